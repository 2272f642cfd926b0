"""What a recording is: its settings (`RecordConfig`, `NoiseConfig`), the constants every part of
the recorder shares, and the dataset-level meta.json it writes (`dataset_meta`). Part of the data
recorder `bench/drive/record.py` (its docstring says what is recorded and why).

The operating regime (`bench/drive/regime.py`) decides the expert (speeds, Turn Distance, planned
acceleration and braking within the ECU's limits), the start states and noise per behaviour, the
speed label, the plant's grip and the in-process ECU's limits; the rest is the recorder's own.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from bench.ecu.low_level import ActuatorLimits
from bench.plant.camera import CameraConfig
from bench.plant.simulator import DomainRandomisation, PlantConfig
from nets.dataset import BEHAVIOR_FOLDERS, INPUT_H, INPUT_W
from selector.behaviors import Behavior
from selector.config_checks import check_numbers, interval
from track_tiles.generator import HOLDOUT_SEED_BASE  # seeds >= it: never recorded

from .expert import ExpertConfig, expert_config
from .loop import PILOT_HZ  # DriveCommand cycle
from .plant_setup import PLANT_HZ
from .regime import Entry, Regime, SpeedLabel, load_regime

SHIPPED_SOURCES = ("loop", "city", "speedway", "paper")
LOOKAHEAD = 3  # a source's behaviours are decided from the results of sources < index - LOOKAHEAD
CONTROL_HZ = PLANT_HZ  # plant cycle (VehicleState / ActuatorCommand), as `bench run`
MAX_SOURCES = 20000

BEHAVIORS = {name: Behavior(v) for name, v in BEHAVIOR_FOLDERS.items()}


@dataclass(frozen=True)
class NoiseConfig:
    """Perturbations of the executed command (never of the label): triangular pulses."""

    steer_probability: float = 0.4  # share of episodes with steering pulses
    steer_amplitude: tuple[float, float] = (0.08, 0.25)  # rad, peak, random sign
    steer_duration: tuple[float, float] = (0.25, 0.7)  # s, base of the triangle
    steer_gap: tuple[float, float] = (0.2, 1.0)  # s between pulses (the first starts after one gap)
    speed_probability: float = 0.3  # share of episodes with speed pulses
    speed_amplitude: float = 0.25  # peak fraction of the target, uniform in +-this
    speed_duration: tuple[float, float] = (0.4, 1.2)  # s
    speed_gap: tuple[float, float] = (0.2, 1.0)  # s

    def __post_init__(self) -> None:
        check_numbers(self, {"steer_probability": "[0, 1]", "steer_amplitude": "[0, 1] rad",
                             "steer_duration": "(0, 10] s", "steer_gap": "(0, 10] s", "speed_probability": "[0, 1]",
                             "speed_amplitude": "[0, 1]", "speed_duration": "(0, 10] s", "speed_gap": "(0, 10] s"})


@dataclass(frozen=True)
class RecordConfig:
    seed: int = 0
    frames_per_behavior: int = 24000
    behaviors: tuple[str, ...] = tuple(BEHAVIOR_FOLDERS)
    backend: str = "homography"  # camera backend: pixel-identical to "tiny" on the ground, 4.6x faster
    randomise: bool = False  # the plant's domain randomisation (light, camera pose, ground tint)
    regime: Regime = field(default_factory=lambda: load_regime("robust"))  # expert, starts, noise, labels, plant, ECU
    noise: NoiseConfig = field(default_factory=NoiseConfig)  # the pulses, in the behaviours whose entry has noise
    preroll: tuple[float, float] = (0.05, 0.3)  # m before a turn/crossing window where the car is spawned
    repeats: dict[str, int] = field(default_factory=lambda: {
        "turn_left": 2, "turn_right": 2, "cross_crossing": 5})  # episodes per window and source
    follow_lane_episode: float = 2.5  # m of Follow Lane recorded at most per episode
    follow_lane_spacing: float = 1.6  # m: a Follow Lane window gets one episode per this much of its length
    follow_lane_min_window: float = 0.4  # m: shorter Follow Lane windows are not recorded
    follow_lane_margin: float = 0.0  # m before the next window where Follow Lane recording stops
    max_lateral_offset: float = 0.12  # m from the lane centre: the episode ends (kept frames stay)
    time_limit: float = 12.0  # s per episode
    shipped_every: int = 5  # every n-th source is a shipped layout
    route_candidates: int = 6  # random start/goal pairs tried per source; the most eventful route is taken
    lookahead: int = LOOKAHEAD

    def __post_init__(self) -> None:
        count = lambda text: interval(text, integer=True)  # noqa: E731
        check_numbers(self, {
            "frames_per_behavior": count("[1, 10000000]"), "preroll": "[0, 5] m", "repeats": count("[1, 1000]"),
            "follow_lane_episode": "(0, 100] m", "follow_lane_spacing": "(0, 100] m",
            "follow_lane_min_window": "[0, 100] m", "follow_lane_margin": "[0, 100] m",
            "max_lateral_offset": "(0, 1] m", "time_limit": "(0, 3600] s", "shipped_every": count("[0, 1000]"),
            "route_candidates": count("[1, 1000]"), "lookahead": count("[0, 1000]")})
        unknown = [b for b in self.behaviors if b not in BEHAVIOR_FOLDERS]
        if unknown or not self.behaviors:
            raise ValueError(f"behaviors must be among {', '.join(BEHAVIOR_FOLDERS)}, got {list(self.behaviors)}")

    @property
    def expert(self) -> ExpertConfig:
        """The regime's expert driver."""
        return expert_config(self.regime)

    def entry(self, behavior: str) -> Entry:
        """How `behavior`'s episodes start, and whether their executed commands carry noise."""
        return self.regime.entry[behavior]

    def ecu_limits(self) -> ActuatorLimits:
        """The in-process ECU's limits: the regime's."""
        return self.regime.actuator_limits()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["behaviors"] = list(self.behaviors)
        d["regime"] = self.regime.to_dict()
        d["expert"] = asdict(self.expert)
        return d



def dataset_meta(cfg: RecordConfig) -> dict[str, Any]:
    """Dataset-level meta.json content (the same for every behaviour folder of a recording)."""
    from vehicle_urdf.car_spec import DEFAULT_CAR

    cam = CameraConfig(backend=cfg.backend)
    car = DEFAULT_CAR
    e = cfg.expert
    return {
        "turn_distance": e.turn_distance,
        "stop_distance": e.stop_distance,
        "windows": {
            "definition": "selector.behaviors.behavior_windows(route.instructions, route.length, "
                          "turn_distance, stop_distance)",
            "turn_left": "from turn_distance before the instruction (or the previous window's end) to its end",
            "turn_right": "from turn_distance before the instruction (or the previous window's end) to its end",
            "cross_crossing": "from turn_distance before the junction entry (or the previous window's end) "
                              "to the junction exit",
            "follow_lane": "between the other windows; recorded up to follow_lane_margin before the next window, "
                           "windows shorter than follow_lane_min_window skipped",
            "follow_lane_margin": cfg.follow_lane_margin,
            "follow_lane_min_window": cfg.follow_lane_min_window,
            "frame_rule": "a frame is kept when the route s at which it was rendered lies in [s_start, s_end) "
                          "of the episode's window",
        },
        "labels": _labels(cfg),
        "camera": {
            "width": cam.width, "height": cam.height, "rate_hz": cam.rate_hz, "backend": cam.backend,
            "vfov_deg": math.degrees(car.camera_vfov), "mount_height": car.camera_height,
            "mount_x": car.camera_x, "pitch_deg": math.degrees(car.camera_pitch),
            "texture_px_per_m": cam.texture_px_per_m,
            "input_width": INPUT_W, "input_height": INPUT_H,
            "preprocessing": "nets.dataset.to_net_input: cv2.resize INTER_AREA to input_width x input_height, RGB",
        },
        "plant": {"control_hz": CONTROL_HZ, "pilot_hz": PILOT_HZ, "physics_hz": PlantConfig().physics_hz,
                  "randomisation": asdict(DomainRandomisation(enabled=cfg.randomise)), "grip": cfg.regime.grip},
        "ecu_limits": asdict(cfg.ecu_limits()),
        "regime": cfg.regime.to_dict(),
        "expert": asdict(e),
        "recording": {**cfg.to_dict(), "holdout_seed_base": HOLDOUT_SEED_BASE,
                      "shipped_sources": list(SHIPPED_SOURCES)},
    }


SETPOINT_LABEL = ("follow_lane: the expert's cruise speed; turns and crossings: the expert's planned speed profile at "
                  "s + preview (bench.drive.expert.ExpertDriver.target_speed)")


def _labels(cfg: RecordConfig) -> dict[str, Any]:
    """What the labels are (meta.json `labels`)."""
    steering = ("the expert's pure-pursuit steering (rad, bicycle angle, + left) for the state the frame was rendered "
                "at; clean: the executed command carried the noise")
    if cfg.regime.speed_label is SpeedLabel.SETPOINT:
        return {"steering": steering, "target_speed": SETPOINT_LABEL, "speed_label": SpeedLabel.SETPOINT.value}
    e = cfg.expert
    return {
        "steering": steering,
        "target_speed": "clip(target, v - decel * tau, v + accel * tau) (bench.drive.expert.followable_speed): the "
                        f"set-point target ({SETPOINT_LABEL}) clipped to what the car can follow from its measured "
                        "speed v within tau at the expert's planned acceleration and braking; the executed speed "
                        "command in the window is the same value (times the noise where the entry has noise)",
        "speed_label": SpeedLabel.FOLLOWABLE.value, "tau_s": cfg.regime.label_horizon_s, "accel": e.accel,
        "decel": e.decel,
    }
