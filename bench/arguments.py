"""The command-line parser of every entry point of the bench: bad input is one line and exit 2.

argparse's own errors (an unknown option, a missing argument, an invalid choice or number) print
the usage and then the error: two lines or more. The project's rule is one line naming what is
wrong, so every `python -m bench ...` command and every other entry point of bench/ parses with
`OneLineErrorParser`, a drop-in `argparse.ArgumentParser` (its subcommands' parsers are of the
same class): `PROG: error: MESSAGE` on stderr, exit code 2; `--help` is unchanged.

    from bench.arguments import OneLineErrorParser
    parser = OneLineErrorParser(prog="python -m bench ecu-check", description=...)

It lives in `selector/config_checks.py` beside the project's other input checks, so that the entry
points outside bench/ (nets, track_tiles, the route planner) use the same one (can_dbc imports no
project package: `generate_c.py` has its own copy).
"""

from __future__ import annotations

from selector.config_checks import OneLineErrorParser, count

__all__ = ["OneLineErrorParser", "count"]
