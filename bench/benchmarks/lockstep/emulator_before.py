"""`python -m bench.ecu.emulator` on the path before issue 14's part 4 (`todays_path`): the
emulator the benchmark's "before" runs talk to."""

from __future__ import annotations

import sys

from bench.ecu.emulator import main

from .todays_path import todays_path

if __name__ == "__main__":
    with todays_path():
        sys.exit(main())
