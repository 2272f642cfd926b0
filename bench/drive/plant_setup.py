"""The plant as the bench drives it: the one place that builds a drive's `PlantConfig`.

Every drive of the bench (a run, a recording episode, a closed-loop trial, a benchmark) steps the
plant once per DBC plant cycle, the VehicleState / ActuatorCommand cycle of 10 ms, and runs the
pilot every second cycle (`bench.drive.loop.PILOT_HZ`). `PlantConfig`'s own default (50 Hz) is
the plant's standalone one; the bench's cycle is set here and nowhere else.
"""

from __future__ import annotations

from bench.plant.camera import CameraConfig
from bench.plant.simulator import DomainRandomisation, PlantConfig

from .config import RunConfig

PLANT_HZ = 100  # the DBC's VehicleState / ActuatorCommand cycle (10 ms); tests check it against the DBC


def bench_plant_config(*, seed: int = 0, gui: bool = False, camera: CameraConfig | None = None,
                       randomisation: DomainRandomisation | None = None, grip: float | None = None) -> PlantConfig:
    """The plant of a bench drive: the DBC's plant cycle, and what the caller sets (`grip`: the
    regime's tyre friction; None the car's own)."""
    return PlantConfig(control_hz=PLANT_HZ, seed=seed, gui=gui, camera=camera or CameraConfig(),
                       randomisation=randomisation or DomainRandomisation(), grip=grip)


def plant_config_for(config: RunConfig, camera: CameraConfig | None = None, grip: float | None = None) -> PlantConfig:
    """The plant of the run `config`; `camera` as the pilot needs it (the networks: as trained;
    the expert: the default, never rendered); `grip` the run's effective regime's (None: the
    config's regime's, with its `grip` knob)."""
    if grip is None:
        grip = config.effective_regime().grip
    return bench_plant_config(seed=config.seed, gui=config.gui, camera=camera, grip=grip)
