"""Edits of scene text that keep its comments: one key set (`warpfib run --set table.key=value`),
one table dropped (the bed of a tank is its scene without the [impeller]).

Each edit works on lines and is then checked by parsing: the result must read as the original
data with exactly that change, else a SceneError says to edit the file instead. So a run
directory's scene.toml is the edited text, comments and all, and `resume` reads the same scene.
"""

import re
import tomllib

from warpfib.scene.tables import SceneError, show

_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.]+)\s*\]\s*(#.*)?$")
_ANY_HEADER = re.compile(r"^\s*\[")


def _table_lines(lines, name) -> tuple:
    """(first, end) line indices of table [name]'s body, or None if there is no such header."""
    for i, line in enumerate(lines):
        match = _HEADER.match(line)
        if match and match.group(1) == name:
            end = next((j for j in range(i + 1, len(lines)) if _ANY_HEADER.match(lines[j])), len(lines))
            return i + 1, end
    return None


def _checked(text: str, expected: dict, what: str) -> str:
    try:
        ok = tomllib.loads(text) == expected
    except tomllib.TOMLDecodeError:
        ok = False
    if not ok:
        raise SceneError(
            f"cannot {what} in this scene's text (write the table as a plain [table] with one key a line, "
            "or edit the scene file)"
        )
    return text


def assign(text: str, assignment: str) -> str:
    """The scene text with `table.key=value` set (value in TOML: 15, true, "fp16", [1, 2, 3])."""
    path, equals, value = assignment.partition("=")
    table, dot, key = path.strip().partition(".")
    if not equals or not dot or not table or not key or "." in key:
        raise SceneError(f"--set {assignment}: give table.key=value, e.g. --set groups.sigma=15")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise SceneError(
            f"--set {assignment}: the value must be TOML (a number, true or false, a quoted string, [...])"
        ) from None
    data = tomllib.loads(text)
    if not isinstance(data.get(table, {}), dict):
        raise SceneError(f"--set {assignment}: [{table}] is not a plain table")
    expected = data | {table: data.get(table, {}) | {key: parsed}}
    line = f"{key} = {value.strip()}  # set by --set"
    lines = text.splitlines()
    body = _table_lines(lines, table)
    if body is None:
        lines += ["", f"[{table}]", line]
    else:
        first, end = body
        at = next((i for i in range(first, end) if re.match(rf"^\s*{re.escape(key)}\s*=", lines[i])), None)
        if at is None:
            lines.insert(first, line)
        else:
            lines[at] = line
    return _checked("\n".join(lines) + "\n", expected, f"set {table}.{key} = {show(parsed)}")


def without_table(text: str, name: str) -> str:
    """The scene text without table [name] (unchanged if there is none)."""
    data = tomllib.loads(text)
    if name not in data:
        return text
    lines = text.splitlines()
    body = _table_lines(lines, name)
    if body is not None:
        first, end = body
        lines = lines[: first - 1] + lines[end:]
    expected = {k: v for k, v in data.items() if k != name}
    return _checked("\n".join(lines) + "\n", expected, f"leave out [{name}]")
