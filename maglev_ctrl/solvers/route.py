"""Where the magnets are along the guideway, and the closed-form free vibration of a span.

x = 0 is the left support of span 1; the front magnet starts ``simulation.approach_m``
before it. :class:`Route` gives the magnet positions, the window of spans under the vehicle,
the Newmark step's per-step inputs (the frame position, the window span, the rail
irregularity under the magnets; the step computes the mode shapes itself) and the whole
forcing those make. :func:`free_vibration` evolves a span the vehicle has left.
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

    def step_inputs(self, t: np.ndarray, first_span, scratch: dict | None = None
                    ) -> np.ndarray:
        """The Newmark step's input rows ``u = [x_mid, s, r, rdot]`` of the steps at times
        ``t`` (s), shape (len(t), 2 + 2 K), C-ordered: the frame midpoint (m), the window's
        first span (0-based; one int, or one per step), the rail irregularity under each
        magnet (m, the model's tabulated profile) and its rate ``v dr/dx`` (m/s). The step
        computes its mode shapes from them (:func:`~maglev_ctrl.solvers.newmark.
        model_forcing`; :meth:`forcing` gives the whole forcing). ``scratch``: a dict whose
        array a later call reuses (the result is then a view of it, valid until that call);
        a run's blocks share one."""
        m = self.model
        K, T = m.layout.n_magnets, len(t)
        if scratch is None or scratch.get("u", np.empty((0, 0))).shape[0] < T:
            u = np.empty((T, 2 + 2 * K))
            if scratch is not None:
                scratch["u"] = u
        else:
            u = scratch["u"]
        u = u[:T]
        x_mid = np.add(self.x_mid0, self.speed_m_s * np.asarray(t), out=u[:, 0])
        u[:, 1] = first_span
        r, drdx = m.rail_irregularity_fast(x_mid[:, None] + m.offsets[None, :])   # (T, K)
        u[:, 2:2 + K] = r
        np.multiply(self.speed_m_s, drdx, out=u[:, 2 + K:])
        return u

    def forcing(self, t: np.ndarray, first_span, n_spans: int) -> np.ndarray:
        """The forcing rows ``f = [vec Phi, vec dPhi, r, rdot]`` of :func:`~maglev_ctrl.
        solvers.newmark.model_rhs` at times ``t`` (s), for the window of spans ``first_span
        + 0..n_spans-1`` (0-based; one int, or one per step): shape (len(t), 2 S nm K + 2 K),
        C-ordered. ``Phi[k, j]``: mode shape ``j`` of the window (span ``j // nm``, mode
        ``j % nm + 1``) at magnet ``k``, stored with the magnet fastest (``f[j K + k]``);
        ``dPhi`` its slope (1/m); ``r``, ``rdot`` as in :meth:`step_inputs`. Rigid spans
        (approach, departure, ``guideway.model = 'rigid'``) and magnets off a span get
        zeros. What the Newmark step computes inside from :meth:`step_inputs`, by the same
        compiled :func:`~maglev_ctrl.solvers.newmark.model_forcing`, :data:`SHAPE_BLOCK`
        steps a call.
        """
        u = self.step_inputs(t, first_span)
        buf, run, nf = self.model.cached(("forcing_buffer", n_spans),
                                         lambda: _forcing_buffer(self.model, n_spans))
        T = len(t)
        blocks = -(-T // SHAPE_BLOCK)
        padded = np.zeros((blocks * SHAPE_BLOCK, u.shape[1]))
        padded[:T] = u
        out = np.empty((blocks * SHAPE_BLOCK, nf))
        for b in range(blocks):
            sl = slice(b * SHAPE_BLOCK, (b + 1) * SHAPE_BLOCK)
            buf.set_arg(0, memoryview(padded[sl]))
            buf.set_res(0, memoryview(out[sl]))
            run()
            if buf.ret() != 0:
                raise RuntimeError(f"vehicle_forcing: evaluation failed ({buf.ret()})")
        return out[:T]


#: steps per call of the compiled, mapped forcing (:meth:`Route.forcing`)
SHAPE_BLOCK = 128


def _forcing_buffer(model: Model, n_spans: int):
    """``(buffer, run, rows)`` of the model's :func:`~maglev_ctrl.solvers.newmark.
    model_forcing` for a window of ``n_spans`` spans, mapped over :data:`SHAPE_BLOCK` steps
    and compiled (:func:`~maglev_ctrl.solvers.codegen.compiled`)."""
    from .codegen import compiled
    from .newmark import model_forcing

    fun = model_forcing(model, n_spans)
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

