"""Tests of ``maglev_ctrl.aero``: coefficient tables, their interpolation and the eq 13 loads.

The contract under test (module docstring of ``aero.py``):

* ``load_table()`` reads the shipped illustrative table; ``load_table(path)`` reads a CSV with
  ``#`` comments and the header ``alpha_deg,C_y,C_M``, alpha strictly increasing, and raises
  ``ParameterError`` (one line naming ``aero.table`` and the file) for anything malformed;
* ``coefficient`` is piecewise-linear interpolation holding the end values outside the table,
  identical on floats and on CasADi expressions (i.e. ``numpy.interp``);
* ``loads``: F_y = rho S v^2 / 2 * scale * C_y(alpha), M_z = rho S v^2 h_v / 2 * scale *
  C_M(alpha), alpha given in rad and looked up in degrees; ``enabled = 0`` switches both off.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maglev_ctrl.physics.aero import AeroTable, coefficient, load_table, loads
from maglev_ctrl.errors import ParameterError
from maglev_ctrl.physics.parameters import paper

HEADER = "alpha_deg,C_y,C_M\n"


def _write(tmp_path: Path, body: str | bytes, name: str = "table.csv") -> Path:
    path = tmp_path / name
    if isinstance(body, bytes):
        path.write_bytes(body)
    else:
        path.write_text(body, encoding="utf-8")
    return path


def _error(path) -> str:
    """Message of the ParameterError raised by load_table(path), checked to be one line."""
    with pytest.raises(ParameterError) as exc:
        load_table(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.strip(), f"not a one-line message: {msg!r}"
    assert "aero.table" in msg, msg
    assert str(path) in msg, f"message does not name the file {path}: {msg!r}"
    return msg


# ---- the shipped table ---------------------------------------------------------------------------

def test_default_table_is_strictly_increasing_and_finite():
    """The shipped default table has strictly increasing, finite alpha and matching columns."""
    t = load_table()
    assert isinstance(t, AeroTable)
    assert t.alpha_deg.ndim == 1 and len(t.alpha_deg) >= 2
    assert t.c_y.shape == t.alpha_deg.shape == t.c_m.shape
    assert np.all(np.diff(t.alpha_deg) > 0)
    assert np.all(np.isfinite(t.alpha_deg)) and np.all(np.isfinite(t.c_y)) and np.all(np.isfinite(t.c_m))


def test_default_table_is_labelled_illustrative_and_matches_the_csv():
    """The default table is flagged illustrative (file header and ``source``) and holds the CSV rows."""
    text = resources.files("maglev_ctrl.data").joinpath("aero_default.csv").read_text()
    assert "illustrative" in text.splitlines()[0].lower()
    t = load_table()
    assert "illustrative" in t.source
    rows = [ln.split(",") for ln in text.splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")][1:]
    np.testing.assert_array_equal(t.alpha_deg, [float(r[0]) for r in rows])
    np.testing.assert_array_equal(t.c_y, [float(r[1]) for r in rows])
    np.testing.assert_array_equal(t.c_m, [float(r[2]) for r in rows])


def test_empty_path_reads_the_default_table():
    """``load_table('')`` (the parameter default) is the shipped table, as ``load_table()``."""
    a, b = load_table(""), load_table()
    np.testing.assert_array_equal(a.alpha_deg, b.alpha_deg)
    np.testing.assert_array_equal(a.c_y, b.c_y)
    np.testing.assert_array_equal(a.c_m, b.c_m)


def test_custom_table_with_comments_and_spaces_is_read(tmp_path):
    """A user CSV with ``#`` comment lines, blank lines and spaces around cells is read exactly."""
    path = _write(tmp_path, "# my table\n alpha_deg , C_y , C_M \n# mid comment\n"
                            "-2, 0.1, -0.01\n\n0.5,0.2,0.0\n 4 ,0.35,0.02\n")
    t = load_table(path)
    np.testing.assert_array_equal(t.alpha_deg, [-2.0, 0.5, 4.0])
    np.testing.assert_array_equal(t.c_y, [0.1, 0.2, 0.35])
    np.testing.assert_array_equal(t.c_m, [-0.01, 0.0, 0.02])
    assert t.source == str(path)


# ---- malformed tables ----------------------------------------------------------------------------

def test_non_monotonic_alpha_is_rejected_naming_the_row(tmp_path):
    """A decreasing alpha raises ParameterError naming the file, the row and both values."""
    path = _write(tmp_path, HEADER + "0,0,0\n2,0.1,0.01\n1,0.2,0.02\n")
    msg = _error(path)
    assert "strictly increasing" in msg
    assert "row 3" in msg and "(1) follows 2" in msg, msg


def test_equal_alphas_are_rejected(tmp_path):
    """Two equal alphas (a zero-width segment) raise ParameterError: strictly increasing."""
    path = _write(tmp_path, HEADER + "0,0,0\n1,0.1,0.01\n1,0.2,0.02\n3,0.3,0.03\n")
    msg = _error(path)
    assert "strictly increasing" in msg


@pytest.mark.parametrize("header", [
    "alpha,C_y,C_M\n",            # wrong name
    "alpha_deg,C_M,C_y\n",        # columns swapped
    "alpha_deg,C_y\n",            # a column missing
    "alpha_deg,C_y,C_M,extra\n",  # a column too many
    "",                           # no header: data first
])
def test_wrong_header_is_rejected(tmp_path, header):
    """Any header other than ``alpha_deg,C_y,C_M`` raises ParameterError mentioning the header."""
    path = _write(tmp_path, header + "0,0,0\n1,0.1,0.01\n")
    msg = _error(path)
    assert "header" in msg


@pytest.mark.parametrize("row", ["1,abc,0.01", "1,0.1,", "x,0.1,0.01", "1,0.1,0.01,5"])
def test_non_numeric_or_wrong_width_cell_is_rejected(tmp_path, row):
    """A non-numeric or empty cell (or an extra column) raises ParameterError naming the data row."""
    path = _write(tmp_path, HEADER + "0,0,0\n" + row + "\n2,0.2,0.02\n")
    msg = _error(path)
    assert "row 2" in msg, msg


@pytest.mark.parametrize("row", ["1,1e308,0.01", "1,0.1,-1e5", "91,0.1,0.01", "-1e300,0,0"])
def test_coefficients_and_angles_beyond_a_body_in_air_are_rejected(tmp_path, row):
    """|C_y|, |C_M| > 100 or |alpha| > 90 deg: refused naming the row and the bounds (such
    values only overflow the loads; a 1e308 coefficient once reached the trim as inf)."""
    path = _write(tmp_path, HEADER + "0,0,0\n" + row + "\n")
    msg = _error(path)
    assert "row 2" in msg and "<= 100" in msg and "<= 90" in msg, msg


def test_row_with_two_columns_is_rejected(tmp_path):
    """A data row with only two columns raises ParameterError naming the data row."""
    path = _write(tmp_path, HEADER + "0,0,0\n1,0.1\n2,0.2,0.02\n")
    msg = _error(path)
    assert "row 2" in msg and "three" in msg, msg


@pytest.mark.parametrize("body", ["", "0,0,0\n"])
def test_fewer_than_two_rows_is_rejected(tmp_path, body):
    """A table with 0 or 1 data rows cannot be interpolated: ParameterError 'at least 2 rows'."""
    path = _write(tmp_path, HEADER + body)
    msg = _error(path)
    assert "at least 2 rows" in msg


@pytest.mark.parametrize("cell", ["nan", "NaN", "inf", "-inf", "Infinity"])
@pytest.mark.parametrize("column", [0, 1, 2])
def test_non_finite_cells_are_rejected(tmp_path, cell, column):
    """nan / inf in any column raises ParameterError (they would poison the interpolation)."""
    row = ["1", "0.1", "0.01"]
    row[column] = cell
    path = _write(tmp_path, HEADER + "0,0,0\n" + ",".join(row) + "\n2,0.2,0.02\n")
    msg = _error(path)
    assert "finite" in msg and "row 2" in msg, msg


def test_missing_file_is_rejected(tmp_path):
    """A path that does not exist raises ParameterError saying it cannot be read."""
    msg = _error(tmp_path / "does_not_exist.csv")
    assert "cannot read" in msg


def test_directory_is_rejected(tmp_path):
    """A directory given as the table raises ParameterError (not IsADirectoryError)."""
    d = tmp_path / "a_folder"
    d.mkdir()
    msg = _error(d)
    assert "cannot read" in msg


def test_invalid_utf8_is_rejected(tmp_path):
    """Bytes that are not UTF-8 raise ParameterError (not UnicodeDecodeError)."""
    path = _write(tmp_path, HEADER.encode() + b"0,0,0\n1,0.1,0.01\n# caf\xe9 \xff\xfe\n")
    msg = _error(path)
    assert "cannot read" in msg


# ---- interpolation -------------------------------------------------------------------------------

@st.composite
def tables(draw):
    """Random strictly increasing grids (2-12 points, steps >= 0.01 deg) with random values."""
    n = draw(st.integers(2, 12))
    start = draw(st.floats(-40.0, 20.0))
    steps = draw(st.lists(st.floats(0.01, 10.0), min_size=n - 1, max_size=n - 1))
    grid = start + np.concatenate([[0.0], np.cumsum(steps)])
    assert np.all(np.diff(grid) > 0)
    values = np.array(draw(st.lists(st.floats(-5.0, 5.0), min_size=n, max_size=n)))
    return grid, values


ALPHAS = st.floats(-30.0, 30.0)


@settings(max_examples=150, deadline=None)
@given(tab=tables(), alpha=ALPHAS)
def test_coefficient_on_floats_equals_numpy_interp(tab, alpha):
    """On floats, coefficient() is numpy.interp, including end values held outside the table."""
    grid, values = tab
    got = coefficient(alpha, grid, values)
    assert np.isfinite(float(got))
    assert float(got) == pytest.approx(np.interp(alpha, grid, values), abs=1e-12 * (1 + np.max(np.abs(values))) * len(grid))


@settings(max_examples=100, deadline=None)
@given(tab=tables(), alpha=ALPHAS)
def test_coefficient_on_casadi_equals_numpy_interp(tab, alpha):
    """As a CasADi SX expression wrapped in a Function, coefficient() is numpy.interp too."""
    grid, values = tab
    a = ca.SX.sym("alpha")
    f = ca.Function("c", [a], [coefficient(a, grid, values)])
    got = float(f(alpha))
    assert got == pytest.approx(np.interp(alpha, grid, values), abs=1e-12 * (1 + np.max(np.abs(values))) * len(grid))


def test_coefficient_hits_the_table_points_and_holds_the_ends():
    """At the grid points the table values are returned; beyond the ends the end values."""
    t = load_table()
    a = ca.SX.sym("alpha")
    f = ca.Function("c", [a], [coefficient(a, t.alpha_deg, t.c_y)])
    for ai, ci in zip(t.alpha_deg, t.c_y):
        assert float(coefficient(float(ai), t.alpha_deg, t.c_y)) == pytest.approx(ci, abs=1e-14)
        assert float(f(ai)) == pytest.approx(ci, abs=1e-14)
    for far in (-90.0, t.alpha_deg[0] - 1.0):
        assert float(f(far)) == pytest.approx(t.c_y[0], abs=1e-15)
    for far in (t.alpha_deg[-1] + 1.0, 90.0):
        assert float(f(far)) == pytest.approx(t.c_y[-1], abs=1e-14)


def test_coefficient_derivative_is_the_segment_slope():
    """CasADi can differentiate the expression: dC/dalpha is the segment slope inside, 0 outside."""
    t = load_table()
    a = ca.SX.sym("alpha")
    c = coefficient(a, t.alpha_deg, t.c_m)
    df = ca.Function("dc", [a], [ca.jacobian(c, a)])
    slopes = np.diff(t.c_m) / np.diff(t.alpha_deg)
    mids = 0.5 * (t.alpha_deg[:-1] + t.alpha_deg[1:])
    for m, s in zip(mids, slopes):
        assert float(df(m)) == pytest.approx(s, rel=1e-12)
    assert float(df(t.alpha_deg[0] - 3.0)) == 0.0
    assert float(df(t.alpha_deg[-1] + 3.0)) == 0.0


# ---- loads (eq 13) -------------------------------------------------------------------------------

def _expected(aero, table, v, alpha_rad):
    q = 0.5 * aero.air_density_kg_m3 * aero.frontal_area_m2 * v ** 2 * aero.scale
    deg = math.degrees(alpha_rad)
    return (q * np.interp(deg, table.alpha_deg, table.c_y),
            q * aero.reference_height_m * np.interp(deg, table.alpha_deg, table.c_m))


AERO_VARIANTS = [
    paper().aero,
    dataclasses.replace(paper().aero, scale=2.5, air_density_kg_m3=1.0, frontal_area_m2=10.0,
                        reference_height_m=3.0),
]


@pytest.mark.parametrize("aero", AERO_VARIANTS, ids=["paper", "modified"])
@settings(max_examples=60, deadline=None)
@given(v=st.one_of(st.just(0.0), st.floats(1e-3, 200.0)), alpha=st.floats(-0.3, 0.3))
def test_loads_on_floats_follow_eq13(aero, v, alpha):
    """Float loads are F_y = rho S v^2/2 scale C_y(deg(alpha)), M_z = same * h_v * C_M(deg(alpha))."""
    table = load_table()
    lift, moment = loads(aero, table, v, alpha, 1.0)
    ey, em = _expected(aero, table, v, alpha)
    scale = 0.5 * aero.air_density_kg_m3 * aero.frontal_area_m2 * v ** 2 * aero.scale
    assert float(lift) == pytest.approx(ey, rel=1e-12, abs=1e-12 * scale)
    assert float(moment) == pytest.approx(em, rel=1e-12, abs=1e-12 * scale * aero.reference_height_m)
    z_lift, z_moment = loads(aero, table, v, alpha, 0.0)
    assert float(z_lift) == 0.0 and float(z_moment) == 0.0


@pytest.mark.parametrize("aero", AERO_VARIANTS, ids=["paper", "modified"])
def test_loads_on_casadi_follow_eq13_and_switch_off(aero):
    """With symbolic speed, angle and switch, one Function gives eq 13 for enabled=1 and 0 for 0."""
    table = load_table()
    v, al, on = ca.SX.sym("v"), ca.SX.sym("alpha"), ca.SX.sym("on")
    f = ca.Function("aero", [v, al, on], list(loads(aero, table, v, al, on)))
    for vv in (0.0, 27.8, 83.3, 138.9):
        for alpha in (-0.3, -0.12, -0.02, 0.0, 0.004, 0.03, 0.1, 0.25):
            ey, em = _expected(aero, table, vv, alpha)
            lift, moment = (float(x) for x in f(vv, alpha, 1.0))
            q = 0.5 * aero.air_density_kg_m3 * aero.frontal_area_m2 * vv ** 2 * aero.scale
            assert lift == pytest.approx(ey, rel=1e-12, abs=1e-12 * q)
            assert moment == pytest.approx(em, rel=1e-12, abs=1e-12 * q * aero.reference_height_m)
            lift0, moment0 = (float(x) for x in f(vv, alpha, 0.0))
            assert lift0 == 0.0 and moment0 == 0.0


def test_loads_use_degrees_not_radians():
    """alpha is converted rad -> deg: 1 deg given as pi/180 rad reads the table at 1 deg."""
    aero, table = paper().aero, load_table()
    v = 100.0
    q = 0.5 * aero.air_density_kg_m3 * aero.frontal_area_m2 * v ** 2
    # the shipped table has a point at alpha = 1 deg
    i = int(np.flatnonzero(table.alpha_deg == 1.0)[0])
    lift, moment = loads(aero, table, v, math.pi / 180.0, 1.0)
    assert float(lift) == pytest.approx(q * table.c_y[i], rel=1e-12)
    assert float(moment) == pytest.approx(q * aero.reference_height_m * table.c_m[i], rel=1e-12)
    # lift grows as v^2
    lift2, _ = loads(aero, table, 2 * v, math.pi / 180.0, 1.0)
    assert float(lift2) == pytest.approx(4 * float(lift), rel=1e-12)
