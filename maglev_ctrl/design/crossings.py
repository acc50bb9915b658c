"""The ultimate-gain experiment done right on an open-loop-unstable plant, and the rules.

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

import numpy as np
from scipy.optimize import brentq

from ..errors import MaglevError
from .linearise import LinearPlant
from .loop import Loop, closed_loop_eigenvalues, loop_frequency_response

__all__ = ["RULES", "UNSTABLE_TOL", "Crossing", "UltimatePoint", "gain_sweep", "ultimate_point",
           "apply_rule"]

RULES = {
    "zn-p": (0.5, None, None),
    "zn-pi": (0.45, 1 / 1.2, None),
    "zn-pid": (0.6, 0.5, 0.125),
    "zn-some-overshoot": (0.33, 0.5, 1 / 3),
    "zn-no-overshoot": (0.2, 0.5, 1 / 3),
    "tyreus-luyben": (1 / 3.2, 2.2, None),
    "tyreus-luyben-pid": (1 / 2.2, 2.2, 1 / 6.3),
}


#: a closed-loop eigenvalue counts as unstable when its real part exceeds this (1/s)
UNSTABLE_TOL = 1e-7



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


