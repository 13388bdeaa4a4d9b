"""Config keys: one declaration per key (default, type, unit, doc) as a dataclass field.

    @table("time", "Time stepping: step n is at t = n dt.")
    class TimeConfig:
        dt: float = key(7.545e-7, number(0), "s", "time step")

A key's type (:class:`KeyType`) is a value :class:`~.values.Check` (wrapped as :class:`Scalar`),
a :func:`group` class (an inline table of keys, replaced as a whole), or a :class:`NameTable`
({name = value} keyed by the entries of a sibling list). Sections are in :mod:`.tables`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol, Sequence, runtime_checkable

from .values import Check, ConfigError, fmt

_KEY = "jaxdem_pod.schema"


def key(default: Any, type_: Any, unit: str, doc: str, *, required: bool = False) -> Any:
    """A dataclass field that is a config key: its default, type, unit ("-" for none) and the
    one-line doc that the commented TOML files and docs/configs.md show."""
    return dataclasses.field(default=default, metadata={_KEY: (type_, unit, doc, required)})


def table_of(where: str, v: Any, header: str | None = None) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: must be a table ({header or '[' + where + ']'}) (got {fmt(v)})")
    return v


def reject_unknown(where: str, tbl: dict, allowed: Sequence[str], context: str) -> None:
    for k in tbl:
        if k not in allowed:
            raise ConfigError(f"{where}{k}: unknown key in {context}; allowed: " + ", ".join(sorted(allowed)))


def no_subkeys(key: str, where: str) -> ConfigError:
    return ConfigError(f"{key}: unknown key (in --set); {where} has no sub-keys")


@runtime_checkable
class KeyType(Protocol):
    """What the schema asks of a key's type. ``where`` is the key's dotted name (for messages),
    ``siblings`` the keys of its section read so far, ``default_obj`` the section's default."""

    desc: str  # "must be ...": completes error messages; the docs show it without "must be"

    def parse(self, where: str, value: Any, siblings: dict, default_obj: Any) -> Any:
        """The Python value of TOML ``value``, or ConfigError."""

    def missing(self, where: str, siblings: dict, default_obj: Any, default: Any) -> Any:
        """The value when the key is not given (``default``: the field's default)."""

    def to_toml(self, value: Any, obj: Any) -> Any:
        """The TOML value of ``value`` (``obj``: the section it belongs to)."""

    def leaves(self, path: tuple, raw_tbl: Any, default_obj: Any) -> list[tuple]:
        """The settable leaf paths at and below ``path`` (bare --set keys)."""

    def resolve(self, where: str, rest: list[str], key: str) -> tuple:
        """The path below this key that the --set key parts ``rest`` name, or ConfigError. Types
        with sub-keys (groups, name tables) also give ``materialise(default)``: the raw node
        that --set creates when the key is absent."""


class Scalar:
    """A key holding one TOML value, checked by a :class:`Check`."""

    def __init__(self, check: Check):
        self.check, self.desc = check, check.desc

    def parse(self, where, value, siblings, default_obj):
        return self.check(where, value)

    def missing(self, where, siblings, default_obj, default):
        return default

    def to_toml(self, value, obj):
        return list(value) if isinstance(value, tuple) else value

    def leaves(self, path, raw_tbl, default_obj):
        return [path]

    def resolve(self, where, rest, key):
        raise no_subkeys(key, where)


@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    type: Any
    unit: str
    doc: str
    default: Any
    required: bool


def fields_of(cls) -> tuple[Field, ...]:
    out = []
    for f in dataclasses.fields(cls):
        type_, unit, doc, required = f.metadata[_KEY]
        type_ = getattr(type_, "__schema__", type_)
        out.append(Field(f.name, Scalar(type_) if isinstance(type_, Check) else type_, unit, doc, f.default, required))
    return tuple(out)


class Group:
    """An inline table of keys (a sphere group), replaced as a whole when given."""

    desc = "must be a group table (below)"

    def __init__(self, cls):
        self.cls, self.fields = cls, fields_of(cls)
        self.names = [f.name for f in self.fields]

    def parse_table(self, where: str, value: Any, header: str):
        tbl = table_of(where, value, header)
        reject_unknown(f"{where}.", tbl, self.names, f"the group {where}")
        vals: dict[str, Any] = {}
        for f in self.fields:
            if f.name in tbl:
                vals[f.name] = f.type.parse(f"{where}.{f.name}", tbl[f.name], vals, None)
            elif f.required:
                raise ConfigError(f"{where}.{f.name}: required key missing; {f.type.desc}")
        return self.cls(**vals)

    def parse(self, where, value, siblings, default_obj):
        return self.parse_table(where, value, f"{where} = {{...}}")

    def missing(self, where, siblings, default_obj, default):
        return default

    def to_toml(self, value, obj=None):
        return {f.name: f.type.to_toml(getattr(value, f.name), value) for f in self.fields
                if getattr(value, f.name) is not None}

    def leaves(self, path, raw_tbl, default_obj):
        return [path + (n,) for n in self.names]

    def resolve(self, where, rest, key):
        if len(rest) != 1:
            raise no_subkeys(key, where)
        if rest[0] not in self.names:
            raise ConfigError(f"{key}: unknown key in the group {where} (in --set); allowed: "
                              + ", ".join(sorted(self.names)))
        return (rest[0],)

    def materialise(self, default):
        return self.to_toml(default)


def group(cls):
    """Class decorator: a frozen dataclass of :func:`key` fields usable as a key type (a group)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    cls.__schema__ = Group(cls)
    return cls


class NameTable:
    """A table {name = value} with one entry for each name listed in the sibling key
    ``names_key`` (a dotted ``section.key``), stored as the tuple of values in that order. A name
    left out falls back to the default table; ``value_check(name)`` checks each value."""

    def __init__(self, names_key: str, universe: Sequence[str], value_check: Callable[[str], Check]):
        self.names_key, self.sibling = names_key, names_key.rpartition(".")[2]
        self.universe, self.value_check = tuple(universe), value_check
        self.desc = f"must be a table {{name = value}} with one value for each of {names_key}"

    def parse(self, where, value, siblings, default_obj):
        names = siblings[self.sibling]
        given = table_of(where, value, f"{where.rpartition('.')[2]} = {{name = value, ...}}")
        for k in given:
            if k not in names:
                raise ConfigError(f"{where}.{k}: unknown key; allowed: the names in {self.names_key} "
                                  f"({', '.join(names)})")
        field = where.rpartition(".")[2]
        fallback = dict(zip(getattr(default_obj, self.sibling), getattr(default_obj, field)))
        out = []
        for n in names:
            check = self.value_check(n)
            if n in given:
                out.append(check(f"{where}.{n}", given[n]))
            elif n in fallback:
                out.append(fallback[n])
            else:
                raise ConfigError(f"{where}.{n}: required key missing (one value for each of "
                                  f"{self.names_key}); {check.desc}")
        return tuple(out)

    def missing(self, where, siblings, default_obj, default):
        return self.parse(where, {}, siblings, default_obj)

    def to_toml(self, value, obj):
        return dict(zip(getattr(obj, self.sibling), value))

    def leaves(self, path, raw_tbl, default_obj):
        names = raw_tbl.get(self.sibling) if isinstance(raw_tbl, dict) else None
        if not isinstance(names, list):
            names = list(getattr(default_obj, self.sibling))
        return [path + (n,) for n in names if n in self.universe]

    def resolve(self, where, rest, key):
        if len(rest) != 1:
            raise no_subkeys(key, where)
        if rest[0] not in self.universe:
            raise ConfigError(f"{key}: unknown key (in --set); allowed: {where}.<name> with <name> one of "
                              + ", ".join(self.universe))
        return (rest[0],)

    def materialise(self, default):
        return {}
