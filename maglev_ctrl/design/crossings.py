"""The ultimate-gain experiment done right on an open-loop-unstable plant, and the rules.

The ultimate-gain experiment: close the named loop with a proportional gain k only and sweep
k. Every gain at which a closed-loop eigenvalue crosses the imaginary axis is found from the
closed-loop eigenvalues themselves, classified as stabilising or destabilising, and checked in
the frequency domain (``det(I - k G(j w)) = 0``). The stable gain windows follow; K_cr is the
upper end of the window the design lives in and T_cr = 2 pi / w there. ``control.margin``
returns one crossing and, on this plant, the wrong one (physics-notes s.4).

Crossings are found on each eigenvalue, not on the number of unstable ones (counting merges
two crossings inside one step of the sweep, or loses a pair that enters and leaves between
two samples: physics-notes s.7). Along a log-spaced sweep each eigenvalue is followed from
one gain to the next (least-distance assignment to its linear prediction); a step is split
where that assignment could confuse eigenvalues on different sides of the axis, where a
real part may reach the axis between samples (a sampled extremum near it, a collision on
the real axis), and around every sign change until it is 1e-10 wide; each sign change of a
followed real part is then solved for its gain (``brentq``) and classified by its
direction. Crossings at one gain and frequency (to ``RESOLUTION_RTOL``) are one crossing of
a multiple eigenvalue; any two others are two, however close. An eigenvalue is unstable
when its real part exceeds ``UNSTABLE_TOL``; its crossing is where the real part is zero,
or, for one hovering near the axis that gets there only more than ``_AXIS_RTOL`` away in
gain, where it passes ``UNSTABLE_TOL``.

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

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, linear_sum_assignment

from ..errors import MaglevError
from .linearise import LinearPlant
from .loop import ClosedLoop, Loop, loop_frequency_response

__all__ = ["RULES", "UNSTABLE_TOL", "RESOLUTION_RTOL", "Crossing", "UltimatePoint", "gain_sweep",
           "ultimate_point", "apply_rule"]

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
#: crossings closer than this (relative, in gain) at the same frequency and in the same
#: direction are one crossing of a multiple eigenvalue (the magnets' symmetric modes)
RESOLUTION_RTOL = 1e-9

_MIN_STEP_RTOL = 1e-12   # no step of the sweep is split below this width (relative, in gain)
_ROOT_STEP_RTOL = 1e-10  # a crossing is solved for inside a step this narrow
_TWIN_RTOL = 1e-9        # eigenvalues this close (relative) at both ends of a step: one multiple
_NEAR = 3.0              # eigenvalues within _NEAR x their prediction errors can be confused
_AXIS_RTOL = 5e-2        # the axis crossing, if this close (in gain) to the threshold one
_NOISE = 1e-13           # round-off of a real part, relative to the largest eigenvalue
_MAX_ROUNDS = 60         # rounds of refinement (excursions between samples; 2 x narrowing)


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

    The sweep is log-spaced, ``per_decade`` gains a decade; each closed-loop eigenvalue is
    followed along it (:class:`_Branches`) and every gain where a followed eigenvalue's real
    part changes sign is one crossing, solved to the axis (``Re = 0``) by ``brentq``;
    eigenvalues crossing at the same gain and frequency (within ``RESOLUTION_RTOL``) are one
    crossing of a multiple eigenvalue. ``sweep``: ``gains``, ``counts`` (eigenvalues with
    ``Re > UNSTABLE_TOL``) and ``eigenvalues`` on the log grid; ``tracked_gains`` and
    ``branches`` (``branches[i, j]``: eigenvalue j followed to ``tracked_gains[i]``) on the
    grid refined where crossings are close.
    """
    n = int(round(per_decade * math.log10(k_max / k_min))) + 1
    ks = np.logspace(math.log10(k_min), math.log10(k_max), n)
    if eig_fun is None:
        closed = ClosedLoop.of(plant, loop)

        def eig_fun(k):
            return closed.eigenvalues(*loop.swept_gains(k))
        # the grid in stacks (one eigvals call per stack: the same values as one by one)
        eigs = list(closed.eigenvalues_many([loop.swept_gains(k) for k in ks]))
    else:
        eigs = [eig_fun(k) for k in ks]
    counts = np.array([_n_unstable(e) for e in eigs])
    track = _Branches(eig_fun, ks, eigs)
    track.resolve_excursions()
    track.narrow_crossings()
    crossings = _crossings(track.events(), int(counts[0]))
    windows = _windows(crossings, int(counts[0]))
    tracked_gains, branches = track.branches()
    sweep = dict(gains=ks, counts=counts, eigenvalues=eigs, tracked_gains=tracked_gains,
                 branches=branches)
    if plant is not None:
        for c in crossings:
            c.freq_residual = _frequency_check(plant, loop, c)
    return crossings, windows, sweep


def _link(La: np.ndarray, pred: np.ndarray, Lb: np.ndarray) -> tuple[np.ndarray, bool]:
    """Which eigenvalue of ``Lb`` continues each branch (``La`` at the last node, ``pred``
    predicted at this one): ``Lb[perm[j]]`` continues branch j, the assignment of least total
    distance to the predictions; and whether that can be wrong where it matters.

    It can be wrong where two branches' predictions or assigned eigenvalues lie within
    ``_NEAR`` times their prediction errors of each other; it matters where they are not all
    on one side of the axis (``Re > UNSTABLE_TOL``) at both ends: a swap could then add, hide
    or move a crossing. Branches equal to ``_TWIN_RTOL`` at both ends (a multiple eigenvalue)
    are interchangeable.
    """
    _, perm = linear_sum_assignment(np.abs(pred[:, None] - Lb[None, :]))
    Lm = Lb[perm]
    sa, sb = La.real > UNSTABLE_TOL, Lm.real > UNSTABLE_TOL
    rows = np.nonzero((sa != sb) | (sa & sb))[0]       # one of each pair that matters
    if not len(rows):
        return perm, False
    e = _NEAR * np.abs(Lm - pred)
    E = np.maximum(e[rows, None], e[None, :])
    dB = np.abs(Lm[rows, None] - Lm[None, :])
    dA = np.abs(La[rows, None] - La[None, :])
    tw = _TWIN_RTOL * (1.0 + np.abs(La[rows, None]))
    confusable = (np.minimum(np.abs(pred[rows, None] - pred[None, :]), dB) < E) & ~(
        (dA <= tw) & (dB <= tw))
    one_side = ((sa[rows, None] == sa[None, :]) & (sb[rows, None] == sb[None, :])
                & (sa[rows, None] == sb[rows, None]))
    return perm, bool(np.any(confusable & ~one_side))


class _Branches:
    """The closed-loop eigenvalues followed along the sweep as branches: per node the gain,
    the eigenvalues in branch order and their velocities ``d lambda / d ln k`` (secant of the
    last step). Each new node is assigned by :func:`_link` to the branches' linear
    predictions, so eigenvalues whose paths cross are told apart (their distance shrinks
    with the step, the prediction error with its square); a step whose assignment is
    ambiguous is split at its geometric mean until it is not (or narrower than
    ``_MIN_STEP_RTOL``), and :meth:`insert` splits a step later on."""

    def __init__(self, eig_fun, ks, eigs):
        self.eig_fun = eig_fun
        L0 = np.asarray(eigs[0], complex)
        self.k, self.L, self.v = [float(ks[0])], [L0], [np.zeros_like(L0)]
        for k, e in zip(ks[1:], eigs[1:]):
            self._extend(self.k, self.L, self.v, float(k), np.asarray(e, complex))

    def _extend(self, ks: list, Ls: list, vs: list, k: float, L: np.ndarray) -> None:
        """Append the node (k, eigenvalues ``L`` in any order) to the chain (ks, Ls, vs)."""
        ka, La, va = ks[-1], Ls[-1], vs[-1]
        h = math.log(k / ka)
        perm, ambiguous = _link(La, La + va * h, L)
        if ambiguous and k / ka - 1.0 > _MIN_STEP_RTOL:
            m = math.sqrt(ka * k)
            self._extend(ks, Ls, vs, m, np.asarray(self.eig_fun(m), complex))
            self._extend(ks, Ls, vs, k, L)
            return
        Lb = L[perm]
        ks.append(k)
        Ls.append(Lb)
        vs.append((Lb - La) / h if h > 1e-9 else va)     # below, round-off would dominate

    def insert(self, k: float) -> None:
        """Insert a node at gain k and follow the branches from the node before it again,
        until the labels and velocities are the old ones (renamed); the nodes after keep
        theirs, renamed the same way."""
        i = bisect.bisect_right(self.k, k) - 1
        if not 0 <= i < len(self.k) - 1 or k == self.k[i]:
            return
        ks, Ls, vs = [self.k[i]], [self.L[i]], [self.v[i]]
        self._extend(ks, Ls, vs, k, np.asarray(self.eig_fun(k), complex))
        j, sigma = i + 1, None
        while j < len(self.k):
            n = len(ks)
            self._extend(ks, Ls, vs, self.k[j], self.L[j])
            if sigma is not None and len(ks) == n + 1 and np.all(
                    np.abs(Ls[-1] - self.L[j][sigma]) <= _TWIN_RTOL * (1.0 + np.abs(Ls[-1]))):
                break                            # node j and its velocity: the old ones, renamed
            sigma = _relabel(Ls[-1], self.L[j])
            j += 1
        self.k[i:j + 1], self.L[i:j + 1], self.v[i:j + 1] = ks, Ls, vs
        if sigma is not None and not np.array_equal(sigma, np.arange(len(sigma))):
            for r in range(i + len(ks), len(self.k)):
                self.L[r], self.v[r] = self.L[r][sigma], self.v[r][sigma]

    def branches(self) -> tuple[np.ndarray, np.ndarray]:
        """(gains, eigenvalues ``[node, branch]``)."""
        return np.array(self.k), np.array(self.L)

    def resolve_excursions(self) -> None:
        """Split the steps where a real part may reach the axis between samples without
        changing sign at them (:func:`_excursion_steps`), until none is left: an eigenvalue
        that enters the right half-plane and leaves it again between two samples is then
        sampled inside."""
        for _ in range(_MAX_ROUNDS):
            k, B = self.branches()
            steps = [i for i in _excursion_steps(k, B)
                     if k[i + 1] / k[i] - 1.0 > _MIN_STEP_RTOL]
            if not steps:
                return
            for i in sorted(steps, reverse=True):
                self.insert(math.sqrt(self.k[i] * self.k[i + 1]))

    def narrow_crossings(self) -> None:
        """Narrow each step where a branch's real part passes zero (:func:`_bracket`) until it
        is narrower than ``_ROOT_STEP_RTOL``, or the real part changes over it by round-off
        only (``_NOISE`` times the largest eigenvalue): the branch is then followed through
        whatever happens inside the step (two eigenvalues passing close, an avoided
        crossing), and linear interpolation inside it (:meth:`_root`) cannot pick another
        eigenvalue. Each
        round inserts two nodes 1 % of the step apart around the root of the real part
        interpolated linearly in log gain (kept in the middle 90 %), and the midpoint when
        that root is in an outer quarter: where the interpolation holds the step becomes 100
        times narrower, else at least a quarter narrower."""
        for _ in range(2 * _MAX_ROUNDS):
            k, B = self.branches()
            S = B.real > UNSTABLE_TOL
            ends = {}
            noise = _NOISE * np.abs(B).max(axis=1)         # of a real part, per node
            for i, j in zip(*np.nonzero(S[1:] != S[:-1])):
                s, level = _bracket(B[:, j].real, k, int(i), bool(S[i + 1, j]))
                fa, fb = B[s, j].real - level, B[s + 1, j].real - level
                if k[s + 1] / k[s] - 1.0 > _ROOT_STEP_RTOL and abs(fa - fb) > noise[s]:
                    ends[s] = (fa, fb)
            if not ends:
                return
            for s in sorted(ends, reverse=True):           # from the right: indices hold
                fa, fb = ends[s]
                t = min(max(fa / (fa - fb), 0.05), 0.95)
                ka, kb = self.k[s], self.k[s + 1]
                mid = {0.5} if abs(t - 0.5) > 0.25 else set()
                for u in sorted({t + 0.005, t - 0.005} | mid):
                    self.insert(ka * (kb / ka) ** u)

    def events(self) -> list[tuple[float, bool, complex]]:
        """Every change of a branch's real part across ``UNSTABLE_TOL`` between nodes, as
        (gain where it crosses the axis, destabilising, eigenvalue there)."""
        k, B = self.branches()
        S = B.real > UNSTABLE_TOL
        out, solved = [], {}
        for i, j in zip(*np.nonzero(S[1:] != S[:-1])):
            up = bool(S[i + 1, j])
            s, level = _bracket(B[:, j].real, k, int(i), up)
            ends = (B[s, j], B[s + 1, j])
            same = next((key for key in solved.get(s, {})
                         if _same(ends, key) or _same(ends, tuple(np.conj(key)))), None)
            if same is None:
                gain, lam = self._root(k[s], k[s + 1], *ends, level)
                solved.setdefault(s, {})[ends] = (gain, lam)
            else:                                # its conjugate or a twin: the same crossing
                gain, lam = solved[s][same]
            out.append((gain, up, lam))
        return out

    def _root(self, ka: float, kb: float, la: complex, lb: complex,
              level: float) -> tuple[float, complex]:
        """Where the branch from ``la`` (at ``ka``) to ``lb`` (at ``kb``) has real part
        ``level`` (``brentq``; at each gain the eigenvalue nearest the branch's linear
        interpolation in log gain), and its eigenvalue there."""
        xa, h = math.log(ka), math.log(kb / ka)

        def follow(kk):
            pred = la + (math.log(kk) - xa) / h * (lb - la)
            ev = np.asarray(self.eig_fun(kk))
            return complex(ev[np.argmin(np.abs(ev - pred))])

        gain = brentq(lambda kk: follow(kk).real - level, ka, kb, xtol=1e-14 * kb, rtol=1e-13,
                      maxiter=200)
        return gain, follow(gain)


def _bracket(re: np.ndarray, k: np.ndarray, i: int, up: bool) -> tuple[int, float]:
    """The step s near step i where a branch's real parts ``re``, passing ``UNSTABLE_TOL``
    (upwards if ``up``) in step i, pass zero, and that level (0): the stable end of step i
    may lie in (0, UNSTABLE_TOL], so the search goes on past such nodes as long as they lie
    within ``_AXIS_RTOL`` in gain. A branch that does not reach zero that close: step i and
    ``UNSTABLE_TOL`` itself (a real part hovering near the axis: its crossing is where it
    passes the threshold)."""
    s = i
    while up and s > 0 and 0.0 < re[s] <= UNSTABLE_TOL and k[i + 1] / k[s - 1] - 1 <= _AXIS_RTOL:
        s -= 1
    while (not up and s < len(re) - 2 and 0.0 < re[s + 1] <= UNSTABLE_TOL
           and k[s + 2] / k[i] - 1 <= _AXIS_RTOL):
        s += 1
    if re[s] * re[s + 1] > 0:
        return i, UNSTABLE_TOL
    return s, 0.0


def _relabel(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """``sigma`` with ``new ~ old[sigma]`` (the same eigenvalues in other labels): the identity
    where they agree to ``_TWIN_RTOL`` (multiple eigenvalues keep their labels), the least
    distance assignment among the rest."""
    sigma = np.arange(len(new))
    rest = np.nonzero(np.abs(new - old) > _TWIN_RTOL * (1.0 + np.abs(new)))[0]
    if len(rest):
        sigma[rest] = rest[linear_sum_assignment(np.abs(new[rest, None] - old[None, rest]))[1]]
    return sigma


def _same(a: tuple, b: tuple) -> bool:
    """The same eigenvalue (to ``_TWIN_RTOL``) at both ends of a step."""
    return all(abs(x - y) <= _TWIN_RTOL * (1.0 + abs(x)) for x, y in zip(a, b))


def _excursion_steps(k: np.ndarray, B: np.ndarray) -> list[int]:
    """Steps to split where a branch's ``f = Re - UNSTABLE_TOL`` (``B[node, branch]``: the
    eigenvalues) may reach zero between samples without changing sign at them:
    :func:`_peak_steps` (extrema) and :func:`_collision_steps` (a complex pair turning into
    two real eigenvalues, or back)."""
    f = B.real - UNSTABLE_TOL
    return sorted(set(_peak_steps(np.log(k), f)) | set(_collision_steps(B, f)))


def _peak_steps(x: np.ndarray, f: np.ndarray) -> list[int]:
    """Around each interior node where ``f`` is a sampled maximum below zero (minimum above)
    and the parabola through it and its two neighbours (in ``x`` = log gain), widened by the
    larger of the two sampled differences, reaches zero: both steps, or of two unequal ones
    only the wider (more than twice)."""
    f0, f1, f2 = f[:-2], f[1:-1], f[2:]
    peak = (f1 < 0) & (f1 >= f0) & (f1 >= f2)
    dip = (f1 > 0) & (f1 <= f0) & (f1 <= f2)
    rows, cols = np.nonzero(peak | dip)
    if not len(rows):
        return []
    h0, h1 = x[rows + 1] - x[rows], x[rows + 2] - x[rows + 1]
    a, m, c = f0[rows, cols], f1[rows, cols], f2[rows, cols]
    s0, s1 = (m - a) / h0, (c - m) / h1
    curv = (s1 - s0) / (h0 + h1)                 # f(t) = m + slope t + curv t^2, t = x - x_mid
    slope = s0 + curv * h0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(curv != 0, -slope / (2 * curv), 0.0)
    t = np.clip(t, -h0, h1)
    vertex = m + slope * t + curv * t * t
    band = np.maximum(np.abs(a - m), np.abs(c - m))
    flag = np.where(peak[rows, cols], vertex + band > 0, vertex - band < 0)
    steps = set()
    for r, w0, w1 in zip(rows[flag], h0[flag], h1[flag]):
        if w0 <= 2 * w1:
            steps.add(int(r) + 1)
        if w1 <= 2 * w0:
            steps.add(int(r))
    return sorted(steps)


def _collision_steps(B: np.ndarray, f: np.ndarray) -> list[int]:
    """Steps at a collision of a complex pair on the real axis (it is a pair at one end of
    step i, two real eigenvalues at the other: steps i - 1, i, i + 1) where the pair's ``f``
    has one sign at both ends but could reach zero inside: there they are m +- sqrt(q),
    sqrt(q) at most half their larger separation as real eigenvalues at the two ends, so the
    bound is their extreme ``f`` plus that half (a real eigenvalue shooting towards the axis
    from the collision). Real: ``|Im| <= _TWIN_RTOL |lambda|`` (multiple real eigenvalues
    come out of the eigensolver as pairs that close)."""
    real = np.abs(B.imag) <= _TWIN_RTOL * (1.0 + np.abs(B))
    steps = set()
    for i in np.nonzero(real[1:].sum(axis=1) != real[:-1].sum(axis=1))[0]:
        for j in np.nonzero(real[i] != real[i + 1])[0]:
            c = i + 1 if real[i, j] else i                 # the complex end: find the partner
            p = int(np.argmin(np.abs(B[c] - np.conj(B[c, j]))))
            if p <= j and real[i, p] != real[i + 1, p]:
                continue                                   # the pair, seen from its partner
            for s in range(max(i - 1, 0), min(i + 2, len(B) - 1)):
                ff = f[s:s + 2, [j, p]]
                if not (np.all(ff < 0) or np.all(ff > 0)):
                    continue                               # a sign change: an event
                half = max((abs(B[n, j] - B[n, p]) / 2 for n in (s, s + 1) if real[n, j]),
                           default=0.0)
                if (ff.max() + half > 0) if ff.max() < 0 else (ff.min() - half < 0):
                    steps.add(s)
    return sorted(steps)


def _crossings(events: list, n0: int) -> list[Crossing]:
    """Crossings from branch events: the events of one gain, frequency and direction (to
    ``RESOLUTION_RTOL``, 1e-6 relative in frequency) are one crossing, counted once per
    eigenvalue; ``n0``: unstable eigenvalues at the bottom of the sweep."""
    groups = []
    for gain, up, lam in sorted(events, key=lambda e: (e[0], not e[1])):
        w = abs(lam.imag)
        g = next((g for g in reversed(groups[-8:]) if g[1] == up
                  and abs(gain - g[0]) <= RESOLUTION_RTOL * gain
                  and abs(w - g[2]) <= 1e-6 * (1.0 + w)), None)
        if g is None:
            groups.append([gain, up, w, 1])
        else:
            g[3] += 1
    out, n = [], n0
    for gain, up, w, mult in groups:
        after = n + mult if up else n - mult
        out.append(Crossing(float(gain), float(w), "destabilising" if up else "stabilising",
                            n, after))
        n = after
    return out


def _windows(crossings: list[Crossing], n0: int) -> list[tuple]:
    """The stable windows ``(k_lo, k_hi)`` between the crossings (``n0``: unstable eigenvalues
    at the bottom of the sweep)."""
    windows, start = [], (0.0 if n0 == 0 else None)
    for c in crossings:
        if c.n_before > 0 and c.n_after == 0:
            start = c.gain
        elif c.n_before == 0 and c.n_after > 0 and start is not None:
            windows.append((start, c.gain))
            start = None
    if start is not None and (crossings[-1].n_after if crossings else n0) == 0:
        windows.append((start, math.inf))
    return windows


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


