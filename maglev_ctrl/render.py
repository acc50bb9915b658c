"""Report rendering shared by every report the toolkit writes: numbers, Markdown, figures.

* :func:`fmt` formats a number for a table (``None`` and NaN as ``-``, infinities as ``inf``);
* :func:`md_table` renders a Markdown table from a header and rows;
* :func:`pyplot` gives matplotlib's pyplot on the non-interactive Agg backend (imported on
  first use: a command that draws nothing never loads matplotlib);
* :func:`save_figure` saves a figure into a report folder and closes it;
* :func:`closing_sections` is the end every report shares: its assumptions, then its figures.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["fmt", "md_table", "pyplot", "save_figure", "closing_sections"]


def fmt(x, spec: str = ".4g", scale: float = 1.0) -> str:
    """``x * scale`` formatted with ``spec``; ``None`` / NaN -> ``-``, +-inf -> ``inf``;
    a value that is not a number is returned as text."""
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return "-" if math.isnan(x) else "inf"
    return format(x * scale, spec)


def md_table(header: list[str], rows) -> list[str]:
    """Lines of a Markdown table (cells already formatted as text)."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return out


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, folder: Path, name: str, dpi: int = 120) -> str:
    """Save ``fig`` as ``folder/name`` (PNG), close it, return ``name``."""
    fig.savefig(Path(folder) / name, dpi=dpi)
    pyplot().close(fig)
    return name


def closing_sections(assumptions: list[str], figures: list[str], folder: str = "") -> list[str]:
    """The closing sections every report shares: its assumptions, then its figures
    (``folder``: where the figure files are, relative to the report, e.g. ``"tuning/"``)."""
    out = ["## Assumptions\n"] + [f"* {a}" for a in assumptions] + [""]
    if figures:
        out.append("## Figures\n")
        out += [f"![{f}]({folder}{f})\n" for f in figures]
    return out
