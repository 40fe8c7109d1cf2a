"""Reading TOML tables with messages that name the key path: every bad input is one `SceneError`.

Every number a scene gives is finite and bounded (MAX_MAGNITUDE, MAX_INTEGER), and so is every
quantity computed from them (`derived`), so no arithmetic on inputs overflows or reaches a
kernel as garbage; messages are one line, whatever control characters a string or key holds.
"""

import json
import math
import re

# Lattice quantities go to float32 kernels (largest 3.4e38); inputs and their products stay finite.
MAX_MAGNITUDE = 1e30
# Whole numbers reach the device as 32-bit integers (steps, cells, counts).
MAX_INTEGER = 2**31 - 1
BOUNDS = f"scene numbers are finite and at most {MAX_MAGNITUDE:g} in magnitude, whole numbers at most {MAX_INTEGER}"
LONGEST_SHOWN = 60  # characters of a string a message repeats
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


class SceneError(ValueError):
    """A scene that cannot run; the message names the key, the bad value and what is allowed."""


_REQUIRED = object()


def show(value) -> str:
    """A value written as in TOML, on one line, for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        shown = value if len(value) <= LONGEST_SHOWN else value[: LONGEST_SHOWN - 3] + "..."
        return json.dumps(shown, ensure_ascii=False)  # escapes newlines, NUL and the rest
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{show_key(k)} = {show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int) and abs(value) > 10**15:
        digits = str(abs(value))
        return f"{'-' if value < 0 else ''}{digits[0]}.{digits[1:4]}e+{len(digits) - 1}"
    return str(value)


def show_key(name: str) -> str:
    """A key as TOML writes it: bare if it can be, else quoted."""
    return name if BARE_KEY.fullmatch(name) else show(name)


def is_number(value) -> bool:
    """A finite int or float within MAX_MAGNITUDE (compared exactly: a 400-digit int does not overflow)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) <= MAX_MAGNITUDE


def is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= MAX_INTEGER


def _out_of_bounds(value) -> bool:
    """Whether a number, or a number in a list, is beyond what any key allows (nan and inf included)."""
    if isinstance(value, list):
        return any(map(_out_of_bounds, value))
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return not is_number(value) or (isinstance(value, int) and not is_integer(value))


def positive(value) -> bool:
    return value > 0


def derived(what: str, value: float, source: str, positive_only: bool = False) -> float:
    """A quantity computed from inputs (gravity from Ar, the SI scale, EI from sigma): finite, at
    most MAX_MAGNITUDE and, if positive_only, at least 1 / MAX_MAGNITUDE (not rounded to zero).
    source names the keys it came from."""
    low = 1.0 / MAX_MAGNITUDE if positive_only else 0.0
    if not (math.isfinite(value) and low <= abs(value) <= MAX_MAGNITUDE):
        allowed = f"from {low:g} to {MAX_MAGNITUDE:g}" if positive_only else f"finite and at most {MAX_MAGNITUDE:g}"
        raise SceneError(f"{source} gives {what} = {show(float(value))}, which is not allowed: it must be {allowed}")
    return value


class Table:
    """One TOML table with its key path and allowed keys; readers check type and range."""

    def __init__(self, data, path: str, keys: tuple):
        if not isinstance(data, dict):
            raise SceneError(f"{path} = {show(data)} is not allowed: must be a table")
        for name in data:
            if name not in keys:
                raise SceneError(f"unknown key {path}.{show_key(name)}; allowed keys in [{path}]: {', '.join(keys)}")
        self.data, self.path = data, path

    def __contains__(self, name) -> bool:
        return name in self.data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}"

    def bad(self, name: str, allowed: str, note: str = "") -> SceneError:
        value = self.data[name]
        if _out_of_bounds(value):
            note += f" ({BOUNDS})"
        return SceneError(f"{self.key(name)} = {show(value)} is not allowed: must be {allowed}{note}")

    def _read(self, name, allowed, default, valid):
        if name not in self.data:
            if default is _REQUIRED:
                raise SceneError(f"{self.key(name)} is missing: give {allowed}")
            return default
        if not valid(self.data[name]):
            raise self.bad(name, allowed)
        return self.data[name]

    def number(self, name, allowed, ok=lambda v: True, default=_REQUIRED) -> float:
        return float(self._read(name, allowed, default, lambda v: is_number(v) and ok(v)))

    def integer(self, name, allowed, ok=lambda v: True, default=_REQUIRED) -> int:
        return int(self._read(name, allowed, default, lambda v: is_integer(v) and ok(v)))

    def vector(self, name, allowed, ok=lambda v: True, default=_REQUIRED, length=3, integers=False) -> tuple:
        element = is_integer if integers else is_number

        def valid(v):
            return isinstance(v, list) and len(v) == length and all(map(element, v)) and ok(v)

        value = self._read(name, allowed, default, valid)
        return tuple(int(v) if integers else float(v) for v in value)

    def choice(self, name, options, default=_REQUIRED) -> str:
        return self._read(name, "one of " + ", ".join(map(show, options)), default, lambda v: v in options)

    def flag(self, name, default) -> bool:
        return self._read(name, "true or false", default, lambda v: isinstance(v, bool))

    def text(self, name, default) -> str:
        return self._read(
            name,
            "a non-empty string without NUL characters",
            default,
            lambda v: isinstance(v, str) and v != "" and "\0" not in v,
        )

    def table(self, name, keys) -> "Table":
        return Table(self.data.get(name, {}), self.key(name), keys)

    def tables(self, name, keys) -> list:
        """The entries of an array of tables, [[path.name]]."""
        entries = self._read(
            name,
            f"one or more [[{self.key(name)}]] tables",
            _REQUIRED,
            lambda v: isinstance(v, list) and len(v) > 0 and all(isinstance(e, dict) for e in v),
        )
        return [Table(entry, f"{self.key(name)}[{i}]", keys) for i, entry in enumerate(entries)]
