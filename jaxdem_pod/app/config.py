"""Strict, typed experiment configuration (TOML).

    cfg = load_config("experiments/beam_vibration.toml", overrides=["material.density=4400"])

Everything the loader rejects raises :class:`ConfigError` (a ``ValueError``) with a one-line
message that names the full dotted key and what is allowed, e.g.
``material.density: must be a number > 0 (got -4800)``. Unknown keys and sections are errors at
every level; so are wrong types (a bool is not a number; an int is accepted where a float is
expected), NaN and infinities, values out of range, vectors of the wrong length and sections
that belong to another experiment.

The experiments' schemas live beside their runners (``beam_config``, ``plate_config``,
``uniaxial_config``, ``calibration_config``; shared sections in ``sections``); this module
collects them. The defaults are the paper's setups (``shared/reference/experiments.md``); the
files in ``experiments/`` spell them out key by key and ``docs/configs.md`` documents every key
(both generated: ``python -m jaxdem_pod.app.schema --write``).

The loaded :class:`ExperimentConfig` is frozen and hashable. ``config.toml_text`` is the fully
resolved configuration (every key, defaults and ``--set`` overrides included) re-serialised as
TOML, so that results files store exactly what ran: ``parse_config(cfg.toml_text) == cfg``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable

from . import beam_config, calibration_config, plate_config, uniaxial_config
from .calibration_config import CALIBRATABLE, CalibrateConfig
from .plate_config import SweepConfig
from .schema import ConfigError, ExperimentConfig, Schema, docs, dumps_toml
from .sections import (DampingConfig, GroupConfig, HyperReductionConfig, LoadConfig, MaterialConfig, OutputConfig,
                       ProbeConfig, RomConfig, RunConfig, SnapshotsConfig, SpecimenConfig, TimeConfig)
from .uniaxial_config import AdaptiveConfig, UniaxialConfig

__all__ = ["ConfigError", "ExperimentConfig", "SCHEMA", "EXPERIMENTS", "SECTIONS", "CALIBRATABLE", "load_config",
           "parse_config", "default_config", "sections_of", "dumps_toml", "field_docs", "commented_toml",
           "generated_files", "GroupConfig", "SpecimenConfig",
           "MaterialConfig", "LoadConfig", "TimeConfig", "ProbeConfig", "DampingConfig", "OutputConfig",
           "RunConfig", "SnapshotsConfig", "RomConfig", "HyperReductionConfig", "SweepConfig", "UniaxialConfig",
           "AdaptiveConfig", "CalibrateConfig"]

SCHEMA = Schema([beam_config.EXPERIMENT, plate_config.EXPERIMENT, uniaxial_config.EXPERIMENT,
                 calibration_config.EXPERIMENT])
EXPERIMENTS = SCHEMA.names
SECTIONS = SCHEMA.section_names


def load_config(path: str | Path, overrides: Iterable[str] = ()) -> ExperimentConfig:
    """Load and validate a TOML config file; ``overrides`` are ``key=value`` strings (--set).
    The packing path is relative to the file's directory; ``name`` defaults to its stem."""
    return SCHEMA.load(path, overrides)


def parse_config(text: str, base_dir: str | Path = ".", overrides: Iterable[str] = (), *,
                 default_name: str | None = None, source: str = "config") -> ExperimentConfig:
    """Parse and validate TOML ``text``; relative packing paths are relative to ``base_dir``.
    ``name`` defaults to ``default_name``, else to the experiment's default name."""
    return SCHEMA.parse(text, base_dir, overrides, default_name=default_name, source=source)


def default_config(experiment: str, *, name: str | None = None, **variant) -> ExperimentConfig:
    """The paper's setup for ``experiment`` (uniaxial: ``uniaxial_mode`` "tension" or
    "compression"), with its toml_text. ``name`` defaults to the matching file stem in
    experiments/ (beam_vibration, plate_density_sweep, uniaxial_tension, uniaxial_compression,
    calibrate_beam)."""
    return SCHEMA.default(experiment, name=name, **variant)


def sections_of(experiment: str) -> tuple[str, ...]:
    """The TOML sections that ``experiment`` accepts."""
    return SCHEMA.experiments[experiment].section_names


def field_docs() -> dict[str, tuple[tuple[str, str, str, str], ...]]:
    """{section: ((key, allowed values, unit, meaning), ...)}; "" is the top level, "group" the
    keys of a sphere group (supports entries, load.group)."""
    return docs.field_docs(SCHEMA)


def commented_toml(cfg: ExperimentConfig, header: str) -> str:
    """``cfg`` as TOML with a unit/meaning comment on every key (used for experiments/*.toml)."""
    return docs.commented_toml(SCHEMA, cfg, header)


def generated_files(root: str | Path) -> dict[Path, str]:
    """{path: text} of docs/configs.md and experiments/*.toml below the repository ``root``, as
    the schema generates them (``python -m jaxdem_pod.app.schema --write`` writes them)."""
    return docs.generated_files(SCHEMA, Path(root), DOCS_INTRO)


DOCS_INTRO = """\
# Experiment configs

<!-- Generated from the schema (app/sections.py, app/*_config.py) by
     `python -m jaxdem_pod.app.schema --write`; edit those, not this file. -->

An experiment is one TOML file. `experiments/` holds the paper's five setups, and two variants in
the paper's regime (`*_elastic`: no bond damage, smooth start; their headers say what differs and
why), and Application 3 with the spheres rotating (`*_rotations`: `[model] rotations = true`, YADE's
default), with every key written out and commented; loading any of them gives exactly the defaults
below, which are the setups of `shared/reference/experiments.md`.

{files}
```
jaxdem-pod run experiments/beam_vibration.toml --steps 200 --set rom.modes=[5,10]
jaxdem-pod calibrate experiments/calibrate_beam.toml
```

In Python: `jaxdem_pod.app.config.load_config(path, overrides=[...])` returns a frozen, hashable
`ExperimentConfig`; `parse_config(text, base_dir, overrides)` does the same from a string, and
`default_config(experiment, uniaxial_mode=...)` builds the defaults.

## Rules

- **Strict.** Unknown keys and sections are errors at every level, and so are sections that
  belong to another experiment (e.g. `[sweep]` in a beam config, `[load]` in a uniaxial one).
- **Types.** Numbers must be finite (no `nan`, `inf`); a boolean is not a number; an integer is
  accepted where a float is expected (`density = 4800`), but a float is not accepted where an
  integer is expected (`steps = 1.5`, `steps = 100.0` are errors). Vectors are lists of exactly 3
  numbers, ranges lists `[lo, hi]` with `lo <= hi`.
- **Defaults.** Only `experiment` is required; every other key has the default of its
  experiment (the tables list them; where the shipped files differ, the exceptions are in
  brackets by file stem). The uniaxial files differ by `uniaxial.mode`; the others by `name`: a
  config whose `name` (default: the file's stem) is a shipped file's stem takes that file's
  defaults, e.g. `name = "beam_vibration_elastic"`, else the experiment's first file's. A
  `[[supports]]` list, a `load.group` table and `calibrate.true_values` are replaced as a whole
  when given; inside a group, `axis` and `face` are required.
- **Errors** raise `ConfigError` (a `ValueError`) with one line that names the full dotted key
  and what is allowed, e.g.
  `material.density: must be a number > 0 (got -4800)`,
  `time.dtt: unknown key in [time]; allowed: chunk, dt, steps`,
  `experiment: must be one of beam_vibration, plate_density_sweep, uniaxial, calibrate (got 'foo')`.
  The command line prints it as `jaxdem-pod: error: <message>` and exits with status 2.
- **Paths.** `specimen.packing` is a packaged name (`beam`, `plate`, `beam_200mm`: `jaxdem_pod/data/*.csv`)
  or a CSV file (`x,y,z,r` columns) relative to the config file's directory.
- **Resolved text.** `config.toml_text` is the complete configuration that ran (every key,
  defaults and overrides included), written back as TOML; results files store it, and
  `parse_config(config.toml_text) == config`.

## Overrides (`--set KEY=VALUE`)

`--set` (repeatable; `overrides=[...]` in Python) changes one key after the file is read:

- a dotted key: `material.density=4400`, `time.steps=100`, `rom.modes=[5,10]`,
  `load.group.within=8e-3`, `supports.0.face=-0.19` (N-th `[[supports]]` entry, from 0),
  `calibrate.true_values.young=2.5e10`, `hyper_reduction.modes=5` (creates the section, which
  turns hyper-reduction on), `experiment=uniaxial` (applied first);
- a bare key when exactly one key of the experiment has that name: `density=4400`, `dt=5e-7`.
  `modes=3`, `steps=10`, `face=0.1` are ambiguous in most experiments and are errors that list
  the candidates;
- the value is parsed as a TOML value (`4400`, `1e-7`, `true`, `[5, 10]`, `{{axis = "x", face =
  0.1}}`, `"text"`); anything that is not TOML is taken as a bare string (`name=run2`,
  `load.kind=velocity`) and then type-checked like a file value;
- an unknown key is an error; `--steps N` is `--set time.steps=N` applied last, `--vtk` is
  `--set output.vtk=true`.

Overrides change single keys; they do not switch the other defaults: `--set
uniaxial.mode=compression` on `uniaxial_tension.toml` keeps its written tension values (strain
rate, steps, cycles). Use `uniaxial_compression.toml` for the compression setup.

## Adding a key

Declare it once, in its section class (`app/sections.py` for the shared sections, the
experiment's `app/*_config.py` for its own): `name: type = key(default, check, unit, "doc")`.
Then run `python -m jaxdem_pod.app.schema --write`, which rewrites this file and the commented
`experiments/*.toml`; `tests/test_config.py` fails while they disagree with the schema.
"""
