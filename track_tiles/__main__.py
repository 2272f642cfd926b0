"""Command line of track_tiles: `python -m track_tiles --help`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from selector.config_checks import ConfigError, OneLineErrorParser, finite_number, interval  # the project's one range check

from .asam_qc import QcRunError, QcUnavailable, format_report, run_checker
from .catalogue import CATALOGUE
from .generator import GRID_RANGE, HOLDOUT_SEED_BASE, RECTANGLES_RANGE, random_layout
from .layout import Layout, LayoutError, Problem, load_layout, shipped_layouts
from .network import build_network
from .opendrive_export import write_opendrive
from .render import PX_PER_M_RANGE, ground_texture, render_picture

LAYOUT_HELP = "a shipped layout's name (see `list`) or a layout YAML file"


def _cmd_list(args: argparse.Namespace) -> int:
    print("Shipped layouts (track_tiles/layouts/):")
    for name in shipped_layouts():
        layout = load_layout(name)
        print(f"  {name:<10} {layout.cols} x {layout.rows} mats, {len(layout.tiles)} pieces, "
              f"routes: {', '.join(layout.routes) or '-'}")
    print("\nTile kinds (KIND or ALIAS, then :ROTATION in degrees counter-clockwise):")
    for kind in CATALOGUE.values():
        w, h = kind.footprint
        print(f"  {kind.name:<12} {kind.alias}  {w}x{h}  {kind.description}")
    return 0


def _summary(layout: Layout) -> str:
    net = build_network(layout)
    unreachable = net.unreachable_routes()
    if unreachable:
        raise LayoutError(layout.source, [Problem(f"route {name!r}: its goal cannot be reached from its start (no "
                                                  "lane path: the track has separate parts)") for name in unreachable])
    return (f"{layout.source}: OK, {layout.cols} x {layout.rows} mats, {len(net.roads)} roads, "
            f"{len(net.junctions)} junctions ({len(net.connecting_roads)} manoeuvres), "
            f"routes: {', '.join(layout.routes) or '-'}")


def _cmd_validate(args: argparse.Namespace) -> int:
    failed = 0
    for name in args.layouts:
        try:
            print(_summary(load_layout(name)))
        except LayoutError as exc:
            print(exc, file=sys.stderr)
            failed += 1
    return 2 if failed else 0


def _cmd_render(args: argparse.Namespace) -> int:
    out = render_picture(load_layout(args.layout), args.output, px_per_m=args.px_per_m,
                         grid=not args.no_grid, routes=not args.no_routes)
    print(f"wrote {out}")
    return 0


def _cmd_texture(args: argparse.Namespace) -> int:
    print(ground_texture(load_layout(args.layout), px_per_m=args.px_per_m))
    return 0


def _cmd_xodr(args: argparse.Namespace) -> int:
    out = write_opendrive(load_layout(args.layout), args.output, date=args.date)
    print(f"wrote {out}")
    return 0


def _cmd_qc(args: argparse.Namespace) -> int:
    targets = list(args.targets) + (shipped_layouts() if args.all else [])
    if not targets:
        print("qc: name .xodr files or layouts, or --all", file=sys.stderr)
        return 2
    failed = 0
    for target in targets:
        path = Path(target)
        if path.suffix != ".xodr":
            path = write_opendrive(load_layout(target), Path(args.build_dir) / f"{Path(target).stem}.xodr")
        report = run_checker(path)
        print(format_report(report))
        failed += not report.ok
    return 1 if failed else 0


def _cmd_generate(args: argparse.Namespace) -> int:
    for flag, value, allowed in (("--rows", args.rows, GRID_RANGE), ("--cols", args.cols, GRID_RANGE),
                                 ("--rectangles", args.rectangles, RECTANGLES_RANGE)):
        finite_number(flag, value, interval(allowed, integer=True))
    try:
        layout = random_layout(args.seed, rows=args.rows, cols=args.cols, rectangles=args.rectangles)
    except RuntimeError as exc:  # no layout found within the generator's attempts
        raise ConfigError(str(exc)) from None
    text = layout.grid_text
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
        print(f"wrote {args.output}: {_summary(layout).split(': ', 1)[1]}")
    else:
        print(text, end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(
        prog="python -m track_tiles",
        description="Track mats: validate layouts, render pictures and textures, export OpenDRIVE maps, "
                    "check them with ASAM's checker, generate random layouts. Lengths in metres; "
                    "world x east, y north, origin at the layout's south-west corner.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("list", help="shipped layouts and tile kinds")
    s.set_defaults(func=_cmd_list)

    s = sub.add_parser("validate", help="check layouts; every problem is named with file, line, row and column")
    s.add_argument("layouts", nargs="+", metavar="LAYOUT", help=LAYOUT_HELP)
    s.set_defaults(func=_cmd_validate)

    s = sub.add_parser("render", help="top-down PNG of a layout for people (mat numbers, route start/goal arrows)")
    s.add_argument("layout", metavar="LAYOUT", help=LAYOUT_HELP)
    s.add_argument("-o", "--output", required=True, help="PNG file to write")
    s.add_argument("--px-per-m", type=float, default=100, help="resolution (default 100 pixels per metre)")
    s.add_argument("--no-grid", action="store_true", help="do not draw the mat seams")
    s.add_argument("--no-routes", action="store_true", help="do not draw the routes' start and goal")
    s.set_defaults(func=_cmd_render)

    s = sub.add_parser("texture", help="render (or find in the cache) the simulator's ground texture; prints its path")
    s.add_argument("layout", metavar="LAYOUT", help=LAYOUT_HELP)
    s.add_argument("--px-per-m", type=float, default=256, help="resolution (default 256 pixels per metre)")
    s.set_defaults(func=_cmd_texture)

    s = sub.add_parser("xodr", help="export the layout's OpenDRIVE 1.7 map")
    s.add_argument("layout", metavar="LAYOUT", help=LAYOUT_HELP)
    s.add_argument("-o", "--output", required=True, help=".xodr file to write")
    s.add_argument("--date", help="header date to write (default: now); fix it for byte-identical files")
    s.set_defaults(func=_cmd_xodr)

    s = sub.add_parser("qc", help="run ASAM's OpenDRIVE checker (needs .venv-qc: `make .venv-qc/.installed`)")
    s.add_argument("targets", nargs="*", metavar="MAP_OR_LAYOUT", help=".xodr files, or layouts to export first")
    s.add_argument("--all", action="store_true", help="every shipped layout")
    s.add_argument("--build-dir", default="build/qc", help="where exported maps go (default build/qc)")
    s.set_defaults(func=_cmd_qc)

    s = sub.add_parser("generate", help="a seeded random valid layout as YAML (stdout, or -o FILE)")
    s.add_argument("--seed", type=int, required=True,
                   help="the generator's seed: same seed, same layout (the bench trains on seeds below "
                        f"{HOLDOUT_SEED_BASE} and evaluates on the others)")
    s.add_argument("--rows", type=int, default=8, help=f"grid rows before cropping, {GRID_RANGE} (default 8)")
    s.add_argument("--cols", type=int, default=10, help=f"grid columns before cropping, {GRID_RANGE} (default 10)")
    s.add_argument("--rectangles", type=int, default=3,
                   help=f"rectangle outlines to overlay, {RECTANGLES_RANGE} (default 3)")
    s.add_argument("-o", "--output", help="YAML file to write")
    s.set_defaults(func=_cmd_generate)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if getattr(args, "px_per_m", None) is not None:
            finite_number("--px-per-m", args.px_per_m, PX_PER_M_RANGE)
        return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except LayoutError as exc:
        print(exc, file=sys.stderr)
        return 2
    except (QcUnavailable, QcRunError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or folder it writes (layouts are read as LayoutError): name it and the cause
        if exc.errno is None:  # the project's own message, e.g. qc's "no OpenDRIVE map at PATH"
            print(f"error: {exc}", file=sys.stderr)
        else:
            print(f"error: cannot write to {exc.filename or 'the output'}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
