"""The pilot of a network run: camera frame -> behaviour networks -> Behavior Selector -> DriveCommand.

What it sees is what a real car would have: the camera frame (through `nets.dataset.to_net_input`,
exactly as the training data was preprocessed), the measured speed, and the route planner's
progress along the route (s, distance to the next instruction, and the localisation's lateral
offset and heading error, which only the interface-aware strategy uses). The pose the drive loop
passes in (x, y, yaw) is not used: the networks steer from the image alone.

Per 20 ms pilot cycle the selector plans which networks it needs (`selector.plan`); they run on
the latest camera frame (20 Hz) in one batched forward pass (`nets.inference`), their outputs
are cached per frame and network set (a new frame, or a different set, runs them again), and the
selector blends them into the command (`selector.command`). The command goes out as the
DriveCommand frame, behaviour and blend coefficient included. Compute per cycle (networks +
selector, wall time) and every behaviour switch (with the vehicle state and whether the next
behaviour's entry interface held) go into the run's results.
"""

from __future__ import annotations

import math
import time
from typing import Mapping

import numpy as np

from nets.dataset import to_net_input
from nets.inference import BehaviorNetworks
from nets.weights import read_manifest
from selector.behavior_selector import BehaviorSelector, NetOutput, SelectorRoute
from selector.behaviors import Behavior
from selector.command import DriveCommand
from selector.interface import VehicleState, interfaces_from_networks_manifest
from selector.route_tracker import RouteProgress
from selector.config_checks import ConfigError, interval
from selector.selector_config import SELECTOR_RANGES, CoefficientMode, SelectorConfig, Strategy

from bench.plant.camera import CameraConfig, camera_settings
from bench.plant.simulator import PlantConfig
from .config import RunConfig
from .expert import ExpertConfig
from .pilot import PilotBase, PilotResults
from .plant_setup import plant_config_for
from .regime import ECU_SHARE, RegimeCheck, weights_mismatch


class SelectorPilot(PilotBase):
    """Drives with the networks through the Behavior Selector; see the module docstring."""

    extra_columns = ("next_behavior", "networks", "holding", "speed_limit", "compute_ms")
    uses_camera = True

    def __init__(self, selector: BehaviorSelector, networks: BehaviorNetworks, strategy: Strategy,
                 regime: RegimeCheck | None = None):
        self.selector = selector
        self.regime = regime  # the run's effective regime and where it differs from the weights'
        self.networks = networks
        self.strategy = Strategy(strategy)
        self._frame: np.ndarray | None = None
        self._frame_id = 0
        self._cache: dict[frozenset, tuple[int, dict[Behavior, NetOutput]]] = {}
        self._speed = 0.0
        self._t = 0.0
        self._last = None  # (command, plan) of the last cycle
        self._compute_s: list[float] = []
        self.network_calls = 0

    def on_frame(self, t: float, image: np.ndarray) -> None:
        self._frame = to_net_input(image)
        self._frame_id += 1
        self._t = t

    def _run_networks(self, needed: frozenset) -> Mapping[Behavior, NetOutput]:
        if not needed:
            return {}
        if self._frame is None:
            raise RuntimeError("no camera frame yet: the plant renders one at the first cycle")
        hit = self._cache.get(needed)
        if hit is not None and hit[0] == self._frame_id:
            return hit[1]
        order = sorted(needed)
        raw = self.networks.predict(self._frame, self._speed, order)
        out = {b: NetOutput(max(0.0, v), steer) for b, (v, steer) in raw.items()}
        self.network_calls += 1
        self._cache[needed] = (self._frame_id, out)
        return out

    def command(self, x: float, y: float, yaw: float, speed: float, progress: RouteProgress) -> DriveCommand:
        del x, y, yaw  # not used: see the module docstring
        self._speed = speed
        t0 = time.perf_counter()
        cmd, plan = self.selector.step(progress.s, VehicleState.from_progress(progress, speed), self._run_networks,
                                       t=self._t)
        self._compute_s.append(time.perf_counter() - t0)
        self._last = (cmd, plan)
        return cmd

    @property
    def stop_decel(self) -> float:
        """The braking the selector plans to stop with (route requests: GOAL_TOO_CLOSE)."""
        decel = self.selector.config.stop_decel
        if decel is None:  # build_selector_pilot always sets it; a selector without one never brakes to a stop
            raise ValueError("the selector config has no stop_decel: route requests need the braking to plan with")
        return float(decel)

    def replace_route(self, route, speed: float) -> None:
        """Drive `route` from now on (a command centre's new destination); `speed` is not needed:
        the selector's windows do not depend on it."""
        del speed
        self.selector.replace_route(SelectorRoute.from_route(route, self.selector.config))

    def extra_row(self) -> dict:
        cmd, plan = self._last
        return {"next_behavior": plan.next.name if plan.next is not None else "",
                "networks": "+".join(b.name for b in sorted(plan.networks)),
                "holding": int(plan.holding),
                "speed_limit": plan.speed_limit if plan.speed_limit is not None else float("nan"),
                "compute_ms": self._compute_s[-1] * 1e3}

    def status_text(self) -> str:
        if self._last is None:
            return self.strategy.value
        cmd, plan = self._last
        nxt = f" -> {plan.next.name} blend {plan.blend:.2f}" if plan.next is not None and plan.blend > 0 else ""
        return f"{self.strategy}: {cmd.behavior.name}{nxt}  v* {cmd.target_speed:.2f} m/s"

    def results(self) -> PilotResults:
        switches = [s.to_dict() for s in self.selector.switches]
        ms = np.asarray(self._compute_s) * 1e3 if self._compute_s else np.zeros(1)
        summary = {"strategy": self.strategy.value, "weights": str(self.networks.source or ""),
                   "switches": len(switches), "interface_violations": sum(1 for s in switches if not s["interface_ok"]),
                   "compute_ms_per_cycle": {"mean": float(ms.mean()), "p50": float(np.percentile(ms, 50)),
                                            "p99": float(np.percentile(ms, 99)), "max": float(ms.max())},
                   "network_calls": self.network_calls}
        return PilotResults(summary, switches)


def _follow_lane_speed(manifest: Mapping) -> float:
    """Follow Lane's trained speed (the 95th percentile of its speed labels), 2 m/s if unknown."""
    try:
        return float(manifest["networks"]["follow_lane"]["entry_interface"]["entry_target_speed"]["p95"])
    except (KeyError, TypeError, ValueError):
        return 2.0


def build_selector_pilot(config: RunConfig, run, log=print) -> tuple[SelectorPilot, PlantConfig, dict]:
    """The pilot, the plant settings it needs (its camera as the networks were trained with) and
    the effective settings for config.json."""
    weights = config.weights_folder()
    manifest = read_manifest(weights)
    # The run's regime, its Turn Distance the weights' unless the run sets one; every way it differs
    # from the regime the weights were trained in is a warning (the Turn Distance's too).
    regime = config.effective_regime(weights_turn_distance=float(manifest["turn_distance"]))
    mismatch = tuple(weights_mismatch(regime, manifest, f"{weights}/manifest.json"))
    for line in mismatch:
        log(f"regime   WARNING {line}")
    camera = CameraConfig(backend=config.camera_backend, texture_px_per_m=config.texture_px_per_m)
    networks = BehaviorNetworks.load(weights, camera=camera_settings(camera))
    # The Stop window: long enough to brake from Follow Lane's speed at the expert's planned braking
    # (the networks never drive Stop; its steering is Follow Lane's), so a car arriving at cruise
    # speed stops at the goal rather than past it. 0.5 m (the data's) would need 4 m/s^2 from 2 m/s.
    # Every braking the selector plans with stays within what the regime's ECU gives.
    cruise = max(_follow_lane_speed(manifest), regime.cruise_speed)
    stop_decel = regime.planned_decel(ExpertConfig.decel)
    stop_distance = max(float(manifest.get("stop_distance", 0.5)), cruise ** 2 / (2 * stop_decel))
    longest = interval(SELECTOR_RANGES["stop_distance"]).hi
    if stop_distance > longest:  # name the knob the user set, not the selector's derived field
        least = math.ceil(cruise ** 2 / (2 * longest) / ECU_SHARE * 1000) / 1000  # rounded up: enough
        raise ConfigError(f"the regime's ECU braking, ecu_max_decel {regime.ecu_max_decel:g} m/s^2 (--ecu-max-decel or "
                          f"the regime file), is too weak to stop from Follow Lane's {cruise:g} m/s within the "
                          f"{longest:g} m the selector's Stop window may span: give at least {least:g} m/s^2")
    selector_cfg = SelectorConfig(
        config.strategy, regime.turn_distance, stop_distance=stop_distance, stop_decel=stop_decel,
        transition_speed=regime.turn_speed, comfort_decel=regime.planned_decel(SelectorConfig.comfort_decel),
        coefficient=config.interpolation,
        interpolation_distance=config.interpolation_distance
        if config.interpolation is CoefficientMode.INTERPOLATION_DISTANCE else None,
        blend_steering=config.blend_steering, interfaces=interfaces_from_networks_manifest(manifest))
    selector = BehaviorSelector.for_route(run.route, selector_cfg)
    plant_cfg = plant_config_for(config, camera, grip=regime.grip)
    effective = {"selector": selector_cfg.to_dict(),
                 "networks": {"weights": weights, "manifest_turn_distance": manifest["turn_distance"],
                              "regime": (manifest.get("regime") or {}).get("name"), "regime_mismatch": list(mismatch),
                              "data_hash": {k: v.get("data_hash") for k, v in manifest.get("networks", {}).items()
                                            if isinstance(v, dict)}}}
    check = RegimeCheck(regime, mismatch)
    return SelectorPilot(selector, networks, config.strategy, check), plant_cfg, effective

