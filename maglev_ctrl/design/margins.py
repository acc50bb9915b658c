"""Stability margins of the closed levitation loop: gain (lower and upper), phase, delay, Ms.

Gain margins are factors on the whole controller at which a closed-loop eigenvalue crosses
the imaginary axis (from eigenvalues, as in the ultimate-gain sweep); phase and delay
margins come from the characteristic loci of ``L = -C P`` where ``|l_i| = 1`` (a phase or
delay common to every channel); Ms is the peak of the largest singular value of the
sensitivity ``(I + L)^-1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .crossings import _n_unstable
from .linearise import LinearPlant
from .loop import ClosedLoop, Loop, loop_frequency_response

__all__ = ["Margins", "margins", "gain_window", "operating_key", "margins_kept"]


@dataclass
class Margins:
    """Stability margins of the loop closed with given gains (common gain on ``loop``)."""

    gm_lower: float          # the loop stays stable for factors on the controller in
    gm_upper: float          # (gm_lower, gm_upper); both 1.0 when unstable
    pm_deg: float            # common phase change to instability (characteristic loci)
    delay_margin_s: float    # common extra delay to instability
    ms: float                # peak sensitivity, max_w sigma_max((I + L)^-1)
    max_real_eig: float
    crossover_rad_s: list
    omega: np.ndarray = field(repr=False, default=None)
    loci: np.ndarray = field(repr=False, default=None)   # eigenvalues of L(jw)

    def to_json(self) -> dict:
        return dict(gm_lower=self.gm_lower, gm_upper=self.gm_upper, pm_deg=self.pm_deg,
                    delay_margin_s=self.delay_margin_s, ms=self.ms,
                    max_real_eig=self.max_real_eig, crossover_rad_s=self.crossover_rad_s)


def margins(plant: LinearPlant, loop: Loop, kp: float, ki: float, kd: float = 0.0,
            tf: float = 1e-3, omega: np.ndarray | None = None) -> Margins:
    """Gain margins (lower, upper), phase and delay margins and Ms of the closed loop.

    Gain margins: the factors alpha on the whole controller at which a closed-loop eigenvalue
    crosses the axis, from eigenvalues (as in :func:`gain_sweep`). Phase and delay margin: from
    the characteristic loci l_i(jw) of L = -C P where |l_i| = 1 (a common phase or delay in
    all channels). Ms: max over w of the largest singular value of (I + L)^-1.
    """
    closed = ClosedLoop.of(plant, loop, tf)
    ev = closed.eigenvalues(kp, ki, kd)
    max_re = float(ev.real.max())

    def eig_alpha(a):
        return closed.eigenvalues(a * kp, a * ki, a * kd)

    if _n_unstable(ev) > 0:
        gm_lo = gm_hi = 1.0
    else:
        gm_lo, gm_hi = gain_window(eig_alpha)
    if omega is None:
        omega = np.logspace(-2, 5, 3000)
    G = loop_frequency_response(plant, loop, omega, kp, ki, kd, tf)
    L = -G
    loci = np.linalg.eigvals(L).astype(complex, copy=False)    # one call for the stack
    mags = np.sort(np.abs(loci), axis=1)
    pm, dm, cross = math.inf, math.inf, []
    for j in range(mags.shape[1]):
        s = mags[:, j] - 1.0
        for i in np.nonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)[0]:
            # interpolate in log w, then take the locus with |l| nearest 1 there
            t = s[i] / (s[i] - s[i + 1])
            w = float(np.exp(np.log(omega[i]) + t * (np.log(omega[i + 1]) - np.log(omega[i]))))
            Lw = -loop_frequency_response(plant, loop, np.array([w]), kp, ki, kd, tf)[0]
            lam = np.linalg.eigvals(Lw)
            near = lam[np.argmin(np.abs(np.abs(lam) - 1))]
            theta = float(np.angle(near))                            # (-pi, pi]
            pm = min(pm, abs(math.degrees(math.pi - abs(theta))))
            lag = (theta - math.pi) % (2 * math.pi)                  # extra lag to reach -1
            dm = min(dm, lag / w)
            cross.append(w)
    S = np.linalg.inv(np.eye(plant.K)[None, :, :] + L)
    ms = float(np.max(np.linalg.svd(S, compute_uv=False)[:, 0]))
    return Margins(float(gm_lo), float(gm_hi), float(pm), float(dm), ms, max_re,
                   _distinct(cross), omega, loci)


def operating_key(model, speed_kmh: float, at, aero: bool) -> tuple:
    """The key of one linearisation of ``model`` (the object: a model with other modes per
    span is another key): speed (km/h), the position ("approach" or x/L, "midspan" = 0.5:
    the same mode shapes) and whether the aerodynamic load is on (never at standstill)."""
    s = 0.5 if at == "midspan" else at if at == "approach" else float(at)
    return id(model), float(speed_kmh), s, bool(aero) and speed_kmh > 0


def margins_kept(cache: dict | None, key: tuple, plant: LinearPlant, loop: Loop, kp: float,
                 ki: float, kd: float = 0.0, tf: float = 1e-3) -> Margins:
    """:func:`margins`, kept in ``cache`` (a dict, or None: not kept) under ``key``
    (:func:`operating_key` of ``plant``) and the gains, so that one tuning computes the
    margins of one operating point once (the tuning's other points and the over-girder
    check share midspan at 0, 300 and 700 km/h)."""
    if cache is None:
        return margins(plant, loop, kp, ki, kd, tf)
    full = (key, loop, float(kp), float(ki), float(kd), float(tf))
    if full not in cache:
        cache[full] = margins(plant, loop, kp, ki, kd, tf)
    return cache[full]


def gain_window(eig_alpha, lo: float = 1e-4, hi: float = 1e4, per_decade: int = 100) -> tuple:
    """The factors (a_lo, a_hi) around 1 between which the loop ``eig_alpha(a)`` (closed-loop
    eigenvalues with the controller times ``a``) stays stable: stepped outward from 1 on a
    log grid of ``per_decade`` points per decade until the number of unstable eigenvalues
    changes, then bisected and refined to the axis crossing of the eigenvalue that crosses
    (as in :func:`~maglev_ctrl.design.crossings.gain_sweep`); ``lo`` / ``hi`` when the loop
    stays stable that far. Only the neighbourhood of 1 is computed."""
    step = 10.0 ** (1.0 / per_decade)
    bounds = []
    for direction, limit in ((1.0 / step, lo), (step, hi)):
        a, inside = 1.0, 1.0
        while True:
            a = max(a * direction, limit) if direction < 1 else min(a * direction, limit)
            if _n_unstable(eig_alpha(a)) > 0:
                bounds.append(_refine(eig_alpha, inside, a))
                break
            inside = a
            if a == limit:
                bounds.append(limit)
                break
    return bounds[0], bounds[1]


def _refine(eig_alpha, stable: float, unstable: float) -> float:
    """The factor between ``stable`` and ``unstable`` where an eigenvalue crosses the axis:
    bisection on the unstable count, then the root of the crossing eigenvalue's real part."""
    from scipy.optimize import brentq

    a, b = stable, unstable
    for _ in range(60):                 # bracket the first crossing to 1e-4 ...
        mid = math.sqrt(a * b)
        if _n_unstable(eig_alpha(mid)) == 0:
            a = mid
        else:
            b = mid
        if max(a, b) / min(a, b) - 1 < 1e-4:
            break

    def re_top(x):
        return float(np.max(eig_alpha(x).real))

    lo_, hi_ = sorted((a, b))           # ... then the root of the crossing eigenvalue
    if re_top(lo_) * re_top(hi_) < 0:
        return float(brentq(re_top, lo_, hi_, xtol=1e-14 * hi_, rtol=1e-13, maxiter=200))
    while max(a, b) / min(a, b) - 1 >= 1e-10:   # no sign change of one real part: bisect on
        mid = math.sqrt(a * b)                  # the count to the end
        a, b = (mid, b) if _n_unstable(eig_alpha(mid)) == 0 else (a, mid)
    return float(math.sqrt(a * b))


def _distinct(values, rel: float = 1e-6) -> list[float]:
    """Sorted values with near-duplicates (relative ``rel``) merged."""
    out = []
    for v in sorted(values):
        if not out or abs(v - out[-1]) > rel * max(abs(v), 1e-300):
            out.append(float(v))
    return out
