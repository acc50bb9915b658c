"""Balanced disk margins (skew 0) of a multi-loop system from its sensitivity ``S(jw)``.

A loop perturbed by a complex factor ``f = (1 + delta/2) / (1 - delta/2)``, ``|delta| < alpha``
in each channel stays stable for every such factor iff ``alpha < 1 / mu(S - I/2)`` at every
frequency (Blight, Dailey, Gangsaas 1994; Seiler, Packard, Gahinet 2020). ``alpha = 2/3``
covers every gain in ``[0.5, 2]`` and every phase in ``+-2 atan(1/3) = +-36.9 deg``.

* loop-at-a-time (one loop perturbed, the others closed and nominal): the break point's
  own sensitivity is ``S_kk``, so ``alpha_k = 1 / max_w |S_kk(jw) - 1/2|``;
* all loops at once (independent perturbations in every channel): ``mu`` with respect to a
  diagonal of complex scalars. python-control's ``disk_margins`` needs slycot (AB13MD) for
  this case; here ``mu`` is bounded above by the D-scaled largest singular value
  ``min_D sigma_max(D M D^-1)`` (Perron scaling at every frequency, refined by
  quasi-Newton over log D where the bound is largest), so the returned margin is a lower
  bound on the true one (conservative).

A peak over frequency lies between the points of any grid: :func:`refine_peak` maximises a
measure in ``log w`` around the grid's largest peaks, and :func:`refined_disk_margins` gives
both margins that way from a function ``w -> S(jw)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize, minimize_scalar

__all__ = [
    "disk_gain_range",
    "disk_margin_loop_at_a_time",
    "disk_margin_multi",
    "disk_margin_siso",
    "disk_phase_deg",
    "mu_upper_bound",
    "refine_peak",
    "refined_disk_margins",
]

#: grid peaks :func:`refine_peak` refines: at most this many, within this fraction of the
#: largest
PEAK_CANDIDATES = 3
PEAK_CANDIDATE_FRACTION = 0.9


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
    with np.errstate(divide="ignore"):
        logd = np.where(ok[:, None], 0.5 * (np.log(y) - np.log(x)), 0.0)
    s0 = np.linalg.svd(M, compute_uv=False)[:, 0]
    d = np.exp(logd - logd[:, -1:])
    s1 = np.linalg.svd(d[:, :, None] * M / d[:, None, :], compute_uv=False)[:, 0]
    better = s1 < s0
    return np.where(better, s1, s0), (logd - logd[:, -1:]) * better[:, None]


def _refine(M: np.ndarray, logd0: np.ndarray) -> float:
    """``min over log D`` of sigma_max(D M D^-1) from ``logd0`` (last entry fixed at 0)."""
    K = M.shape[0]

    def f(z):
        d = np.exp(np.r_[z, 0.0])
        Ms = d[:, None] * M / d[None, :]
        U, s, Vh = np.linalg.svd(Ms)
        u, v = U[:, 0], Vh[0].conj()
        grad = s[0] * (np.abs(u) ** 2 - np.abs(v) ** 2)
        return s[0], grad[:K - 1]

    res = minimize(f, logd0[:K - 1] - logd0[K - 1], jac=True, method="BFGS",
                   options={"gtol": 1e-10, "maxiter": 200})
    return float(min(res.fun, f(logd0[:K - 1] - logd0[K - 1])[0]))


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
                bound[i] = min(bound[i], _refine(M[i], logd[i]))
                done[i] = True
    i = int(np.argmax(bound))
    return bound, i


def disk_margin_multi(S: np.ndarray) -> tuple[float, int]:
    """(balanced disk margin for simultaneous independent perturbations of every loop, a
    lower bound through the mu upper bound; index of the frequency where it is smallest)."""
    K = S.shape[-1]
    bound, i = mu_upper_bound(S - 0.5 * np.eye(K)[None])
    return float(1.0 / bound[i]), i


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
