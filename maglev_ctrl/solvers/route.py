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

    def forcing(self, t: np.ndarray, first_span: np.ndarray, n_spans: int) -> dict:
        """Mode shapes at the magnets for spans ``first_span + 0..n_spans-1`` and the rail.

        Returns Phi, dPhi of shape (len(t), K, n_spans * n_modes) and r, rdot of shape
        (len(t), K). Rigid spans (approach, departure, ``guideway.model = 'rigid'``) get zeros.
        """
        m = self.model
        g = m.params.guideway
        L, nm, K = g.span_length_m, g.modes_per_span, m.layout.n_magnets
        x = self.magnet_positions(t)                                  # (K, T)
        spans = first_span[None, :] + np.arange(n_spans)[:, None]     # (S, T)
        xi = x[None, :, :] - spans[:, None, :] * L                    # (S, K, T)
        phi, dphi = m.mode_shapes(xi.reshape(1, -1))       # evaluated column by column
        phi = np.asarray(phi).reshape(nm, n_spans, K, len(t))
        dphi = np.asarray(dphi).reshape(nm, n_spans, K, len(t))
        flexible = (spans >= 0) & (spans < g.n_spans) & (g.model == "modal")   # (S, T)
        phi = phi * flexible[None, :, None, :]
        dphi = dphi * flexible[None, :, None, :]
        # -> (T, K, S*nm) with the mode index fastest inside each span block
        Phi = np.transpose(phi, (3, 2, 1, 0)).reshape(len(t), K, n_spans * nm)
        dPhi = np.transpose(dphi, (3, 2, 1, 0)).reshape(len(t), K, n_spans * nm)
        r, drdx = m.rail_irregularity_fast(x)
        return dict(Phi=Phi, dPhi=dPhi, r=r.T, rdot=(self.speed_m_s * drdx).T)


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

