"""Config sections: a :func:`table` class is a TOML ``[section]`` of keys, an :class:`ArrayOf`
groups a TOML ``[[section]]`` array of tables. Both follow :class:`Section`: read the section
from the raw document, write it back, list its settable leaves, resolve a dotted ``--set`` key
and make the node that ``--set`` writes into."""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

from .fields import NameTable, fields_of, reject_unknown, table_of
from .values import ConfigError, fmt


@runtime_checkable
class Section(Protocol):
    """What the schema asks of a section. ``raw`` is the whole TOML document (a dict),
    ``default`` the section's default value in the experiment's variant."""

    name: str
    comment: str  # heads the section in the commented TOML files ("" for none)
    notes: str  # Markdown after its table in docs/configs.md
    optional: bool  # absent means off (None)
    resolve_paths: Callable | None  # (value, base_dir) -> value, once the whole config is read

    def default(self) -> Any:
        """The section's own default (the shared sections': the beam's)."""

    def parse(self, raw: dict, default: Any) -> Any:
        """The section's value from ``raw``, or ConfigError."""

    def to_toml(self, value: Any) -> Any:
        """The TOML value (a table or an array of tables) of ``value``."""

    def leaves(self, raw: dict, default: Any) -> list[tuple]:
        """Every settable leaf path of the section (bare --set keys)."""

    def resolve(self, key: str, rest: list[str], raw: dict, default: Any) -> tuple:
        """The path that the --set ``key`` (``rest``: its parts after the section) names."""

    def materialise(self, default: Any) -> Any:
        """The raw node --set creates when the section is absent from the document."""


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
