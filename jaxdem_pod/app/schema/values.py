"""Value checks of config keys: each turns a TOML value into a Python one or rejects it with a
one-line :class:`ConfigError` that names the dotted key, what is allowed and what was given, e.g.
``material.density: must be a number > 0 (got -4800)``.

A bool is not a number; an int is accepted where a float is expected (it becomes a float), not
the other way round; NaN and infinities are never numbers.
"""
from __future__ import annotations

import math
import re
from typing import Any, Callable, Sequence


class ConfigError(ValueError):
    """An invalid configuration; the message is one line and names the dotted key."""

    def __init__(self, message: str):
        super().__init__(str(message).replace("\r", "\\r").replace("\n", "\\n"))


class Invalid(Exception):
    """Raised by a conversion function: the value is not allowed (the Check words the message)."""


def fmt(v: Any, limit: int = 60) -> str:
    """A short one-line rendering of a TOML value for error messages."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, dict):
        s = "{" + ", ".join(f"{k} = {fmt(x, limit)}" for k, x in v.items()) + "}"
    elif isinstance(v, list):
        s = "[" + ", ".join(fmt(x, limit) for x in v) + "]"
    else:
        s = repr(v)
    s = s.replace("\n", " ")
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _g(x: float) -> str:
    return repr(x) if not float(x).is_integer() or abs(x) >= 1e16 else str(int(x))


class Check:
    """A scalar key's check: ``desc`` completes 'key: <desc> (got ...)'; ``conv`` converts the
    TOML value or raises :class:`Invalid`."""

    def __init__(self, desc: str, conv: Callable[[Any], Any]):
        self.desc = desc
        self.conv = conv

    def __call__(self, key: str, value: Any) -> Any:
        try:
            return self.conv(value)
        except Invalid:
            raise ConfigError(f"{key}: {self.desc} (got {fmt(value)})") from None


def as_float(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Invalid
    try:
        f = float(v)
    except OverflowError:
        raise Invalid from None
    if not math.isfinite(f):
        raise Invalid
    return f


def as_int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise Invalid
    return v


def _interval(lo, hi, lo_open, hi_open, hi_label=None) -> tuple[str, Callable[[float], bool]]:
    if lo is None and hi is None:
        return "", lambda x: True
    if hi is None:
        return (f" > {_g(lo)}" if lo_open else f" >= {_g(lo)}",
                (lambda x: x > lo) if lo_open else (lambda x: x >= lo))
    if lo is None:
        return (f" < {_g(hi)}" if hi_open else f" <= {_g(hi)}",
                (lambda x: x < hi) if hi_open else (lambda x: x <= hi))
    text = f" in {'(' if lo_open else '['}{_g(lo)}, {hi_label or _g(hi)}{')' if hi_open else ']'}"

    def ok(x):
        return (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    return text, ok


def number(lo=None, hi=None, lo_open=True, hi_open=True, hi_label=None) -> Check:
    text, ok = _interval(lo, hi, lo_open, hi_open, hi_label)

    def conv(v):
        f = as_float(v)
        if not ok(f):
            raise Invalid
        return f
    return Check(f"must be a number{text}" if text else "must be a finite number", conv)


def integer(lo=None, hi=None) -> Check:
    text, ok = _interval(lo, hi, False, False)

    def conv(v):
        i = as_int(v)
        if not ok(i):
            raise Invalid
        return i
    return Check(f"must be an integer{text}", conv)


def boolean() -> Check:
    def conv(v):
        if not isinstance(v, bool):
            raise Invalid
        return v
    return Check("must be true or false", conv)


def choice(options: Sequence[Any]) -> Check:
    def conv(v):
        for o in options:
            if type(v) is type(o) and v == o:
                return v
        raise Invalid
    if all(isinstance(o, int) for o in options):
        desc = "must be " + " or ".join(str(o) for o in options)
    else:
        desc = "must be one of " + ", ".join(str(o) for o in options)
    return Check(desc, conv)


def vec3(nonzero: bool = False) -> Check:
    def conv(v):
        if not isinstance(v, list) or len(v) != 3:
            raise Invalid
        t = tuple(as_float(x) for x in v)
        if nonzero:
            n = math.sqrt(sum(x * x for x in t))
            if not n > 0 or not math.isfinite(n):
                raise Invalid
            if abs(n - 1.0) > 1e-12:
                t = tuple(x / n for x in t)
        return t
    desc = "must be a list of 3 finite numbers"
    return Check(desc + (", not all zero (it is normalised)" if nonzero else ""), conv)


def range2() -> Check:
    def conv(v):
        if not isinstance(v, list) or len(v) != 2:
            raise Invalid
        lo, hi = (as_float(x) for x in v)
        if not lo <= hi:
            raise Invalid
        return (lo, hi)
    return Check("must be a list [lo, hi] of 2 finite numbers with lo <= hi", conv)


def int_list(lo: int = 1, increasing: bool = True) -> Check:
    def conv(v):
        if not isinstance(v, list) or not v:
            raise Invalid
        t = tuple(as_int(x) for x in v)
        if any(x < lo for x in t):
            raise Invalid
        if increasing and any(b <= a for a, b in zip(t, t[1:])):
            raise Invalid
        return t
    order = "strictly increasing " if increasing else ""
    return Check(f"must be a non-empty list of {order}integers >= {lo}", conv)


def positive_list(allow_empty: bool = False) -> Check:
    def conv(v):
        if not isinstance(v, list) or (not v and not allow_empty):
            raise Invalid
        t = tuple(as_float(x) for x in v)
        if any(not x > 0 for x in t) or len(set(t)) != len(t):
            raise Invalid
        return t
    what = "a list" if allow_empty else "a non-empty list"
    return Check(f"must be {what} of distinct numbers > 0", conv)


def name_list(names: Sequence[str]) -> Check:
    """A non-empty list of distinct names out of ``names``, kept in the given order."""
    def conv(v):
        if not isinstance(v, list) or not v:
            raise Invalid
        if any(not isinstance(x, str) or x not in names for x in v) or len(set(v)) != len(v):
            raise Invalid
        return tuple(v)
    return Check("must be a non-empty list of distinct names from " + ", ".join(names), conv)


def as_text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise Invalid
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        raise Invalid from None
    return v


def text(desc: str) -> Check:
    """A non-empty UTF-8 string; ``desc`` says what it stands for."""
    return Check(f"must be a non-empty string: {desc}", as_text)


_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\Z")


def _name(v: Any) -> str:
    v = as_text(v)
    if not _NAME_RE.match(v):
        raise Invalid
    return v


NAME = Check("must be a non-empty file name stem of letters, digits, '_', '-' and '.'", _name)
