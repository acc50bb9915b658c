"""The hard constraints of the robust design as the optimiser sees them: smooth-per-piece
surrogates at every envelope point, with their gradients (docs/design.md, s.1).

For gains ``g = ref exp(theta)`` (:data:`~maglev_ctrl.design.envelope.GAIN_KEYS`), at each
envelope point, rows ``c >= 0`` when met, each scaled to order 1:

* ``max_real_eig``: ``b - max Re`` over the vehicle-coupled closed-loop modes, gradient
  ``dlambda = (V^-1 dA V)_jj``;
* ``ms``: ``(b - max_w sigma_max(S)) / b``, ``S = (I + L)^-1``;
* ``disk_margin`` (loop at a time): ``(1 / alpha - max_w max_k |S_kk - 1/2|) alpha``;
* ``disk_margin_multi``: ``(1 / alpha - max_w sigma_max(S - I/2)) alpha`` -- the unscaled
  ``sigma_max`` bounds ``mu`` above, so the row is sufficient for the exact (D-scaled) check;
* ``delay``: ``1 - max_w sigma_max(T) 2 sin(min(w tau, pi) / 2)``, ``T = I - S``: small-gain
  condition for an extra common delay up to ``tau`` (sufficient).

**Peaks between grid points.** Each ``max_w`` is taken on the design grid and, when the grid's
peak is above :data:`REFINE_FROM` of its bound, *refined*: the largest local maxima of the grid
are each maximised in ``log w`` between their grid neighbours
(:func:`~maglev_ctrl.design.disk.refine_peak`: 9 points, then Brent to 1e-9), the frequency
responses evaluated at the new frequencies from the point's eigendecomposition
(:class:`~maglev_ctrl.design.envelope.Responses`). The row is the refined peak, so the
optimiser holds the true maximum, not the grid's; its gradient is the partial derivative at the
peak frequency (envelope theorem: ``d/dtheta max_w f = df/dtheta`` at ``w*``). Every row is held
:data:`ROW_MARGIN` inside its bound.

**Active set.** :meth:`Constraints.evaluate` takes the points to include; the optimiser
(:func:`~maglev_ctrl.design.robust.optimise`) works on the points near their bounds and
adds any other point the full check finds violated (docs/design.md, s.1).
"""

from __future__ import annotations

import math

import numpy as np

from .disk import refine_peak
from .envelope import (
    CONSTRAINT_BOUNDS,
    GAIN_KEYS,
    DesignPlant,
    Responses,
    closed_loop_matrix,
    design_grid,
    gains_of,
    loop_gain,
)
from .modes import UNCOUPLED_SHARE

__all__ = [
    "POINT_ROWS",
    "ROW_MARGIN",
    "STEADY_GAP_OFFSET_M",
    "Constraints",
    "peak_measures",
]

#: the rows of one envelope point, in this order
POINT_ROWS = ("max_real_eig", "ms", "disk_margin", "disk_margin_multi", "delay")
#: the optimiser holds every row at least this far inside its bound (scaled units: 1e-4 of
#: the bound), so that the exact check about the final trim, which moves a little between
#: the passes, still finds every constraint met; the bounds themselves are never changed
ROW_MARGIN = 1e-4
#: a peak is refined between the grid points when the grid's peak is above this fraction of
#: its bound (a grid peak was found up to 4 % below the true one; the exact check refines all)
REFINE_FROM = 0.85
#: a design requirement added to the hard constraints: the largest steady gap offset under
#: the aerodynamic load of the design speeds (no integral action on the gap), m. 10 mm = h0/3:
#: the gap settles at 20 mm at 700 km/h (the Z-N run's smallest gap there is 17.8 mm)
STEADY_GAP_OFFSET_M = 0.010


def peak_measures(S: np.ndarray, omega: np.ndarray, tau: float,
                  which=(0, 1, 2, 3)) -> np.ndarray:
    """``(len(w), len(which))`` of the measures ``0``: ``sigma_max(S)``, ``1``:
    ``max_k |S_kk - 1/2|``, ``2``: ``sigma_max(S - I/2)``, ``3``:
    ``2 sin(min(w tau, pi)/2) sigma_max(I - S)`` at each frequency (``S``: (w, K, K))."""
    eye = np.eye(S.shape[-1])[None]

    def one(j):
        if j == 1:
            return np.max(np.abs(np.diagonal(S, axis1=1, axis2=2) - 0.5), axis=1)
        M = {0: S, 2: S - 0.5 * eye, 3: eye - S}[j]
        if len(M) > 16:                  # batched: the Hermitian eigenvalues are cheaper
            s = np.sqrt(np.maximum(np.linalg.eigvalsh(np.conj(np.swapaxes(M, 1, 2)) @ M)[:, -1],
                                   0.0))
        else:
            s = np.linalg.svd(M, compute_uv=False)[:, 0]
        return s * 2 * np.sin(np.minimum(omega * tau, math.pi) / 2) if j == 3 else s

    return np.stack([one(j) for j in which], axis=1)


class Constraints:
    """The surrogate rows of every envelope point ``dps`` (module docstring) for theta =
    ``log(gains / ref)``; first row: the steady gap offset requirement. ``n``: log-grid
    points of the design grid (plus each point's lightly damped pole frequencies);
    ``bounds``: overrides of :data:`~maglev_ctrl.design.envelope.CONSTRAINT_BOUNDS` and
    ``steady_gap_offset_m``; ``offset_plants``: more operating points (the objective's
    speeds) over which the steady gap offset is taken."""

    def __init__(self, dps: list[DesignPlant], ref: dict, *, n: int = 200,
                 bounds: dict | None = None, offset_plants=()):
        self.dps, self.ref = dps, gains_of(ref)
        self.bounds = {**CONSTRAINT_BOUNDS, "steady_gap_offset_m": STEADY_GAP_OFFSET_M,
                       **(bounds or {})}
        self.omegas = [design_grid([dp], n=n) for dp in dps]
        self.fast = [Responses(dp) for dp in dps]
        self.resp = [f(w) for f, w in zip(self.fast, self.omegas, strict=True)]
        self.tau = dps[0].delay_s * self.bounds["delay_margin_factor"]
        self._cache: dict = {}
        # steady gap offset under the aerodynamic load: (gamma_k - gamma0) / g_h, with the
        # flux change fixed by the force balance (independent of the gains: the force is the
        # flux's alone)
        self.flux_offset = max(float(np.max(np.abs(dp.trim.h - dp.h0))) * dp.gains["gap_gain"]
                               for dp in [*dps, *offset_plants])
        self.gap_offset_max = self.bounds["steady_gap_offset_m"]

    @property
    def n_points(self) -> int:
        return len(self.dps)

    def names(self, points=None) -> list[str]:
        pts = range(self.n_points) if points is None else points
        return ["steady_gap_offset"] + [f"{name} at {self.dps[i].label}" for i in pts
                                         for name in POINT_ROWS]

    def steady_gap_offset(self, g: dict) -> float:
        """The largest steady gap offset under the aerodynamic load (m) with ``g``."""
        return self.flux_offset / g["gap_gain"]

    def gains(self, theta) -> dict:
        return {k: float(self.ref[k] * math.exp(t)) for k, t in zip(GAIN_KEYS, theta, strict=True)}

    def evaluate(self, theta, points=None) -> tuple[np.ndarray, np.ndarray]:
        """``(c, dc/dtheta)``: the steady-offset row, then :data:`POINT_ROWS` of each point of
        ``points`` (indices into ``dps``; default all). Per-point rows are cached per theta."""
        theta = np.asarray(theta, float)
        key = theta.tobytes()
        if key not in self._cache:
            self._cache = {key: {}}
        memo = self._cache[key]
        g = self.gains(theta)
        off = self.steady_gap_offset(g) / self.gap_offset_max
        rows, jac = [1.0 - off - ROW_MARGIN], [np.array([0.0, 0.0, off, 0.0])]
        for i in (range(self.n_points) if points is None else points):
            if i not in memo:
                memo[i] = self._point(i, g)
            rows += memo[i][0]
            jac += memo[i][1]
        return np.array(rows), np.array(jac)

    def point_slack(self, theta) -> np.ndarray:
        """The smallest row of each point (>= 0: the point's constraints hold)."""
        c, _ = self.evaluate(theta)
        return c[1:].reshape(self.n_points, len(POINT_ROWS)).min(axis=1)

    def _point(self, i: int, g: dict):
        dp, resp, w, fast = self.dps[i], self.resp[i], self.omegas[i], self.fast[i]
        b = self.bounds
        mre, dmre = _eig_constraint(dp, g)
        rows, jac = [b["max_real_eig"] - mre - ROW_MARGIN], [-dmre]
        S = np.linalg.inv(np.eye(dp.K)[None] + loop_gain(resp, w, g))
        vals = peak_measures(S, w, self.tau)
        scale = ((1.0 / b["ms"], b["ms"]), (b["disk_margin"], 1 / b["disk_margin"]),
                 (b["disk_margin_multi"], 1 / b["disk_margin_multi"]), (1.0, 1.0))
        for j, (s, bound) in enumerate(scale):
            def fun(x, j=j):
                Sx = np.linalg.inv(np.eye(dp.K)[None] + loop_gain(fast(x), x, g))
                return peak_measures(Sx, x, self.tau, (j,))[:, 0]

            if np.max(vals[:, j]) >= REFINE_FROM * bound:
                wj, vj = refine_peak(fun, w, vals[:, j])
            else:                            # far inside its bound: the grid's peak
                wj, vj = float(w[np.argmax(vals[:, j])]), float(np.max(vals[:, j]))
            rows.append((bound - vj) * s - ROW_MARGIN)
            jac.append(-s * self._peak_gradient(j, fast, wj, g))
        return rows, jac

    def _peak_gradient(self, j: int, fast: Responses, w: float, g: dict) -> np.ndarray:
        """d(measure j at the fixed frequency w)/dtheta: ``dS = -S dL S`` with ``dL`` the loop
        gain's derivative in each log gain, through the top singular pair (or the diagonal
        entry of the loop-at-a-time measure)."""
        P0, Ph, Pdh = (r[0] for r in fast(w))
        K = P0.shape[0]
        c = g["kp"] + g["ki"] / (1j * w)
        Pe = P0 + g["gap_gain"] * Ph + g["gap_rate_gain"] * Pdh
        S = np.linalg.inv(np.eye(K) + (-c * Pe))
        dL = [-g["kp"] * Pe, -(g["ki"] / (1j * w)) * Pe, -g["gap_gain"] * c * Ph,
              -g["gap_rate_gain"] * c * Pdh]
        dS = [-S @ d @ S for d in dL]
        if j == 1:                                   # max_k |S_kk - 1/2|
            k = int(np.argmax(np.abs(np.diag(S) - 0.5)))
            z = S[k, k] - 0.5
            return np.array([np.real(np.conj(z) / abs(z) * d[k, k]) for d in dS])
        M, sign, weight = {0: (S, 1.0, 1.0), 2: (S - 0.5 * np.eye(K), 1.0, 1.0),
                           3: (np.eye(K) - S, -1.0,
                               2 * math.sin(min(w * self.tau, math.pi) / 2))}[j]
        U, _, Vh = np.linalg.svd(M)
        u, v = U[:, 0], Vh[0].conj()
        return np.array([sign * weight * np.real(u.conj() @ d @ v) for d in dS])


def _eig_constraint(dp: DesignPlant, g: dict) -> tuple[float, np.ndarray]:
    """(largest real part over the vehicle-coupled closed-loop modes, its gradient in the log
    gains), from ``dlambda = (V^-1 dA V)_jj``."""
    Acl = closed_loop_matrix(dp, g)
    ev, V = np.linalg.eig(Acl)
    mask = np.r_[dp.girder, np.zeros(dp.K, bool)]
    share = np.linalg.norm(V[~mask], axis=0) / np.linalg.norm(V, axis=0)
    cand = np.nonzero(share >= UNCOUPLED_SHARE)[0]
    j = int(cand[np.argmax(ev[cand].real)])
    w = np.linalg.solve(V.T, np.eye(len(ev))[:, j])     # row j of V^-1
    n = dp.A.shape[0]
    wx, wz, vx, vz = w[:n], w[n:], V[:n, j], V[n:, j]
    wB = wx @ dp.B
    kp = g["kp"]
    d = [kp * wB @ (dp.Ce(g) @ vx), g["ki"] * wB @ vz,
         g["gap_gain"] * (kp * wB + wz) @ (dp.Ch @ vx),
         g["gap_rate_gain"] * (kp * wB + wz) @ (dp.Cdh @ vx)]
    return float(ev[j].real), np.real(np.array(d))
