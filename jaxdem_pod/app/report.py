"""Markdown reports with embedded figures and tables."""
from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Sequence

from .io import atomic_write_text


def format_value(value, digits: int = 4) -> str:
    """A table cell: floats to ``digits`` significant digits, integers and text as they are,
    None as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, (bool, str)):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        value = float(value)
        return str(value) if not math.isfinite(value) else f"{value:.{digits}g}"
    return str(value)


def markdown_table(headers: Sequence, rows: Sequence[Sequence], digits: int = 4) -> str:
    """A GitHub-flavoured Markdown table; numbers via :func:`format_value`."""
    def line(cells):
        return "| " + " | ".join(format_value(c, digits).replace("|", r"\|") for c in cells) + " |"

    for row in rows:
        if len(row) != len(headers):
            raise ValueError(f"row {row!r} has {len(row)} cells, the header {len(headers)}")
    return "\n".join([line(headers), "|" + "---|" * len(headers), *map(line, rows)]) + "\n"


def write_report(path, title: str,
                 sections: Sequence[tuple[str, str, Sequence]]) -> Path:
    """Write a Markdown report; figures are linked relative to the report's directory.

    Args:
        sections: ``(heading, markdown_text, figure_paths)`` each.
    """
    path = Path(path)
    base = path.parent.resolve()
    parts = [f"# {title}\n"]
    for heading, text, figures in sections:
        parts.append(f"## {heading}\n")
        if text:
            parts.append(text.rstrip() + "\n")
        for figure in figures:
            relative = Path(os.path.relpath(Path(figure).resolve(), base)).as_posix()
            parts.append(f"![{Path(figure).stem}]({relative})\n")
    return atomic_write_text(path, "\n".join(parts))
