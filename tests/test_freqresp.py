"""Frequency responses (design/freqresp.py): the balanced modal form against closed forms,
against iteratively refined solves on the paper's plants, and its fallback."""

import numpy as np
import pytest

import maglev_ctrl as mc
from maglev_ctrl.design.freqresp import ModalResponse, direct_response
from maglev_ctrl.design.linearise import linearize
from maglev_ctrl.design.loop import MODAL_MIN_POINTS, Loop, loop_frequency_response
from maglev_ctrl.design.over_girder import more_modes

W = np.logspace(-2, 5, 3000)


def _refined(A, B, C, omega):
    """C (jw I - A)^-1 B by a solve and one step of iterative refinement, frequency by
    frequency (the reference)."""
    out = []
    for w in omega:
        M = 1j * w * np.eye(A.shape[0]) - A
        X = np.linalg.solve(M, B)
        X = X + np.linalg.solve(M, B - M @ X)
        out.append(C @ X)
    return np.array(out)


def _rel(got, ref):
    return float(np.max(np.linalg.norm(got - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))))


def test_two_mass_oscillator_closed_form():
    """Two masses, a spring between them and one to the ground, forced on the first: the
    receptances of both masses in closed form, over 1e-2..1e5 rad/s (modal form: 1e-12)."""
    m1, m2, k1, k2, c1 = 3.0, 0.5, 4.0e4, 9.0e5, 30.0
    M = np.diag([m1, m2])
    Kmat = np.array([[k1 + k2, -k2], [-k2, k2]])
    Cmat = np.array([[c1, 0.0], [0.0, 0.0]])
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ Kmat, -Minv @ Cmat]])
    B = np.r_[0.0, 0.0, 1.0 / m1, 0.0][:, None]
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    s = 1j * W
    det = (m1 * s**2 + c1 * s + k1 + k2) * (m2 * s**2 + k2) - k2**2
    exact = np.stack([(m2 * s**2 + k2) / det, k2 / det], axis=1)[:, :, None]
    fast = ModalResponse(A, B, C)
    assert not fast.direct
    assert _rel(fast(W), exact) < 1e-12
    # the solves of the unbalanced system lose more digits (5e-12 here): states of unlike
    # scale, the reason the modal form balances first
    assert _rel(direct_response(A, B, C, W), exact) < 1e-10


def test_defective_matrix_keeps_the_solves():
    """A Jordan block has no eigenvector basis: the check sends it to the direct solves,
    which give 1/(s + 1)^4 exactly."""
    n = 4
    A = -np.eye(n) + np.diag(np.ones(n - 1), 1)
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    fast = ModalResponse(A, B, C)
    assert fast.direct
    exact = (1.0 / (1j * W + 1.0) ** 4)[:, None, None]
    assert _rel(fast(W), exact) < 1e-12


@pytest.fixture(scope="module")
def plants():
    model = mc.Model(mc.paper())
    more = more_modes(model)
    return [linearize(m, v, at) for m in (model, more) for v, at in
            ((0.0, "approach"), (0.0, 0.25), (700.0, "approach"), (700.0, 1.0))]


def test_modal_form_on_the_paper_plants(plants):
    """On the paper's plants (3 and 4 modes per span, standstill and 700 km/h, approach and
    over a girder) the balanced modal form agrees with refined solves to 1e-12; balancing is
    what makes it so: the eigenvectors of the unbalanced A have a condition number above 1e5,
    of the balanced one below 1e3."""
    for pl in plants:
        ref = _refined(pl.A, pl.B, pl.Ce, W[::10])
        fast = ModalResponse(pl.A, pl.B, pl.Ce)
        assert not fast.direct
        assert _rel(fast(W[::10]), ref) < 1e-12
        assert np.linalg.cond(np.linalg.eig(pl.A)[1]) > 1e5
        assert np.linalg.cond(np.linalg.eig(fast.A)[1]) < 1e3


def test_loop_response_grid_equals_pointwise(plants):
    """loop_frequency_response on a grid (modal form) equals its values one frequency at a
    time (solves) to 1e-10, for a PI loop."""
    loop = Loop()
    pl = plants[1]
    grid = W[::25]
    assert len(grid) >= MODAL_MIN_POINTS
    G = loop_frequency_response(pl, loop, grid, 56.25, 8165.0)
    pointwise = np.concatenate([loop_frequency_response(pl, loop, grid[i:i + 1], 56.25, 8165.0)
                                for i in range(len(grid))])
    assert _rel(G, pointwise) < 1e-10
