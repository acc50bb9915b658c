"""The fast Newmark step (Schur elimination of the linear first-order unknowns, buffers)
computes the step of the full 50 x 50 Newton system, finite voltage limit included."""

import numpy as np
import pytest

from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers.newmark import NewmarkIntegrator
from maglev_ctrl.solvers.route import SHAPE_BLOCK, Route
from maglev_ctrl.solvers.newmark_run import step_inputs


class FullSystem(NewmarkIntegrator):
    """The same collocation, Newton on the whole Jacobian (nothing eliminated)."""

    def linear_rows(self, syms, res):
        return []


def _pair(params, speed, n=400):
    m = Model(params)
    fast = NewmarkIntegrator.for_model(m)
    sim = params.simulation
    full = FullSystem(fast.rhs, fast.mass, fast.scales, sim.newmark_beta, sim.newmark_gamma,
                      sim.max_newton_iter)
    p = m.run_inputs(speed, aero_on=True)
    route = Route(m, p.speed_m_s, p.dt_s)
    eq = m.equilibrium(p)
    X0 = np.zeros(fast.nX)
    X0[:4] = eq.qv
    X0[3 * fast.n2:3 * fast.n2 + fast.n1] = eq.y
    t = np.arange(1, route.n_steps + 1) * p.dt_s
    tt = t[route.rear_span(t) == 0][:n]        # the rear magnet on span 1: both spans loaded
    u = step_inputs(route, tt, 0)                           # what the fast step reads
    f = route.forcing(tt, 0, m.layout.n_window).T            # the forcing it computes from u
    assert np.abs(f[:2 * m.layout.n_magnets * m.layout.n_girder]).max() > 0.5
    return m, fast, full, X0, (u, f), p.vector()


@pytest.mark.parametrize("vmax", [np.inf, 440.0])
def test_fast_step_equals_full_newton_system(vmax):
    pr = paper().replace(**{"guideway.n_spans": 2, "magnet.voltage_limit_V": vmax})
    m, fast, full, X0, (u, f), p = _pair(pr, 700.0)
    (w, X, ff, pp), res, _, _ = fast._collocation()
    lin = fast.linear_rows((w, X, ff, pp), res)
    K = m.layout.n_magnets
    if np.isinf(vmax):      # the integrals and the delay states leave the Newton system
        assert lin == list(range(fast.n2 + K, fast.n2 + fast.n1))
    else:                   # saturation: the integrals and the states feeding V stay in Newton
        assert lin and min(lin) >= fast.n2 + 2 * K and len(lin) < fast.n1 - 2 * K
    a, b = fast.run_steps(X0, u, p), full.run_steps(X0, f, p)   # mode shapes in the step, or given
    assert np.all(a[1][0] >= 1)                          # Newton worked in every step
    np.testing.assert_array_equal(a[1][0], b[1][0])      # the same iterations
    for u, v in ((a[0], b[0]), (a[2], b[2])):      # states; G, h, V, i: to round-off
        row = np.max(np.abs(v), axis=1, keepdims=True)   # relative to each row's magnitude
        assert np.all(np.abs(u - v) <= 1e-9 * row + 1e-20)
    if not np.isinf(vmax):
        assert np.max(np.abs(a[2][2 * K:3 * K])) == pytest.approx(vmax)   # it saturated


def test_step_function_with_run_constants_equals_core():
    """``step(X, f, p)`` (constants from p inside) equals the core on ``run_constants(p)``."""
    pr = paper().replace(**{"guideway.n_spans": 2})
    m, fast, _, X0, (u, _f), p = _pair(pr, 300.0, n=4)
    one = [np.asarray(v) for v in fast.step(X0, u[:, 0], p)]
    core = [np.asarray(v) for v in fast.step_core(X0, u[:, 0], fast.run_constants(p))]
    for u, v in zip(one, core):
        np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("model_kind", ["modal", "rigid"])
@pytest.mark.parametrize("modes", [1, 3, 4])
def test_forcing_equals_the_mode_shapes_of_every_magnet_and_span(model_kind, modes):
    """Route.forcing's compiled window rows equal ``model.mode_shapes`` evaluated point by
    point at each magnet's local coordinate on each window span (zero on rigid spans and off
    a span), and its rail rows the tabulated profile, for a step count that is not a whole
    number of blocks and a window span per step that runs from before span 1 to past the
    last."""
    pr = paper().replace(**{"guideway.modes_per_span": modes, "guideway.model": model_kind})
    m = Model(pr)
    g, K, S = pr.guideway, m.layout.n_magnets, m.layout.n_window
    p = m.run_inputs(500.0, aero_on=True, dt=2e-3)
    route = Route(m, p.speed_m_s, p.dt_s)
    t = np.arange(1, route.n_steps + 1) * p.dt_s
    assert len(t) % SHAPE_BLOCK and len(t) > SHAPE_BLOCK
    first = route.rear_span(t)
    assert first.min() < 0 and first.max() >= g.n_spans - 1
    f = route.forcing(t, first, S)
    x = route.magnet_positions(t)                                       # (K, T)
    xi = x[None, :, :] - (first[None, None, :] + np.arange(S)[:, None, None]) * g.span_length_m
    phi, dphi = (np.asarray(a).reshape(modes, S, K, len(t))
                 for a in m.mode_shapes(xi.reshape(1, -1)))             # (mode, span, K, T)
    span = first[None, :] + np.arange(S)[:, None]                       # (S, T)
    flexible = (span >= 0) & (span < g.n_spans) & (model_kind == "modal")
    phi, dphi = phi * flexible[None, :, None, :], dphi * flexible[None, :, None, :]
    a = S * modes * K
    # f[(j nm + n) K + k] = Phi[k, j nm + n]: span j, mode n, magnet k
    np.testing.assert_array_equal(f[:, :a], phi.transpose(3, 1, 0, 2).reshape(len(t), a))
    np.testing.assert_array_equal(f[:, a:2 * a], dphi.transpose(3, 1, 0, 2).reshape(len(t), a))
    if model_kind == "modal":
        assert np.count_nonzero(f[:, :a]) > 0.3 * a * len(t) / S
    r, drdx = m.rail_irregularity_fast(x.T)
    np.testing.assert_array_equal(f[:, 2 * a:2 * a + K], r)
    np.testing.assert_array_equal(f[:, 2 * a + K:], p.speed_m_s * drdx)
    one = route.forcing(t[:5], 3, S)                                    # one span for all steps
    np.testing.assert_array_equal(one, route.forcing(t[:5], np.full(5, 3), S))


