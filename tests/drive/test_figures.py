"""The run's figures: legends that hide no curve (the close-ups' places: test_switch_metrics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.drive import figures


@pytest.fixture
def drawn(monkeypatch):
    """The figures a call drew (kept open: `plt.close` is recorded instead)."""
    kept, close = [], figures.plt.close
    monkeypatch.setattr(figures.plt, "close", kept.append)
    yield kept
    for fig in kept:
        close(fig)


def _legend_boxes(fig):
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
    return [lg.get_window_extent(renderer) for lg in legends], [ax.get_window_extent(renderer) for ax in fig.axes]


def _cruise_series() -> dict[str, np.ndarray]:
    """A run whose measured speed fills the top right of the plot, where a legend used to sit."""
    n = 200
    t = np.arange(n) * 0.05
    v = np.full(n, 2.0)
    return {"t": t, "speed": v, "target_speed": v + 0.01,
            "behavior": np.array(["FOLLOW_LANE"] * 100 + ["TURN_RIGHT"] * 100),
            "steering": np.zeros(n), "steering_cmd": np.zeros(n), "blend": np.zeros(n)}


@pytest.mark.parametrize("draw", [
    lambda s, out: figures.speed_figure(s, out, "speed"),
    lambda s, out: figures.steering_figure(s, out, "steering"),
    lambda s, out: figures.switch_closeup_figure(s, out, "close-up", "FOLLOW_LANE", "TURN_RIGHT"),
])
def test_no_legend_overlaps_the_axes(tmp_path, drawn, draw):
    assert draw(_cruise_series(), tmp_path / "f.png").is_file()
    legends, axes = _legend_boxes(drawn[-1])
    assert legends
    for lg in legends:
        assert not any(lg.overlaps(ax) for ax in axes), (lg, axes)
