"""A run folder's figures: route.png (the plan), speed.png and path.png (what was driven).

A run draws them as its `figures` setting asks (`Figures`: every run, only the runs that were not
clean, or none): drawing takes about a quarter of a short campaign run's wall time and the PNGs
are most of its folder's bytes, so a campaign draws them only for the runs a user will open.
`python -m bench figures RUN...` draws them later from what the folder holds (config.json,
route.json, the map, series.csv, route_requests.json), the same pictures a run draws.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from selector.config_checks import ConfigError
from selector.route import InstructionKind, Route
from track_tiles.layout import Layout, load_layout
from track_tiles.render import Canvas, draw_route_ends, render_picture

from bench.output import writing

from .config import Figures
from .figures import path_overlay, speed_figure
from .run_folder import PATH_PNG, ROUTE_PNG, SPEED_PNG, RunFolder, RunFolderError

INSTRUCTION_RGB = {
    InstructionKind.TURN_LEFT: (30, 90, 220),
    InstructionKind.TURN_RIGHT: (230, 120, 20),
    InstructionKind.CROSS: (150, 40, 170),
    InstructionKind.STOP: (220, 30, 30),
}


def wanted(policy: Figures, clean: bool | None) -> bool:
    """Whether a run with this outcome draws its figures (`clean` None: not driven yet)."""
    if policy is Figures.ALL:
        return True
    if policy is Figures.NOT_CLEAN:
        return clean is False
    return False


def draw_route(canvas: Canvas, route: Route) -> None:
    """The route's centre line in yellow, each instruction's stretch in its colour, numbered."""
    xy = np.stack([route.x, route.y], axis=1)
    canvas.polyline(xy, (250, 210, 40), 3)
    for n, ins in enumerate(route.instructions, start=1):
        mask = (route.s >= ins.s_start) & (route.s <= ins.s_end)
        rgb = INSTRUCTION_RGB[ins.kind]
        if mask.sum() >= 2:
            canvas.polyline(xy[mask], rgb, 5)
        i = min(int(np.searchsorted(route.s, ins.s_start)), len(route.s) - 1)
        canvas.dot((route.x[i], route.y[i]), 6, rgb)
        canvas.text((route.x[i] + 0.08, route.y[i] + 0.08), f"{n} {ins.kind.name}", rgb)


def draw_route_requests(canvas: Canvas, decisions: Iterable[dict]) -> None:
    """The command centre's goals (RouteDecision.to_dict form): green accepted, grey rejected, R<id>."""
    for d in decisions:
        accepted = d["result"] == "ACCEPTED"
        rgb = (40, 200, 80) if accepted else (150, 150, 150)
        x, y = d["goal"]
        canvas.dot((x, y), 7, rgb)
        canvas.text((x + 0.08, y + 0.08), f"R{d['request_id']}" + ("" if accepted else f" {d['reason']}"), rgb)


def _route_ends(canvas: Canvas, route: Route) -> None:
    """The run's own route's start and goal (the layout's other routes are not this run's)."""
    draw_route_ends(canvas, route.start_pose, (float(route.x[-1]), float(route.y[-1]), float(route.heading[-1])))


def route_figure(layout: Layout, route: Route, out: Path) -> Path:
    def overlay(canvas: Canvas) -> None:
        draw_route(canvas, route)
        _route_ends(canvas, route)
    return render_picture(layout, out, routes=False, overlay=overlay)


def path_figure(layout: Layout, route: Route, series: dict[str, np.ndarray], decisions: Sequence[dict],
                out: Path) -> Path:
    def overlay(canvas: Canvas) -> None:
        path_overlay(canvas, series)
        draw_route_requests(canvas, decisions)
        _route_ends(canvas, route)
    return render_picture(layout, out, routes=False, overlay=overlay)


# ----------------------------------------------------------------------------- drawn later


def redraw(folder: Path) -> list[Path]:
    """route.png, speed.png and path.png of a run folder from its files; the paths written."""
    from selector.route_planner import RoutePlanner

    run = RunFolder(folder)  # its one reader: RunFolderError names a file missing or unreadable
    config = run.read_config().get("run")
    if not isinstance(config, dict):
        raise RunFolderError(f"{run / 'config.json'}: no `run` settings (not a config.json of a run)")
    planned = run.read_route()
    requests = run.read_route_requests() or {"requests": []}
    try:
        layout = load_layout(config["layout"])
    except Exception as exc:  # noqa: BLE001 - any reason the layout is gone, in one line
        raise ConfigError(f"{folder}: its layout {config['layout']!r} cannot be loaded ({exc})") from None
    start, goal = planned["start"], planned["goal"]
    route = RoutePlanner.from_file(run / planned["map"], turn_max_radius=config["turn_max_radius"]).plan(
        (start["x"], start["y"], math.radians(start["yaw_deg"])), (goal["x"], goal["y"]))
    series = run.read_series()
    title = (f"{layout.name}: expert driver" if config["pilot"] == "expert"
             else f"{layout.name}: {config['strategy']} selector")
    written = []
    for name, draw in ((ROUTE_PNG, lambda p: route_figure(layout, route, p)),
                       (SPEED_PNG, lambda p: speed_figure(series, p, title)),
                       (PATH_PNG, lambda p: path_figure(layout, route, series, requests["requests"], p))):
        with writing(run / name):
            written.append(draw(run / name))
    return written


def main(argv: Sequence[str] | None = None, prog: str = "python -m bench figures") -> int:
    import sys

    from selector.opendrive_model import OpenDriveError
    from selector.route import RoutingError

    from bench.arguments import OneLineErrorParser
    from bench.output import OutputError

    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0] + " Draw them for run folders "
                                                  "whose run drew none (a campaign's clean runs).")
    p.add_argument("runs", nargs="+", type=Path, help="run folders")
    args = p.parse_args(argv)
    for folder in args.runs:
        try:
            written = redraw(folder)
        except (ConfigError, RunFolderError, OutputError, OpenDriveError, RoutingError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"figures  {', '.join(str(w) for w in written)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
