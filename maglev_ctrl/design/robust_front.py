"""What the amplifier allows: the voltage-comfort trade-off of the controller structure and a
bound over every linear controller (docs/design.md, s.2).

* :func:`voltage_floor`: the smallest surrogate voltage rms at one speed that gains of this
  structure reach with every hard constraint met (SLSQP on ``u_rms(v)^2`` alone);
* :func:`pareto_front`: the front of that speed, voltage rms against the output (comfort or
  gap) with the hard constraints met: its left end (:func:`voltage_floor`), then the best
  output for each voltage cap (epsilon-constraint: minimise ``y(v)^2`` subject to
  ``u_rms(v) <= cap``), each point with its gap rms and gains;
* :func:`passive_response`: the structure-independent bound. The plant equations hold at each
  frequency for every stable closed loop (``h = P_h u + q_h``, ``a = P_a u + q_a``), so the
  voltage no linear controller can do without is bounded below by the pointwise problem
  ``min |u|`` at each frequency subject to the output and gap targets; ``u = 0`` meets them
  when the responses with ``u = 0`` already do (the constant-voltage magnet holds its flux,
  hence its force, over the disturbance band: the vehicle floats), so the bound is 0 V and
  the figures are the output and gap rms with ``u = 0``. The relaxation leaves out the
  stabilisation of the slow open-loop instability, which needs little voltage.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics.comfort import wk_transfer
from .envelope import DesignPlant
from .robust import (
    _disturbance_responses,
    girder_excitation,
    irregularity_excitation,
    optimise,
)

__all__ = ["pareto_front", "passive_response", "voltage_floor"]

#: SLSQP's tolerance for the points of a front (the design itself: 1e-9)
FRONT_FTOL = 1e-7



class _Part:
    """One speed's mean square (``"u"``: the voltage, ``"y"``: the output) of an
    :class:`~maglev_ctrl.design.robust.Objective` as an objective of its own."""

    def __init__(self, obj, i: int, which: str, scale: float = 1.0):
        self.obj, self.i, self.k, self.scale = obj, i, 1 if which == "u" else 0, scale

    def value(self, theta) -> float:
        return float(self.obj.mean_squares(theta, False)[self.k][self.i]) / self.scale ** 2

    def gradient(self, theta) -> np.ndarray:
        return np.asarray(self.obj.mean_squares(theta)[2 + self.k][self.i]).ravel() / self.scale ** 2


def voltage_floor(obj, cons, theta0, i: int) -> tuple[float, np.ndarray, bool]:
    """``(u_rms, theta, feasible)``: the smallest voltage rms (V) at the ``i``-th speed of
    ``obj`` with every row of ``cons`` met, from ``theta0``."""
    r = optimise(_Part(obj, i, "u", obj.v_ref if math.isfinite(obj.v_ref) else 1.0), cons,
                 theta0, start="voltage floor", ftol=FRONT_FTOL)
    return float(obj.rms(r.theta)[1][i]), r.theta, r.feasible


def pareto_front(obj, gap_obj, cons, theta0, i: int, caps_V=(), points: int = 2) -> list[dict]:
    """The front at the ``i``-th speed of ``obj`` (module docstring): its two ends, the
    voltage floor and the best output with no voltage cap, and the best output for
    ``points`` caps spaced geometrically between them plus each of ``caps_V`` (V) between
    them; each ``{"point", "cap_V", "voltage_rms_V", "output_rms", "gap_rms_m", "gains",
    "feasible"}`` (``gap_obj``: the gap-kind objective at the same speed), by voltage."""
    vmin, th_lo, ok = voltage_floor(obj, cons, theta0, i)
    free = min((optimise(_Part(obj, i, "y", obj.a_ref[i]), cons, t, start="no cap",
                         ftol=FRONT_FTOL) for t in (theta0, th_lo)),
               key=lambda r: (not r.feasible, r.objective))
    vmax = float(obj.rms(free.theta)[1][i])
    pts = [_front_point(obj, gap_obj, i, None, th_lo, ok, "voltage floor")]
    caps = [vmin * (vmax / vmin) ** (k / (points + 1)) for k in range(1, points + 1)]
    caps += [c for c in caps_V if vmin < c < vmax]
    th = th_lo
    for cap in sorted(caps):
        def row(t, cap=cap):
            _, u, _, du = obj.rms(t)
            return np.array([1.0 - u[i] / cap]), -du[i:i + 1] / cap

        r = optimise(_Part(obj, i, "y", obj.a_ref[i]), cons, th, start=f"cap {cap:g} V",
                     extra=row, ftol=FRONT_FTOL)
        v_new = float(obj.rms(r.theta)[1][i])
        if r.feasible and v_new < 0.999 * cap and abs(v_new - pts[-1]["voltage_rms_V"]) \
                <= 5e-3 * v_new and len(pts) > 1:
            continue                         # the cap does not bind: the same point again
        pts.append(_front_point(obj, gap_obj, i, cap, r.theta, r.feasible, "voltage cap"))
        if r.feasible:
            th = r.theta
    pts.append(_front_point(obj, gap_obj, i, None, free.theta, free.feasible, "no cap"))
    return pts


def _front_point(obj, gap_obj, i, cap, theta, feasible, kind) -> dict:
    y, u, _, _ = obj.rms(theta)
    return {"speed_kmh": obj.speeds[i], "point": kind, "cap_V": cap, "voltage_rms_V": float(u[i]),
            "output_rms": float(y[i]), "gap_rms_m": float(gap_obj.rms(theta)[0][0]),
            "gains": obj.gains(theta), "feasible": bool(feasible)}


def passive_response(model, dp: DesignPlant, ir, n: int = 240) -> dict:
    """The bound of the module docstring at the speed of ``dp``: the W_k-weighted car-body
    acceleration (m/s^2) and the gap rms (m) with ``u = 0`` (a constant coil voltage V0),
    under the same excitations as the objective; ``voltage_rms_V`` 0, and the open loop's
    largest real part (1/s, the instability feedback must remove)."""
    exc = [irregularity_excitation(dp, ir, n)]
    if model.params.guideway.model != "rigid":
        exc.append(girder_excitation(model, dp))
    a2 = h2 = 0.0
    for omega, wv, weight in exc:
        d = _disturbance_responses(dp, omega, wv)
        a2 += float(np.sum(weight * np.abs(wk_transfer(1j * omega)) ** 2 * np.abs(d["qa"]) ** 2))
        h2 += float(np.sum(weight * np.sum(np.abs(d["qh"]) ** 2, axis=1)) / dp.K)
    return {"speed_kmh": dp.speed_kmh, "voltage_rms_V": 0.0, "output_rms": math.sqrt(a2),
            "gap_rms_m": math.sqrt(h2),
            "open_loop_max_real": float(np.max(np.linalg.eigvals(dp.A).real))}
