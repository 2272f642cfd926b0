"""The run configuration: one typed, validated dataclass per run, written next to its results.

A run is configured from defaults, then an optional YAML/JSON file (`--config`), then command
line flags. Unknown keys and wrong types are errors that name the file and the key, so a typo
in a config file never silently falls back to a default. Every number must be finite and inside
the interval `RUN_RANGES` gives it (`selector/config_checks.py`): the error names the key, and
the file and line (or the flag) it came from. The choices are enums (`Strategy`, `PilotKind`,
`EcuKind`, `Clock`, `CoefficientMode`, `OnCaptureLoss`, `Figures`): a file or a flag gives their values as
strings, config.json records them as those strings. config.json is strict JSON (no NaN, no
Infinity). The bus fields are python-can's own options (`-i/--interface`, `-c/--channel`,
`--bus-kwargs`) plus the bench's `--run-id`, with the same names as keys.

The operating regime (`regime`: a preset of bench/drive/regimes.yaml or a regime file) with the
run's knobs on top (`ecu_max_decel`, `ecu_max_accel`, `grip`, `turn_distance`; 0 keeps the
regime's, or for the Turn Distance the weights') is the run's effective regime
(`RunConfig.effective_regime`); the weights default to the regime's (`nets/weights/<name>`).
"""

from __future__ import annotations

import dataclasses
import enum
import os
import re
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from selector.config_checks import (ConfigError, check_numbers, compose_config_yaml, finite_number, load_config_yaml,
                                    read_config_text, refuse_duplicate_keys, yaml_error_line)
from selector.route_planner import TURN_MAX_RADIUS_RANGE
from selector.selector_config import CoefficientMode, Strategy
from track_tiles.render import PX_PER_M_RANGE

from bench.bus.capture import OnCaptureLoss
from bench.bus.selection import BusConfig, new_run_id, resolve_bus_config
from bench.nodes.faults import FaultConfig
from bench.nodes.route_link import parse_route_requests
from .regime import Regime, load_regime

__all__ = ["Clock", "EcuKind", "Figures", "PilotKind", "RUN_RANGES", "RunConfig", "Strategy", "build_config"]


class PilotKind(enum.StrEnum):
    """Who drives a run."""

    NETS = "nets"  # camera -> behaviour networks -> Behavior Selector (one run per strategy)
    EXPERT = "expert"  # the privileged, map-aware expert driver (the networks' teacher)


class EcuKind(enum.StrEnum):
    """Where the actuator ECU of a run is."""

    EMULATOR = "emulator"  # our emulator process on the bus, started by the run
    EXTERNAL = "external"  # an ECU already on the bus (a real one); the run starts none
    INPROCESS = "inprocess"  # the same ECU logic and frames in the bench's process, no bus


class Figures(enum.StrEnum):
    """Which runs draw route.png, speed.png and path.png (bench/drive/run_figures.py)."""

    ALL = "all"  # every run (a single run's default)
    NOT_CLEAN = "not-clean"  # only runs that were not clean: the ones a user opens (a campaign's default)
    NONE = "none"  # no run; `python -m bench figures RUN` draws them later


class Clock(enum.StrEnum):
    """Whose clock paces the plant cycle."""

    LOCKSTEP = "lockstep"  # the plant steps when the ECU has answered: deterministic
    REALTIME = "realtime"  # the DBC's cycles on the wall clock (a real ECU)


# Keys a config file may still have from before the bus options took python-can's names: the
# error names the new key.
RENAMED_KEYS = {"bus_interface": "interface", "bus_channel": "channel", "bus_run_id": "run_id"}


# The interval of every number of a run (see selector/config_checks.py). time_limit is bounded
# (a day) so that its cycle count, time_limit x 100 Hz, is a sane integer; the texture's
# resolution so that the ground texture stays an image the renderer and the memory take (the
# default 256 px/m is the measured knee, bench/plant/camera.py; 1024 px/m makes a 10 m layout a
# 10240 px square).
RUN_RANGES = {
    "texture_px_per_m": PX_PER_M_RANGE,
    "turn_max_radius": TURN_MAX_RADIUS_RANGE,
    "time_limit": "(0, 86400] s",
    "fault_drop_pct": "[0, 100] %",
    "fault_corrupt_pct": "[0, 100] %",
    "fault_duplicate_pct": "[0, 100] %",
    "fault_delay_pct": "[0, 100] %",
    "fault_delay_cycles": "[1, 1000] plant cycles",
    "turn_distance": "[0, 10] m",
    "interpolation_distance": "(0, 10] m",
    "ecu_max_decel": "[0, 20] m/s^2",
    "ecu_max_accel": "[0, 20] m/s^2",
    "grip": "[0, 2]",
    "rt_priority": "[0, 98]",
}
REGIME_KNOBS = ("ecu_max_decel", "ecu_max_accel", "grip", "turn_distance")  # 0 in RunConfig: the regime's value
WEIGHTS_ROOT = "nets/weights"  # the shipped weights, one folder per regime preset


@dataclass(frozen=True)
class RunConfig:
    layout: str = "paper"  # shipped layout name or layout YAML path
    route: str = "default"  # a route of the layout
    out: str = "build/paper"  # run folder
    texture_px_per_m: float = 256.0  # ground texture resolution for the simulator
    turn_max_radius: float = 1.0  # bends tighter than this are turns; gentler curves are Follow Lane
    time_limit: float = 120.0  # s of simulated time before a run is given up (timeout)
    seed: int = 0  # plant seed (domain randomisation, if enabled)
    gui: bool = False  # open PyBullet's window (needs a display)
    ecu: EcuKind = EcuKind.EMULATOR  # where the actuator ECU is (EcuKind)
    interface: str = ""  # python-can interface (-i); "" = python-can's config, else vcan0, else host-local
    channel: str = ""  # python-can channel (-c) for the interface
    bus_kwargs: dict = field(default_factory=dict, hash=False)  # further bus options (--bus-kwargs, -b, --fd, --data-bitrate)
    run_id: str = ""  # host-local bus: the run id of its group and port ("" = a fresh one per run)
    capture_formats: str = "log"  # comma-separated: log (always), asc, blf
    clock: Clock = Clock.LOCKSTEP  # lockstep: the plant waits for each ActuatorCommand; realtime: wall-clock cycles
    rt_priority: int = 20  # realtime: SCHED_FIFO priority of the loop and the emulator, memory locked, GC held; 0 = none of it
    fault_drop_pct: float = 0.0  # fault insertion on the pilot's DriveCommand frames (seeded)
    fault_corrupt_pct: float = 0.0
    fault_duplicate_pct: float = 0.0
    fault_delay_pct: float = 0.0
    fault_delay_cycles: int = 2
    fault_seed: int = 0
    pilot: PilotKind = PilotKind.NETS  # nets: camera -> behaviour networks -> Behavior Selector; expert: the expert
    strategy: Strategy = Strategy.INTERPOLATION  # the selector's strategy (one per run; the CLI expands "all")
    regime: str = "robust"  # the operating regime: a preset of bench/drive/regimes.yaml or a regime YAML path
    ecu_max_decel: float = 0.0  # m/s^2, the ECU's braking limit; 0 = the regime's
    ecu_max_accel: float = 0.0  # m/s^2, the ECU's acceleration limit; 0 = the regime's
    grip: float = 0.0  # tyre friction coefficient of the plant; 0 = the regime's
    weights: str = ""  # folder of the networks' weights and manifest.json; "" = nets/weights/<regime name>
    turn_distance: float = 0.0  # m; 0 = the networks' manifest value (the training data's); else an experiment
    blend_steering: bool = False  # interpolate steering too (the paper found it destabilising)
    interpolation: CoefficientMode = CoefficientMode.TURN_DISTANCE  # coefficient from the turn_distance (the paper's) or interpolation_distance
    interpolation_distance: float = 1.0  # m, for interpolation = "interpolation_distance"
    camera_backend: str = "homography"  # tiny (TinyRenderer) or homography (same ground image, 4.6x faster)
    figures: Figures = Figures.ALL  # which runs draw route.png, speed.png, path.png (all | not-clean | none)
    video: bool = False  # write video.mp4: chase view and car camera with behaviour and blend
    route_requests: str = ""  # scripted command centre: "T@X,Y; ..." new goals at run times T (s)
    on_capture_loss: OnCaptureLoss = OnCaptureLoss.CONTINUE  # the capture process ended mid-drive: continue | stop

    def __post_init__(self) -> None:
        for f in fields(self):  # a value of an enum field may come as its string (a caller, a worker's dict)
            default = f.default
            if isinstance(default, enum.Enum):
                object.__setattr__(self, f.name, _choice(f.name, getattr(self, f.name), type(default)))
        check_numbers(self, RUN_RANGES)
        if not str(self.out).strip():
            raise ConfigError("out: give a folder (an empty path would write the run into the current folder)")
        if not isinstance(self.bus_kwargs, dict) or not all(isinstance(k, str) for k in self.bus_kwargs):
            raise ConfigError(f"bus_kwargs must be a mapping of option names to values, got {self.bus_kwargs!r}")
        if self.gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                                 or os.environ.get("WAYLAND_DISPLAY")):
            # PyBullet's GUI without one prints "cannot connect to X server" and ends the process
            raise ConfigError("gui: PyBullet's window needs a display, and DISPLAY is not set (leave gui off, "
                              "or --video for a recording of the run)")
        if self.camera_backend not in ("tiny", "homography"):
            raise ConfigError(f"camera_backend must be 'tiny' or 'homography', got {self.camera_backend!r}")
        unknown = set(self.capture_formats.split(",")) - {"log", "asc", "blf"}
        if unknown:
            raise ConfigError(f"capture_formats: unknown format(s) {', '.join(repr(u) for u in sorted(unknown))} "
                              "(log, asc, blf, comma-separated)")
        if self.clock is Clock.REALTIME and self.ecu is EcuKind.INPROCESS:
            raise ConfigError("clock 'realtime' needs an ECU on a bus (ecu 'emulator' or 'external')")
        if self.ecu is EcuKind.INPROCESS:  # no bus: a bus or a capture asked for would silently be none
            asked = [name for name, value, unset in (("interface (-i)", self.interface, ""),
                                                     ("channel (-c)", self.channel, ""),
                                                     ("bus_kwargs (--bus-kwargs, -b, --fd)", self.bus_kwargs, {}),
                                                     ("capture_formats", self.capture_formats, "log"))
                     if value != unset]
            if asked:
                raise ConfigError(f"ecu 'inprocess' has no bus and captures nothing: {', '.join(asked)} would be "
                                  "ignored (use ecu 'emulator' or 'external', or leave them out)")
        try:
            self.faults()
        except ValueError as exc:
            raise ConfigError(f"fault settings: {exc}") from None
        try:
            requests = parse_route_requests(self.route_requests)
        except ValueError as exc:
            raise ConfigError(f"route_requests: {exc}") from None
        late = [t for t, _ in requests if t >= self.time_limit]
        if late:  # it would never be sent, and the run would not say so
            raise ConfigError(f"route_requests: a request at {late[0]:g} s comes at or after the time limit "
                              f"({self.time_limit:g} s): it would never be sent")
        self.effective_regime()  # the regime loads and the knobs fit it

    def effective_regime(self, weights_turn_distance: float | None = None) -> Regime:
        """The run's regime: the preset or file `regime` with the knobs that are set; the Turn
        Distance is `turn_distance` if set, else the weights' (`weights_turn_distance`, their
        training data's), else the regime's."""
        return load_regime(self.regime).with_overrides(
            ecu_max_decel=self.ecu_max_decel, ecu_max_accel=self.ecu_max_accel, grip=self.grip,
            turn_distance=self.turn_distance or weights_turn_distance)

    def weights_folder(self) -> str:
        """`weights`, or the regime's shipped weights: nets/weights/<regime name> of the working
        directory (a checkout; shown as that short path), else of the installed package, else
        that short path (to name in the error: no weights for this regime yet)."""
        if self.weights:
            return self.weights
        name = load_regime(self.regime).name
        here = f"{WEIGHTS_ROOT}/{name}"
        import nets  # its package folder (nets/__init__ imports nothing heavy)

        installed = Path(nets.__file__).resolve().parent / "weights" / name
        return str(installed) if not Path(here).is_dir() and installed.is_dir() else here

    def layout_route(self) -> tuple[Any, Any]:
        """The run's layout and its route (track_tiles.layout; no PyBullet): a layout that is not
        one, or a route it does not have, is one line before the plant is imported."""
        from track_tiles.layout import load_layout

        layout = load_layout(self.layout)
        if self.route not in layout.routes:
            raise ConfigError(f"layout {layout.name!r} has no route {self.route!r} "
                              f"(it has: {', '.join(layout.routes) or 'none'})")
        return layout, layout.routes[self.route]

    def faults(self) -> FaultConfig:
        return FaultConfig(drop_pct=self.fault_drop_pct, corrupt_pct=self.fault_corrupt_pct,
                           duplicate_pct=self.fault_duplicate_pct, delay_pct=self.fault_delay_pct,
                           delay_cycles=self.fault_delay_cycles, seed=self.fault_seed)

    def to_dict(self) -> dict[str, Any]:
        """Plain values: the enums as their strings (config.json, a worker's task)."""
        return {k: v.value if isinstance(v, enum.Enum) else v for k, v in dataclasses.asdict(self).items()}


def _choice(name: str, value: Any, want: type[enum.Enum], source: str | None = None) -> Any:
    """`value` as a member of the enum `want` (from the member or its string), else a ConfigError
    naming the key (and the file and line, or the command line, when known)."""
    try:
        return want(value)
    except ValueError:
        where = f"{source}: " if source else ""
        raise ConfigError(f"{where}`{name}` must be one of {', '.join(m.value for m in want)}, "
                          f"got {value!r}") from None


def _typed(name: str, value: Any, default: Any, source: str) -> Any:
    want = type(default)
    if isinstance(default, enum.Enum):
        return _choice(name, value, want, source)
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, want) or isinstance(value, bool) != isinstance(default, bool):
        kind = {dict: "a mapping", int: "an integer", float: "a number", bool: "true or false", str: "text"}.get(
            want, f"a {want.__name__}")
        raise ConfigError(f"{source}: `{name}` must be {kind}, got {value!r}")
    shown = f"--{name.replace('_', '-')}" if source == "command line" else name
    if name in RUN_RANGES:  # here, where the file and line or the flag are still known
        allowed = RUN_RANGES[name]
        if name in REGIME_KNOBS and value != 0:  # 0 is the marker (_not_zero); a value set is > 0
            allowed = "(" + allowed[1:]
        finite_number(shown, value, allowed, source)
    if name == "regime":  # a preset's name, or a file (its errors name their file and line)
        try:
            load_regime(value)
        except ConfigError as exc:
            if Path(value).suffix in (".yaml", ".yml", ".json") or "/" in value:
                raise
            raise ConfigError(f"{source}: {shown}: {exc}") from None
    return value


def _key_lines(text: str, source: str, section: str | None = None) -> dict[Any, int]:
    """Line (1-based) of each top-level key of a YAML/JSON mapping (or of its mapping `section`), for
    error messages; a key given twice anywhere is refused (YAML would silently keep the last)."""
    try:
        root = compose_config_yaml(text)
    except yaml.YAMLError:
        return {}
    refuse_duplicate_keys(root, source)
    if isinstance(root, yaml.MappingNode) and section is not None:
        root = next((v for k, v in root.value if isinstance(k, yaml.ScalarNode) and k.value == section), None)
    if not isinstance(root, yaml.MappingNode):
        return {}
    return {k.value: k.start_mark.line + 1 for k, _ in root.value if isinstance(k, yaml.ScalarNode)}


RUN_SECTION = "run"  # a run folder's config.json: its run settings are under "run"


def _run_folder_config(data: dict) -> bool:
    """True for the config.json a run writes (RunFolder.write_config): "run" holds the settings,
    the other sections are what they resolved to."""
    return isinstance(data.get(RUN_SECTION), dict) and "layout" in data[RUN_SECTION]


def _file_settings(file: str | Path) -> tuple[str, dict, dict, bool]:
    """A config file's (source, settings, key lines, whether it is a run's config.json): a run
    folder's config.json gives its run settings (all but its out)."""
    source = str(file)
    text = read_config_text(file)
    try:
        data = load_config_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(yaml_error_line(source, exc)) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a config file is a mapping of keys to values")
    rerun = _run_folder_config(data)  # a run's own config.json: that run again
    lines = _key_lines(text, source, RUN_SECTION if rerun else None)
    if rerun:  # its 0s are the regime's values, as written; its out is the run it came from
        data = {k: v for k, v in data[RUN_SECTION].items() if k != "out"}
    return source, data, lines, rerun


def file_keys(file: str | Path | None) -> set[str]:
    """The settings a config file gives (a knob given as null is not given)."""
    if file is None:
        return set()
    return {k for k, v in _file_settings(file)[1].items() if not (k in REGIME_KNOBS and v is None)}


def build_config(file: str | Path | None = None, **overrides: Any) -> RunConfig:
    """Defaults, then the file's keys, then the overrides that are not None. The file may be a run
    folder's config.json: its run settings, all but its out, which the overrides must give (the
    rerun would overwrite the run it came from)."""
    defaults = RunConfig()
    known = {f.name for f in fields(RunConfig)}
    values: dict[str, Any] = {}
    origin: dict[str, str] = {}  # where each value came from (file:line, command line), for RunConfig's errors
    if file is not None:
        source, data, lines, rerun = _file_settings(file)
        if rerun and overrides.get("out") is None:
            raise ConfigError(f"{source}: a run's config.json drives that run again: give --out, the new run's "
                              "folder (the default may be the run's own, and would be overwritten)")
        for key, value in data.items():
            line = lines.get(key) or lines.get(str(key))  # a key YAML read as a number: its line by its text
            where = f"{source}:{line}" if line else source
            if key in RENAMED_KEYS:
                raise ConfigError(f"{where}: `{key}` is now `{RENAMED_KEYS[key]}` (python-can's option name)")
            if key not in known:
                raise ConfigError(f"{where}: unknown key `{key}` (known: {', '.join(sorted(known))})")
            if key in REGIME_KNOBS and value is None:  # null: the regime's value (as config.json writes it)
                continue
            values[key] = _typed(key, value, getattr(defaults, key), where)
            origin[key] = where
            if not rerun:  # a run's config.json of before null was written has 0 for the regime's
                _not_zero(key, values[key], where)
    for key, value in overrides.items():
        if value is not None:
            values[key] = _typed(key, value, getattr(defaults, key), "command line")
            origin[key] = "command line"
            _not_zero(key, values[key], "command line")
    try:
        return RunConfig(**values)
    except ConfigError as exc:  # a check of RunConfig's own: say where the value it names came from
        named = [k for k in origin if re.match(rf"`?{k}`?\b", str(exc)) and origin[k] != "command line"]
        if named:  # a file's value (a flag's names itself)
            raise ConfigError(f"{origin[max(named, key=len)]}: {exc}") from None
        raise


def _not_zero(key: str, value: Any, where: str) -> None:
    """A regime knob given as 0 would silently mean "the regime's" (RunConfig's marker): refused;
    a file says null (or leaves the key out) for the regime's value."""
    if key in REGIME_KNOBS and value == 0:
        name = "--" + key.replace("_", "-") if where == "command line" else key
        leave = "leave it out" if where == "command line" else "null or leave it out"
        default = "the weights' value, else the regime's" if key == "turn_distance" else "the regime's value"
        raise ConfigError(f"{where}: {name} must be > 0 ({leave} for {default})")


def run_bus_config(config: RunConfig) -> BusConfig:
    """The bus of a run: python-can's configuration (`-i/--interface`, `-c/--channel`,
    `--bus-kwargs`, CAN_INTERFACE/CAN_CHANNEL/CAN_CONFIG, ~/can.conf), else vcan0, else the
    host-local bus of `run_id`. With our emulator a fresh run id per run (parallel runs never hear
    each other); an external ECU is already there: `run_id` or SELECTOR_BENCH_RUN_ID (default
    "default": where `python -m bench emulator` started alone listens)."""
    run_id = config.run_id or (None if config.ecu is EcuKind.EXTERNAL else new_run_id())
    return resolve_bus_config(config.interface or None, config.channel or None, run_id=run_id, **config.bus_kwargs)
