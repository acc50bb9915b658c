"""The Newmark-consistent collocation and the runs built on it.

Checks against closed forms (Newmark on an SDOF, the trapezoidal rule on y' = -lambda y,
a moving force on a simple beam), against SUNDIALS IDAS on the same model, and the run
contracts: trimmed start, determinism, levitation over the paper's speed range.
"""

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.solvers.newmark import NewmarkIntegrator
from maglev_ctrl.solvers.route import free_vibration
from maglev_ctrl.solvers.simulate import simulate
from maglev_ctrl.physics.inputs import RunInputs
from maglev_ctrl.physics.model import N_INPUTS, Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers.moving_force import moving_force


def _p(dt, tol=1e-12):
    return RunInputs(dt_s=dt, tol=tol).vector()


def _sdof(mass, k, lam, beta=0.25, gamma=0.5):
    """m q'' = -k q together with y' = -lam y, through the generic collocation."""
    q, v, y = ca.SX.sym("q"), ca.SX.sym("v"), ca.SX.sym("y")
    f, p = ca.SX.sym("f", 0), ca.SX.sym("p", N_INPUTS)
    rhs = ca.Function("sdof", [q, v, y, f, p], [-k * q, -lam * y, q])
    return NewmarkIntegrator(rhs, np.array([mass]), lambda _p: (ca.DM([1.0]), ca.DM([1.0])),
                             beta, gamma, 8)


def test_newmark_average_acceleration_on_undamped_sdof():
    """Average acceleration: no amplitude decay; the discrete frequency is exactly
    2 atan(w dt / 2) / dt, i.e. the period elongates by about (w dt)^2 / 12."""
    m, k, dt = 2.0, 800.0, 0.01           # w = 20 rad/s, w dt = 0.2
    w = math.sqrt(k / m)
    nw = _sdof(m, k, 0.0)
    n = 2000
    X0 = np.array([1.0, 0.0, -k / m * 1.0, 0.0, 0.0])     # q, v, a, y, y'
    Xs, diag, _ = nw.run_steps(X0, np.zeros((0, n)), _p(dt))
    t = dt * np.arange(1, n + 1)
    wd = 2 * math.atan(w * dt / 2) / dt
    np.testing.assert_allclose(Xs[0], np.cos(wd * t), atol=1e-9)
    energy = 0.5 * m * Xs[1] ** 2 + 0.5 * k * Xs[0] ** 2
    np.testing.assert_allclose(energy, 0.5 * k, rtol=1e-9)
    assert (2 * math.pi / wd) / (2 * math.pi / w) - 1 == pytest.approx((w * dt) ** 2 / 12, rel=0.01)


def test_first_order_states_follow_the_trapezoidal_rule():
    """y' = -lam y: each step multiplies y by (1 - lam dt/2) / (1 + lam dt/2) (gamma = 1/2),
    and by 1 / (1 + lam dt) for gamma = 1 (backward Euler), consistent with Newmark."""
    lam, dt, n = 30.0, 0.01, 50
    for gamma, factor in ((0.5, (1 - lam * dt / 2) / (1 + lam * dt / 2)), (1.0, 1 / (1 + lam * dt))):
        nw = _sdof(1.0, 0.0, lam, beta=0.25 if gamma == 0.5 else 0.5, gamma=gamma)
        X0 = np.array([0.0, 0.0, 0.0, 1.0, -lam])
        Xs, _, _ = nw.run_steps(X0, np.zeros((0, n)), _p(dt))
        np.testing.assert_allclose(Xs[3], factor ** np.arange(1, n + 1), rtol=1e-10)


def test_free_vibration_closed_form_solves_the_ode():
    """free_vibration() satisfies m q'' + c q' + k q = 0 and its initial conditions."""
    m, c, k = 3.0, np.array([0.5, 40.0]), np.array([300.0, 30.0])    # under- and over-damped
    tau = np.linspace(0, 2, 201)[:, None]
    q, v, a = free_vibration(np.array([1e-3, -2e-3]), np.array([0.1, 0.3]), tau, m, c, k)
    np.testing.assert_allclose(q[0], [1e-3, -2e-3], rtol=1e-12)
    np.testing.assert_allclose(v[0], [0.1, 0.3], rtol=1e-12)
    np.testing.assert_allclose(m * a + c * v + k * q, 0.0, atol=1e-10)


@pytest.mark.parametrize("speed", [150.0, 500.0])
def test_moving_force_matches_closed_form(speed):
    """Span 1 under a moving constant force: Newmark on the model's girder equations vs
    the damped modal closed form (Fryba), midspan deflection within 1 % of the peak."""
    ds = moving_force(Model(paper()), speed, 1.0e5)
    exact = ds.midspan_deflection_closed_form.values
    err = np.max(np.abs(ds.midspan_deflection.values - exact))
    assert err <= 0.01 * np.max(np.abs(exact))
    # the static midspan deflection P L^3 / (48 EI) bounds the response from below
    g = paper().guideway
    static = 1e5 * g.span_length_m ** 3 / (48 * g.flexural_rigidity_Nm2)
    assert np.max(exact) > 0.95 * static


def test_moving_force_with_one_mode_per_span():
    """One mode per span (the 1x1 Newton unknown once broke a CasADi slice): the Newmark
    result still matches the one-mode closed form."""
    params = paper().replace(**{"guideway.modes_per_span": 1, "guideway.n_spans": 2})
    ds = moving_force(Model(params), 300.0, 1.0e5)
    exact = ds.midspan_deflection_closed_form.values
    assert np.max(np.abs(ds.midspan_deflection.values - exact)) <= 0.01 * np.max(np.abs(exact))


def test_trimmed_start_has_no_transient():
    """At 500 km/h with aero, no irregularity, rigid guideway: the trimmed state stays put."""
    pr = paper().replace(**{"irregularity.enabled": False, "guideway.model": "rigid",
                            "guideway.n_spans": 2})
    run = simulate(Model(pr), 500.0, aero=True).raise_if_failed()
    ds = run.dataset
    assert float(np.max(np.abs(ds.body_accel_at_magnet))) < 1e-7
    assert float(np.ptp(ds.gap.values, axis=0).max()) < 1e-10
    assert float(np.max(np.abs(ds.midspan_displacement))) == 0.0


def test_runs_are_deterministic():
    """Same parameters and seed: identical outputs, bit for bit; another seed differs."""
    pr = paper().replace(**{"guideway.n_spans": 3})
    a = simulate(Model(pr), 400.0, aero=True).dataset
    b = simulate(Model(pr), 400.0, aero=True).dataset
    for name in ("gap", "flux", "body_accel_at_magnet", "midspan_acceleration"):
        assert np.array_equal(a[name].values, b[name].values)
    c = simulate(Model(pr.replace(**{"irregularity.seed": 2})), 400.0, aero=True).dataset
    assert not np.array_equal(a.gap.values, c.gap.values)


@pytest.mark.parametrize("kw", [{}, {"magnet.voltage_limit_V": 440.0},
                                {"simulation.girder_period_match": False}])
def test_forcing_blocks_and_chunk_checks_do_not_change_a_run(monkeypatch, kw):
    """The forcing computed many chunks at a time (each step with its own window) and the
    one-pass chunk check give the run, bit for bit, that one forcing call per chunk gives;
    so does a block shorter than a chunk."""
    import xarray.testing

    from maglev_ctrl.solvers import newmark_run

    model = Model(paper().replace(**{"guideway.n_spans": 3, **kw}))
    fast = simulate(model, 500.0, aero=True)
    calls = []
    inputs = newmark_run.step_inputs
    monkeypatch.setattr(newmark_run, "step_inputs", lambda *a: calls.append(1) or inputs(*a))
    monkeypatch.setattr(newmark_run, "FORCING_STEPS", 1)          # one call per chunk, as before
    per_chunk = simulate(model, 500.0, aero=True)
    assert len(calls) > 3
    fast.dataset.attrs.pop("wall_time_s")
    per_chunk.dataset.attrs.pop("wall_time_s")
    xarray.testing.assert_identical(fast.dataset, per_chunk.dataset)
    a, b = fast.summary, per_chunk.summary
    a.wall_time_s = b.wall_time_s = 0.0
    assert a == b


def test_a_chunk_of_huge_finite_values_is_not_a_failure():
    """The one-pass check of a chunk: values near the largest float (whose sum would
    overflow) are finite, gaps above contact and residuals below the tolerance pass; one
    NaN anywhere is found column by column."""
    from maglev_ctrl.errors import NumericalError
    from maglev_ctrl.solvers.failure import first_failure

    model = Model(paper().replace(**{"guideway.n_spans": 2}))
    t = np.arange(1, 6) * 1e-3
    h, diag = np.full((8, 5), 0.01), np.zeros((2, 5))
    big = np.full((3, 5), 1.5e308)
    assert first_failure(model, h, diag, t, channels=((["a", "b", "c"], big),)) == (None, None)
    big[2, 4] = np.nan
    idx, err = first_failure(model, h, diag, t, channels=((["a", "b", "c"], big),))
    assert idx == 4 and isinstance(err, NumericalError) and err.name == "c"


@pytest.fixture(scope="module")
def paper_model():
    return Model(paper())


@pytest.mark.slow
@pytest.mark.parametrize("aero", [False, True])
@pytest.mark.parametrize("speed", [100.0, 300.0, 500.0, 700.0])
def test_default_gains_levitate_100_to_700_kmh(paper_model, speed, aero):
    """The preset's gains keep every gap within +-10 mm of h0 over 12 spans."""
    run = simulate(paper_model, speed, aero=aero).raise_if_failed()
    s = run.summary
    assert s.status == "ok" and s.steps > 1000
    assert 0.020 < s.gap_min < s.gap_max < 0.040
    assert np.all(np.isfinite(run.dataset.gap.values))
    assert s.newton_iterations_max <= 4


@pytest.fixture(scope="module")
def reference_300():
    """IDAS on the same model, all 12 spans, tight tolerance, output every 0.25 ms."""
    return simulate(Model(paper()), 300.0, aero=True, dt=2.5e-4, integrator="idas",
                    reference_tol=1e-8).raise_if_failed()


@pytest.mark.slow
def test_newmark_matches_idas_at_300kmh(reference_300, capsys):
    """Closed loop, irregularity and aero at 300 km/h, the paper's plain Newmark (no girder
    pre-warping, tests/test_period_match.py for that): a_v,max within 1 % at dt = 1 ms;
    departure-girder midspan a_max within 2 % at dt = 0.25 ms, converging at order ~2."""
    paper_model = Model(paper().replace(**{"simulation.girder_period_match": False}))
    ref = reference_300.summary
    runs = {dt: simulate(paper_model, 300.0, aero=True, dt=dt).raise_if_failed().summary
            for dt in (1e-3, 5e-4, 2.5e-4)}
    av_err = abs(runs[1e-3].a_v_max / ref.a_v_max - 1)
    am_err = {dt: abs(r.a_mid_max_departure / ref.a_mid_max_departure - 1)
              for dt, r in runs.items()}
    order = [math.log2(am_err[a] / am_err[b]) for a, b in ((1e-3, 5e-4), (5e-4, 2.5e-4))]
    with capsys.disabled():
        print(f"\n  a_v,max: IDAS {ref.a_v_max:.5f}, Newmark 1 ms {runs[1e-3].a_v_max:.5f} "
              f"({av_err:.2%})")
        print("  a_mid,max departure: IDAS {:.4f}; Newmark ".format(ref.a_mid_max_departure)
              + ", ".join(f"{dt * 1e3:g} ms {runs[dt].a_mid_max_departure:.4f} ({e:.2%})"
                          for dt, e in am_err.items())
              + f"; observed order {order[0]:.2f}, {order[1]:.2f}")
    assert av_err <= 0.01
    assert am_err[2.5e-4] <= 0.02
    assert am_err[1e-3] > am_err[5e-4] > am_err[2.5e-4]
    assert min(order) > 1.5
    # the whole gap history agrees too, not only the maxima
    gap_n = simulate(paper_model, 300.0, aero=True, dt=2.5e-4).dataset.gap
    diff = np.max(np.abs(gap_n.values - reference_300.dataset.gap.values))
    assert diff <= 0.01 * float(np.ptp(reference_300.dataset.gap.values))
