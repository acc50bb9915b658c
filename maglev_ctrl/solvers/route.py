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

__all__ = ["Route", "free_vibration"]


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

    def forcing(self, t: np.ndarray, first_span, n_spans: int, scratch: dict | None = None
                ) -> np.ndarray:
        """The Newmark step's forcing rows ``f = [vec Phi, vec dPhi, r, rdot]`` of the steps
        at times ``t`` (s), for the window of spans ``first_span + 0..n_spans-1`` (0-based;
        one int, or one per step): shape (len(t), 2 S nm K + 2 K), C-ordered (each step's
        row contiguous). ``Phi[k, j]``: mode shape ``j`` of the window (span ``j // nm``, mode
        ``j % nm + 1``) at magnet ``k``, stored with the magnet fastest (``f[j K + k]``);
        ``dPhi`` its slope (1/m); ``r``, ``rdot``: the rail irregularity under each magnet
        (m) and its rate ``v dr/dx`` (m/s). Rigid spans (approach, departure,
        ``guideway.model = 'rigid'``) and magnets off a span get zeros.

        The mode-shape rows come from the compiled
        :func:`~maglev_ctrl.physics.model.window_shape_function`, :data:`SHAPE_BLOCK` steps
        a call, written straight into the result (``Function.buffer``); the rail rows from
        the model's tabulated profile. ``scratch``: a dict whose arrays a later call may
        reuse (the result is then a view of them, valid until that call); a run's blocks
        reuse one (memory the step has not evicted from the caches; 1.0 -> 0.86 us/step at
        400 km/h, 0.5 ms).
        """
        m = self.model
        K, T = m.layout.n_magnets, len(t)
        buf, run, nf = m.cached(("window_shapes_buffer", n_spans),
                                lambda: _window_shapes_buffer(m, n_spans))
        blocks = -(-T // SHAPE_BLOCK)
        rows = blocks * SHAPE_BLOCK
        if scratch is None or scratch.get("u", np.empty((0, 2))).shape[0] < rows:
            u, out = np.zeros((rows, 2)), np.empty((rows, nf))
            if scratch is not None:
                scratch.update(u=u, out=out)
        else:
            u, out = scratch["u"], scratch["out"]
        x_mid = np.add(self.x_mid0, self.speed_m_s * np.asarray(t), out=u[:T, 0])
        u[:T, 1] = first_span
        for b in range(blocks):
            sl = slice(b * SHAPE_BLOCK, (b + 1) * SHAPE_BLOCK)
            buf.set_arg(0, memoryview(u[sl]))
            buf.set_res(0, memoryview(out[sl]))
            run()
            if buf.ret() != 0:
                raise RuntimeError(f"window_shapes: evaluation failed ({buf.ret()})")
        out = out[:T]
        x = x_mid[:, None] + m.offsets[None, :]                          # (T, K)
        r, drdx = m.rail_irregularity_fast(x)                            # (T, K) each
        out[:, nf - 2 * K:nf - K] = r
        np.multiply(self.speed_m_s, drdx, out=out[:, nf - K:])
        return out


#: steps per call of the compiled, mapped window mode shapes (:meth:`Route.forcing`)
SHAPE_BLOCK = 128


def _window_shapes_buffer(model: Model, n_spans: int):
    """``(buffer, run, rows)`` of the model's :func:`~maglev_ctrl.physics.model.
    window_shape_function` for a window of ``n_spans`` spans, mapped over
    :data:`SHAPE_BLOCK` steps and compiled (:func:`~maglev_ctrl.solvers.codegen.compiled`)."""
    from ..physics.model import window_shape_function
    from .codegen import compiled

    g = model.params.guideway
    fun = window_shape_function(g.span_length_m, g.modes_per_span, model.offsets, n_spans,
                                g.n_spans, g.model == "modal")
    buf, run = compiled(fun.map(SHAPE_BLOCK)).buffer()
    return buf, run, fun.size1_out(0)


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

