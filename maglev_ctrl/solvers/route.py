"""Where the magnets are along the guideway, and the closed-form free vibration of a span.

x = 0 is the left support of span 1; the front magnet starts ``simulation.approach_m``
before it. :class:`Route` gives the magnet positions, the window of spans under the vehicle,
and the per-step forcing every integrator needs (mode shapes at the magnets, the rail
irregularity under them). :func:`free_vibration` evolves a span the vehicle has left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..physics.model import Model

__all__ = ["Route", "free_vibration", "mode_shapes_at"]


@dataclass(frozen=True)
class Route:
    """Where the magnets are: positions along the guideway as functions of time.

    x = 0 is the left support of span 1; the front magnet starts ``approach_m`` before it;
    the run ends when the rear magnet is ``departure_m`` past the last span.
    """

    model: Model
    speed_m_s: float
    dt: float

    @property
    def x_mid0(self) -> float:
        """Frame midpoint at t = 0, m."""
        return self.model.x_front_start - float(self.model.offsets.max())

    @property
    def x_end_rear(self) -> float:
        g = self.model.params.guideway
        return g.n_spans * g.span_length_m + self.model.params.simulation.departure_m

    @property
    def n_steps(self) -> int:
        dist = self.x_end_rear - (self.x_mid0 + float(self.model.offsets.min()))
        return int(math.ceil(dist / (self.speed_m_s * self.dt) - 1e-9))

    def magnet_positions(self, t: np.ndarray) -> np.ndarray:
        """x_k(t), shape (K, len(t)), m."""
        return self.x_mid0 + self.speed_m_s * np.asarray(t)[None, :] + self.model.offsets[:, None]

    def rear_span(self, t: np.ndarray) -> np.ndarray:
        """Index (0-based, may be < 0 or >= N) of the span under the rear magnet."""
        L = self.model.params.guideway.span_length_m
        return np.floor(self.magnet_positions(t).min(axis=0) / L + 1e-12).astype(int)

    def forcing(self, t: np.ndarray, first_span, n_spans: int) -> np.ndarray:
        """The Newmark step's forcing rows ``f = [vec Phi, vec dPhi, r, rdot]`` of the steps
        at times ``t`` (s), for the window of spans ``first_span + 0..n_spans-1`` (0-based;
        one int, or one per step): shape (len(t), 2 S nm K + 2 K), C-ordered (each step's
        row contiguous). ``Phi[k, j]``: mode shape ``j`` of the window (span ``j // nm``, mode
        ``j % nm + 1``) at magnet ``k``, stored with the magnet fastest (``f[j K + k]``);
        ``dPhi`` its slope (1/m); ``r``, ``rdot``: the rail irregularity under each magnet
        (m) and its rate ``v dr/dx`` (m/s). Rigid spans (approach, departure,
        ``guideway.model = 'rigid'``) and magnets off a span get zeros.
        """
        m = self.model
        g = m.params.guideway
        L, nm, K, S, T = g.span_length_m, g.modes_per_span, m.layout.n_magnets, n_spans, len(t)
        x = self.magnet_positions(t)                                     # (K, T)
        spans = np.broadcast_to(first_span, (T,))[:, None] + np.arange(S)[None, :]   # (T, S)
        xi = x.T[:, None, :] - spans[:, :, None] * L                      # (T, S, K)
        flexible = (spans >= 0) & (spans < g.n_spans) & (g.model == "modal")   # (T, S)
        phi, dphi = mode_shapes_at(m, xi.ravel())                        # (T S K, nm) each
        a = S * nm * K
        out = np.empty((T, 2 * a + 2 * K))
        # (T, S, K, nm) -> (T, S, nm, K): the mode index outside the magnet index in a span
        for cols, f in ((slice(0, a), phi), (slice(a, 2 * a), dphi)):
            f = f.reshape(T, S, K, nm) * flexible[:, :, None, None]
            out[:, cols] = f.transpose(0, 1, 3, 2).reshape(T, a)
        r, drdx = m.rail_irregularity_fast(x.T)                          # (T, K) each
        out[:, 2 * a:2 * a + K] = r
        np.multiply(self.speed_m_s, drdx, out=out[:, 2 * a + K:])
        return out


#: points per call of the compiled, mapped mode shapes (:func:`mode_shapes_at`)
SHAPE_BLOCK = 4096


def mode_shapes_at(model: Model, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``model.mode_shapes`` at the local coordinates ``xi`` (1-D, m): ``(phi, dphi_dx)``,
    each of shape (len(xi), n_modes).

    The model's Function mapped over :data:`SHAPE_BLOCK` points, compiled
    (:func:`~maglev_ctrl.solvers.codegen.compiled`) and evaluated on numpy memory
    (``Function.buffer``): the same numbers as calling ``model.mode_shapes`` on the row
    ``xi``, without CasADi's conversion of large matrices (which cost as much as a step)."""
    from .codegen import compiled

    buf, run = model.cached("mode_shapes_block_buffer",
                            lambda: compiled(model.mode_shapes.map(SHAPE_BLOCK)).buffer())
    nm = model.mode_shapes.size1_out(0)
    n = len(xi)
    blocks = -(-n // SHAPE_BLOCK)
    pad = np.zeros(blocks * SHAPE_BLOCK)
    pad[:n] = xi
    phi, dphi = np.empty((blocks * SHAPE_BLOCK, nm)), np.empty((blocks * SHAPE_BLOCK, nm))
    for b in range(blocks):
        sl = slice(b * SHAPE_BLOCK, (b + 1) * SHAPE_BLOCK)
        buf.set_arg(0, memoryview(pad[sl]))
        buf.set_res(0, memoryview(phi[sl]))
        buf.set_res(1, memoryview(dphi[sl]))
        run()
        if buf.ret() != 0:
            raise RuntimeError(f"mode_shapes: evaluation failed ({buf.ret()})")
    return phi[:n], dphi[:n]


def free_vibration(q0, v0, tau, m, c, k):
    """Free vibration of ``m q'' + c q' + k q = 0`` from (q0, v0) at tau = 0, closed form.

    Arrays broadcast: ``q0, v0, c, k`` of shape (modes,), ``tau`` (T, 1) >= 0.
    Returns (q, v, a), each (T, modes). Under- and over-damped (not critically damped).
    """
    disc = np.sqrt((c / (2 * m)) ** 2 - k / m + 0j)
    l1, l2 = -c / (2 * m) + disc, -c / (2 * m) - disc
    c1 = (v0 - l2 * q0) / (l1 - l2)
    c2 = q0 - c1
    e1, e2 = np.exp(l1 * tau), np.exp(l2 * tau)
    q = c1 * e1 + c2 * e2
    v = c1 * l1 * e1 + c2 * l2 * e2
    a = c1 * l1 ** 2 * e1 + c2 * l2 ** 2 * e2
    return q.real, v.real, a.real

