"""Reading TOML with errors that name the field and the line.

`tomllib` gives no positions for keys, so :func:`locate_keys` scans the text once and maps every
dotted key path (``loader.arm.mass``, ``ballast[0].mass``) to the 1-based line where it is set,
and every table to the line of its header. Good enough for the flat, hand-written files that
loadtwin reads (tables, arrays of tables, dotted keys; no multi-line strings).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from loadtwin.errors import FileFormatError

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_.\-\"']+)\s*=")
_LINE_IN_MSG = re.compile(r"line (\d+)")


def locate_keys(text: str) -> dict[str, int]:
    """Map dotted key paths to 1-based line numbers.

    Args:
        text: TOML source.

    Returns:
        ``{"loader.arm.mass": 42, "loader.arm": 40, "ballast[0]": 12, ...}``.
    """
    where: dict[str, int] = {}
    table = ""
    counts: dict[str, int] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(line)
        if m:
            name = m.group(2).replace('"', "").replace("'", "").replace(" ", "")
            if m.group(1) == "[[":
                idx = counts.get(name, 0)
                counts[name] = idx + 1
                table = f"{name}[{idx}]"
            else:
                table = name
            where.setdefault(table, lineno)
            continue
        k = _KEY.match(line)
        if k:
            key = k.group(1).replace('"', "").replace("'", "")
            path = f"{table}.{key}" if table else key
            where.setdefault(path, lineno)
    return where


def dotted(loc: Sequence[int | str]) -> str:
    """Turn a pydantic error location into a dotted path (``ballast[0].mass``)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def line_of(path: str, where: dict[str, int]) -> int | None:
    """The line of ``path`` or of its nearest enclosing table, or None."""
    p = path
    while p:
        if p in where:
            return where[p]
        cut = max(p.rfind("."), p.rfind("["))
        if cut <= 0:
            break
        p = p[:cut]
    return where.get(p)


def read_toml(text: str, path: str | Path | None, error: type[FileFormatError]) -> dict[str, Any]:
    """Parse TOML text, raising ``error`` with the line on a syntax error (and on an integer of
    more digits than Python converts)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = _LINE_IN_MSG.search(str(exc))
        raise error(
            f"not valid TOML: {exc}", path=path, line=int(m.group(1)) if m else None
        ) from exc
    except ValueError as exc:
        raise error(f"not valid TOML: {exc}", path=path) from None


def validate(
    build: Callable[[dict[str, Any]], Any],
    data: dict[str, Any],
    text: str | None,
    path: str | Path | None,
    error: type[FileFormatError],
) -> Any:
    """Run a pydantic constructor; turn its first error into ``error`` naming field and line.

    A validator may name the field inside its message as ``"field_name: detail"``; that name is
    appended to the location.
    """
    try:
        return build(data)
    except ValidationError as exc:
        errors = exc.errors()
        # a typo (unknown key) explains the "missing" error it causes: report it first
        errors.sort(key=lambda e: e["type"] != "extra_forbidden")
        first = errors[0]
        loc = list(first["loc"])
        msg = str(first["msg"])
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        m = re.match(r"^([a-z_]+): (.*)$", msg, re.S)
        if m:
            loc.append(m.group(1))
            msg = m.group(2)
        field = dotted(loc)
        kind = first["type"]
        if kind == "missing":
            msg = "required field is missing"
        elif kind == "extra_forbidden":
            msg = "unknown field (a typo?)"
        elif "input" in first and not isinstance(first["input"], dict | list):
            msg = f"{msg} (got {first['input']!r})"
        where = locate_keys(text) if text is not None else {}
        raise error(msg, path=path, field=field or None, line=line_of(field, where)) from exc
