"""Figures of one run, for people: speeds and the paper's squared speed error over time, with the
behaviour switches marked, close-ups of stretches of it, and the driven path over the track.

matplotlib with the Agg backend (no display needed); PNG files next to the run's results. Every
legend sits outside the axes (right of them, or below a close-up), so it hides no curve.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from selector.behaviors import Behavior  # noqa: E402

from .metrics import launch_end_index, switch_indices  # noqa: E402

BEHAVIOR_COLOURS = {
    Behavior.FOLLOW_LANE.name: "#9e9e9e",
    Behavior.TURN_LEFT.name: "#1e5adc",
    Behavior.TURN_RIGHT.name: "#e67814",
    Behavior.CROSS_CROSSING.name: "#9628aa",
    Behavior.TRANSITION.name: "#f0c419",
    Behavior.STOP.name: "#dc1e1e",
}


def _behaviour_bands(ax, t: np.ndarray, behavior: np.ndarray) -> None:
    edges = np.concatenate(([0], switch_indices(behavior), [len(t) - 1]))
    seen = set()
    for i0, i1 in zip(edges[:-1], edges[1:]):
        name = str(behavior[i0])
        ax.axvspan(t[i0], t[i1], color=BEHAVIOR_COLOURS.get(name, "#cccccc"), alpha=0.15, lw=0,
                   label=name.replace("_", " ").lower() if name not in seen else None)
        seen.add(name)


def _legend_right(ax) -> None:
    """The axes' legend right of them, outside (constrained layout makes the room)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)


def speed_figure(series: dict[str, np.ndarray], out: str | Path, title: str) -> Path:
    """Top: target ('predicted') and measured speed; bottom: their squared error, switches and
    the launch's end marked."""
    t, v, vt, beh = series["t"], series["speed"], series["target_speed"], series["behavior"]
    err = (vt - v) ** 2
    sw = switch_indices(beh)
    k = launch_end_index(vt, v)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True, constrained_layout=True)
    _behaviour_bands(ax1, t, beh)
    ax1.plot(t, vt, color="#333333", lw=1.2, label="commanded speed")
    ax1.plot(t, v, color="#1b9e77", lw=1.5, label="measured speed")
    ax1.set_ylabel("speed (m/s)")
    _legend_right(ax1)
    ax1.set_title(title)
    ax2.plot(t, err, color="#d95f02", lw=1.2, label="squared error")
    ax2.plot(t[sw], err[sw], "o", color="red", ms=5, label="behaviour switch")
    after = ""
    if k is not None:
        ax2.axvline(t[k], color="#555555", lw=1, ls=":", label="launch ends")
        after = f", after the launch {np.mean(err[k:]):.4f}"
    ax2.set_ylabel("squared speed error (m/s)$^2$")
    ax2.set_xlabel("time (s)")
    ax2.set_title(f"mean {np.mean(err):.4f}{after}" if len(err) else "", fontsize=9, loc="left")
    _legend_right(ax2)
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def path_overlay(canvas, series: dict[str, np.ndarray]) -> None:
    """Draw the driven path (coloured by behaviour) on a track picture's canvas."""
    xy = np.stack([series["x"], series["y"]], axis=1)
    beh = series["behavior"]
    edges = np.concatenate(([0], switch_indices(beh), [len(xy) - 1]))
    for i0, i1 in zip(edges[:-1], edges[1:]):
        colour = BEHAVIOR_COLOURS.get(str(beh[i0]), "#ffffff").lstrip("#")
        rgb = tuple(int(colour[k:k + 2], 16) for k in (0, 2, 4))
        if i1 > i0:
            canvas.polyline(xy[i0:i1 + 1], rgb, 3)


def _closeup(series: dict[str, np.ndarray], t0: float, t1: float, out: str | Path, title: str,
             spike: int | None = None) -> Path:
    """Speeds (top) and squared error (bottom) between t0 and t1, every switch in it a dashed
    line; one legend below both axes."""
    t, v, vt, beh = series["t"], series["speed"], series["target_speed"], series["behavior"]
    sel = (t >= t0) & (t <= t1)
    err = (vt - v) ** 2
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.4, 5.6), sharex=True, layout="constrained")
    _behaviour_bands(ax1, t[sel], beh[sel])
    ax1.plot(t[sel], vt[sel], color="#333333", lw=1.2, label="commanded")
    ax1.plot(t[sel], v[sel], color="#1b9e77", lw=1.5, label="measured")
    ax1.set_ylabel("speed (m/s)")
    ax1.set_title(title, fontsize=9)
    ax2.plot(t[sel], err[sel], color="#d95f02", lw=1.2, label="squared error")
    for n, i in enumerate(i for i in switch_indices(beh) if t0 <= t[i] <= t1):
        ax2.axvline(t[i], color="red", lw=1, ls="--", label="switch" if n == 0 else None)
    if spike is not None:
        ax2.plot([t[spike]], [err[spike]], "v", color="black", ms=6, label=f"peak {err[spike]:.3f}")
    ax2.set_ylabel("squared error (m/s)$^2$")
    ax2.set_xlabel("time (s)")
    ax2.set_xlim(max(t0, float(t[0])), min(t1, float(t[-1])))  # the stretch asked for, as far as the run has it
    handles = [h for ax in (ax1, ax2) for h in ax.get_legend_handles_labels()[0]]
    labels = [lb for ax in (ax1, ax2) for lb in ax.get_legend_handles_labels()[1]]
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def switch_closeup_figure(series: dict[str, np.ndarray], out: str | Path, title: str,
                          before: str = "FOLLOW_LANE", after: str = "TURN_RIGHT", half_window_s: float = 1.5) -> Path | None:
    """The paper's close-up: squared speed error and speeds around the first `before` -> `after`
    switch (the paper shows Follow Lane -> Turn Right). None if the run has no such switch."""
    t, beh = series["t"], series["behavior"]
    sw = [i for i in switch_indices(beh) if str(beh[i - 1]) == before and str(beh[i]) == after]
    if not sw:
        return None
    i = sw[0]
    return _closeup(series, t[i] - half_window_s, t[i] + half_window_s, out,
                    f"{title}: {before.lower()} -> {after.lower()} at {t[i]:.2f} s")


def spike_closeup_figure(series: dict[str, np.ndarray], out: str | Path, title: str,
                         half_window_s: float = 1.5) -> Path | None:
    """Around the run's largest squared speed error after the launch (the paper shows the
    transition run's). None if the car never reached its commanded speed."""
    t, v, vt = series["t"], series["speed"], series["target_speed"]
    k = launch_end_index(vt, v)
    if k is None:
        return None
    err = (vt - v) ** 2
    i = k + int(np.argmax(err[k:]))
    return _closeup(series, t[i] - half_window_s, t[i] + half_window_s, out,
                    f"{title}: largest error after the launch, at {t[i]:.2f} s", spike=i)


def _segments(behavior: np.ndarray, name: str) -> list[tuple[int, int]]:
    """(first row, last row) of every stretch with `name` in control."""
    edges = [0, *switch_indices(behavior), len(behavior)]
    return [(a, b - 1) for a, b in zip(edges[:-1], edges[1:]) if str(behavior[a]) == name]


def stretch_closeup_figure(series: dict[str, np.ndarray], out: str | Path, title: str,
                           first: str = "TURN_RIGHT", near: str = "CROSS_CROSSING",
                           margin_s: float = 1.0) -> Path | None:
    """From `margin_s` before to `margin_s` after the first `first` stretch and the `near` stretch
    closest to it in time (the paper shows hybrid around Turn Right and a Cross Crossing). None if
    the run has no stretch of one of them."""
    t, beh = series["t"], series["behavior"]
    firsts, nears = _segments(beh, first), _segments(beh, near)
    if not firsts or not nears:
        return None
    a = firsts[0]
    b = min(nears, key=lambda seg: min(abs(t[seg[0]] - t[a[1]]), abs(t[a[0]] - t[seg[1]])))
    lo, hi = min(a[0], b[0]), max(a[1], b[1])
    order = " and ".join(f"{n.lower().replace('_', ' ')} at {t[seg[0]]:.2f} s"
                         for n, seg in sorted(((first, a), (near, b)), key=lambda x: x[1][0]))
    return _closeup(series, t[lo] - margin_s, t[hi] + margin_s, out, f"{title}: {order}")


def steering_figure(series: dict[str, np.ndarray], out: str | Path, title: str) -> Path:
    """Commanded and measured steering angle over time, behaviours as bands, blend coefficient."""
    t, beh = series["t"], series["behavior"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True, constrained_layout=True,
                                   gridspec_kw={"height_ratios": [3, 1]})
    _behaviour_bands(ax1, t, beh)
    ax1.plot(t, np.degrees(series["steering_cmd"]), color="#333333", lw=1.0, label="commanded")
    ax1.plot(t, np.degrees(series["steering"]), color="#1b9e77", lw=1.3, label="measured")
    ax1.set_ylabel("steering (deg)")
    _legend_right(ax1)
    ax1.set_title(title)
    ax2.plot(t, series["blend"], color="#7570b3", lw=1.2)
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("blend")
    ax2.set_xlabel("time (s)")
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
