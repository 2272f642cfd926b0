"""A run's regime reaches the ECU: the emulator process gets its limits as flags, the in-process ECU
as its config; with the regime's own numbers a run is today's (issue 11)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.drive.config import RunConfig
from bench.drive.metrics import read_time_series
from bench.drive.run import drive_configured, prepare


def _launch(tmp_path, ecu: str, **knobs) -> dict:
    config = RunConfig(layout="paper", out=str(tmp_path / ecu), strategy="basic", ecu=ecu, time_limit=1.2, **knobs)
    drive_configured(config, prepare(config), log=lambda line: None)
    return read_time_series(tmp_path / ecu / "series.csv")


@pytest.mark.slow
@pytest.mark.parametrize("ecu", ["emulator", "inprocess"])
def test_the_ecu_accelerates_within_the_regime_limit(tmp_path, ecu):
    """The launch: Follow Lane asks for cruise speed from standstill, so the ECU's acceleration
    limit is what the car's speed follows."""
    today = _launch(tmp_path / "today", ecu)
    soft = _launch(tmp_path / "soft", ecu, ecu_max_accel=0.5)
    at = lambda series, t: float(np.interp(t, series["t"], series["speed"]))  # noqa: E731
    assert at(today, 1.0) > 1.2  # the regime's 2.0 m/s^2
    assert 0.3 < at(soft, 1.0) < 0.5 + 0.05  # 0.5 m/s^2 (the plant lags the wheel-speed target a little)
    rise = np.diff(soft["speed"]) / np.diff(soft["t"])
    assert np.percentile(rise, 95) < 0.5 * 1.2
