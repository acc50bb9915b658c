"""The trim is kept per process and shared by models that differ only in what it does not
see (the irregularity: a sweep's seeds), never by models whose plant differs."""

from __future__ import annotations

import numpy as np
import pytest

from maglev_ctrl.errors import EquilibriumError
from maglev_ctrl.physics import trim as trim_mod
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.physics.structure import structural_key


@pytest.fixture
def solves(monkeypatch):
    """An empty trim cache; the list of the (model, speed) the solver was called for."""
    monkeypatch.setattr(trim_mod, "_trims", type(trim_mod._trims)())
    calls, solve = [], trim_mod._solve

    def counted(model, p, Phi, integral):
        calls.append((model, p.speed_kmh))
        return solve(model, p, Phi, integral)

    monkeypatch.setattr(trim_mod, "_solve", counted)
    return calls


def _fields(eq) -> list[np.ndarray]:
    return [eq.q, eq.y, eq.u, eq.G, eq.h, eq.V, eq.i, eq.e]


def test_seeds_share_one_trim_equal_to_its_own_solve(solves):
    a = Model(paper().replace(**{"irregularity.seed": 1}))
    b = Model(paper().replace(**{"irregularity.seed": 2}))
    pa, pb = a.run_inputs(400.0, aero_on=True), b.run_inputs(400.0, aero_on=True)
    ea, eb = a.equilibrium(pa), b.equilibrium(pb)
    assert len(solves) == 1
    direct = trim_mod._solve(b, pb, np.zeros((b.layout.n_magnets, b.layout.n_girder)), True)
    assert len(solves) == 2                                  # that one is counted too
    for u, v, w in zip(_fields(ea), _fields(eb), _fields(direct)):
        np.testing.assert_array_equal(u, v)
        np.testing.assert_array_equal(v, w)
    # each call its own arrays: changing one leaves the kept trim as it was
    eb.y[:] = np.nan
    np.testing.assert_array_equal(b.equilibrium(pb).y, ea.y)
    assert len(solves) == 2


def test_another_speed_gain_or_plant_is_solved_again(solves, tmp_path):
    base = Model(paper())
    base.equilibrium(base.run_inputs(400.0, aero_on=True))
    base.equilibrium(base.run_inputs(500.0, aero_on=True))
    base.equilibrium(base.run_inputs(400.0, aero_on=True, gains={"kp": 0.05}))
    heavier = Model(paper().replace(**{"vehicle.magnet_mass_kg": 250.0}))
    e_heavy = heavier.equilibrium(heavier.run_inputs(400.0, aero_on=True))
    assert len(solves) == 4
    # the same table path with other contents is another plant
    table = tmp_path / "t.csv"
    table.write_text("alpha_deg,C_y,C_M\n-5,0.1,0.0\n5,0.3,0.01\n")
    first = Model(paper().replace(**{"aero.table": str(table)}))
    e1 = first.equilibrium(first.run_inputs(400.0, aero_on=True))
    table.write_text("alpha_deg,C_y,C_M\n-5,-0.2,0.0\n5,0.0,0.01\n")
    second = Model(paper().replace(**{"aero.table": str(table)}))
    e2 = second.equilibrium(second.run_inputs(400.0, aero_on=True))
    assert len(solves) == 6
    assert not np.array_equal(e1.q, e2.q) and not np.array_equal(e_heavy.q, e1.q)


def test_a_paper_literal_set_has_a_structure_and_a_trim(solves):
    """structural_text's neutral gains respect paper_literal (no gap feedback; it raised the
    ParameterError of a neutral gap gain the printed law forbids): the key is shared across
    the run inputs, the trim keyed by it is solved; with aero the flux-only law has none."""
    lit = paper().replace(**{"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0,
                             "simulation.paper_literal": True})
    assert structural_key(lit) == structural_key(lit.replace(**{"controller.kp": 0.05}))
    assert structural_key(lit) != structural_key(paper())
    m = Model(lit)
    eq = m.equilibrium(m.run_inputs(300.0, aero_on=False))
    assert np.all(np.isfinite(eq.q)) and np.all(eq.h > 0) and len(solves) == 1
    with pytest.raises(EquilibriumError, match="flux-only law"):
        m.equilibrium(m.run_inputs(300.0, aero_on=True))


def test_a_paper_literal_set_runs_through_newmark():
    """The printed law (aero off, two spans) is stepped to the end; its structural text
    raised a ParameterError before the first step at 4b525bf."""
    from maglev_ctrl.solvers.simulate import simulate

    lit = paper().replace(**{"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0,
                             "simulation.paper_literal": True, "guideway.n_spans": 2,
                             "aero.enabled": False})
    s = simulate(Model(lit), 300.0, aero=False, record=False).summary
    assert s.status == "ok" and s.completed and s.steps > 1000
    assert np.isfinite(s.a_v_max) and s.gap_min > lit.magnet.contact_gap_m
