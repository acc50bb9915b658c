"""Both bounds of mu over diagonal complex scalars (maglev_ctrl.design.disk): the lower bound
(power iteration and phase ascent, rho(Q M) with Q diagonal unitary) never above the upper
(D-scaled sigma_max), both equal to mu where it is known in closed form, the lower bound's
destabilising perturbation, the upper bound against an independent optimiser, and the robust
design's binding point (0 km/h, x/L 0.375) where the two agree: the all-magnets disk margin
there is exact."""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import eigh
from scipy.optimize import minimize

import maglev_ctrl as mc
from maglev_ctrl.design import disk
from maglev_ctrl.design import envelope as env
from maglev_ctrl.design import robust_report
from maglev_ctrl.design.robust_result import multi_loop_interval, summarise_constraints

#: the gains `maglev-ctrl design` finds on the preset (docs/design.md, s.2)
ROBUST = {"kp": 7.121, "ki": 126.60, "gap_gain": 5295.9, "gap_rate_gain": 130.21}
#: rounding between the two bounds' own eigenvalue / singular value computations
ROUND = 1e-12


def _upper(M: np.ndarray) -> float:
    """The upper bound of one matrix (a batch of one: always refined)."""
    return float(disk.mu_upper_bound(M[None])[0][0])


def _lower(M: np.ndarray) -> float:
    return float(disk.mu_lower_bound(M[None], ascend="all")[0])


def _independent_upper(M: np.ndarray, starts: int = 2, seed: int = 0) -> float:
    """``min over X = diag(x) > 0`` of ``sqrt(lambda_max(M^H X M, X))`` (the same bound as
    ``min_D sigma_max(D M D^-1)``, X = D^2, by the generalised symmetric eigenproblem) by
    Nelder-Mead over log x, from x = 1 and from random starts, each restarted from its own
    result: no gradient, no Perron start, no SVD."""
    K = M.shape[0]
    MH = M.conj().T
    rng = np.random.default_rng(seed)

    def f(z):
        X = np.diag(np.exp(np.r_[z, 0.0]))
        return float(np.sqrt(max(eigh(MH @ X @ M, X, eigvals_only=True)[-1], 0.0)))

    best = np.inf
    for s in range(starts):
        z = np.zeros(K - 1) if s == 0 else rng.normal(size=K - 1)
        for _ in range(3):
            res = minimize(f, z, method="Nelder-Mead",
                           options={"xatol": 1e-10, "fatol": 1e-14, "maxfev": 40000,
                                    "adaptive": True})
            z = res.x
        best = min(best, float(res.fun))
    return best


def _complex(rng, K, scale=None):
    M = rng.normal(size=(K, K)) + 1j * rng.normal(size=(K, K))
    return M if scale is None else np.diag(scale) @ M @ np.diag(1 / scale)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(K=st.integers(1, 6), seed=st.integers(0, 2**32 - 1), spread=st.floats(0.0, 3.0))
def test_lower_bound_never_exceeds_the_upper(K, seed, spread):
    """Random complex K x K matrices, rows and columns scaled over up to 10^3 each way: the
    lower bound is at most the upper (to rounding), and both lie between the spectral radius
    and sigma_max (rho(M) <= mu <= sigma_max(M)); for K <= 3 the D-scaled bound is mu itself
    (Doyle 1982) and the two agree to 1e-6."""
    rng = np.random.default_rng(seed)
    M = _complex(rng, K, 10 ** rng.uniform(-spread, spread, K))
    lo, up = _lower(M), _upper(M)
    rho = np.max(np.abs(np.linalg.eigvals(M)))
    assert rho * (1 - ROUND) <= lo <= up * (1 + ROUND)
    assert up <= np.linalg.norm(M, 2) * (1 + ROUND)
    if K <= 3:
        assert lo == pytest.approx(up, rel=1e-6)


def test_diagonal_matrix_mu_is_its_largest_entry():
    M = np.diag([0.3, -2.0, 1.0 + 1j, 0.5j])
    assert _lower(M) == pytest.approx(2.0, rel=1e-12)
    assert _upper(M) == pytest.approx(2.0, rel=1e-9)
    # the power iteration alone (no ascent) finds it on a batch
    assert disk.mu_lower_bound(M[None])[0] == pytest.approx(2.0, rel=1e-12)


def test_rank_one_mu_is_the_sum_of_products():
    """M = u v^H: mu = sum |u_i v_i|, while sigma_max = |u| |v| is larger."""
    rng = np.random.default_rng(11)
    u = rng.normal(size=6) + 1j * rng.normal(size=6)
    v = (rng.normal(size=6) + 1j * rng.normal(size=6)) * np.array([1, 10, 0.1, 3, 0.3, 1])
    M = np.outer(u, v.conj())
    mu = float(np.sum(np.abs(u * v)))
    assert _lower(M) == pytest.approx(mu, rel=1e-10)
    assert disk.mu_lower_bound(M[None])[0] == pytest.approx(mu, rel=1e-10)
    assert _upper(M) == pytest.approx(mu, rel=1e-6)
    assert np.linalg.norm(M, 2) > 1.2 * mu


@pytest.mark.parametrize("a", [0.7, -3.0 + 4.0j, 1e-3j])
def test_scalar_and_multiple_of_identity(a):
    """1 x 1: mu = |m|; M = a I (K = 5): mu = |a|."""
    M1 = np.array([[a]])
    assert _lower(M1) == pytest.approx(abs(a), rel=1e-12)
    assert _upper(M1) == pytest.approx(abs(a), rel=1e-12)
    M = a * np.eye(5)
    assert _lower(M) == pytest.approx(abs(a), rel=1e-12)
    assert _upper(M) == pytest.approx(abs(a), rel=1e-12)


def test_lower_bound_comes_with_a_destabilising_perturbation():
    """The diagonal delta of the lower bound has |delta_i| = 1 / mu_lower in every channel
    and makes I - M diag(delta) singular."""
    rng = np.random.default_rng(5)
    for K in (2, 4, 7):
        M = _complex(rng, K)
        mu, delta = disk.destabilising_perturbation(M)
        assert mu == pytest.approx(_lower(M), rel=1e-12)
        np.testing.assert_allclose(np.abs(delta), 1 / mu, rtol=1e-12)
        smin = np.linalg.svd(np.eye(K) - M @ np.diag(delta), compute_uv=False)[-1]
        assert smin < 1e-10 * (1 + np.linalg.norm(M, 2) / mu)


def test_upper_bound_is_the_independent_optimum():
    """The D-scaling optimum of mu_upper_bound (Perron start + BFGS over log D with the
    singular-vector gradient) equals Nelder-Mead's on the generalised eigenproblem, 1e-9."""
    rng = np.random.default_rng(23)
    for K, spread in ((3, 0.0), (5, 1.0), (6, 0.5)):
        M = _complex(rng, K, 10 ** rng.uniform(-spread, spread, K))
        assert _upper(M) == pytest.approx(_independent_upper(M), rel=1e-9)


def test_decoupled_loops_multi_margin_is_the_loop_at_a_time_one():
    """A diagonal S: both bounds of the all-loops margin equal the loop-at-a-time margin."""
    w = np.logspace(-2, 2, 400)
    L = np.zeros((len(w), 3, 3), complex)
    for k, g in enumerate((2.0, 0.5, 1.2)):
        L[:, k, k] = g / (1j * w + 1) ** 3
    S = np.linalg.inv(np.eye(3)[None] + L)
    lo, hi, i = disk.disk_margin_multi_bounds(S)
    assert lo == pytest.approx(disk.disk_margin_loop_at_a_time(S), rel=1e-9)
    assert hi == pytest.approx(lo, rel=1e-12)
    assert (lo, i) == pytest.approx(disk.disk_margin_multi(S))


@pytest.fixture(scope="module")
def binding():
    """The robust design's binding point of the all-magnets disk margin: 0 km/h, x/L 0.375,
    the preset's envelope model (4 modes per span), linearised about the robust gains' trim."""
    model = env.envelope_model(mc.Model(mc.paper()))
    dp = env.design_plant(model, 0.0, 0.375, ROBUST)
    fast = env.Responses(dp)

    def S_at(x):
        return np.linalg.inv(np.eye(dp.K)[None] + env.loop_gain(fast(x), x, ROBUST))

    return model, dp, S_at


def test_binding_point_margin_is_exact(binding):
    """At the design's binding point both bounds of the all-magnets margin are 0.67008 and
    agree to 1e-12 (measured: 2.5e-15): the D-scaled bound is mu there, so the constraint
    alpha >= 0.67 holds with the true margin, not only with its lower bound. The lower
    bound's perturbation, applied to the loop as gain-phase factors f = (1 + d/2)/(1 - d/2),
    puts a closed-loop pole on the imaginary axis at the peak frequency."""
    model, dp, S_at = binding
    omega = env.design_grid([dp], n=1000, lo=1e-2, hi=1e5)
    lo, hi, w = disk.refined_multi_bounds(S_at, omega)
    assert lo == pytest.approx(env.evaluate(dp, ROBUST, omega).disk_margin_multi, rel=1e-12)
    assert lo == pytest.approx(0.67008, abs=1e-5)
    assert abs(hi - lo) <= 1e-12 * lo
    M = S_at(np.array([w]))[0] - 0.5 * np.eye(dp.K)
    assert _upper(M) == pytest.approx(_independent_upper(M), rel=1e-9)
    mu, delta = disk.destabilising_perturbation(M)
    assert 1 / mu == pytest.approx(hi, rel=1e-12)
    f = (1 + delta / 2) / (1 - delta / 2)
    L = env.loop_gain(env.Responses(dp)(w), np.array([w]), ROBUST)[0]
    smin = np.linalg.svd(np.eye(dp.K) + L @ np.diag(f), compute_uv=False)[-1]
    assert smin < 1e-10 * np.linalg.norm(np.eye(dp.K) + L, 2)


def test_design_rows_carry_both_bounds(binding):
    """robust_result.multi_loop_interval rebuilds the worst envelope point and returns both
    bounds there; the report puts them in the constraint row (design.json ``alpha_interval``)
    and its constraints table."""
    model, dp, _ = binding
    point = env.evaluate(dp, ROBUST)
    other = env.evaluate(env.design_plant(model, 0.0, None, ROBUST), ROBUST)
    rows = summarise_constraints([other, point], 2e-3, 0.0)
    d = SimpleNamespace(params=mc.paper(), modes_per_span=model.params.guideway.modes_per_span,
                        gains=ROBUST, envelope=[other, point], constraints=rows,
                        constraints_reference=summarise_constraints([other], 2e-3, 0.0))
    robust_report._add_multi_interval(d)
    row = next(c for c in rows if c["name"] == "disk_margin_multi")
    iv = row["alpha_interval_detail"]
    assert iv == multi_loop_interval(d)
    assert iv["where"] == row["where"] == "0 km/h, x/L = 0.375" and iv["exact"]
    assert row["alpha_interval"] == [iv["alpha_lower"], iv["alpha_upper"]]
    assert iv["alpha_lower"] == pytest.approx(point.disk_margin_multi, rel=1e-12)
    assert iv["alpha_upper"] == pytest.approx(iv["alpha_lower"], rel=1e-12)
    table = "\n".join(robust_report._constraints_table(d))
    assert "disk margin, all magnets: alpha in [lo, hi]" in table
    assert f"[{iv['alpha_lower']:.5f}, {iv['alpha_upper']:.5f}] (exact" in table
