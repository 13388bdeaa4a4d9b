"""What the schema generates: the commented TOML of a config (experiments/*.toml), the key
reference docs/configs.md, and their regeneration (``python -m jaxdem_pod.app.schema``)."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

from .core import Schema
from .fields import Group
from .tables import ArrayOf
from .toml import dumps_toml, value_text
from .values import NAME

TOP_DOCS = (("experiment", "which application (required)"),
            ("name", "results file stem; default: the config file's stem"))


def _comment(unit: str, doc: str) -> str:
    return (f"[{unit}] " if unit not in ("-", "") else "") + doc


def _key_docs(section) -> dict:
    fields = section.item.fields if isinstance(section, ArrayOf) else section.fields
    return {f.name: _comment(f.unit, f.doc) for f in fields}


def commented_toml(schema: Schema, cfg, header: str) -> str:
    """``cfg`` as TOML with a unit/meaning comment on every key (the form of experiments/*.toml)."""
    exp = schema.experiments[cfg.experiment]
    docs = {s.name: _key_docs(s) for s in exp.sections}
    docs[""] = {k: doc for k, doc in TOP_DOCS}
    return dumps_toml(exp.to_dict(cfg), header=header, comments=lambda sec, k: docs.get(sec, {}).get(k),
                      section_comments=lambda sec: exp.section(sec).comment if sec else None)


def _groups(schema: Schema) -> dict[str, tuple[Group, list[str]]]:
    """{name: (group, where it is used)} of the group types (e.g. "group": supports entries)."""
    out: dict[str, tuple[Group, list[str]]] = {}
    for e in schema.experiments.values():
        for s in e.sections:
            uses = [(s.item, f"`[[{s.name}]]` entries")] if isinstance(s, ArrayOf) else \
                [(f.type, f"`{s.name}.{f.name}`") for f in s.fields if isinstance(f.type, Group)]
            for g, where in uses:
                _, places = out.setdefault(g.cls.__name__.removesuffix("Config").lower(), (g, []))
                if where not in places:
                    places.append(where)
    return out


def _desc(t) -> str:
    return t.desc.removeprefix("must be ")


def field_docs(schema: Schema) -> dict[str, tuple[tuple[str, str, str, str], ...]]:
    """{section: ((key, allowed values, unit, meaning), ...)}; "" is the top level, a group's
    name (e.g. "group") the keys of that group."""
    out = {"": (("experiment", _desc(schema.experiment_check), "-", TOP_DOCS[0][1]),
                ("name", _desc(NAME), "-", TOP_DOCS[1][1]))}
    for name, (g, _) in _groups(schema).items():
        out[name] = tuple((f.name, _desc(f.type), f.unit, f.doc) for f in g.fields)
    for name in schema.section_names:
        s = next(e.section(name) for e in schema.experiments.values() if name in e.section_names)
        if not isinstance(s, ArrayOf):
            out[name] = tuple((f.name, _desc(f.type), f.unit, f.doc) for f in s.fields)
    return out


def _variants(schema: Schema, name: str):
    """(stem, default value) of section ``name`` for every shipped variant that has it."""
    for e in schema.experiments.values():
        if name in e.section_names:
            s = e.section(name)
            for v in e.variants.values():
                d = e.default_of(v, s)
                yield v.stem, (s.cls() if d is None else d)


def _defaults_cell(pairs: list[tuple[str, str]]) -> str:
    counts = Counter(text for _, text in pairs)
    main = max(counts, key=lambda t: (counts[t], -[x for _, x in pairs].index(t)))
    others = "; ".join(f"{stem}: {text}" for stem, text in pairs if text != main)
    return main + (f" ({others})" if others else "")


def _cell(value, type_, obj) -> str:
    return "(unset)" if value is None else f"`{value_text(type_.to_toml(value, obj))}`"


def _table(rows: list[list[str]], head: list[str]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _section_doc(schema: Schema, name: str) -> str:
    exps = [e for e in schema.experiments.values() if name in e.section_names]
    s = exps[0].section(name)
    where = [] if len(exps) == len(schema.experiments) else [", ".join(e.name for e in exps)]
    head = f"[[{name}]]" if isinstance(s, ArrayOf) else f"[{name}]"
    out = [f"## {head}" + (f" ({'; '.join((['optional'] if s.optional else []) + where)})"
                           if where or s.optional else ""), ""]
    if s.notes:
        out += [s.notes, ""]
    variants = list(_variants(schema, name))
    if isinstance(s, ArrayOf):
        out += ["Default: " + _defaults_cell([(stem, f"`{value_text(s.to_toml(v))}`") for stem, v in variants]), ""]
        return "\n".join(out)
    rows = []
    for f in s.fields:
        cells = [(stem, _cell(getattr(v, f.name), f.type, v)) for stem, v in variants]
        rows.append([f"`{f.name}`", _desc(f.type), f.unit, _defaults_cell(cells), f.doc])
    out.append(_table(rows, ["key", "type and range", "unit", "default", "meaning"]))
    return "\n".join(out)


def _sections_table(schema: Schema) -> str:
    exps = list(schema.experiments.values())

    def names(s):
        return f"`[[{s.name}]]`" if isinstance(s, ArrayOf) else f"`[{s.name}]`"
    common = [s for s in exps[0].sections if all(s.name in e.section_names for e in exps)]
    rows = [["all", " ".join(names(s) for s in common)]]
    for e in exps:
        own = [s for s in e.sections if s not in common]
        text = "+ " + " ".join(names(s) for s in own if not s.optional)
        text += "".join(f", optional {names(s)}" for s in own if s.optional)
        text += "".join(f"; no `[{a}]` (derived from `{src}`)" for a, (src, _) in e.derived.items())
        rows.append([f"`{e.name}`", text])
    return _table(rows, ["experiment", "sections"])


def _first_sentence(header: str) -> str:
    text = " ".join(line.removeprefix("#").strip() for line in header.splitlines())
    return text.split(". ")[0].rstrip(".") + "."


def configs_md(schema: Schema, intro: str) -> str:
    """docs/configs.md: ``intro`` (Markdown; ``{files}`` is replaced by the table of shipped
    files), then every section's keys."""
    files = [[f"`experiments/{v.stem}.toml`",
              f"`{e.name}`" + (f" (`{e.selector[0]}.{e.selector[1]} = \"{e.selector_value(k)}\"`"
                               + (f", `name = \"{v.stem}\"`)" if "/" in k else ")") if e.selector else
                               f" (`name = \"{v.stem}\"`)" if len(e.variants) > 1 else ""),
              _first_sentence(v.header)]
             for e in schema.experiments.values() for k, v in e.variants.items()]
    top = [[f"`{k}`", a, u, "**required**" if k == "experiment" else "the config file's stem", m]
           for k, a, u, m in field_docs(schema)[""]]
    parts = [intro.format(files=_table(files, ["file", "`experiment`", "what"])).rstrip() + "\n",
             "## Top level\n", _table(top, ["key", "type and range", "unit", "default", "meaning"]),
             "Sections per experiment (anything else is rejected):\n", _sections_table(schema)]
    for g, places in _groups(schema).values():
        rows = [[f"`{f.name}`", _desc(f.type), f.unit,
                 "**required**" if f.required else _cell(f.default, f.type, None), f.doc] for f in g.fields]
        parts += [f"## Sphere groups ({', '.join(places)})\n", " ".join((g.cls.__doc__ or "").split()) + "\n",
                  _table(rows, ["key", "type and range", "unit", "default", "meaning"])]
    parts += [_section_doc(schema, n) for n in schema.section_names]
    return "\n".join(parts).rstrip() + "\n"


def generated_files(schema: Schema, root: Path, intro: str) -> dict[Path, str]:
    """{path: text} of every generated file below the repository ``root``."""
    out = {root / "docs" / "configs.md": configs_md(schema, intro)}
    for e in schema.experiments.values():
        for k, v in e.variants.items():
            cfg = schema.default(e.name, name=v.stem,
                                 **({f"{e.selector[0]}_{e.selector[1]}": e.selector_value(k)} if e.selector else {}))
            out[root / "experiments" / f"{v.stem}.toml"] = commented_toml(schema, cfg, v.header)
    return out


def stale(files: dict[Path, str]) -> list[Path]:
    """The generated files whose text on disk differs from the schema's."""
    return [p for p, text in files.items() if not p.is_file() or p.read_text() != text]

