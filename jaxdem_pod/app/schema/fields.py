"""Declaring config keys and sections: one declaration per key (default, check, unit, doc).

    @table("time", "Time stepping: step n is at t = n dt.")
    class TimeConfig:
        dt: float = key(7.545e-7, number(0), "s", "time step")

A key's type is a value :class:`~.values.Check`, a group class (an inline table of keys,
replaced as a whole), or a :class:`NameTable` ({name = value} keyed by the entries of a sibling
list). A section is a :func:`table` class (a TOML ``[table]``) or an :class:`ArrayOf` groups (a
TOML ``[[array of tables]]``). Each type knows how to read its TOML value, write it back, list
its settable leaves and resolve a dotted ``--set`` key below it.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Sequence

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


@dataclasses.dataclass(frozen=True)
class Tag:
    """A key whose value decides which other keys its section has (``load.kind``: "sine" uses
    direction, amplitude, frequency; "velocity" uses velocity). The keys of the other values are
    None; switching the value takes the class defaults of its keys, updated by ``defaults``."""

    key: str
    keys: Mapping[str, tuple[str, ...]]
    defaults: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def base(self, cls, value, default):
        if value == getattr(default, self.key):
            return default
        cls_defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        changes = {k: None for ks in self.keys.values() for k in ks}
        changes.update({k: cls_defaults[k] for k in self.keys[value]}, **self.defaults.get(value, {}))
        return dataclasses.replace(default, **{self.key: value}, **changes)

    def allowed(self, names, value) -> list[str]:
        tagged = {k for ks in self.keys.values() for k in ks}
        return [n for n in names if n not in tagged or n in self.keys[value]]


class Table:
    """A ``[section]`` of keys, read into the frozen dataclass ``cls``."""

    def __init__(self, cls, name: str, comment: str, notes: str = "", tag: Tag | None = None,
                 optional: bool = False, resolve: Callable | None = None):
        self.cls, self.name, self.comment, self.notes = cls, name, comment, notes
        self.tag, self.optional, self.resolve_paths = tag, optional, resolve
        self.fields = fields_of(cls)
        self.names = [f.name for f in self.fields]
        self.by_name = {f.name: f for f in self.fields}

    def default(self):
        return None if self.optional else self.cls()

    def parse(self, raw: dict, default):
        if self.optional and self.name not in raw:
            return None
        base = self.cls() if default is None else default
        sec = self.name
        tbl = table_of(sec, raw.get(sec, {}))
        reject_unknown(f"{sec}.", tbl, self.names, f"[{sec}]")
        vals: dict[str, Any] = {}
        if self.tag is not None:
            t = self.tag.key
            vals[t] = self.by_name[t].type.parse(f"{sec}.{t}", tbl[t], vals, base) if t in tbl else getattr(base, t)
            base = self.tag.base(self.cls, vals[t], base)
            allowed = self.tag.allowed(self.names, vals[t])
            for k in tbl:
                if k not in allowed:
                    raise ConfigError(f"{sec}.{k}: not allowed when {sec}.{t} = '{vals[t]}'; allowed keys: "
                                      + ", ".join(sorted(allowed)))
        # NameTables last: they are keyed by a sibling.
        for f in sorted(self.fields, key=lambda f: isinstance(f.type, NameTable)):
            if f.name in vals:
                continue
            where = f"{sec}.{f.name}"
            vals[f.name] = (f.type.parse(where, tbl[f.name], vals, base) if f.name in tbl
                            else f.type.missing(where, vals, base, getattr(base, f.name)))
        return self.cls(**vals)

    def to_toml(self, value):
        return {f.name: f.type.to_toml(getattr(value, f.name), value) for f in self.fields
                if getattr(value, f.name) is not None}

    def leaves(self, raw: dict, default):
        tbl = raw.get(self.name)
        default = self.cls() if default is None else default
        return [p for f in self.fields for p in f.type.leaves((self.name, f.name), tbl, default)]

    def resolve(self, key: str, rest: list[str], raw: dict, default) -> tuple:
        sec = self.name
        if rest[0] not in self.names:
            raise ConfigError(f"{sec}.{rest[0]}: unknown key in [{sec}] (in --set); allowed: "
                              + ", ".join(sorted(self.names)))
        if len(rest) == 1:
            return (sec, rest[0])
        return (sec, rest[0]) + self.by_name[rest[0]].type.resolve(f"{sec}.{rest[0]}", rest[1:], key)

    def materialise(self, default):
        return {}

    def materialise_field(self, name: str, default):
        default = self.cls() if default is None else default
        return self.by_name[name].type.materialise(getattr(default, name))


def table(name: str, comment: str, *, notes: str = "", tag: Tag | None = None, optional: bool = False,
          resolve: Callable | None = None):
    """Class decorator: a frozen dataclass of :func:`key` fields that is the section ``[name]``.

    ``comment`` heads the section in the commented TOML files, ``notes`` (Markdown) follows its
    table in docs/configs.md. ``optional``: absent means off (None), present (even empty) means
    on with the class defaults. ``resolve(value, base_dir)`` completes it once the whole config
    is read (e.g. file paths). A ``validate(self)`` method, if the class has one, raises
    ConfigError on combinations of its keys."""
    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True)(cls)
        cls.__schema__ = Table(cls, name, comment, notes, tag, optional, resolve)
        return cls
    return wrap


class ArrayOf:
    """A ``[[section]]`` array of groups, replaced as a whole when given."""

    optional, resolve_paths = False, None

    def __init__(self, name: str, item, default: tuple, comment: str, notes: str = ""):
        self.name, self.item, self.comment, self.notes = name, item.__schema__, comment, notes
        self.default_value = default

    def default(self):
        return self.default_value

    def parse(self, raw: dict, default):
        if self.name not in raw:
            return default
        v = raw[self.name]
        if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
            shown = [f.name for f in self.item.fields if f.default is not None]
            raise ConfigError(f"{self.name}: must be a non-empty array of group tables ([[{self.name}]] with "
                              f"{', '.join(shown)}) (got {fmt(v)})")
        return tuple(self.item.parse_table(f"{self.name}.{i}", x, f"[[{self.name}]]") for i, x in enumerate(v))

    def to_toml(self, value):
        return [self.item.to_toml(g) for g in value]

    def _count(self, raw: dict, default) -> int:
        return len(raw[self.name]) if isinstance(raw.get(self.name), list) else len(default)

    def leaves(self, raw: dict, default):
        return [(self.name, i, n) for i in range(self._count(raw, default)) for n in self.item.names]

    def resolve(self, key: str, rest: list[str], raw: dict, default) -> tuple:
        n, names = self._count(raw, default), ", ".join(sorted(self.item.names))
        if not (rest[0].isascii() and rest[0].isdigit()) or int(rest[0]) >= n:
            raise ConfigError(f"{key}: unknown key (in --set); use {self.name}.N.<key> with N in "
                              f"0..{n - 1} and <key> one of {names}")
        if len(rest) == 1:
            return (self.name, int(rest[0]))
        if len(rest) == 2 and rest[1] in self.item.names:
            return (self.name, int(rest[0]), rest[1])
        raise ConfigError(f"{key}: unknown key in the group {self.name}.{rest[0]} (in --set); allowed: {names}")

    def materialise(self, default):
        return self.to_toml(default)


def section_of(obj):
    """The section declaration of a :func:`table` class, or ``obj`` itself (an :class:`ArrayOf`)."""
    return getattr(obj, "__schema__", obj)
