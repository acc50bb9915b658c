"""Checks of single parameter fields against their metadata (type, range, list length).

:mod:`~maglev_ctrl.physics.parameters` declares each field with its unit, symbol, meaning and
allowed range; the functions here read that metadata and raise
:class:`~maglev_ctrl.errors.ParameterError` with one line naming the field, the value and
the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..errors import ParameterError

__all__ = ["check_field", "check_table_path", "range_text"]


def _check_list(name: str, f: dataclasses.Field, value: Any) -> None:
    md = f.metadata
    lo_n, hi_n = md["length"]
    if not isinstance(value, tuple) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ParameterError(f"{name} = {value!r} has the wrong type: expected a number or a "
                             "list of numbers")
    if len(value) < lo_n or (hi_n is not None and len(value) > hi_n):
        want = f"{lo_n}" if lo_n == hi_n else f"at least {lo_n}"
        raise ParameterError(f"{name} = {list(value)!r} needs {want} value(s)")
    for v in value:
        _check_number(name, md, v)


def _check_number(name: str, md, value) -> None:
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        finite = False
    if not finite and not (md.get("allow_inf") and value == math.inf):
        shown = value if isinstance(value, float) else f"{str(value)[:20]}... ({len(str(value))} digits)"
        raise ParameterError(f"{name} = {shown} must be a finite number of float range"
                             + (" (or inf: no limit)" if md.get("allow_inf") else ""))
    lo, hi = md.get("lo"), md.get("hi")
    bad = ((lo is not None and (value <= lo if md["lo_open"] else value < lo))
           or (hi is not None and (value >= hi if md["hi_open"] else value > hi)))
    if bad:
        raise ParameterError(f"{name} = {value!r} is out of range: allowed {range_text(md)}"
                             f" ({md['unit']})")


def check_field(name: str, f: dataclasses.Field, value: Any) -> None:
    md = f.metadata
    if md.get("length"):
        return _check_list(name, f, value)
    want = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str,
                                                      "bool": bool}[f.type]
    if want is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif want is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, want)
    if not ok:
        raise ParameterError(f"{name} = {value!r} has the wrong type: expected {want.__name__}")
    if md.get("choices") and value not in md["choices"]:
        raise ParameterError(f"{name} = {value!r} is not allowed: choose one of "
                             + ", ".join(repr(c) for c in md["choices"]))
    if want in (int, float):
        _check_number(name, md, value)


def check_table_path(path: str) -> None:
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in path):
        raise ParameterError(f"aero.table = {path!r} contains control characters: not a file path")


def range_text(md) -> str:
    lo, hi = md.get("lo"), md.get("hi")
    parts = []
    if lo is not None:
        parts.append(f"{'>' if md['lo_open'] else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if md['hi_open'] else '<='} {hi:g}")
    return " and ".join(parts) if parts else "any value"


# ---- presets ---------------------------------------------------------------------------------
