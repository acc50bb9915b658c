"""The identity of a model's structure: what two parameter sets must share for one
compiled Newmark step (and its record in the compile cache), one trim at the same run
inputs.

:func:`~maglev_ctrl.physics.parameters.structural_text` names the aerodynamic table by its
path; :func:`structural_key` adds the table's contents (:func:`table_text`, the text
:func:`~maglev_ctrl.physics.aero.load_table` parses).
"""

from __future__ import annotations

import hashlib
from importlib import resources
from pathlib import Path

from ..errors import ParameterError
from .parameters import Parameters, structural_text

__all__ = ["structural_key", "table_text"]


def table_text(path: str | Path | None = None) -> tuple[str, str]:
    """``(text, source)`` of an aerodynamic table file (``None`` or ``""``: the shipped
    illustrative table); ParameterError naming the file when it cannot be read."""
    if not path:
        text = resources.files("maglev_ctrl.data").joinpath("aero_default.csv").read_text()
        return text, "maglev_ctrl/data/aero_default.csv (illustrative)"
    try:
        return Path(path).read_text(encoding="utf-8-sig"), str(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"aero.table = '{path}': cannot read: "
                             f"{getattr(exc, 'strerror', None) or exc}") from None


def structural_key(params: Parameters) -> str:
    """sha256 of :func:`structural_text` and the aerodynamic table's contents (the text
    names the table's path only): what two parameter sets must share for one compiled
    step (and its record, :mod:`~maglev_ctrl.solvers.step_cache`), one trim at the same run
    inputs."""
    text = structural_text(params) + table_text(params.aero.table)[0]
    return hashlib.sha256(text.encode()).hexdigest()
