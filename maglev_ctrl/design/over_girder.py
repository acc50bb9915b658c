"""The tuned loop with the vehicle over a girder: stability and margins at frozen positions.

The linearisation of the one model with the vehicle's midpoint frozen at ``x / L`` along an
interior span (its neighbours girders too; :func:`~maglev_ctrl.design.linearise.linearize`
with ``at = x/L``), at standstill and at the design speeds with the steady aerodynamic load,
closed with the tuned gains. At each point: the largest real part over the closed-loop modes
*coupled to the vehicle* (a girder the vehicle is not on decays at -c/2m under the paper's
damping and must not mask the others), the mode that has it (frequency, damping ratio,
dominating DOF), and the margins of :func:`~maglev_ctrl.design.margins.margins`.

This is where the vehicle-guideway self-excited vibration shows: with four or more girder
modes per span and the paper's mass-proportional damping, a girder mode near 104 Hz
(mode 4) couples with a levitation loop whose crossover is near 58 Hz (physics-notes s.7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..errors import MaglevError
from ..physics.model import Model
from .linearise import linearize
from .loop import Loop
from .margins import margins_kept, operating_key
from .modes import ModeDescription, closed_loop_modes, describe_mode

__all__ = ["GirderPoint", "over_girder", "DESIGN_SPEEDS_KMH", "girder_modes", "nearest_girder_mode",
           "modal_convergence", "with_more_modes", "girder_tasks", "girder_stage", "more_modes"]

#: speeds of the over-girder check by default, km/h (standstill: the self-excited case)
DESIGN_SPEEDS_KMH = (0.0, 300.0, 500.0, 700.0)


@dataclass(frozen=True)
class GirderPoint:
    """The tuned loop at one frozen position over a girder."""

    position: float              #: vehicle midpoint x / L along the span
    speed_kmh: float             #: km/h (the steady aerodynamic load of this speed, aero on)
    modes_per_span: int          #: girder modes per span in the model
    max_real_eig: float          #: largest real part over the vehicle-coupled modes, 1/s
    gm_lower: float              #: lower gain margin (factor on the controller); 1 if unstable
    gm_upper: float              #: upper gain margin; 1 if unstable
    pm_deg: float                #: phase margin, deg (common to all channels)
    delay_margin_s: float        #: extra common delay to instability, s
    ms: float                    #: peak sensitivity
    mode: ModeDescription | None  #: the least damped coupled mode
    girder_mode: int | None = None        #: girder mode n whose frequency that mode is nearest
    girder_mode_hz: float | None = None   #: its open-loop frequency f_n, Hz
    girder_mode_damping: float | None = None  #: its open-loop damping ratio zeta_n
    error: str = ""              #: why the point could not be computed (no trim), else ""

    @property
    def stable(self) -> bool:
        return not self.error and self.max_real_eig < 0

    def to_json(self) -> dict:
        return dict(position=self.position, speed_kmh=self.speed_kmh,
                    modes_per_span=self.modes_per_span, max_real_eig=self.max_real_eig,
                    gm_lower=self.gm_lower, gm_upper=self.gm_upper, pm_deg=self.pm_deg,
                    delay_margin_s=self.delay_margin_s, ms=self.ms,
                    mode=None if self.mode is None else self.mode.to_json(),
                    girder_mode=self.girder_mode, girder_mode_hz=self.girder_mode_hz,
                    girder_mode_damping=self.girder_mode_damping,
                    **({"error": self.error} if self.error else {}))


def girder_modes(model: Model) -> list[tuple[int, float, float]]:
    """``(n, f_n in Hz, zeta_n)`` of each girder mode per span: the open-loop modal
    frequencies and damping ratios of the model's girders."""
    w = np.asarray(model.omega_modes, float)
    c = np.broadcast_to(np.asarray(model.modal_damping, float), w.shape)
    zeta = c / (2.0 * model.modal_mass * w)
    return [(n + 1, float(w[n] / (2 * math.pi)), float(zeta[n])) for n in range(len(w))]


def nearest_girder_mode(model: Model, f_hz: float, rel: float = 0.05):
    """The girder mode within ``rel`` (relative) of ``f_hz``: ``(n, f_n, zeta_n)`` or None."""
    best = min(girder_modes(model), key=lambda m: abs(m[1] - f_hz))
    return best if abs(best[1] - f_hz) <= rel * best[1] else None


def _point(model: Model, loop: Loop, g: dict, tf: float, position: float, speed: float,
           aero: bool, cache: dict | None = None) -> GirderPoint:
    nm = model.layout.n_modes
    try:
        pl = linearize(model, speed, float(position), aero=aero and speed > 0)
    except MaglevError as exc:
        nan = math.nan
        return GirderPoint(float(position), speed, nm, nan, nan, nan, nan, nan, nan, None,
                           error=" ".join(str(exc).split()))
    modes = closed_loop_modes(pl, g, tf, loop)
    worst = describe_mode(pl, modes, modes.worst_coupled)
    near = nearest_girder_mode(model, worst.frequency_hz)
    near = near if near else (None, None, None)
    if modes.coupled_max_real >= 0:     # margins of an unstable loop: gain margins 1, rest n/a
        nan = math.nan
        return GirderPoint(float(position), speed, nm, modes.coupled_max_real, 1.0, 1.0, nan,
                           nan, nan, worst, *near)
    m = margins_kept(cache, operating_key(model, speed, float(position), aero), pl, loop,
                     g["kp"], g["ki"], g["kd"], tf)
    return GirderPoint(float(position), speed, nm, modes.coupled_max_real, m.gm_lower,
                       m.gm_upper, m.pm_deg, m.delay_margin_s, m.ms, worst, *near)


def girder_tasks(model: Model, gains: dict, *, speeds_kmh=DESIGN_SPEEDS_KMH,
                 positions: int = 17, aero: bool = True, loop: Loop | None = None,
                 cache: dict | None = None) -> list[tuple]:
    """The points of :func:`over_girder` as ``(speed km/h, x/L, task)``, in its order: each
    ``task()`` computes one :class:`GirderPoint` (independent of the others: any process
    may compute any of them)."""
    if positions < 2:
        raise MaglevError(f"positions = {positions}: at least 2 (x/L = 0 and 1)",
                          argument="positions")
    loop = loop or Loop()
    tf = model.params.controller.derivative_filter_s
    g = dict(kp=gains["kp"], ki=gains["ki"], kd=gains.get("kd", 0.0))
    return [(float(v), float(s), partial(_point, model, loop, g, tf, s, float(v), aero, cache))
            for v in speeds_kmh for s in np.linspace(0, 1, positions)]


def over_girder(model: Model, gains: dict, *, speeds_kmh=DESIGN_SPEEDS_KMH, positions: int = 17,
                aero: bool = True, loop: Loop | None = None, progress=None,
                cache: dict | None = None) -> list[GirderPoint]:
    """The loop closed with ``gains`` (kp, ki, kd) at ``positions`` frozen positions x/L =
    0 ... 1 along a span, at each of ``speeds_kmh`` (aero on at speed), on ``model`` (its
    modes per span and damping). ``progress(msg)`` is called once per speed; ``cache``:
    margins already computed (:func:`~maglev_ctrl.design.margins.margins_kept`)."""
    tasks = girder_tasks(model, gains, speeds_kmh=speeds_kmh, positions=positions, aero=aero,
                         loop=loop, cache=cache)
    out = []
    for i, (v, _, task) in enumerate(tasks):
        if progress and i % positions == 0:
            progress(girder_stage(model, v))
        out.append(task())
    return out


def girder_stage(model: Model, speed_kmh: float) -> str:
    """The progress message of the over-girder check at one speed."""
    return f"over the girder at {speed_kmh:g} km/h ({model.layout.n_modes} modes per span)"


def more_modes(model: Model, extra: int = 1) -> Model:
    """The same model with ``extra`` more girder modes per span."""
    P = model.params
    return Model(P.replace(**{"guideway.modes_per_span": P.guideway.modes_per_span + extra}))


def with_more_modes(model: Model, gains: dict, *, extra: int = 1, **kw) -> list[GirderPoint]:
    """:func:`over_girder` on ``model`` and on the same model with ``extra`` more girder
    modes per span (the modal-convergence re-check); keywords as for :func:`over_girder`."""
    return over_girder(model, gains, **kw) + over_girder(more_modes(model, extra), gains, **kw)


def modal_convergence(points: list[GirderPoint]) -> list[dict]:
    """Per modes-per-span count in ``points``: unstable positions, the largest coupled real
    part, the thinnest margins over the stable positions, and (after the first) whether the
    stability verdict changed with the extra modes."""
    rows = []
    for nm in sorted({p.modes_per_span for p in points}):
        pts = [p for p in points if p.modes_per_span == nm and not p.error]
        stable = [p for p in pts if p.max_real_eig < 0]
        rows.append(dict(
            modes_per_span=nm, points=len(pts), unstable=len(pts) - len(stable),
            max_real_eig=max((p.max_real_eig for p in pts), default=math.nan),
            pm_deg_min=min((p.pm_deg for p in stable), default=math.nan),
            ms_max=max((p.ms for p in stable), default=math.nan),
            gm_upper_min=min((p.gm_upper for p in stable), default=math.nan),
            gm_lower_max=max((p.gm_lower for p in stable), default=math.nan)))
    for r in rows[1:]:
        r["stability_changed"] = (r["unstable"] > 0) != (rows[0]["unstable"] > 0)
    return rows
