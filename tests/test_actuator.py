"""Actuator limits (docs/model.md, "Actuator limits"): voltage saturation after the loop
delay, the two-quadrant chopper (i >= 0, optional i <= i_max), anti-windup of the integral.

Checked against independent references: the closed-form RL circuit of eq 6 under a
saturated voltage with the diode holding the current at zero, the ideal-amplifier model
(a limit far above the peak reproduces it), the IDAS reference integrator on a saturated
run, and the unsaturated linearisation.
"""

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.design.linearise import linearize
from maglev_ctrl.errors import ContactError, ParameterError
from maglev_ctrl.physics.inputs import SIZE as N_INPUTS
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.physics.plant import has_actuator_limits
from maglev_ctrl.solvers.newmark import NewmarkIntegrator, newmark_for
from maglev_ctrl.solvers.simulate import simulate

TWO_SPANS = {"guideway.n_spans": 2}

#: a run the irregularity (4 x the PSD level) drives to zero current at 700 km/h
UNLOADING = {**TWO_SPANS, "irregularity.psd_amplitude": 6e-7}


def _params(**changes):
    return paper().replace(**{**TWO_SPANS, **changes})


def _saturated(V: np.ndarray, vmax: float) -> np.ndarray:
    """Steps with any magnet at the limit (the run summary's criterion)."""
    return np.any(np.abs(V) >= vmax * (1 - 1e-9), axis=1)


# ---- the equations themselves ----------------------------------------------------------------

def test_limited_core_matches_the_chopper_equations():
    """At random states the limited model's V, flux rate and integral rate are the ideal
    model's command clipped, eq 6 with the clamps, and z' = e + (V - V_cmd)/(Ki T_t)."""
    vmax, imax = 200.0, 40.0
    ideal = Model(paper())
    lim = Model(paper().replace(**{"magnet.voltage_limit_V": vmax,
                                   "magnet.current_limit_A": imax}))
    lay, K = ideal.layout, ideal.layout.n_magnets
    rng = np.random.default_rng(3)
    p = ideal.run_inputs(300.0)
    dt, R0, G0 = p.dt_s, 1.0, ideal.Gamma0
    tt = lim.params.controller.antiwindup_tracking_s
    hits = {"sat": 0, "zero": 0, "imax": 0}
    for _ in range(40):
        y = ideal.initial_guess()["y"].copy()
        y[:K] = ideal.gamma0 * rng.uniform(0.0, 1.6, K)
        y[:K][rng.random(K) < 0.3] *= 1e-3              # some fluxes near zero
        y[K:2 * K] = rng.normal(0, 0.05, K)             # integrals: Ki z ~ +-400 V
        y[2 * K:] *= rng.uniform(-20, 20, lay.n_delay)  # delay states: commands of kV
        qv, vv = rng.normal(0, 2e-3, 4), rng.normal(0, 0.05, 4)
        args = (qv, vv, y, np.zeros(K), np.zeros(K), np.zeros(K), np.zeros(K), np.zeros(K),
                p.vector())
        _, yd0, _, h, Vc, i, e = (np.asarray(a).ravel() for a in ideal.core(*args))
        _, yd1, _, h1, V, _, _ = (np.asarray(a).ravel() for a in lim.core(*args))
        np.testing.assert_array_equal(h1, h)
        Vs = np.clip(Vc, -vmax, vmax)
        free = (Vs - R0 * i) / G0
        gmax = imax / h
        dh = (-(vv[0] + ideal.offsets * vv[1]))
        hold = np.maximum(-imax * dh / h ** 2 + 2 / dt * (gmax - y[:K]), (-vmax - R0 * i) / G0)
        rate = np.minimum(np.maximum(free, -2 / dt * y[:K]), hold)
        np.testing.assert_allclose(yd1[:K], rate, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(V, Vs + G0 * (rate - free), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(yd1[K:2 * K], e + (V - Vc) / (p.ki * tt), rtol=1e-12,
                                   atol=1e-9)
        np.testing.assert_array_equal(yd1[2 * K:], yd0[2 * K:])   # the delay sees V_cmd
        hits["sat"] += int(np.sum(np.abs(Vc) > vmax))
        hits["zero"] += int(np.sum(-2 / dt * y[:K] > free))
        hits["imax"] += int(np.sum(hold < np.maximum(free, -2 / dt * y[:K])))
    assert min(hits.values()) > 0, hits      # every branch was exercised


def test_limits_below_the_static_point_are_rejected():
    """The amplifier must hold the operating point: V_max > V0 = R0 i0, i_max > i0."""
    for field, value in (("magnet.voltage_limit_V", 20.0), ("magnet.current_limit_A", 25.0)):
        m = Model(paper().replace(**{field: value}))
        with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
            m.core  # noqa: B018 - the build checks


def _coil_integrator(model):
    """A Newmark step over the magnets' first-order states only (vehicle fixed at the static
    position, rigid rail): y' = core's rates with the external command u as forcing."""
    K, n1 = model.layout.n_magnets, model.layout.n_first
    q, v = ca.SX.sym("q", 1), ca.SX.sym("v", 1)
    y, u, p = ca.SX.sym("y", n1), ca.SX.sym("u", K), ca.SX.sym("p", N_INPUTS)
    zK = ca.DM.zeros(K)
    _, ydot, _, _, V, i, _ = model.core(ca.DM.zeros(4), ca.DM.zeros(4), y, zK, zK, zK, zK, u, p)
    rhs = ca.Function("coil_rhs", [q, v, y, u, p], [-q, ydot, ca.vertcat(V, i)])
    scales = lambda p: (ca.DM([1.0]), ca.DM.ones(n1) / model.gamma0)
    return rhs, NewmarkIntegrator(rhs, [1.0], scales, 0.25, 0.5, 8)


def test_chopper_follows_the_closed_form_rl_circuit():
    """Eq 6 at the static gap under a saturated voltage, against its closed form
    gamma(t) = V/(R0 h0) + (gamma_a - V/(R0 h0)) exp(-(t - t_a)/T), T = Gamma0/(R0 h0):
    -V_max drives the flux to zero, the diode then holds the current at exactly zero (it
    never goes negative), +V_max raises it until the current limit holds it at i_max."""
    vmax, imax, dt = 100.0, 30.0, 1e-3
    P = paper().replace(**{"controller.loop_delay_s": 0.0, "magnet.voltage_limit_V": vmax,
                           "magnet.current_limit_A": imax})
    m = Model(P)
    K, h0, R0 = m.layout.n_magnets, P.magnet.nominal_gap_m, P.magnet.coil_resistance_ohm
    g0, T, ginf = m.gamma0, m.Gamma0 / (R0 * h0), vmax / (R0 * h0)
    gains = {"kp": 0.0, "ki": 0.0, "gap_gain": 0.0, "gap_rate_gain": 0.0}
    # Newton to round-off (the run default 1e-6 would accept the predictor here)
    p = m.run_inputs(1.0, aero_on=False, dt=dt, gains=gains).replace(tol=1e-12).vector()
    n, t_on = 4000, 1.5
    t = np.arange(1, n + 1) * dt
    u = np.where(t < t_on - 1e-12, -1000.0, 1000.0)[None, :].repeat(K, 0)
    rhs, nw = _coil_integrator(m)
    y0 = np.r_[np.full(K, g0), np.zeros(K)]
    yd0 = np.asarray(rhs(0, 0, y0, u[:, 0], p)[1]).ravel()     # consistent start (u = -1 kV)
    X0 = np.r_[0.0, 0.0, 0.0, y0, yd0]
    Xs, diag, out = nw.run_steps(X0, u, p)
    assert np.all(diag[1] < 1e-12)
    gam, V, i = Xs[3], out[0], out[K]                      # magnet 1
    t_zero = T * math.log((g0 + ginf) / ginf)              # 1.223 s
    t_lim = t_on - dt / 2 + T * math.log(ginf / (ginf - imax / h0))   # 3.45 s
    down = t < t_zero - 2 * dt
    np.testing.assert_allclose(gam[down], -ginf + (g0 + ginf) * np.exp(-t[down] / T),
                               rtol=0, atol=1e-6 * g0)
    assert np.all(V[down] == -vmax)                        # exactly the limit
    assert gam.min() >= -1e-12 * g0 and i.min() >= -1e-12  # never negative
    held = (t > t_zero + 2 * dt) & (t < t_on - dt)
    assert np.all(np.abs(i[held]) <= 1e-12) and np.all(np.abs(V[held]) <= 1e-9)
    first_zero = t[np.argmax(gam <= 1e-12 * g0)]
    assert abs(first_zero - t_zero) <= 2 * dt
    # the switch acts at t_on - dt/2 for the one-step rule (the rate jumps inside the step)
    up = (t > t_on) & (t < t_lim - 2 * dt)
    np.testing.assert_allclose(gam[up], ginf * (1 - np.exp(-(t[up] - t_on + dt / 2) / T)),
                               rtol=0, atol=1e-6 * g0)
    assert np.all(V[up] == vmax)
    at_limit = t > t_lim + 2 * dt
    assert i.max() <= imax * (1 + 1e-12)
    np.testing.assert_allclose(i[at_limit], imax, rtol=1e-12)


# ---- runs --------------------------------------------------------------------------------

def test_low_limit_saturates_and_holds_the_limit():
    """60 V at 300 km/h: saturated most of the time, |V| <= 60 V at every step, exactly 60 V
    when saturated; the run completes with Newton converged."""
    vmax = 60.0
    r = simulate(Model(_params(**{"magnet.voltage_limit_V": vmax})), 300.0)
    assert r.error is None, r.summary.message
    V = r.dataset.voltage.values
    assert np.max(np.abs(V)) <= vmax
    assert np.any(np.abs(V) == vmax)
    assert _saturated(V, vmax).mean() > 0.5             # 0.99 measured
    ideal = simulate(Model(_params()), 300.0)
    assert np.max(np.abs(ideal.dataset.voltage.values)) > 10 * vmax   # the limit binds


def test_far_limit_reproduces_the_ideal_amplifier():
    """A limit far above the peak (1e9 V, 1e9 A) builds the saturation, the chopper and the
    anti-windup, none of which acts: the run equals the ideal amplifier's to round-off."""
    far = _params(**{"magnet.voltage_limit_V": 1e9, "magnet.current_limit_A": 1e9})
    m0, m1 = Model(_params()), Model(far)
    assert not has_actuator_limits(m0.params) and has_actuator_limits(m1.params)
    assert m1.core.n_instructions() > m0.core.n_instructions()   # a different graph
    r0, r1 = simulate(m0, 300.0), simulate(m1, 300.0)
    assert r0.error is None and r1.error is None
    for name, a in r0.dataset.data_vars.items():
        a, b = a.values, r1.dataset[name].values
        if name == "unbalanced":                          # the Newton residual: round-off
            assert np.all(b < m0.params.simulation.unbalanced_tol)
        elif name == "newton_iterations":
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-10 * max(np.abs(a).max(), 1e-30),
                                       err_msg=name)


def test_current_never_negative_when_driven_to_zero():
    """At 700 km/h with 4 x the irregularity PSD the ideal amplifier reverses the current
    (-3 A: a magnet pushing); the chopper holds it at zero and never below."""
    ideal = simulate(Model(paper().replace(**UNLOADING)), 700.0)
    assert ideal.dataset.current.values.min() < -1.0
    r = simulate(Model(paper().replace(**{**UNLOADING, "magnet.voltage_limit_V": 1e9})), 700.0)
    assert r.error is None, r.summary.message
    i = r.dataset.current.values
    assert i.min() >= -1e-12                  # round-off bound (measured: exactly 0.0)
    assert np.sum(i <= 1e-9) >= 1             # the run did reach zero current
    assert r.dataset.flux.values.min() >= -1e-12


def test_current_limit_holds_in_a_run():
    """i_max = 30 A at 700 km/h (the ideal amplifier peaks at 39 A): the current stays at
    the limit within the one-step rule's error of i_max / h(t) (0.02 A measured)."""
    imax = 30.0
    r = simulate(Model(_params(**{"magnet.voltage_limit_V": 1e9,
                                  "magnet.current_limit_A": imax})), 700.0)
    assert r.error is None, r.summary.message
    i = r.dataset.current.values
    assert i.max() <= imax * (1 + 2e-3)
    assert np.sum(i >= imax * (1 - 1e-6)) > 10            # the limit acted
    ideal = simulate(Model(_params()), 700.0)
    assert ideal.dataset.current.values.max() > imax + 5


def _run_with_integral(model, speed):
    """A run and the history of the integrals z (from the Newmark states)."""
    nw = newmark_for(model)
    states = []
    run_steps = NewmarkIntegrator.run_steps

    def recording(X0, f, p):
        out = run_steps(nw, X0, f, p)
        states.append(out[0])
        return out

    nw.run_steps = recording
    try:
        r = simulate(model, speed)
    finally:
        del nw.run_steps
    K, n2 = model.layout.n_magnets, model.layout.n_second
    return r, np.hstack(states)[3 * n2 + K:3 * n2 + 2 * K]


def test_anti_windup_keeps_the_integral_bounded():
    """1000 V at 300 km/h (saturated 90 % of the time): with back-calculation the integral
    voltage Ki z stays within a few V_max and the run completes; without anti-windup
    (T_t = inf) Ki z winds up to MV and the magnet hits the rail."""
    vmax = 1000.0
    base = {"magnet.voltage_limit_V": vmax}
    r, z = _run_with_integral(Model(_params(**base)), 300.0)
    ki = r.dataset.attrs["ki"]
    assert r.error is None, r.summary.message
    assert np.abs(ki * z).max() < 3 * vmax                # 1567 V measured
    assert 0.020 < r.summary.gap_min and r.summary.gap_max < 0.040
    r_off, z_off = _run_with_integral(
        Model(_params(**base, **{"controller.antiwindup_tracking_s": math.inf})), 300.0)
    assert isinstance(r_off.error, ContactError)
    assert np.abs(ki * z_off).max() > 100 * vmax


@pytest.mark.slow
def test_saturated_run_matches_idas():
    """A saturated run (1000 V, 300 km/h, one span) by the Newmark step at 1 ms and by the
    IDAS reference on the same model: car-body a_v,max and the gap range agree."""
    m = Model(paper().replace(**{"guideway.n_spans": 1, "magnet.voltage_limit_V": 1000.0}))
    nm = simulate(m, 300.0).raise_if_failed().summary
    ref = simulate(m, 300.0, integrator="idas", reference_tol=1e-6).raise_if_failed().summary
    assert nm.saturated_fraction > 0.5 and ref.saturated_fraction > 0.5
    assert nm.a_v_max == pytest.approx(ref.a_v_max, rel=5e-3)       # 0.4715 / 0.4720
    assert nm.gap_min == pytest.approx(ref.gap_min, abs=2e-5)
    assert nm.gap_max == pytest.approx(ref.gap_max, abs=2e-5)


# ---- linearisation -----------------------------------------------------------------------------

@pytest.mark.parametrize("speed, at", [(0.0, "approach"), (500.0, "midspan")])
def test_linearisation_sees_the_unsaturated_plant(speed, at):
    """At the trim the voltage (~25 V) is far inside the limit and the current positive:
    A, B, C, D with finite limits equal the ideal amplifier's."""
    ideal = linearize(Model(paper()), speed, at)
    lim = linearize(Model(paper().replace(**{"magnet.voltage_limit_V": 440.0,
                                             "magnet.current_limit_A": 40.0})), speed, at)
    for name in "ABCD":
        a, b = getattr(ideal, name), getattr(lim, name)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max(),
                                   err_msg=name)
    assert np.abs(lim.B).max() > 0
