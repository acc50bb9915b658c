"""The named run-time inputs of every CasADi function of the model.

What changes from run to run (speed, step, gains, the aero switch, the Newton tolerance)
is an *input* of the compiled functions, not a constant, so one build serves every speed
and every gain. :class:`RunInputs` names them; it is converted to the CasADi vector ``p``
in one place (:meth:`RunInputs.vector`) and read back by name (:meth:`RunInputs.of`, which
works on numbers and on CasADi symbols alike). Nothing else indexes ``p``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["RunInputs", "FIELDS", "SIZE"]


@dataclass(frozen=True)
class RunInputs:
    """Run-time inputs; each field is a float (or a CasADi scalar inside a function)."""

    speed_m_s: Any = 0.0      #: vehicle speed v, m/s
    dt_s: Any = 1e-3          #: time step of the collocation, s
    kp: Any = 0.0             #: proportional gain on the flux error, V m/A (eq 7)
    ki: Any = 0.0             #: integral gain on the flux error, V m/(A s) (eq 7)
    gap_gain: Any = 0.0       #: flux reference per metre of gap error g_h, A/m per m
    gap_rate_gain: Any = 0.0  #: flux reference per m/s of gap rate g_d, A s/m per m
    aero_on: Any = 0.0        #: 1: aerodynamic loads applied, 0: not
    tol: Any = 1e-6           #: Newton tolerance on the RMS scaled residual (fraction of G0)
    kd: Any = 0.0             #: derivative gain on the flux error, V m s/A
    #: 1: girder modes pre-warped to Newmark's discrete frequency (plant.period_match_factors)
    period_match: Any = 0.0

    @classmethod
    def of(cls, p) -> "RunInputs":
        """Read a vector ``p`` (numpy, list, CasADi SX/MX/DM) by name."""
        return cls(*(p[i] for i in range(SIZE)))

    def vector(self):
        """The vector ``p`` the CasADi functions take: numpy for numbers, a CasADi column
        (``vertcat``) when any field is symbolic."""
        vals = [getattr(self, f) for f in FIELDS]
        if all(isinstance(v, (int, float, np.floating, np.integer)) for v in vals):
            return np.array(vals, dtype=float)
        import casadi as ca

        return ca.vertcat(*vals)

    def replace(self, **changes) -> "RunInputs":
        return dataclasses.replace(self, **changes)

    def open_loop(self) -> "RunInputs":
        """The same inputs with the controller's PI(D) removed (Kp = Ki = Kd = 0): the
        command is then ``V0 + u`` (the loop open at ``u``)."""
        return self.replace(kp=0.0, ki=0.0, kd=0.0)

    @property
    def speed_kmh(self):
        return self.speed_m_s * 3.6

    @property
    def aero(self) -> bool:
        return bool(self.aero_on)


FIELDS = tuple(f.name for f in dataclasses.fields(RunInputs))
SIZE = len(FIELDS)
