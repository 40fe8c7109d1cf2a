"""Reading TOML tables with messages that name the key path: every bad input is one `SceneError`."""

import math


class SceneError(ValueError):
    """A scene that cannot run; the message names the key, the bad value and what is allowed."""


_REQUIRED = object()


def show(value) -> str:
    """A value written as in TOML, for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def positive(value) -> bool:
    return value > 0


class Table:
    """One TOML table with its key path and allowed keys; readers check type and range."""

    def __init__(self, data, path: str, keys: tuple):
        if not isinstance(data, dict):
            raise SceneError(f"{path} = {show(data)} is not allowed: must be a table")
        for name in data:
            if name not in keys:
                raise SceneError(f"unknown key {path}.{name}; allowed keys in [{path}]: {', '.join(keys)}")
        self.data, self.path = data, path

    def __contains__(self, name) -> bool:
        return name in self.data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}"

    def bad(self, name: str, allowed: str, note: str = "") -> SceneError:
        return SceneError(f"{self.key(name)} = {show(self.data[name])} is not allowed: must be {allowed}{note}")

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
        return self._read(name, "a non-empty string", default, lambda v: isinstance(v, str) and v != "")

    def table(self, name, keys) -> "Table":
        return Table(self.data.get(name, {}), self.key(name), keys)

    def tables(self, name, keys) -> list:
        """The entries of an array of tables, [[path.name]]."""
        entries = self._read(
            name, f"one or more [[{self.key(name)}]] tables", _REQUIRED,
            lambda v: isinstance(v, list) and len(v) > 0 and all(isinstance(e, dict) for e in v),
        )  # fmt: skip
        return [Table(entry, f"{self.key(name)}[{i}]", keys) for i, entry in enumerate(entries)]
