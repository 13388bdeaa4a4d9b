"""A small TOML writer (the standard library only reads TOML) and the reading of --set values.

Floats are written in their shortest exact form, so that reading the text back gives the same
numbers bit for bit: ``parse(dumps_toml(doc)) == doc``.
"""
from __future__ import annotations

import math
import re
import tomllib
from typing import Any, Callable

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")


def key_text(k: str) -> str:
    return k if _BARE_KEY.match(k) else _str(k)


def _str(s: str) -> str:
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif o < 0x20 or o == 0x7F:
            out.append(f"\\u{o:04x}")
        elif 0xD800 <= o <= 0xDFFF:
            raise ValueError("a string with a lone surrogate cannot be written as TOML")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _float_str(x: float) -> str:
    """Shortest exact text of a finite float: positional in [1e-3, 1e5), else like 2.4e10."""
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return repr(x)
    for p in range(17):
        s = f"{x:.{p}e}"
        if float(s) == x:
            break
    mant, exp = s.split("e")
    return f"{mant}e{int(exp)}"


def value_text(v: Any) -> str:
    """One TOML value (nested dicts become inline tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return _float_str(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value_text(x) for x in v) + "]"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{ " + ", ".join(f"{key_text(k)} = {value_text(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps_toml(doc: dict[str, Any], header: str | None = None,
               comments: Callable[[str, str], str | None] | None = None,
               section_comments: Callable[[str], str | None] | None = None) -> str:
    """Write a TOML document (nested dicts and lists of TOML values). Top-level dicts become
    [tables], top-level non-empty lists of dicts become [[arrays of tables]], deeper dicts are
    inline tables. ``comments(section, key)`` may give an end-of-line comment per key (section ""
    for top-level keys), ``section_comments(section)`` a comment line above each header."""
    lines: list[str] = [header] if header else []

    def kv(sec: str, k: str, v: Any) -> str:
        line = f"{key_text(k)} = {value_text(v)}"
        c = comments(sec, k) if comments else None
        return f"{line:<44} # {c}" if c else line

    def head(sec: str, text: str) -> None:
        if lines:
            lines.append("")
        c = section_comments(sec) if section_comments else None
        if c:
            lines.extend(f"# {x}" if x else "#" for x in c.split("\n"))
        lines.append(text)

    for k, v in doc.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(kv("", k, v))
    for k, v in doc.items():
        if isinstance(v, dict):
            head(k, f"[{key_text(k)}]")
            lines.extend(kv(k, k2, v2) for k2, v2 in v.items())
        elif _is_table_array(v):
            for i, entry in enumerate(v):
                if i == 0:
                    head(k, f"[[{key_text(k)}]]")
                else:
                    lines.append("")
                    lines.append(f"[[{key_text(k)}]]")
                lines.extend(kv(k, k2, v2) for k2, v2 in entry.items())
    return "\n".join(lines) + "\n"


def parse_value(text: str) -> Any:
    """A TOML value (``4400``, ``[5, 10]``, ``true``, ``"x"``, ``{a = 1}``), else the bare string."""
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    if list(doc) != ["v"]:
        return text
    return doc["v"]


def one_line(s: str) -> str:
    return " ".join(part.strip() for part in s.splitlines() if part.strip())
