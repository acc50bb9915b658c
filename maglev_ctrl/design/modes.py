"""The closed loop's modes: eigenvalues, eigenvectors, which DOF dominates each, and which
are girder modes of a span no magnet is on (uncoupled from the vehicle).

Used by the tuning sheet's over-girder check and by the stability study to say *which*
mode goes unstable, at what frequency and damping, and to keep the decay of an uncoupled
girder (-c / 2m under the paper's damping) from masking the vehicle-coupled modes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .linearise import LinearPlant
from .loop import Loop, close_loop

__all__ = ["DOF_LABELS", "UNCOUPLED_SHARE", "ClosedLoopModes", "closed_loop_modes", "dominant_dof",
           "ModeDescription", "describe_mode"]

#: a mode whose eigenvector has less than this share outside the girder states is uncoupled
UNCOUPLED_SHARE = 1e-8
#: the vehicle DOFs by state name
DOF_LABELS = {"u_b": "levitation-frame heave", "theta_b": "levitation-frame pitch",
              "u_v": "car-body heave", "theta_v": "car-body pitch"}


@dataclass(frozen=True)
class ClosedLoopModes:
    """Eigenvalues (1/s), eigenvectors (columns), ``uncoupled[j]``: mode j is a girder mode
    with (numerically) no vehicle, flux or controller motion; ``names``: the closed loop's
    state names (plant, then controller)."""

    eigenvalues: np.ndarray
    vectors: np.ndarray
    uncoupled: np.ndarray
    names: list

    @property
    def coupled_max_real(self) -> float:
        """The largest real part over the modes coupled to the vehicle (1/s)."""
        ev = self.eigenvalues[~self.uncoupled]
        return float(ev.real.max()) if ev.size else -math.inf

    @property
    def worst_coupled(self) -> int:
        """Index of the coupled mode with the largest real part."""
        idx = np.nonzero(~self.uncoupled)[0]
        return int(idx[np.argmax(self.eigenvalues[idx].real)])


def closed_loop_modes(pl: LinearPlant, g: dict, tf: float, loop: Loop | None = None) -> ClosedLoopModes:
    """The modes of ``pl`` closed with the PI(D) gains ``g`` (kp, ki, kd; ``tf``: the
    derivative filter time constant, s) on ``loop`` (default: every magnet)."""
    loop = loop or Loop()
    ctrl = loop.controller_matrices(pl.K, g["kp"], g["ki"], g["kd"], tf)
    A = close_loop(pl, ctrl)
    names = list(pl.state_names) + [f"controller_{j + 1}" for j in range(A.shape[0] - pl.A.shape[0])]
    ev, vec = np.linalg.eig(A)
    girder = np.array([n.startswith(("q_w", "dq_w")) for n in names])
    outside = np.linalg.norm(vec[~girder], axis=0) / np.linalg.norm(vec, axis=0)
    return ClosedLoopModes(ev, vec, outside < UNCOUPLED_SHARE, names)


def dominant_dof(pl: LinearPlant, vec: np.ndarray, names: list[str]) -> tuple[str, str]:
    """(state name, description) of the mechanical DOF that dominates a mode shape: vehicle
    heave in m, pitch times l/2 (``pl.half_length_m``: m at the car ends), girder modal
    coordinates in m; a mode whose relative flux change is ten times its relative gap change
    (against ``pl.h0``) is a flux-loop mode."""
    P = pl.trim
    n2 = len(P.q)
    mech = np.abs(vec[:n2]).astype(float)
    scale = np.ones(n2)
    for j, n in enumerate(names[:n2]):
        if n.startswith("theta"):
            scale[j] = pl.half_length_m
    mech = mech * scale
    j = int(np.argmax(mech))
    flux = [i for i, n in enumerate(names) if n.startswith("gamma_")]
    gamma0 = float(np.mean(P.y[:pl.K]))
    rel_flux = float(np.max(np.abs(vec[flux]))) / max(gamma0, 1e-12) if flux else 0.0
    rel_gap = float(mech.max()) / pl.h0
    if rel_flux > 10 * rel_gap:
        return "gamma", "magnet flux loop (flux-dominated)"
    name = names[j]
    if name in DOF_LABELS:
        return name, DOF_LABELS[name]
    return name, f"girder mode {name}"


@dataclass(frozen=True)
class ModeDescription:
    """One closed-loop mode in words and numbers."""

    real_1_s: float          #: real part of the eigenvalue, 1/s (> 0: growing)
    frequency_hz: float      #: |Im| / 2 pi, Hz
    damping_ratio: float     #: -Re / |lambda| (< 0: negative damping)
    dof: str                 #: the dominating state (e.g. "q_w0_4": window span 0, mode 4)
    description: str         #: the same in words

    @property
    def girder_mode(self) -> int | None:
        """The girder mode number n when a girder modal coordinate dominates, else None."""
        if self.dof.startswith("q_w"):
            return int(self.dof.rsplit("_", 1)[1])
        return None

    def to_json(self) -> dict:
        return dict(real_1_s=self.real_1_s, frequency_hz=self.frequency_hz,
                    damping_ratio=self.damping_ratio, dof=self.dof, description=self.description,
                    girder_mode=self.girder_mode)


def describe_mode(pl: LinearPlant, modes: ClosedLoopModes, j: int) -> ModeDescription:
    """Mode ``j`` of ``modes`` described (frequency, damping ratio, dominating DOF)."""
    lam = complex(modes.eigenvalues[j])
    dof, desc = dominant_dof(pl, modes.vectors[:, j], modes.names)
    return ModeDescription(real_1_s=lam.real, frequency_hz=abs(lam.imag) / (2 * math.pi),
                           damping_ratio=-lam.real / max(abs(lam), 1e-300), dof=dof,
                           description=desc)
