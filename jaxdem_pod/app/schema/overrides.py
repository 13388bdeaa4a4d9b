"""``--set key=value``: resolve a dotted or bare key against an experiment's schema and set it
in the raw TOML document before validation.

Dotted keys name a section and a key (``material.density``), a group's key
(``load.group.within``, ``supports.0.face``) or a table entry (``calibrate.true_values.young``);
a bare key must be unique among the experiment's settable leaves (``density``).
"""
from __future__ import annotations

from typing import Any, Sequence

from .toml import parse_value
from .values import ConfigError, fmt


def _dotted(path: Sequence[Any]) -> str:
    return ".".join(str(p) for p in path)


def leaf_paths(exp, raw: dict) -> list[tuple[Any, ...]]:
    """Every settable leaf key of ``exp`` (for bare-key lookup)."""
    variant = exp.variant_of(raw, strict=False)
    paths: list[tuple[Any, ...]] = [("experiment",), ("name",)]
    for s in exp.sections:
        paths += s.leaves(raw, exp.default_of(variant, s))
    return paths


def resolve(schema, key: str, raw: dict, exp) -> tuple[Any, ...]:
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set {key}: malformed key (expected section.key, e.g. material.density)")
    if parts[0] == "experiment" and len(parts) == 1:
        return ("experiment",)
    if exp is None:
        raise ConfigError(f"--set {key}: the config needs a valid 'experiment' before other keys can be set")
    sections = exp.section_names
    top = ("experiment", "name") + sections
    if len(parts) == 1:
        if parts[0] in top:
            if parts[0] == "name":
                return ("name",)
            raise ConfigError(f"{parts[0]}: is a section; --set needs one of its keys, e.g. {parts[0]}.<key>")
        cands = [p for p in leaf_paths(exp, raw) if p[-1] == parts[0]]
        if not cands:
            raise ConfigError(f"{parts[0]}: unknown key (in --set); no section of experiment "
                              f"'{exp.name}' has it (sections: {', '.join(sorted(sections))})")
        if len(cands) > 1:
            raise ConfigError(f"{parts[0]}: ambiguous key (in --set); use one of "
                              + ", ".join(sorted(_dotted(c) for c in cands)))
        return cands[0]
    sec = parts[0]
    if sec not in sections:
        if sec in schema.section_names:
            raise ConfigError(f"{sec}: section not allowed for experiment '{exp.name}' (in --set); "
                              "allowed: " + ", ".join(sorted(top)))
        raise ConfigError(f"{sec}: unknown key at top level (in --set); allowed: " + ", ".join(sorted(top)))
    s = exp.section(sec)
    return s.resolve(key, parts[1:], raw, exp.default_of(exp.variant_of(raw, strict=False), s))


def _set_path(raw: dict, path: tuple[Any, ...], value: Any, exp) -> None:
    node: Any = raw
    for i, p in enumerate(path[:-1]):
        where = _dotted(path[: i + 1])
        if isinstance(p, int):
            node = node[p]
            continue
        if p not in node:
            # Replace-as-a-whole units (groups, arrays of groups) start from their defaults, so
            # that one of their keys can change alone.
            s = exp.section(path[0])
            default = exp.default_of(exp.variant_of(raw, strict=False), s)
            node[p] = s.materialise(default) if i == 0 else s.materialise_field(p, default)
        node = node[p]
        if isinstance(path[i + 1], int):
            if not isinstance(node, list) or path[i + 1] >= len(node):
                raise ConfigError(f"{where}: must be an array of tables ([[{where}]]) (got {fmt(node)})")
            if not isinstance(node[path[i + 1]], dict):
                raise ConfigError(f"{where}.{path[i + 1]}: must be a table (got {fmt(node[path[i + 1]])})")
        elif not isinstance(node, dict):
            raise ConfigError(f"{where}: must be a table (got {fmt(node)})")
    node[path[-1]] = value


def apply(schema, raw: dict, overrides: Sequence[str]) -> None:
    """Set every ``key=value`` of ``overrides`` in ``raw``; ``experiment`` first, since the other
    keys are looked up in its schema."""
    pairs = []
    for o in overrides:
        if not isinstance(o, str) or "=" not in o:
            raise ConfigError(f"--set {fmt(o)}: expected key=value (e.g. material.density=4400)")
        k, _, v = o.partition("=")
        pairs.append((k.strip(), v.strip()))
    pairs.sort(key=lambda kv: kv[0] != "experiment")
    for k, v in pairs:
        exp = schema.experiments.get(raw.get("experiment")) if isinstance(raw.get("experiment"), str) else None
        if k != "experiment" and exp is None:   # report the experiment problem itself
            if "experiment" not in raw:
                raise ConfigError(f"experiment: required key missing; {schema.experiment_check.desc}")
            schema.experiment_check("experiment", raw["experiment"])
        path = resolve(schema, k, raw, exp)
        _set_path(raw, path, parse_value(v), exp)
