"""The unrolled sparse elimination (solvers/sparse_lu.py) against numpy's dense LU with
partial pivoting, and on the Newton matrix of the collocation itself."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers.newmark import LU_GROWTH_MAX, NewmarkIntegrator
from maglev_ctrl.solvers.sparse_lu import (elimination_growth, has_full_diagonal, lu_solve,
                                           minimum_degree_order)


def _solve_numeric(pattern: np.ndarray, values: np.ndarray, b: np.ndarray) -> np.ndarray:
    """lu_solve on an SX matrix of the given pattern, evaluated at the given values."""
    n = pattern.shape[0]
    rows, cols = (list(map(int, a)) for a in np.nonzero(pattern))
    A = ca.SX.sym("A", ca.Sparsity.triplet(n, n, rows, cols))
    bs = ca.SX.sym("b", n)
    fun = ca.Function("lu", [A, bs], [lu_solve(A, bs)])
    Anum = ca.DM.triplet(rows, cols, ca.DM(values[pattern]), n, n)
    return np.asarray(fun(Anum, b)).ravel()


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 14), density=st.floats(0.0, 0.6), seed=st.integers(0, 2**31 - 1))
def test_random_diagonally_dominant_systems(n, density, seed):
    """Random sparse patterns with a full diagonal: the same solution as numpy to 1e-12."""
    rng = np.random.default_rng(seed)
    pattern = (rng.random((n, n)) < density) | np.eye(n, dtype=bool)
    values = np.where(pattern, rng.normal(size=(n, n)), 0.0)
    values[np.diag_indices(n)] = np.abs(values).sum(axis=1) + 1.0      # pivots stay large
    b = rng.normal(size=n)
    x = _solve_numeric(pattern, values, b)
    ref = np.linalg.solve(values, b)
    np.testing.assert_allclose(x, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def _fill(P: np.ndarray, order) -> int:
    """Entries created by eliminating the symmetric pattern P in this order."""
    P, left, fill = P.copy(), list(order), 0
    for k in order:
        left.remove(k)
        nb = [i for i in left if P[i, k]]
        for i in nb:
            for j in nb:
                if not P[i, j]:
                    P[i, j], fill = True, fill + 1
    return fill


def test_arrow_matrix_is_ordered_without_fill():
    """An arrow (one dense row and column): minimum degree leaves the dense unknown to the
    last two, so nothing fills in; eliminating it first fills the whole matrix."""
    n = 7
    P = np.eye(n, dtype=bool)
    P[0, :] = P[:, 0] = True
    order = minimum_degree_order(P)
    assert sorted(order) == list(range(n)) and 0 in order[-2:]
    assert _fill(P, order) == 0 and _fill(P, range(n)) == (n - 1) * (n - 2)


def test_structural_zero_on_the_diagonal_is_refused():
    A = ca.SX.sym("A", ca.Sparsity.triplet(2, 2, [0, 1], [1, 0]))
    assert not has_full_diagonal(A)
    with pytest.raises(ValueError, match="structurally full diagonal"):
        lu_solve(A, ca.SX.sym("b", 2))


@pytest.mark.parametrize("dt", [1e-4, 5e-4, 1e-3, 4e-3])
def test_newton_matrix_of_the_collocation(dt):
    """The reduced Newton matrix of the step (ideal amplifier) at the trimmed equilibrium with
    every magnet over every window mode: the unrolled elimination solves it as accurately as
    numpy's pivoted LU, and grows no row (the claim sparse_lu.py rests on)."""
    m = Model(paper())
    nw = NewmarkIntegrator.for_model(m)
    assert nw.linear_solver == "lu"
    S = nw.newton_matrix()
    nres = nw.n2 + nw.n1
    pr = m.run_inputs(500.0, True, dt, None)
    X = nw.rest_state(m.equilibrium(pr))
    f = np.zeros(nw.nf)
    f[:m.layout.n_magnets * m.layout.n_girder] = 0.7
    pv = pr.vector()
    Sn = np.asarray(S(np.zeros(nres), X, f, pv, nw._constants(pv)))
    assert Sn.shape == (18, 18)
    rhs = np.random.default_rng(1).normal(size=len(Sn))
    Ss, r = ca.SX.sym("S", S.sparsity_out(0)), ca.SX.sym("r", len(Sn))
    x = np.asarray(ca.Function("solve", [Ss, r], [lu_solve(Ss, r)])(ca.DM(Sn), rhs)).ravel()
    ref = np.linalg.solve(Sn, rhs)
    np.testing.assert_allclose(x, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    order = minimum_degree_order(np.asarray(ca.DM(S.sparsity_out(0), 1)) != 0)
    assert elimination_growth(Sn, order) < 1.01


def test_finite_voltage_limit_keeps_the_pivoting_qr():
    """With a 440 V amplifier the integrals and delay states stay in Newton and elimination
    without pivoting would grow rows by thousands: the integrator measures it and keeps the
    QR; the ideal amplifier's matrix does not grow."""
    growth = {}
    for vmax in (np.inf, 440.0):
        m = Model(paper().replace(**{"magnet.voltage_limit_V": vmax}))
        nw = NewmarkIntegrator.for_model(m)
        growth[vmax] = (nw.elimination_growth(m), nw.linear_solver)
    assert growth[np.inf][0] < 1.01 and growth[np.inf][1] == "lu"
    assert growth[440.0][0] > 100 * LU_GROWTH_MAX and growth[440.0][1] == "qr"


def test_growth_of_a_matrix_that_needs_pivoting():
    """elimination_growth on closed forms: none for a diagonal matrix, 1/eps for the classic
    [[eps, 1], [1, 1]], inf for a zero pivot."""
    assert elimination_growth(np.diag([2.0, 3.0]), [0, 1]) == 1.0
    eps = 1e-6
    assert elimination_growth(np.array([[eps, 1.0], [1.0, 1.0]]), [0, 1]) == pytest.approx(1 / eps, rel=1e-5)
    assert elimination_growth(np.array([[0.0, 1.0], [1.0, 1.0]]), [0, 1]) == float("inf")
