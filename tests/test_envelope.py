"""The envelope of the robust design and its hard constraints (maglev_ctrl.design.envelope,
maglev_ctrl.design.disk): textbook disk margins, and the Z-N numbers of the tuning sheet."""

import math

import control
import numpy as np
import pytest

import maglev_ctrl as mc
from maglev_ctrl.design import disk
from maglev_ctrl.design import envelope as env

ZN = {"kp": 56.25, "ki": 8165.0, "gap_gain": 1.51e4, "gap_rate_gain": 1.12e3}


def test_siso_disk_margin_matches_python_control():
    """A third-order loop: the balanced disk margin from |S - 1/2| equals control.disk_margins."""
    L = control.tf([2.0], [1.0, 3.0, 3.0, 1.0])
    w = np.logspace(-2, 2, 4000)
    resp = L(1j * w)
    alpha, _, _ = control.disk_margins(L, w, skew=0.0)
    assert disk.disk_margin_siso(resp) == pytest.approx(alpha, rel=1e-10)
    lo, hi = disk.disk_gain_range(2 / 3)
    assert (lo, hi) == pytest.approx((0.5, 2.0))
    assert disk.disk_phase_deg(2 / 3) == pytest.approx(36.87, abs=0.01)


def test_loop_at_a_time_is_the_siso_margin_of_each_decoupled_loop():
    w = np.logspace(-2, 2, 2000)
    l1, l2 = 2.0 / (1j * w + 1) ** 3, 0.5 / (1j * w + 1) ** 3
    L = np.zeros((len(w), 2, 2), complex)
    L[:, 0, 0], L[:, 1, 1] = l1, l2
    S = np.linalg.inv(np.eye(2)[None] + L)
    assert disk.disk_margin_loop_at_a_time(S) == pytest.approx(
        min(disk.disk_margin_siso(l1), disk.disk_margin_siso(l2)), rel=1e-12)


def test_mu_upper_bound_is_exact_for_rank_one_and_diagonal_matrices():
    """mu over diagonal complex scalars: sum |a_i b_i| for M = a b^T, max |M_kk| for a
    diagonal M; the unscaled sigma_max is larger in both cases."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=5) + 1j * rng.normal(size=5)
    b = rng.normal(size=5) * np.array([1, 10, 0.1, 3, 0.3])
    M = np.outer(a, b)[None]
    bound, _ = disk.mu_upper_bound(M)
    assert bound[0] == pytest.approx(np.sum(np.abs(a * b)), rel=1e-6)
    assert np.linalg.norm(M[0], 2) > 1.2 * bound[0]
    D = np.diag([0.3, 2.0, 1.0 + 1j, 0.5])[None]
    assert disk.mu_upper_bound(D)[0][0] == pytest.approx(2.0, rel=1e-9)


def test_gap_feedback_split_reproduces_the_linearisation():
    """e = (Ce0 + g_h Ch + g_d Cdh) x is linearize()'s flux-error output for those gains."""
    model = mc.Model(mc.paper())
    for v, at in ((0.0, None), (300.0, 0.5)):
        g = dict(ZN, gap_gain=9000.0, gap_rate_gain=700.0)
        dp = env.design_plant(model, v, at, g)
        pl = mc.linearize(model, v, "approach" if at is None else at,
                          gains={"gap_gain": 9000.0, "gap_rate_gain": 700.0})
        np.testing.assert_allclose(dp.Ce(g), pl.Ce, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(dp.A, pl.A)


def test_zn_constraints_are_the_tuning_sheet_numbers():
    """Z-N on the approach at standstill (docs/tuning.md): gm 0.1518 / 1.8385, PM 20.27 deg,
    delay margin 0.960 ms, Ms 3.19; vehicle-coupled max Re -3.516 (docs/stability.md); over a
    girder with 4 modes it is unstable (+5.28 1/s at 300 km/h, midspan)."""
    model = mc.Model(mc.paper())
    r = env.evaluate(env.design_plant(model, 0.0, None, ZN), ZN)
    assert (r.gm_lower, r.gm_upper) == pytest.approx((0.1518, 1.8385), abs=1e-4)
    assert r.pm_deg == pytest.approx(20.27, abs=0.01)
    assert r.delay_margin_s == pytest.approx(0.960e-3, abs=1e-6)
    assert r.ms == pytest.approx(3.192, abs=1e-3)
    assert r.max_real_eig == pytest.approx(-3.516, abs=1e-3)
    # the disk margins are thinner than Ms alone says: alpha < 2 / (Ms + ...) here
    assert r.disk_margin_multi <= r.disk_margin < 0.67
    four = env.envelope_model(model)
    assert four.layout.n_modes == 4
    bad = env.evaluate(env.design_plant(four, 300.0, 0.5, ZN), ZN)
    assert bad.max_real_eig == pytest.approx(5.28, abs=0.01)
    assert bad.disk_margin == 0.0 and math.isnan(bad.ms)


def test_exact_check_locates_what_margins_samples():
    """evaluate() by margins()' definitions with the extrema located: the same gain margins,
    phase and delay margins that margins() approaches as its grid is refined, and Ms and the
    disk margins at least as bad as any grid's (the first robust gains at 0 km/h midspan:
    a closed-loop resonance at 164 rad/s between the grid points)."""
    g = {"kp": 22.318, "ki": 1149.3, "gap_gain": 14747.0, "gap_rate_gain": 100.73}
    dp = env.design_plant(env.envelope_model(mc.Model(mc.paper())), 0.0, 0.5, g)
    r = env.evaluate(dp, g)
    w = np.logspace(-2, 5, 6000)
    m = mc.margins(dp.linear_plant(g), mc.Loop(), g["kp"], g["ki"], 0.0, omega=w)
    assert (r.gm_lower, r.gm_upper) == pytest.approx((m.gm_lower, m.gm_upper), rel=1e-9)
    assert r.pm_deg == pytest.approx(m.pm_deg, abs=2e-3)
    assert r.delay_margin_s == pytest.approx(m.delay_margin_s, rel=1e-4)
    assert m.ms <= r.ms == pytest.approx(1.61056, abs=1e-5)
    S = np.linalg.inv(np.eye(dp.K)[None] + env.loop_gain(env.open_loop_responses(dp, w), w, g))
    assert r.disk_margin <= disk.disk_margin_loop_at_a_time(S) + 1e-12
    assert r.disk_margin_multi <= disk.disk_margin_multi(S)[0] + 1e-9
    assert r.disk_margin_multi == pytest.approx(0.66963, abs=2e-5)
