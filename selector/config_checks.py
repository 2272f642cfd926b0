"""Range checks for the numbers of every config: one helper, one error message.

Every config of the project (run, faults, campaign, plant, camera, expert, drive, selector, data
recording, training) declares the interval each of its numeric fields may take, as text such as
``"(0, 86400] s"``, and checks its fields in ``__post_init__`` with :func:`check_numbers`. A value
outside, or not finite (NaN and infinities pass a plain ``x <= 0`` test), is one
:class:`ConfigError`::

    time_limit must be a finite number in (0, 86400] s, got nan

A float field with no declared interval is still checked for finiteness, and
``tests/test_config_checks.py`` fails until it has one, so a new option cannot skip the check.

Beside it, the project's other checks of what users type: config files read as text
(`read_config_text`), YAML errors and keys given twice as one `file:line` line (`yaml_error_line`,
`duplicate_key`), the YAML loader of every config file (`ConfigLoader`, `load_config_yaml`), and
`OneLineErrorParser`, the argparse parser of every entry point.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NoReturn

import yaml

__all__ = ["ConfigError", "ConfigLoader", "Interval", "OneLineErrorParser", "PLAIN_NAME", "PLAIN_NAME_RULE", "naming_flags", "compose_config_yaml", "load_config_yaml", "check_numbers", "count", "duplicate_key", "finite_number",
           "interval", "read_config_text", "refuse_duplicate_keys", "yaml_error_line"]


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong kind or out of range."""


_INTERVAL = re.compile(r"^\s*([\[(])\s*([^,]+?)\s*,\s*([^\])]+?)\s*([\])])\s*(.*?)\s*$")


@dataclass(frozen=True)
class Interval:
    """The numbers a setting may take: lo..hi, each end included or not, and a unit for messages."""

    lo: float
    hi: float
    lo_open: bool
    hi_open: bool
    unit: str = ""
    integer: bool = False  # whole numbers only (counts, cycles)

    def __contains__(self, value: float) -> bool:
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def __str__(self) -> str:
        def num(v: float) -> str:
            return "inf" if v == math.inf else "-inf" if v == -math.inf else f"{v:g}"
        text = f"{'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}{')' if self.hi_open else ']'}"
        return f"{text} {self.unit}" if self.unit else text


def interval(text: str | Interval, integer: bool = False) -> Interval:
    """``"(0, 86400] s"`` -> Interval; round brackets leave an end out, square ones keep it."""
    if isinstance(text, Interval):
        return text
    m = _INTERVAL.match(text)
    if not m:
        raise ValueError(f"not an interval: {text!r} (e.g. '(0, 10] m')")
    lo, hi = float(m.group(2)), float(m.group(3))
    if not lo <= hi:
        raise ValueError(f"empty interval: {text!r}")
    return Interval(lo, hi, m.group(1) == "(", m.group(4) == ")", m.group(5), integer)


def read_config_text(path: str | Path) -> str:
    """A config file's text, or a ConfigError naming the file: unreadable, a folder, or not UTF-8."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        line = exc.object[:exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}:{line}: not a text file (byte {exc.start} is not UTF-8)") from None


def yaml_error_line(source: str, exc: Exception) -> str:
    """A YAML parser's error as one line: file:line and the problem."""
    mark = getattr(exc, "problem_mark", None)
    where = f"{source}:{mark.line + 1}" if mark is not None else source
    problem = getattr(exc, "problem", None) or " ".join(str(exc).split())
    return f"{where}: not valid YAML: {problem}"


def duplicate_key(node: Any) -> tuple[int, str] | None:
    """The first key given twice in one mapping of a composed YAML tree (`yaml.compose`), as
    (its line, the problem); None if every key is unique. YAML keeps the last one silently."""
    if hasattr(node, "value") and isinstance(node.value, list):
        seen: dict[Any, int] = {}
        for item in node.value:
            key, value = item if isinstance(item, tuple) else (None, item)
            if key is not None and hasattr(key, "tag") and isinstance(key.value, str):
                line = key.start_mark.line + 1
                if (key.tag, key.value) in seen:
                    return line, f"`{key.value}` is given twice (first on line {seen[key.tag, key.value]})"
                seen[key.tag, key.value] = line
            found = duplicate_key(value)
            if found:
                return found
    return None


def naming_flags(message: str, flags: Mapping[str, str]) -> str:
    """A config's error `message` ("max_epochs must be ...") with the field it starts with named as
    the command-line flag it came from (`flags`: field -> flag), for one-line errors of a CLI."""
    field, space, rest = message.partition(" ")
    return flags[field] + space + rest if space and field in flags else message


PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  # a name that is also a file or folder name
PLAIN_NAME_RULE = "1-64 letters, digits, '_', '-' or '.', not starting with '.', '_' or '-'"


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads YAML 1.2's (and JSON's) floats without a point: `1e-05`,
    `1e2`. YAML 1.1 reads them as strings, so a run's own config.json (Python's json writes 0.00001
    as 1e-05) could not be read back, and `time_limit: 1e2` was "not a float"."""


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def load_config_yaml(text: str) -> Any:
    """A config file's text as data (`ConfigLoader`); raises yaml.YAMLError."""
    return yaml.load(text, Loader=ConfigLoader)


def compose_config_yaml(text: str) -> Any:
    """A config file's text as a YAML node tree (`ConfigLoader`), for key lines and duplicate keys."""
    return yaml.compose(text, Loader=ConfigLoader)


def refuse_duplicate_keys(root: Any, source: str) -> None:
    """A ConfigError `source:line: `key` is given twice ...` for the first key given twice."""
    twice = duplicate_key(root)
    if twice:
        raise ConfigError(f"{source}:{twice[0]}: {twice[1]}")


def _number_kind(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def finite_number(name: str, value: Any, allowed: str | Interval | None = None, where: str = "") -> float:
    """`value` as a float if it is a finite number inside `allowed`, else a ConfigError naming `name`.

    `where` goes in front of the message (a file and line, "command line"); `allowed` None: any
    finite number.
    """
    rng = interval(allowed) if allowed is not None else None
    try:
        number = float(value) if _number_kind(value) else math.nan
    except OverflowError:  # an int beyond any float
        number = math.nan
    ok = math.isfinite(number) and (rng is None or number in rng)
    if ok and rng is not None and rng.integer and not number.is_integer():
        ok = False
    if not ok:
        kind = "an integer" if rng is not None and rng.integer else "a finite number"
        inside = f" in {rng}" if rng is not None else ""
        shown = repr(value) if isinstance(value, str) else str(value)
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        raise ConfigError(f"{where + ': ' if where else ''}{name} must be {kind}{inside}, got {shown}")
    return number


def _numbers_in(value: Any, name: str, strict: bool) -> list[tuple[str, Any]]:
    """(name, number) for a number, or for each number inside a tuple, list or dict value; with
    `strict`, also (name, value) for whatever is not a number, so that it is refused."""
    if _number_kind(value):
        return [(name, value)]
    if isinstance(value, (tuple, list)):
        return [pair for i, v in enumerate(value) for pair in _numbers_in(v, f"{name}[{i}]", strict)]
    if isinstance(value, Mapping):
        return [pair for k, v in value.items() for pair in _numbers_in(v, f"{name}[{k!r}]", strict)]
    return [(name, value)] if strict else []


def check_numbers(config: Any, ranges: Mapping[str, str | Interval], where: str = "") -> None:
    """Check the numeric fields of the dataclass `config` (and the numbers inside its tuples, lists
    and dicts): each field named in `ranges` must hold finite numbers inside its interval (None
    stands for "not set" and passes); a float in any other field must at least be finite.
    Integer fields not named are left alone (seeds). Raises ConfigError naming the first bad one."""
    names = {f.name for f in dataclasses.fields(config)}
    unknown = set(ranges) - names
    if unknown:
        raise TypeError(f"{type(config).__name__} has no field(s) {', '.join(sorted(unknown))} to range-check")
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name in ranges:
            if value is not None:
                for name, number in _numbers_in(value, f.name, strict=True):
                    finite_number(name, number, ranges[f.name], where)
        else:
            for name, number in _numbers_in(value, f.name, strict=False):
                if isinstance(number, float):
                    finite_number(name, number, None, where)


# ----------------------------------------------------------------------------- command lines

class OneLineErrorParser(argparse.ArgumentParser):
    """`argparse.ArgumentParser` whose errors are one line, `PROG: error: MESSAGE`, and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")


def count(text: str) -> int:
    """argparse type of a how-many option (`--show`): a whole number >= 0 (a negative one would
    slice from the end: `[:-1]`, all but one)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {value}")
    return value
