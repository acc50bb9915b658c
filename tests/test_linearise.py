"""Linearisation of the one model: CasADi Jacobians against finite differences of the
nonlinear plant, the girder's modal frequencies, and the python-control system's names."""

import math

import control
import numpy as np

from maglev_ctrl.design.linearise import _mode_shapes_at, linearize
from maglev_ctrl.physics.parameters import paper


def test_linearisation_matches_finite_differences(model):
    """A, B equal central differences of the nonlinear plant at the equilibrium (1e-6)."""
    pl = linearize(model, 400.0, "midspan", aero=True)
    lay = model.layout
    K, n2 = lay.n_magnets, lay.n_second
    keep = np.r_[np.arange(K), 2 * K + lay.n_deriv + np.arange(lay.n_delay)]
    Phi, dPhi = _mode_shapes_at(model, "midspan")
    p = model.run_inputs(400.0, aero_on=True).open_loop().vector()

    def f(x, u):
        y = np.zeros(lay.n_first)
        y[keep] = x[2 * n2:]
        F, yd, *_ = model.plant(x[:n2], x[n2:2 * n2], y, Phi, dPhi, np.zeros(K), np.zeros(K),
                                u + pl.trim.u, p)
        return np.concatenate([x[n2:2 * n2], np.asarray(F).ravel() / model.mass_diagonal(),
                               np.asarray(yd).ravel()[keep]])

    x0, u0 = pl.x0, np.zeros(K)
    assert np.max(np.abs(f(x0, u0))) < 1e-6
    hs = np.maximum(np.abs(x0), 1e-3) * 1e-6
    Afd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h)
                           for h, e in zip(hs, np.eye(len(x0)))])
    Bfd = np.column_stack([(f(x0, u0 + 1e-4 * e) - f(x0, u0 - 1e-4 * e)) / 2e-4 for e in np.eye(K)])
    for J, Jfd in ((pl.A, Afd), (pl.B, Bfd)):
        scale = np.abs(J).max(axis=1, keepdims=True) + 1e-300
        assert np.max(np.abs(J - Jfd) / scale) < 1e-6


def test_girder_eigenvalues_are_the_modal_frequencies(plant, model):
    """On the approach the girder block is uncoupled: its eigenvalues are the damped modes."""
    ev = np.linalg.eigvals(plant.A)
    g = paper().guideway
    for n in range(1, g.modes_per_span + 1):
        w = (n * math.pi / g.span_length_m) ** 2 * math.sqrt(g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)
        zeta_w = g.damping_Ns_m2 / (2 * g.mass_per_length_kg_m)
        target = complex(-zeta_w, math.sqrt(w ** 2 - zeta_w ** 2))
        assert np.min(np.abs(ev - target)) < 1e-6 * w


def test_linearisation_is_a_named_statespace(plant):
    """python-control StateSpace with named states, inputs u_k and outputs e_k, h_k."""
    assert isinstance(plant.sys, control.StateSpace)
    assert plant.sys.input_labels == [f"u_{k}" for k in range(1, 9)]
    assert plant.sys.output_labels[:8] == [f"e_{k}" for k in range(1, 9)]
    assert plant.sys.state_labels[0] == "u_b" and "gamma_1" in plant.sys.state_labels
