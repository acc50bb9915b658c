"""The paper study's aerodynamic-table variants (issue 12 item 4): what each table is, what it
does to the trimmed vehicle, and how the report reads their effect."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHORT

from maglev_ctrl import Model, paper
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.physics.aero import load_table
from maglev_ctrl.studies.paper_sensitivity import VARIANTS, sensitivity, variant_table
from maglev_ctrl.studies.paper_verdicts import table_effect

ALPHAS = np.linspace(-9.5, 9.5, 39)


def _c(table, alpha):
    return (np.interp(alpha, table.alpha_deg, table.c_y), np.interp(alpha, table.alpha_deg, table.c_m))


@pytest.fixture(scope="module")
def base():
    return load_table(None)


def test_downward_reverses_the_lift_at_zero_and_keeps_its_slopes(base, tmp_path):
    t = load_table(variant_table("", tmp_path / "d.csv", "downward"))
    cy0, cm0 = _c(base, 0.0)
    assert cy0 > 0                                   # the shipped table lifts
    cy, cm = _c(t, ALPHAS)
    by, bm = _c(base, ALPHAS)
    np.testing.assert_allclose(cy, by - 2 * cy0, atol=1e-12)
    np.testing.assert_allclose(cm, bm, atol=1e-12)
    assert _c(t, 0.0)[0] == pytest.approx(-cy0)


def test_nose_down_reverses_the_moment_at_zero_and_keeps_its_slopes(base, tmp_path):
    t = load_table(variant_table("", tmp_path / "n.csv", "nose-down"))
    cy0, cm0 = _c(base, 0.0)
    assert cm0 > 0                                   # the shipped table is nose up
    cy, cm = _c(t, ALPHAS)
    by, bm = _c(base, ALPHAS)
    np.testing.assert_allclose(cm, bm - 2 * cm0, atol=1e-12)
    np.testing.assert_allclose(cy, by, atol=1e-12)


def test_mirrored_is_c_of_minus_alpha(base, tmp_path):
    t = load_table(variant_table("", tmp_path / "m.csv", "mirrored"))
    cy, cm = _c(t, ALPHAS)
    by, bm = _c(base, -ALPHAS)
    np.testing.assert_allclose(cy, by, atol=1e-12)
    np.testing.assert_allclose(cm, bm, atol=1e-12)


def test_downward_load_raises_the_trim_current_with_speed(tmp_path):
    """With downforce the magnets carry more than the weight: the trimmed currents at 700
    km/h exceed those at standstill, and with the shipped (lifting) table they fall."""
    p0 = paper()
    down = p0.replace(**{"aero.table": str(variant_table("", tmp_path / "d.csv", "downward"))})
    def current(params, v):
        m = Model(params)
        return float(np.mean(m.equilibrium(m.run_inputs(v, aero_on=True)).i))
    assert current(down, 700.0) > 1.01 * current(down, 0.0)
    assert current(p0, 700.0) < 0.99 * current(p0, 0.0)


@pytest.mark.parametrize("ci, seeds, effect", [
    ([1.02, 1.10], 3, "amplifies"), ([0.90, 0.98], 3, "reduces"), ([0.97, 1.03], 3, "undetermined"),
    ([float("nan"), float("nan")], 3, "undetermined")])
def test_table_effect_reads_the_interval_against_one(ci, seeds, effect):
    s = dict(ratio_600_700=float(np.mean(ci)), ci_600_700=ci, seeds=seeds)
    assert table_effect(s) == effect


def test_table_effect_with_one_seed_reads_the_mean():
    assert table_effect(dict(ratio_600_700=1.2, ci_600_700=[None, None], seeds=1)) == "amplifies"
    assert table_effect(dict(ratio_600_700=0.8, seeds=1)) == "reduces"


def test_sensitivity_runs_every_variant_in_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    params = prm.loads(SHORT)
    rows = sensitivity(params, [700.0], tmp_path, 1, False, params.simulation.dt_s)
    assert [r["key"] for r in rows] == list(VARIANTS)
    for r in rows:
        folder = tmp_path / "sensitivity" / VARIANTS[r["key"]][0]
        assert (folder / "params.toml").exists()
        assert np.isfinite(r["ratios"][0])
    # the four tables give four different ratios (each variant reaches the runs)
    assert len({round(r["ratios"][0], 9) for r in rows}) == 4
