"""Quasi-steady aerodynamic lift and pitching moment, eq 13, from piecewise-linear tables.

    F_y = rho S v^2 / 2 * C_y(alpha),   M_z = rho S v^2 h_v / 2 * C_M(alpha)

F_y is upward positive, M_z nose-up positive; alpha is the angle of attack in degrees
(car-body pitch, nose up positive, optionally plus the heave-induced angle -du/dt / v).
The coefficient curves are tables of (alpha_deg, C_y, C_M) read from CSV and interpolated
linearly between the points (the paper's "piecewise connected linear segments"); outside
the table the end values are held.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ParameterError
from .parameters import Aero
from .structure import table_text

__all__ = ["AeroTable", "load_table", "coefficient", "loads"]


@dataclass(frozen=True)
class AeroTable:
    """Aerodynamic coefficient table: ``alpha_deg`` strictly increasing, ``c_y``, ``c_m``."""

    alpha_deg: np.ndarray
    c_y: np.ndarray
    c_m: np.ndarray
    source: str


#: the table's bounds: angles of attack of a vehicle (deg), coefficients of a body in air
#: (a coefficient of 100 is already twenty times a flat plate's; larger ones only overflow)
ALPHA_MAX_DEG = 90.0
COEFF_MAX = 100.0


def load_table(path: str | Path | None = None) -> AeroTable:
    """Read a CSV table (``#`` comment lines, header ``alpha_deg,C_y,C_M``).

    ``None`` or ``""`` reads the shipped illustrative table. Raises ParameterError naming
    the file and row for anything malformed.
    """
    text, source = table_text(path)
    rows = [r for r in csv.reader(io.StringIO(text))
            if r and not r[0].lstrip().startswith("#")]
    if not rows or [c.strip() for c in rows[0]] != ["alpha_deg", "C_y", "C_M"]:
        raise ParameterError(f"aero.table = '{source}': the header must be alpha_deg,C_y,C_M")
    values = []
    for i, row in enumerate(rows[1:], start=2):
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise ParameterError(f"aero.table = '{source}': data row {i - 1} {row!r} is not "
                                 "three numbers") from None
        if len(vals) != 3 or not np.all(np.isfinite(vals)):
            raise ParameterError(f"aero.table = '{source}': data row {i - 1} {row!r} must hold "
                                 "three finite numbers")
        if abs(vals[0]) > ALPHA_MAX_DEG or max(abs(vals[1]), abs(vals[2])) > COEFF_MAX:
            raise ParameterError(f"aero.table = '{source}': data row {i - 1} {row!r} is out of "
                                 f"range: allowed |alpha_deg| <= {ALPHA_MAX_DEG:g}, |C_y|, |C_M| "
                                 f"<= {COEFF_MAX:g}")
        values.append(vals)
    if len(values) < 2:
        raise ParameterError(f"aero.table = '{source}': needs at least 2 rows, has {len(values)}")
    arr = np.array(values)
    steps = np.diff(arr[:, 0])
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ParameterError(
            f"aero.table = '{source}': alpha_deg must be strictly increasing; row {i + 2} "
            f"({arr[i + 1, 0]:g}) follows {arr[i, 0]:g}")
    return AeroTable(arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy(), source)


def coefficient(alpha_deg, grid: np.ndarray, values: np.ndarray):
    """Piecewise-linear interpolation, constant beyond the ends; works on CasADi and floats.

    Written as a sum of ramps, C(a) = C_0 + sum_i s_i (min(max(a, a_i), a_{i+1}) - a_i),
    so that CasADi sees a plain expression it can differentiate and generate code for.
    """
    slopes = np.diff(values) / np.diff(grid)
    out = float(values[0])
    for a0, a1, s in zip(grid[:-1], grid[1:], slopes):
        out = out + float(s) * (ca.fmin(ca.fmax(alpha_deg, float(a0)), float(a1)) - float(a0))
    return out


def loads(aero: Aero, table: AeroTable, speed_m_s, alpha_rad, enabled=1.0):
    """Lift F_y (N, up) and pitching moment M_z (N m, nose up) of eq 13.

    ``enabled`` may be a symbol (0 or 1) so that one CasADi function serves aero on and off.
    """
    q = 0.5 * aero.air_density_kg_m3 * speed_m_s ** 2 * aero.frontal_area_m2 * aero.scale * enabled
    alpha_deg = alpha_rad * (180.0 / np.pi)
    lift = q * coefficient(alpha_deg, table.alpha_deg, table.c_y)
    moment = q * aero.reference_height_m * coefficient(alpha_deg, table.alpha_deg, table.c_m)
    return lift, moment
