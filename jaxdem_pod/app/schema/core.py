"""Experiments and the schema that reads their configs.

An :class:`Experiment` lists its sections (shared ones and its own), the variants of its
defaults (one per shipped file in experiments/), the attributes derived from its sections and
its cross-section checks. A :class:`Schema` holds every experiment: it validates TOML text into
an :class:`ExperimentConfig`, applies ``--set`` overrides and writes the resolved TOML back.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from . import overrides as ov
from .fields import table_of
from .tables import section_of
from .toml import dumps_toml, one_line
from .values import NAME, ConfigError, choice, fmt

RESOLVED_HEADER = "# jaxdem-pod configuration, fully resolved (every key written out)"


@dataclasses.dataclass(frozen=True)
class Variant:
    """One set of defaults of an experiment: ``stem`` is its default name and the file
    experiments/<stem>.toml, ``header`` that file's leading comment, ``defaults`` the section
    values that differ from the sections' own defaults."""

    stem: str
    header: str
    defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, eq=False)
class Experiment:
    """An experiment's config schema.

    sections: :func:`~.fields.table` classes and :class:`~.fields.ArrayOf` declarations, in
        file order. variants: keyed by the value of ``selector`` = (section, key), which picks
        the defaults of the whole config; without a selector the config's ``name`` picks them
        (the variant whose stem it is, else the first: a "named variant"). With a selector, a
        key "<value>/<suffix>" is a further variant of that value, picked when the config's name
        is its stem (e.g. uniaxial_compression_rotations).
    derived: attribute -> (what it derives from, function of the {section: value} dict), for
        config attributes that are not TOML sections. checks: functions of the whole config
        that raise ConfigError. runner: the module with ``case_names(config)`` and ``run(ctx)``.
    """

    name: str
    runner: str
    sections: tuple
    variants: Mapping[str, Variant]
    selector: tuple[str, str] | None = None
    derived: Mapping[str, tuple[str, Callable[[dict], Any]]] = dataclasses.field(default_factory=dict)
    checks: tuple[Callable[["ExperimentConfig"], None], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "sections", tuple(section_of(s) for s in self.sections))

    @property
    def section_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sections)

    def section(self, name: str):
        return next(s for s in self.sections if s.name == name)

    def selector_field(self):
        sec, key = self.selector
        return self.section(sec).by_name[key]

    def variant_of(self, raw: dict, strict: bool = True, default_name: str | None = None) -> Variant:
        """The variant that the selector key of ``raw`` names (without a selector: whose stem is
        the config's name, ``raw["name"]`` or else ``default_name``), else the first. ``strict``:
        a selector value that is not a variant raises ConfigError (else the first is taken)."""
        first = next(iter(self.variants.values()))
        if self.selector is None:
            return self.named_variant(raw.get("name", default_name))
        sec, key = self.selector
        try:
            tbl = table_of(sec, raw.get(sec, {}))
            if key not in tbl:
                return first
            return self.selected_variant(self.selector_field().type.parse(f"{sec}.{key}", tbl[key], {}, None),
                                         raw.get("name", default_name))
        except ConfigError:
            if strict:
                raise
            return first

    def selected_variant(self, value: Any, name: Any) -> Variant:
        """The variant of selector value ``value``: its "<value>/<suffix>" variant whose stem is
        ``name`` if there is one, else the plain one."""
        return next((v for k, v in self.variants.items() if k.split("/")[0] == value and v.stem == name),
                    self.variants[value])

    def selector_value(self, variant_key: str) -> str:
        """The selector value of a variant key ("<value>" or "<value>/<suffix>")."""
        return variant_key.split("/")[0]

    def named_variant(self, name: Any) -> Variant:
        """The variant whose stem is ``name``, else the first."""
        return next((v for v in self.variants.values() if v.stem == name), next(iter(self.variants.values())))

    def default_of(self, variant: Variant, section) -> Any:
        return variant.defaults.get(section.name, section.default())

    def to_dict(self, cfg: "ExperimentConfig") -> dict[str, Any]:
        out: dict[str, Any] = {"experiment": cfg.experiment, "name": cfg.name}
        for s in self.sections:
            value = getattr(cfg, s.name)
            if value is not None:
                out[s.name] = s.to_toml(value)
        return out


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """A complete, validated experiment, frozen and hashable. Each section is an attribute
    (``cfg.material.density``); sections that the experiment does not have are None.
    ``toml_text`` is the fully resolved configuration: ``parse_config(cfg.toml_text) == cfg``."""

    experiment: str
    name: str
    sections: tuple[tuple[str, Any], ...]
    toml_text: str = ""
    spec: Experiment | None = dataclasses.field(default=None, compare=False, repr=False)

    def __getattr__(self, attr: str):
        if attr.startswith("__") or attr in ("sections", "spec"):
            raise AttributeError(attr)
        for name, value in self.sections:
            if name == attr:
                return value
        raise AttributeError(f"{type(self).__name__} has no section {attr!r}")

    def to_dict(self) -> dict[str, Any]:
        """The TOML document (nested dicts/lists) that parses back into this config; every key
        written out."""
        return self.spec.to_dict(self)


class Schema:
    """Every experiment's schema: reading, defaults, overrides and the resolved TOML."""

    def __init__(self, experiments: Iterable[Experiment]):
        self.experiments = {e.name: e for e in experiments}
        self.names = tuple(self.experiments)
        self.experiment_check = choice(self.names)
        names: list[str] = []
        for e in self.experiments.values():
            names += [n for n in (*e.section_names, *e.derived) if n not in names]
        self.attributes = tuple(names)
        self.section_names = tuple(n for n in names if any(n in e.section_names for e in self.experiments.values()))

    def experiment(self, name: Any) -> Experiment:
        return self.experiments[self.experiment_check("experiment", name)]

    def _config(self, exp: Experiment, name: str, values: dict) -> ExperimentConfig:
        cfg = ExperimentConfig(exp.name, name, tuple((n, values.get(n)) for n in self.attributes), spec=exp)
        return dataclasses.replace(cfg, toml_text=dumps_toml(exp.to_dict(cfg), header=RESOLVED_HEADER))

    def default(self, experiment: str, *, name: str | None = None, **selector) -> ExperimentConfig:
        """The defaults of ``experiment``; an experiment with a selector (section, key) takes its
        variant as the keyword ``<section>_<key>`` (e.g. ``uniaxial_mode="compression"``), one
        without takes the variant that ``name`` names (e.g. ``name="beam_vibration_elastic"``)."""
        if experiment not in self.experiments:
            raise ConfigError(f"experiment: {self.experiment_check.desc} (got {fmt(experiment)})")
        exp = self.experiments[experiment]
        variant = exp.named_variant(name) if exp.selector is None else next(iter(exp.variants.values()))
        if exp.selector is not None and f"{exp.selector[0]}_{exp.selector[1]}" in selector:
            value = selector.pop(f"{exp.selector[0]}_{exp.selector[1]}")
            variant = exp.selected_variant(exp.selector_field().type.parse(".".join(exp.selector), value, {}, None),
                                           name)
        if selector:
            raise TypeError(f"default(): experiment {experiment!r} has no variant keyword {next(iter(selector))!r}")
        values = {s.name: exp.default_of(variant, s) for s in exp.sections}
        values.update({a: fn(values) for a, (_, fn) in exp.derived.items()})
        return self._config(exp, variant.stem if name is None else NAME("name", name), values)

    def load(self, path: str | Path, overrides: Iterable[str] = ()) -> ExperimentConfig:
        """Load and validate a TOML config file; ``overrides`` are ``key=value`` strings (--set).
        Relative paths are relative to the file's directory; ``name`` defaults to its stem."""
        p = Path(path)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise ConfigError(f"{p}: config file not found") from None
        except IsADirectoryError:
            raise ConfigError(f"{p}: is a directory, not a config file") from None
        except OSError as e:
            raise ConfigError(f"{p}: cannot read config file ({e.strerror or e})") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ConfigError(f"{p}: invalid TOML: not UTF-8 text ({e.reason} at byte {e.start})") from None
        return self.parse(text, p.resolve().parent, overrides, default_name=p.stem, source=str(p))

    def parse(self, text: str, base_dir: str | Path = ".", overrides: Iterable[str] = (), *,
              default_name: str | None = None, source: str = "config") -> ExperimentConfig:
        """Parse and validate TOML ``text``; relative paths are relative to ``base_dir``. ``name``
        defaults to ``default_name``, else to the experiment's default name."""
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{source}: invalid TOML: {one_line(str(e))}") from None
        ov.apply(self, raw, [overrides] if isinstance(overrides, str) else list(overrides))
        return self.build(raw, Path(base_dir), default_name)

    def build(self, raw: dict, base_dir: Path, default_name: str | None) -> ExperimentConfig:
        if "experiment" not in raw:
            raise ConfigError(f"experiment: required key missing; {self.experiment_check.desc}")
        exp = self.experiment(raw["experiment"])
        allowed = ("experiment", "name") + exp.section_names
        for k in raw:
            if k in allowed:
                continue
            if k in self.section_names:
                owners = [e.name for e in self.experiments.values() if k in e.section_names]
                extra = f" (its {k} is derived from {exp.derived[k][0]})" if k in exp.derived else ""
                raise ConfigError(f"{k}: section not allowed for experiment '{exp.name}'{extra} "
                                  f"(it belongs to {', '.join(owners)}); allowed: " + ", ".join(sorted(allowed)))
            raise ConfigError(f"{k}: unknown key at top level; allowed: " + ", ".join(sorted(allowed)))
        variant = exp.variant_of(raw, default_name=default_name)
        if "name" in raw:
            name = NAME("name", raw["name"])
        elif default_name is not None:
            name = NAME("name (default: the config file's stem)", default_name)
        else:
            name = variant.stem
        values = {s.name: s.parse(raw, exp.default_of(variant, s)) for s in exp.sections}
        for s in exp.sections:
            if s.resolve_paths is not None:
                values[s.name] = s.resolve_paths(values[s.name], base_dir)
        values.update({a: fn(values) for a, (_, fn) in exp.derived.items()})
        cfg = self._config(exp, name, values)
        for s in exp.sections:
            if hasattr(values[s.name], "validate"):
                values[s.name].validate()
        for check in exp.checks:
            check(cfg)
        return cfg
