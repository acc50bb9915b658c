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

from .crossings import _n_unstable, gain_sweep
from .linearise import LinearPlant
from .loop import Loop, closed_loop_eigenvalues, loop_frequency_response

__all__ = ["Margins", "margins"]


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
    ev = closed_loop_eigenvalues(plant, loop, kp, ki, kd, tf)
    max_re = float(ev.real.max())

    def eig_alpha(a):
        return closed_loop_eigenvalues(plant, loop, a * kp, a * ki, a * kd, tf)

    if _n_unstable(ev) > 0:
        gm_lo = gm_hi = 1.0
    else:
        _, windows, _ = gain_sweep(None, loop, 1e-4, 1e4, 100, eig_fun=eig_alpha)
        win = next((w for w in windows if w[0] <= 1.0 <= w[1]), (1.0, 1.0))
        gm_lo, gm_hi = win
    if omega is None:
        omega = np.logspace(-2, 5, 3000)
    G = loop_frequency_response(plant, loop, omega, kp, ki, kd, tf)
    L = -G
    loci = np.array([np.linalg.eigvals(m) for m in L])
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
            l = lam[np.argmin(np.abs(np.abs(lam) - 1))]
            theta = float(np.angle(l))                              # (-pi, pi]
            pm = min(pm, abs(math.degrees(math.pi - abs(theta))))
            lag = (theta - math.pi) % (2 * math.pi)                  # extra lag to reach -1
            dm = min(dm, lag / w)
            cross.append(w)
    S = np.linalg.inv(np.eye(plant.K)[None, :, :] + L)
    ms = float(np.max(np.linalg.svd(S, compute_uv=False)[:, 0]))
    return Margins(float(gm_lo), float(gm_hi), float(pm), float(dm), ms, max_re,
                   _distinct(cross), omega, loci)


def _distinct(values, rel: float = 1e-6) -> list[float]:
    """Sorted values with near-duplicates (relative ``rel``) merged."""
    out = []
    for v in sorted(values):
        if not out or abs(v - out[-1]) > rel * max(abs(v), 1e-300):
            out.append(float(v))
    return out
