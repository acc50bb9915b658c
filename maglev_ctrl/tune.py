"""Ziegler-Nichols tuning done right on an open-loop-unstable plant, and loop verification.

The ultimate-gain experiment: close the named loop with a proportional gain k only and sweep
k. Every gain at which a closed-loop eigenvalue crosses the imaginary axis is found from the
closed-loop eigenvalues themselves (a log-spaced sweep, then bisection on the number of
right-half-plane eigenvalues), classified as stabilising or destabilising, and checked in
the frequency domain (``det(I - k G(j w)) = 0``). The stable gain windows follow; K_cr is the
upper end of the window the design lives in and T_cr = 2 pi / w there. ``control.margin``
returns one crossing and, on this plant, the wrong one (physics-notes s.4).

Rules (K_u = K_cr, T_u = T_cr; Ki = Kp / Ti, Kd = Kp Td):

=====================  =========  =========  =========
rule                   Kp / K_u   Ti / T_u   Td / T_u
=====================  =========  =========  =========
zn-p                   0.5        -          -
zn-pi (the paper's)    0.45       1/1.2      -
zn-pid                 0.6        0.5        0.125
zn-some-overshoot      0.33       0.5        1/3
zn-no-overshoot        0.2        0.5        1/3
tyreus-luyben (PI)     1/3.2      2.2        -
tyreus-luyben-pid      1/2.2      2.2        1/6.3
=====================  =========  =========  =========

zn-pi gives Kp = 0.45 K_cr, Ki = 0.54 K_cr / T_cr: the paper's Table 3 rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg
from scipy.optimize import brentq

from .errors import MaglevError
from .linearise import LinearPlant, close_loop, pid_matrices

__all__ = ["RULES", "Loop", "Crossing", "UltimatePoint", "gain_sweep", "ultimate_point",
           "apply_rule", "Margins", "margins", "loop_frequency_response", "closed_loop_eigenvalues"]

RULES = {
    "zn-p": (0.5, None, None),
    "zn-pi": (0.45, 1 / 1.2, None),
    "zn-pid": (0.6, 0.5, 0.125),
    "zn-some-overshoot": (0.33, 0.5, 1 / 3),
    "zn-no-overshoot": (0.2, 0.5, 1 / 3),
    "tyreus-luyben": (1 / 3.2, 2.2, None),
    "tyreus-luyben-pid": (1 / 2.2, 2.2, 1 / 6.3),
}

#: the controller gains a sweep can run over (the others held at ``Loop.base``)
SWEPT_GAINS = ("kp", "ki", "kd")

#: a closed-loop eigenvalue counts as unstable when its real part exceeds this (1/s)
UNSTABLE_TOL = 1e-7


@dataclass(frozen=True)
class Loop:
    """Which loop is tuned: the gain ``k`` is swept on ``channels`` (default all magnets,
    a common gain); the other magnets stay closed with ``others`` = (Kp, Ki, Kd)."""

    channels: tuple[int, ...] | None = None
    others: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "flux-error PI of eq 7, gap-feedback reference closed, all magnets (common gain)"
    swept: str = "kp"                                   # the gain of the ultimate-gain sweep
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (Kp, Ki, Kd) held while sweeping

    def swept_gains(self, k: float) -> tuple[float, float, float]:
        """(Kp, Ki, Kd) on the swept channels when the swept gain is ``k``."""
        if self.swept not in SWEPT_GAINS:
            raise MaglevError(f"swept gain = {self.swept!r}: choose one of {', '.join(SWEPT_GAINS)}")
        g = list(self.base)
        g[SWEPT_GAINS.index(self.swept)] = k
        return tuple(g)

    def channel_gains(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0) -> list[tuple]:
        """(Kp, Ki, Kd) of each magnet: the swept gains on ``channels``, ``others`` elsewhere."""
        chans = range(K) if self.channels is None else self.channels
        return [(kp, ki, kd) if k in chans else tuple(self.others) for k in range(K)]

    def controller(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0, tf: float = 1e-3):
        """The block-diagonal controller as a :class:`control.StateSpace`."""
        return control.ss(*self.controller_matrices(K, kp, ki, kd, tf))

    def controller_matrices(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0,
                            tf: float = 1e-3) -> tuple:
        """(A, B, C, D) of the controller: per magnet an integrator when Ki != 0 and a
        derivative filter when Kd != 0 (:func:`~maglev_ctrl.linearise.pid_matrices`)."""
        mats = [pid_matrices(*g, tf=tf) for g in self.channel_gains(K, kp, ki, kd)]
        return (scipy.linalg.block_diag(*[m[0] for m in mats]) if any(m[0].size for m in mats)
                else np.zeros((0, 0)),
                _block_cols([m[1] for m in mats], K, rows=True),
                _block_cols([m[2] for m in mats], K, rows=False),
                np.diag([float(m[3][0, 0]) for m in mats]))

    def frequency_response(self, K: int, omega: np.ndarray, kp: float, ki: float = 0.0,
                           kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
        """C(j w) (diagonal), shape (len(w), K, K): Kp + Ki/s + Kd s/(1 + Tf s) per magnet."""
        s = 1j * np.asarray(omega)[:, None]
        g = np.array(self.channel_gains(K, kp, ki, kd))
        c = g[None, :, 0] + g[None, :, 1] / s + g[None, :, 2] * s / (1 + tf * s)
        out = np.zeros((len(omega), K, K), complex)
        idx = np.arange(K)
        out[:, idx, idx] = c
        return out


def _block_cols(blocks, K, rows):
    """Stack per-magnet B (n_i x 1) or C (1 x n_i) blocks block-diagonally."""
    n = sum(b.shape[0] if rows else b.shape[1] for b in blocks)
    M = np.zeros((n, K)) if rows else np.zeros((K, n))
    i = 0
    for k, b in enumerate(blocks):
        m = b.shape[0] if rows else b.shape[1]
        if rows:
            M[i:i + m, k] = b[:, 0] if m else 0
        else:
            M[k, i:i + m] = b[0, :] if m else 0
        i += m
    return M


def closed_loop_eigenvalues(plant: LinearPlant, loop: Loop, kp: float, ki: float = 0.0,
                            kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
    """Eigenvalues (1/s) of the loop closed with the given gains."""
    return np.linalg.eigvals(close_loop(plant, loop.controller_matrices(plant.K, kp, ki, kd, tf)))


def _n_unstable(ev: np.ndarray) -> int:
    return int(np.sum(ev.real > UNSTABLE_TOL))


@dataclass
class Crossing:
    """A gain at which closed-loop eigenvalues cross the imaginary axis."""

    gain: float
    omega: float                 # rad/s at the crossing (0: real crossing)
    kind: str                    # "stabilising" or "destabilising" as the gain grows
    n_before: int
    n_after: int
    freq_residual: float = float("nan")   # smallest singular value of I - k G(j w)

    @property
    def period_s(self) -> float:
        return 2 * math.pi / self.omega if self.omega > 0 else float("inf")

    def to_json(self) -> dict:
        return dict(gain=self.gain, omega_rad_s=self.omega, period_s=self.period_s,
                    kind=self.kind, unstable_before=self.n_before, unstable_after=self.n_after,
                    freq_domain_residual=self.freq_residual)


def gain_sweep(plant: LinearPlant, loop: Loop, k_min: float = 1e-4, k_max: float = 1e5,
               per_decade: int = 200, eig_fun=None) -> tuple[list[Crossing], list[tuple], dict]:
    """All crossings of a P-gain sweep on ``loop``, the stable windows, and the sweep data.

    ``eig_fun(k) -> eigenvalues`` may replace the plant/loop (used for textbook plants).
    Returns ``(crossings, windows, sweep)`` with windows ``(k_lo, k_hi)`` (``k_lo = 0`` when
    the loop is stable for vanishing gain, ``k_hi = inf`` when stable up to ``k_max``).
    """
    if eig_fun is None:
        def eig_fun(k):
            return closed_loop_eigenvalues(plant, loop, *loop.swept_gains(k))
    n = int(round(per_decade * math.log10(k_max / k_min))) + 1
    ks = np.logspace(math.log10(k_min), math.log10(k_max), n)
    eigs = [eig_fun(k) for k in ks]
    counts = np.array([_n_unstable(e) for e in eigs])
    crossings = []
    for i in np.nonzero(np.diff(counts))[0]:
        lo, hi = ks[i], ks[i + 1]
        c_lo = counts[i]
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            if _n_unstable(eig_fun(mid)) == c_lo:
                lo = mid
            else:
                hi = mid
            if hi / lo - 1 < 1e-10:
                break
        k = math.sqrt(lo * hi)
        # refine to the exact axis crossing: the real part of the eigenvalue that crosses
        m = min(int(c_lo), int(counts[i + 1]))

        def re_m(kk, m=m):
            return float(np.sort(eig_fun(kk).real)[::-1][m])

        a_, b_ = ks[i], ks[i + 1]
        ga, gb = re_m(a_), re_m(b_)
        if ga * gb < 0:
            k = brentq(re_m, a_, b_, xtol=1e-14 * b_, rtol=1e-13, maxiter=200)
        ev = eig_fun(k)
        # the eigenvalue nearest the axis among those that moved across
        j = int(np.argmin(np.abs(ev.real)))
        omega = float(abs(ev[j].imag))
        n_after = int(counts[i + 1])
        crossings.append(Crossing(k, omega, "stabilising" if n_after < c_lo else "destabilising",
                                  int(c_lo), n_after))
    windows = []
    start = 0.0 if counts[0] == 0 else None
    for i in range(1, len(ks)):
        if counts[i - 1] > 0 and counts[i] == 0:
            start = next(c.gain for c in crossings if c.gain >= ks[i - 1])
        if counts[i - 1] == 0 and counts[i] > 0 and start is not None:
            windows.append((start, next(c.gain for c in crossings if c.gain >= ks[i - 1])))
            start = None
    if counts[-1] == 0 and start is not None:
        windows.append((start, math.inf))
    sweep = dict(gains=ks, counts=counts, eigenvalues=eigs)
    if plant is not None:
        for c in crossings:
            c.freq_residual = _frequency_check(plant, loop, c)
    return crossings, windows, sweep


def _frequency_check(plant: LinearPlant, loop: Loop, c: Crossing) -> float:
    """Smallest singular value of det-form I - k G(jw) at a crossing (0: exact)."""
    G = loop_frequency_response(plant, loop, np.array([max(c.omega, 1e-9)]),
                                *loop.swept_gains(c.gain))[0]
    return float(np.linalg.svd(np.eye(G.shape[0]) - G, compute_uv=False).min())


def loop_frequency_response(plant: LinearPlant, loop: Loop, omega: np.ndarray, kp: float,
                            ki: float = 0.0, kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
    """G(jw) = C(jw) P(jw), shape (len(w), K, K); closed loop: det(I - G) = 0.

    The return ratio in the negative-feedback convention is L = -G (critical point -1).
    """
    A, B, Ce = plant.A, plant.B, plant.Ce
    Cs = loop.frequency_response(plant.K, omega, kp, ki, kd, tf)
    n = A.shape[0]
    out = []
    for w, C in zip(omega, Cs):
        P = Ce @ np.linalg.solve(1j * w * np.eye(n) - A, B)
        out.append(C @ P)
    return np.array(out)


@dataclass
class UltimatePoint:
    """The result of the ultimate-gain experiment."""

    loop: Loop
    crossings: list[Crossing]
    windows: list[tuple]
    window: tuple | None
    applicable: bool
    reason: str
    K_cr: float | None = None
    T_cr: float | None = None
    omega_cr: float | None = None
    sweep: dict = field(default_factory=dict, repr=False)


def ultimate_point(plant: LinearPlant, loop: Loop | None = None, window_containing: float | None = None,
                   k_min: float = 1e-4, k_max: float = 1e5) -> UltimatePoint:
    """Find K_cr, T_cr: the upper end of the stable window the design lives in.

    The design window is the one containing ``window_containing`` (a gain) if given, else the
    widest (in gain ratio) bounded window. No window, an unbounded one (stable up to
    ``k_max``), or a real-axis crossing at its upper end (no sustained oscillation) make
    Ziegler-Nichols inapplicable; ``reason`` says why.
    """
    loop = loop or Loop()
    crossings, windows, sweep = gain_sweep(plant, loop, k_min, k_max)
    up = UltimatePoint(loop, crossings, windows, None, False, "", sweep=sweep)
    if not windows:
        up.reason = (f"no proportional gain in [{k_min:g}, {k_max:g}] stabilises this loop: "
                     "there is no stable window, so there is no ultimate gain")
        if not crossings:
            up.reason += " (no closed-loop eigenvalue crosses the imaginary axis at all)"
        return up
    if window_containing is not None:
        win = next((w for w in windows if w[0] <= window_containing <= w[1]), None)
        if win is None:
            up.reason = f"gain {window_containing:g} lies in no stable window"
            return up
    else:
        bounded = [w for w in windows if math.isfinite(w[1])]
        pool = bounded or windows
        win = max(pool, key=lambda w: w[1] / max(w[0], k_min))
    up.window = win
    if not math.isfinite(win[1]):
        up.reason = (f"the loop stays stable from {win[0]:.4g} up to the top of the sweep "
                     f"({k_max:g}): no finite ultimate gain exists. Without the loop delay the "
                     "flux loop has no upper crossing (physics-notes s.3); Ziegler-Nichols does "
                     "not apply")
        return up
    c = next(c for c in crossings if c.gain == win[1])
    if loop.swept != "kp":
        up.K_cr = c.gain
        up.reason = (f"the swept gain is {loop.swept}, not Kp: the window's upper end is "
                     f"{c.gain:.4g}, but Ziegler-Nichols rules are defined on the proportional "
                     "gain's ultimate point only")
        return up
    if c.omega <= 1e-6:
        up.reason = (f"the window's upper end {c.gain:.4g} is a real-axis crossing (divergence, "
                     "no sustained oscillation): T_cr is undefined and Ziegler-Nichols does not apply")
        up.K_cr = c.gain
        return up
    up.K_cr, up.omega_cr, up.T_cr = c.gain, c.omega, c.period_s
    up.applicable = True
    up.reason = (f"K_cr is the upper end of the stable window ({win[0]:.4g}, {win[1]:.4g}); the "
                 f"loop oscillates there at {c.omega:.4g} rad/s")
    return up


def apply_rule(rule: str, K_cr: float, T_cr: float) -> dict:
    """Gains of a tuning rule from the ultimate point: ``{"kp", "ki", "kd"}``."""
    if rule not in RULES:
        raise MaglevError(f"--rule = {rule!r} does not exist: choose one of {', '.join(RULES)}")
    a, ti, td = RULES[rule]
    kp = a * K_cr
    ki = kp / (ti * T_cr) if ti else 0.0
    kd = kp * td * T_cr if td else 0.0
    return dict(kp=kp, ki=ki, kd=kd)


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
