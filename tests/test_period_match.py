"""Girder modes pre-warped to Newmark's discrete frequency (``simulation.girder_period_match``,
``physics/plant.py: period_match_factors``; docs/model.md s.4), against closed forms.

The model's own girder equations (``Model.girder_function``) under one load, integrated by
the toolkit's Newmark step (:class:`~maglev_ctrl.solvers.newmark.NewmarkIntegrator`):

* free vibration of one mode from a displacement: the pre-warped step oscillates at the
  mode's own frequency (the plain one with Newmark's period elongation ``(w dt)^2 / 12``);
* a harmonic modal force at the mode's frequency: the steady acceleration amplitude is the
  closed form ``F w / c_n`` (the plain step, detuned by more than the damping, misses it);
* the factors themselves: ``tan^2(x/2) / (x/2)^2`` for beta = 1/4, 1 when off.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl import Model, paper
from maglev_ctrl.physics.inputs import SIZE as N_INPUTS
from maglev_ctrl.physics.inputs import RunInputs
from maglev_ctrl.physics.plant import period_match_factors, period_match_handover
from maglev_ctrl.solvers.newmark import NewmarkIntegrator

DT = 1e-3


@pytest.fixture(scope="module")
def model():
    return Model(paper())


def _one_span(model):
    """Newmark over the girder of one span under one load ``G`` applied through the mode
    shapes ``Phi`` (both per step, in ``f = [Phi, G]``)."""
    nm = model.layout.n_modes
    girder = model.girder_function(1, n_loads=1)
    q, qd = ca.SX.sym("q", nm), ca.SX.sym("v", nm)
    f, p = ca.SX.sym("f", nm + 1), ca.SX.sym("p", N_INPUTS)
    Fg, w, _ = girder(q, qd, f[nm], f[:nm].T, ca.DM.zeros(1, nm), p)
    rhs = ca.Function("one_span", [q, qd, ca.SX.sym("y", 0), f, p], [Fg, ca.SX(0, 1), w])
    s = model.params.simulation
    return NewmarkIntegrator(rhs, np.full(nm, model.modal_mass),
                             lambda _p: (ca.DM.ones(nm) / model.G0, ca.DM(0, 1)),
                             s.newmark_beta, s.newmark_gamma, s.max_newton_iter)


def _p(match: bool):
    return RunInputs(dt_s=DT, period_match=1.0 if match else 0.0, tol=1e-12).vector()


def test_the_factors(model):
    kf, cf = (np.asarray(x).ravel() for x in period_match_factors(model, _p(True)))
    x = model.omega_modes * DT / 2
    np.testing.assert_allclose(kf, (np.tan(x) / x) ** 2, rtol=1e-12)
    np.testing.assert_allclose(cf, np.tan(x) / x, rtol=1e-12)
    off = [np.asarray(v).ravel() for v in period_match_factors(model, _p(False))]
    assert np.all(off[0] == 1.0) and np.all(off[1] == 1.0)
    np.testing.assert_allclose(period_match_handover(model, DT)[0], kf, rtol=1e-12)  # default
    plain = Model(paper().replace(**{"simulation.girder_period_match": False}))
    assert period_match_handover(plain, DT) is None


@pytest.mark.parametrize("mode", [1, 3])
def test_free_vibration_has_the_modes_own_period(model, mode):
    """Undamped free vibration of one mode from a displacement, 2 s: the pre-warped step
    is the exact cosine (to round-off); the plain one drifts by Newmark's period error."""
    nm = model.layout.n_modes
    nw = _one_span(Model(paper().replace(**{"guideway.damping_Ns_m2": 0.0})))
    n = int(2.0 / DT)
    f = np.zeros((nm + 1, n))
    X0 = np.zeros(nw.nX)
    X0[mode - 1] = 1e-3
    w = model.omega_modes[mode - 1]
    X0[2 * nm + mode - 1] = -w ** 2 * 1e-3               # consistent initial acceleration
    t = np.arange(1, n + 1) * DT
    exact = 1e-3 * np.cos(w * t)
    plain = nw.run_steps(X0, f, _p(False))[0][mode - 1]
    X0m = X0.copy()
    X0m[2 * nm + mode - 1] *= np.asarray(period_match_factors(model, _p(True))[0])[mode - 1, 0]
    matched = nw.run_steps(X0m, f, _p(True))[0][mode - 1]
    # the matched discrete cosine keeps the exact phase (its amplitude is the start's)
    err_m = np.max(np.abs(matched - exact)) / 1e-3
    err_p = np.max(np.abs(plain - exact)) / 1e-3
    assert err_m < 1e-8, err_m
    expected_p = min(2.0, w * t[-1] * (w * DT) ** 2 / 12)   # phase drift of the plain step
    assert err_p > 0.5 * expected_p, (err_p, expected_p)


def test_resonant_acceleration_amplitude_is_the_closed_form(model):
    """Mode 3 driven at its own frequency by a modal force F0 sin(w t) (Phi = 1 for mode 3):
    steady acceleration amplitude F0 w / c_3 (closed form); pre-warped within 0.5 %, plain
    Newmark (resonance detuned by the period error 1.1 %, twice the damping ratio) off by
    more than 30 %."""
    nm = model.layout.n_modes
    nw = _one_span(model)
    w, c = model.omega_modes[2], model.modal_damping[2]
    zeta = c / (2 * model.modal_mass * w)
    assert 0.003 < zeta < 0.01
    n = int(12.0 / (zeta * w) / DT)                        # 12 time constants: settled
    t = np.arange(1, n + 1) * DT
    F0 = 1e4
    f = np.zeros((nm + 1, n))
    f[2] = 1.0
    f[nm] = F0 * np.sin(w * t)
    exact = F0 * w / c
    last = slice(n - int(4 * 2 * math.pi / w / DT), n)     # the last four periods
    amp = {}
    for match in (True, False):
        Xs = nw.run_steps(np.zeros(nw.nX), f, _p(match))[0]
        amp[match] = np.max(np.abs(Xs[2 * nm + 2, last]))
    assert amp[True] == pytest.approx(exact, rel=5e-3)
    assert abs(amp[False] / exact - 1) > 0.3


def test_the_handover_gives_the_physical_state_at_resonance(model):
    """Mode 3 in resonant steady state under F0 sin(w t): the continuous solution is
    q = -F0 / (c w) cos(w t), v = F0 / c sin(w t). The pre-warped discrete state mapped by
    ``period_match_handover`` (psi^2 q, psi v) equals it within 0.1 % of the amplitude; the
    unmapped one is off by about psi^2 - 1 = 2.3 % (what a span leaving the window would
    otherwise carry into its closed-form free vibration)."""
    nm = model.layout.n_modes
    nw = _one_span(model)
    w, c = model.omega_modes[2], model.modal_damping[2]
    zeta = c / (2 * model.modal_mass * w)
    n = int(12.0 / (zeta * w) / DT)
    t = np.arange(1, n + 1) * DT
    F0 = 1e4
    f = np.zeros((nm + 1, n))
    f[2], f[nm] = 1.0, F0 * np.sin(w * t)
    Xs = nw.run_steps(np.zeros(nw.nX), f, _p(True))[0]
    on = Model(paper().replace(**{"simulation.girder_period_match": True}))
    k2, k1 = (h[2] for h in period_match_handover(on, DT))
    last = slice(n - int(2 * 2 * math.pi / w / DT), n)
    q_exact, v_exact = -F0 / (c * w) * np.cos(w * t[last]), F0 / c * np.sin(w * t[last])
    amp_q, amp_v = F0 / (c * w), F0 / c
    q_d, v_d = Xs[2, last], Xs[nm + 2, last]
    assert np.max(np.abs(k2 * q_d - q_exact)) < 1e-3 * amp_q
    assert np.max(np.abs(k1 * v_d - v_exact)) < 1e-3 * amp_v
    assert np.max(np.abs(q_d - q_exact)) > 0.015 * amp_q


def test_unresolved_modes_are_left_alone(model):
    """A mode with w dt >= 1 (fewer than 6.3 steps a period) keeps its stiffness: its
    resonance cannot be carried by the step and the pre-warped static deflection would be
    more than 9 % off."""
    from maglev_ctrl.physics.plant import PERIOD_MATCH_MAX_WDT

    w = model.omega_modes
    dt = 1.01 * PERIOD_MATCH_MAX_WDT / w[1]          # mode 2 just beyond, mode 1 within
    p = RunInputs(dt_s=dt, period_match=1.0).vector()
    kf = np.asarray(period_match_factors(model, p)[0]).ravel()
    x = w[0] * dt / 2
    assert kf[0] == pytest.approx((np.tan(x) / x) ** 2, rel=1e-12) and kf[0] > 1.01
    assert kf[1] == 1.0 and kf[2] == 1.0


def test_only_for_gamma_one_half():
    """The frequency relation is gamma = 1/2's: with numerical damping (gamma > 1/2) the
    modes keep their stiffness and damping."""
    damped = Model(paper().replace(**{"simulation.newmark_gamma": 0.6,
                                      "simulation.newmark_beta": 0.3025}))
    kf, cf = (np.asarray(v).ravel() for v in period_match_factors(damped, _p(True)))
    assert np.all(kf == 1.0) and np.all(cf == 1.0)
