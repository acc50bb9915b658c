"""Balanced disk margins (skew 0) of a multi-loop system from its sensitivity ``S(jw)``.

A loop perturbed by a complex factor ``f = (1 + delta/2) / (1 - delta/2)``, ``|delta| < alpha``
in each channel stays stable for every such factor iff ``alpha < 1 / mu(S - I/2)`` at every
frequency (Blight, Dailey, Gangsaas 1994; Seiler, Packard, Gahinet 2020). ``alpha = 2/3``
covers every gain in ``[0.5, 2]`` and every phase in ``+-2 atan(1/3) = +-36.9 deg``.

* loop-at-a-time (one loop perturbed, the others closed and nominal): the break point's
  own sensitivity is ``S_kk``, so ``alpha_k = 1 / max_w |S_kk(jw) - 1/2|``;
* all loops at once (independent perturbations in every channel): ``mu`` with respect to a
  diagonal of complex scalars, bounded on both sides:

  - above by the D-scaled largest singular value ``min_D sigma_max(D M D^-1)``
    (:func:`mu_upper_bound`: Perron scaling at every frequency, refined by quasi-Newton
    over log D where the bound is largest; it agrees with SLICOT AB13MD (slycot 0.7.1,
    docs/design.md) and with a derivative-free optimiser (tests/test_disk.py)), so
    ``alpha_lo = 1 / mu_upper`` is a lower bound on the true margin (conservative: what the
    design's constraint holds);
  - below by ``rho(Q M)`` for a diagonal unitary ``Q`` (:func:`mu_lower_bound`: the power
    iteration of Packard, Fan and Doyle, then a local ascent in the phases): a diagonal
    perturbation of size ``1 / rho`` in every channel makes ``I - M Delta`` singular
    (:func:`destabilising_perturbation`), so ``alpha_hi = 1 / mu_lower`` is an upper bound.

  The true margin lies in ``[alpha_lo, alpha_hi]`` (:func:`disk_margin_multi_bounds`,
  :func:`refined_multi_bounds`); where the two agree (:data:`EXACT_RTOL`) it is exact. For
  three loops or fewer the D-scaled bound is mu itself (Doyle 1982); for more it may be
  above, and the ascent is local, so a gap means either.

A peak over frequency lies between the points of any grid: :func:`refine_peak` maximises a
measure in ``log w`` around the grid's largest peaks, and :func:`refined_disk_margins` gives
both margins that way from a function ``w -> S(jw)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eig
from scipy.optimize import minimize, minimize_scalar

__all__ = [
    "destabilising_perturbation",
    "disk_gain_range",
    "disk_margin_loop_at_a_time",
    "disk_margin_multi",
    "disk_margin_multi_bounds",
    "disk_margin_siso",
    "disk_phase_deg",
    "mu_lower_bound",
    "mu_upper_bound",
    "refine_peak",
    "refined_disk_margins",
    "refined_multi_bounds",
]

#: grid peaks :func:`refine_peak` refines: at most this many, within this fraction of the
#: largest
PEAK_CANDIDATES = 3
PEAK_CANDIDATE_FRACTION = 0.9
#: the two bounds of the multi-loop margin are called equal (the margin exact) when they
#: agree to this relative tolerance
EXACT_RTOL = 1e-6


def disk_gain_range(alpha: float) -> tuple[float, float]:
    """The gain factors ``[(1 - a/2)/(1 + a/2), (1 + a/2)/(1 - a/2)]`` a balanced disk
    margin ``alpha`` covers (upper inf for alpha >= 2)."""
    lo = (1 - alpha / 2) / (1 + alpha / 2)
    return lo, (1 + alpha / 2) / (1 - alpha / 2) if alpha < 2 else math.inf


def disk_phase_deg(alpha: float) -> float:
    """The phase (deg, either sign) a balanced disk margin ``alpha`` covers."""
    return math.degrees(2 * math.atan(alpha / 2)) if alpha < 2 else 90.0


def disk_margin_siso(L: np.ndarray) -> float:
    """``1 / max_w |S - 1/2|`` of a SISO loop from its return ratio values ``L(jw)``."""
    S = 1.0 / (1.0 + np.asarray(L))
    return float(1.0 / np.max(np.abs(S - 0.5)))


def disk_margin_loop_at_a_time(S: np.ndarray) -> float:
    """The smallest loop-at-a-time balanced disk margin over the channels of ``S`` (w, K, K)."""
    d = np.diagonal(S, axis1=1, axis2=2)
    return float(1.0 / np.max(np.abs(d - 0.5)))


def _perron_bound(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frequency: the smaller of sigma_max(M) and sigma_max(D M D^-1) with the Perron
    scaling of |M| (D_i = sqrt(y_i / x_i), x, y the right and left Perron vectors), and
    that log D."""
    absM = np.abs(M) + 1e-300
    ev, R = np.linalg.eig(absM)                     # batched over the frequencies
    evl, Lv = np.linalg.eig(np.swapaxes(absM, 1, 2))
    idx = np.arange(len(M))
    x = np.abs(R[idx, :, np.argmax(ev.real, axis=1)])
    y = np.abs(Lv[idx, :, np.argmax(evl.real, axis=1)])
    ok = np.all(x > 0, axis=1) & np.all(y > 0, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):    # a zero Perron entry: unscaled
        logd = np.where(ok[:, None], 0.5 * (np.log(y) - np.log(x)), 0.0)
    s0 = np.linalg.svd(M, compute_uv=False)[:, 0]
    d = np.exp(logd - logd[:, -1:])
    s1 = np.linalg.svd(d[:, :, None] * M / d[:, None, :], compute_uv=False)[:, 0]
    better = s1 < s0
    return np.where(better, s1, s0), (logd - logd[:, -1:]) * better[:, None]


def _refine(M: np.ndarray, logd0: np.ndarray) -> tuple[float, np.ndarray]:
    """``min over log D`` of sigma_max(D M D^-1) from ``logd0`` (last entry fixed at 0), and
    that log D."""
    K = M.shape[0]
    if K == 1:                                  # nothing to scale: mu = |m|
        return float(abs(M[0, 0])), np.zeros(1)

    def f(z):
        d = np.exp(np.r_[z, 0.0])
        Ms = d[:, None] * M / d[None, :]
        U, s, Vh = np.linalg.svd(Ms)
        u, v = U[:, 0], Vh[0].conj()
        grad = s[0] * (np.abs(u) ** 2 - np.abs(v) ** 2)
        return s[0], grad[:K - 1]

    z0 = logd0[:K - 1] - logd0[K - 1]
    res = minimize(f, z0, jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": 200})
    f0 = float(f(z0)[0])
    return (float(res.fun), np.r_[res.x, 0.0]) if res.fun < f0 else (f0, np.r_[z0, 0.0])


def mu_upper_bound(M: np.ndarray, refine: int = 8) -> tuple[np.ndarray, int]:
    """Upper bounds of ``mu`` (diagonal complex scalars) of each ``M[i]`` (w, K, K), and the
    index of the largest. The largest bounds are refined (quasi-Newton over log D) until the
    largest is a refined one (at most ``refine`` rounds of the 4 largest)."""
    bound, logd = _perron_bound(M)
    done = np.zeros(len(bound), bool)
    for _ in range(refine):
        top = np.argsort(bound)[::-1][:4]
        if done[top[0]]:
            break
        for i in top:
            if not done[i]:
                bound[i] = min(bound[i], _refine(M[i], logd[i])[0])
                done[i] = True
    i = int(np.argmax(bound))
    return bound, i


#: power iterations of :func:`_power_phases` (batched over the frequencies)
POWER_ITERATIONS = 60
#: random phase starts of the local ascent in :func:`mu_lower_bound` (fixed seed)
LOWER_STARTS = 4
LOWER_SEED = 20240611


def _spectral_radius(A: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(A)), axis=-1)


def _power_phases(M: np.ndarray, iters: int = POWER_ITERATIONS) -> np.ndarray:
    """Diagonal unitary phases ``q`` (w, K) from the power iteration for complex scalar
    blocks (Packard, Fan, Doyle 1988): ``beta a = M b``, ``z_i = |w_i| a_i/|a_i|``,
    ``beta w = M^H z``, ``b_i = |a_i| w_i/|w_i|``. Then ``b = Q a`` with ``Q = diag(q)``,
    ``q_i = (w_i/|w_i|) / (a_i/|a_i|)``; at a fixed point ``M Q a = beta a``, so ``beta``
    is an eigenvalue of ``M Q`` (the caller takes ``rho(Q M)``, valid for any ``q``)."""
    n, K = M.shape[0], M.shape[1]
    MH = np.conj(np.swapaxes(M, 1, 2))
    b = np.ones((n, K, 1), complex) / math.sqrt(K)
    w = b.copy()
    tiny = 1e-300

    def unit(x):
        return x / np.maximum(np.abs(x), tiny)

    for _ in range(iters):
        a = M @ b
        a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), tiny)
        z = np.abs(w) * unit(a)
        w = MH @ z
        w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), tiny)
        b = np.abs(a) * unit(w)
    return (unit(w) * np.conj(unit(a)))[:, :, 0]


def _ascend(M: np.ndarray, theta0: np.ndarray) -> tuple[float, np.ndarray]:
    """``max over theta`` (local, BFGS) of ``rho(diag(e^{j theta}) M)`` from ``theta0`` (the
    last phase fixed at 0: a common phase does not change rho), with the eigenvalue
    derivative ``d lambda/d theta_i = j conj(y_i) lambda x_i / (y^H x)``: the largest value
    met (every one is a valid lower bound) and its phases."""
    best = [-1.0, theta0 - theta0[-1]]

    def f(t):
        th = np.r_[t, 0.0]
        A = np.exp(1j * th)[:, None] * M
        lam, Y, X = eig(A, left=True, right=True)
        k = int(np.argmax(np.abs(lam)))
        r = float(abs(lam[k]))
        if r > best[0]:
            best[:] = [r, th]
        x, y = X[:, k], Y[:, k]                  # A x = lam x, y^H A = lam y^H
        yx = np.vdot(y, x)
        if r == 0.0 or abs(yx) < 1e-12:          # a defective top eigenvalue: stop here
            return -r, np.zeros(len(t))
        dlam = 1j * np.conj(y) * lam[k] * x / yx
        return -r, -np.real(np.conj(lam[k]) / r * dlam)[:-1]

    minimize(f, theta0[:-1] - theta0[-1], jac=True, method="BFGS",
             options={"gtol": 1e-11, "maxiter": 300})
    return best[0], best[1]


def _best_phases(M: np.ndarray, q0: np.ndarray, rng, starts: int) -> tuple[float, np.ndarray]:
    """The largest ``rho(diag(q) M)`` found and its ``q``: the power phases ``q0``, and a
    local ascent (:func:`_ascend`) from them, from the phases of the D-scaled top singular
    vectors and from ``starts`` random phases."""
    best = (float(np.max(np.abs(np.linalg.eigvals(q0[:, None] * M)))), q0)
    if M.shape[0] == 1:
        return best
    cand = [np.angle(q0), _svd_phases(M)]
    cand += [rng.uniform(-math.pi, math.pi, M.shape[0]) for _ in range(starts)]
    for t in cand:
        r, th = _ascend(M, t)
        if r > best[0]:
            best = (r, np.exp(1j * th))
    return best


def mu_lower_bound(M: np.ndarray, ascend=None, starts: int = LOWER_STARTS) -> np.ndarray:
    """Lower bounds of ``mu`` (diagonal complex scalars) of each ``M[i]`` (w, K, K).

    For any diagonal unitary ``Q``, ``rho(Q M)`` is a lower bound: with ``Q M x = lambda x``,
    ``|lambda| = rho``, the perturbation ``Delta = Q / lambda`` is diagonal, of size
    ``1 / rho`` in every channel, and ``det(I - M Delta) = det(I - Q M / lambda) = 0``
    (and ``mu = max_Q rho(Q M)``, Doyle 1982: the bound is exact at the global maximum, which
    a local ascent may miss). ``Q`` from :func:`_power_phases` at every frequency; at the
    indices ``ascend`` (default: none; ``"all"``: every one), the best of a local ascent
    (:func:`_best_phases`; ``starts`` random starts, seeded: deterministic)."""
    M = np.asarray(M, complex)
    q = _power_phases(M)
    low = _spectral_radius(q[:, :, None] * M)
    idx = range(len(M)) if isinstance(ascend, str) and ascend == "all" else (ascend or ())
    rng = np.random.default_rng(LOWER_SEED)
    for i in idx:
        low[i] = max(low[i], _best_phases(M[i], q[i], rng, starts)[0])
    return low


def destabilising_perturbation(M: np.ndarray, starts: int = LOWER_STARTS
                               ) -> tuple[float, np.ndarray]:
    """``(mu_lower, delta)`` of one ``M`` (K, K): the lower bound of :func:`mu_lower_bound`
    (with the ascent) and the diagonal ``delta`` (K,), ``|delta_i| = 1 / mu_lower``, with
    ``det(I - M diag(delta)) = 0``: the certificate of the bound."""
    M = np.asarray(M, complex)
    q0 = _power_phases(M[None])[0]
    r, q = _best_phases(M, q0, np.random.default_rng(LOWER_SEED), starts)
    lam = np.linalg.eigvals(q[:, None] * M)
    return r, q / lam[np.argmax(np.abs(lam))]


def _svd_phases(M: np.ndarray) -> np.ndarray:
    """Phases ``angle(v_i) - angle(u_i)`` of the top singular pair of ``D M D^-1`` at the
    Perron and quasi-Newton scaling: where the upper bound is tight, ``Q u = v`` up to a
    common phase gives ``rho(Q M) = sigma_max``."""
    _, logd = _perron_bound(M[None])
    d = np.exp(_refine(M, logd[0])[1])
    U, _, Vh = np.linalg.svd(d[:, None] * M / d[None, :])
    return np.angle(Vh[0].conj()) - np.angle(U[:, 0])


def disk_margin_multi(S: np.ndarray) -> tuple[float, int]:
    """(balanced disk margin for simultaneous independent perturbations of every loop, a
    lower bound through the mu upper bound; index of the frequency where it is smallest)."""
    K = S.shape[-1]
    bound, i = mu_upper_bound(S - 0.5 * np.eye(K)[None])
    return float(1.0 / bound[i]), i


def disk_margin_multi_bounds(S: np.ndarray, candidates: int = PEAK_CANDIDATES
                             ) -> tuple[float, float, int]:
    """``(alpha_lo, alpha_hi, i)``: the all-loops balanced disk margin on the grid of ``S``
    (w, K, K) lies in ``[alpha_lo, alpha_hi]``: ``alpha_lo = 1 / max_w mu_upper`` (as
    :func:`disk_margin_multi`, ``i`` its index), ``alpha_hi = 1 / mu_lower`` with the lower
    bound (:func:`mu_lower_bound`, local ascent) at the ``candidates`` largest upper bounds
    (a destabilising perturbation of size ``alpha_hi`` exists at one of them)."""
    M = S - 0.5 * np.eye(S.shape[-1])[None]
    bound, i = mu_upper_bound(M)
    top = np.argsort(bound)[::-1][:candidates]
    low = mu_lower_bound(M[top], ascend="all")
    return float(1.0 / bound[i]), float(1.0 / max(np.max(low), 1e-300)), i


def refined_multi_bounds(S_at, omega: np.ndarray) -> tuple[float, float, float]:
    """``(alpha_lo, alpha_hi, w)``: bounds of the all-loops balanced disk margin of
    ``S_at(w) -> (len(w), K, K)``, the upper bound of mu's peak refined between the points of
    ``omega`` as in :func:`refined_disk_margins` (``w``, rad/s) and the lower bound
    (:func:`mu_lower_bound` with local ascent) there and at the grid's largest peaks of the
    upper bound. The true margin lies in ``[alpha_lo, alpha_hi]``; the two agree to
    :data:`EXACT_RTOL` where the D-scaled bound is mu itself."""
    half = 0.5 * np.eye(S_at(omega[:1]).shape[-1])[None]
    bound, _ = mu_upper_bound(S_at(omega) - half)
    wm, pm = refine_peak(lambda x: mu_upper_bound(S_at(x) - half)[0], omega, bound)
    n = len(omega)
    peak = np.r_[bound[0] >= bound[1] if n > 1 else True,
                 (bound[1:-1] >= bound[:-2]) & (bound[1:-1] >= bound[2:]),
                 bound[-1] >= bound[-2] if n > 1 else False]
    idx = np.nonzero(peak)[0]
    idx = idx[np.argsort(bound[idx])[::-1][:PEAK_CANDIDATES]]
    w = np.r_[wm, omega[idx]]
    low = mu_lower_bound(S_at(w) - half, ascend="all")
    return float(1.0 / pm), float(1.0 / max(np.max(low), 1e-300)), wm


def refine_peak(fun, omega: np.ndarray, values: np.ndarray, *,
                candidates: int = PEAK_CANDIDATES,
                fraction: float = PEAK_CANDIDATE_FRACTION) -> tuple[float, float]:
    """``(w*, f(w*))``: the largest of ``fun`` (``w array -> values``) near the largest grid
    peaks of ``values = fun(omega)``: each candidate local maximum is sampled on 9 points
    between its grid neighbours and then maximised by Brent's method in ``log w`` (to 1e-9)
    around the best of them; never below the grid's own maximum."""
    n = len(omega)
    interior = np.r_[values[0] >= values[1] if n > 1 else True,
                     (values[1:-1] >= values[:-2]) & (values[1:-1] >= values[2:]),
                     values[-1] >= values[-2] if n > 1 else False]
    peaks = np.nonzero(interior)[0]
    peaks = peaks[np.argsort(values[peaks])[::-1]]
    top = values[peaks[0]]
    best_w, best_v = float(omega[peaks[0]]), float(top)
    for i in peaks[:candidates]:
        if values[i] < fraction * top:
            break
        x = np.geomspace(omega[max(i - 1, 0)], omega[min(i + 1, n - 1)], 9)
        v = fun(x)
        k = int(np.argmax(v))
        if v[k] > best_v:
            best_w, best_v = float(x[k]), float(v[k])
        res = minimize_scalar(lambda z: -float(fun(np.array([math.exp(z)]))[0]),
                              bounds=(math.log(x[max(k - 1, 0)]), math.log(x[min(k + 1, 8)])),
                              method="bounded", options={"xatol": 1e-9})
        if -res.fun > best_v:
            best_w, best_v = float(math.exp(res.x)), float(-res.fun)
    return best_w, best_v


def _loop_measure(S: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.diagonal(S, axis1=1, axis2=2) - 0.5), axis=1)


def refined_disk_margins(S_at, omega: np.ndarray) -> tuple[tuple, tuple]:
    """``((alpha_loop, w), (alpha_multi, w))``: the loop-at-a-time and the all-loops balanced
    disk margins of the sensitivity ``S_at(w) -> (len(w), K, K)`` and the frequencies (rad/s)
    where they are smallest, each peak refined between the points of ``omega``
    (:func:`refine_peak`; the multi-loop one on the mu upper bound of :func:`mu_upper_bound`)."""
    S = S_at(omega)
    half = 0.5 * np.eye(S.shape[-1])[None]
    w1, p1 = refine_peak(lambda x: _loop_measure(S_at(x)), omega, _loop_measure(S))
    bound, _ = mu_upper_bound(S - half)
    wm, pm = refine_peak(lambda x: mu_upper_bound(S_at(x) - half)[0], omega, bound)
    return (1.0 / p1, w1), (1.0 / pm, wm)
