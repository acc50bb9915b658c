"""Sizes and names of the model's state vectors (no CasADi: the parameter checks and the
resource estimates size a model with it before, or instead of, building one)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Layout", "VEHICLE_DOFS"]

#: the vehicle's second-order DOFs: frame heave and pitch, body heave and pitch
VEHICLE_DOFS = ("u_b", "theta_b", "u_v", "theta_v")


@dataclass(frozen=True)
class Layout:
    """Sizes and index ranges of the model's state vectors."""

    n_magnets: int
    n_modes: int
    n_window: int
    pade_order: int
    derivative: bool = False

    @property
    def n_girder(self) -> int:
        return self.n_window * self.n_modes

    @property
    def n_second(self) -> int:
        return 4 + self.n_girder

    @property
    def n_delay(self) -> int:
        return self.n_magnets * self.pade_order

    @property
    def n_deriv(self) -> int:
        return self.n_magnets if self.derivative else 0

    @property
    def n_first(self) -> int:
        return 2 * self.n_magnets + self.n_deriv + self.n_delay

    def first_order_names(self) -> list[str]:
        """Names of ``y``: fluxes, flux-error integrals, derivative filters, delay states."""
        K = self.n_magnets
        return ([f"gamma_{k + 1}" for k in range(K)] + [f"z_{k + 1}" for k in range(K)]
                + [f"xfilt_{k + 1}" for k in range(self.n_deriv)]
                + [f"xdelay_{k + 1}_{j + 1}" for k in range(K) for j in range(self.pade_order)])

    def second_order_names(self) -> list[str]:
        """Names of ``q``: vehicle DOFs, then window span j (0-based offset), mode n."""
        return list(VEHICLE_DOFS) + [f"q_w{j}_{n + 1}" for j in range(self.n_window)
                                     for n in range(self.n_modes)]

    @classmethod
    def of(cls, params) -> "Layout":
        """The layout of the model of ``params`` (without building it): the window is the
        spans under the magnets at any time, ``floor((K-1) d / L) + 2``; delay states only
        with a loop delay, derivative filters only with Kd > 0."""
        offsets = params.magnet_offsets_m
        n_window = math.floor((max(offsets) - min(offsets)) / params.guideway.span_length_m) + 2
        c = params.controller
        return cls(params.vehicle.n_magnets, params.guideway.modes_per_span, int(n_window),
                   c.pade_order if c.loop_delay_s > 0 else 0, c.kd > 0)

