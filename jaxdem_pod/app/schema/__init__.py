"""The generic config schema: keys declared once (default, check, unit, doc) in section classes,
experiments made of sections, validation with one-line errors, ``--set`` overrides, the resolved
TOML writer and the generated documentation.

The experiments' schemas are declared beside their runners (``app/*_config.py``, the shared
sections in ``app/sections.py``) and collected in ``app/config.py``. Regenerate the docs and the
commented experiment files with ``python -m jaxdem_pod.app.schema --write`` (``--check`` tells
whether they are up to date).
"""
from . import docs
from .core import RESOLVED_HEADER, Experiment, ExperimentConfig, Schema, Variant
from .fields import KeyType, NameTable, group, key
from .tables import ArrayOf, Section, Tag, section_of, table
from .toml import dumps_toml
from .values import (NAME, Check, ConfigError, Invalid, boolean, choice, fmt, int_list, integer, name_list, number,
                     positive_list, range2, text, vec3)

__all__ = ["RESOLVED_HEADER", "Experiment", "ExperimentConfig", "Schema", "Variant", "ArrayOf", "KeyType", "NameTable",
           "Section", "Tag", "group", "key", "section_of", "table", "docs", "dumps_toml", "NAME", "Check",
           "ConfigError", "Invalid", "boolean", "choice", "fmt", "int_list", "integer", "name_list", "number",
           "positive_list", "range2", "text", "vec3"]
