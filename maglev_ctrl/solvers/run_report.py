"""What a run reports besides its extremes (docs/model.md, "What a run reports").

The departure girder's maximum midspan acceleration including its free vibration after the
record (:func:`departure`, :func:`free_tail`), each mode's share of it, the ride comfort of
the car body (:func:`comfort`: ISO 2631-1, Sperling) and the actuator peaks
(:func:`actuator`), from the series :func:`~maglev_ctrl.solvers.simulate.simulate` reads off
an integrator's trajectory; :func:`midspan` is eq 10 at midspan.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics.comfort import ride_comfort
from ..physics.model import Model
from .route import free_vibration

__all__ = ["departure", "free_tail", "comfort", "actuator", "midspan", "midspan_shapes",
           "TAIL_PERIODS_MAX", "SATURATION_RTOL"]


#: the departure girder's free vibration after the record: at most this many periods of mode 1
TAIL_PERIODS_MAX = 20
#: a magnet is saturated when |V| >= magnet.voltage_limit_V * (1 - SATURATION_RTOL)
SATURATION_RTOL = 1e-9


def midspan(modal: np.ndarray) -> np.ndarray:
    """``sum_n x_n sin(n pi / 2)`` of one span's modal history (modes, T): its midspan
    value (eq 10), (T,)."""
    return midspan_shapes(modal.shape[0]) @ modal


def midspan_shapes(n_modes: int) -> np.ndarray:
    """sin(n pi / 2), n = 1..n_modes: the mode shapes at midspan (eq 10; 0 for even n)."""
    return np.sin(np.arange(1, n_modes + 1) * math.pi / 2)


def departure(model: Model, traj: dict, a_mid_last: np.ndarray, dt: float,
               completed: bool) -> dict:
    """Max |midspan acceleration| of the last span, its time, and each mode's own maximum.

    Over the computed record and, for a completed run on modal spans, the span's free
    vibration after the record ends (:func:`free_tail`): the run stops when the rear magnet
    leaves the last span (plus ``simulation.departure_m``), so the span's peak may come later.
    Midspan acceleration ``sum_n a_n sin(n pi / 2)`` (eq 10), m/s^2, downward positive.
    """
    time = traj["time"]
    a_mid = np.abs(a_mid_last)                                          # (T,)
    k = int(np.argmax(a_mid))
    best, t_best = float(a_mid[k]), float(time[k])
    ga = traj["girder"][2][-1]                                          # (modes, T)
    modes = np.max(np.abs(ga * np.rint(midspan_shapes(ga.shape[0]))[:, None]), axis=1)
    if completed and model.params.guideway.model == "modal":
        q_end, v_end = traj["girder"][0][-1][:, -1], traj["girder"][1][-1][:, -1]
        handover, last = traj.get("handover"), model.params.guideway.n_spans - 1
        if handover is not None and last not in traj.get("released_spans", ()):
            q_end, v_end = q_end * handover[0], v_end * handover[1]
        tail, tau, modes = free_tail(model, q_end, v_end, dt, best, modes)
        if tail > best:
            best, t_best = tail, float(time[-1]) + tau
    return {"a_mid_max_departure": best, "t_a_mid_max": t_best,
            "a_mid_max_departure_modes": [float(m) for m in modes],
            "a_mid_dominant_mode": int(np.argmax(modes)) + 1 if len(modes) else None}


def free_tail(model: Model, q0, v0, dt: float, best: float, modes: np.ndarray):
    """The last span's free vibration after the record: ``(max |a_mid| of the evaluated tail
    (0 if none was needed), its delay after the record's end s, per-mode maxima including
    ``modes``, the maxima so far)``.

    From the span's modal state ``(q0, v0)`` at the record's end (for a released span this is
    the closed form from the state at the moment the rear magnet left it), evaluated with
    :func:`~maglev_ctrl.solvers.route.free_vibration` on the run's grid ``t_end + j dt``, one
    period of mode 1 at a time. It stops when no later value can beat the maxima so far: the
    modal energy ``E_n = m v^2/2 + k_n q^2/2`` does not grow (``c_n >= 0``), so every later
    ``|a_n| = |c_n v + k_n q| / m <= sqrt(2 E_n) (sqrt(k_n) + c_n / sqrt(m)) / m``; the sum of
    these bounds (times ``|sin(n pi/2)|``) must be below ``best`` and each mode's bound below
    that mode's maximum. At most :data:`TAIL_PERIODS_MAX` periods of mode 1 (undamped spans).
    """
    m, k = model.modal_mass, np.asarray(model.modal_stiffness, float)
    c = np.broadcast_to(np.asarray(model.modal_damping, float), k.shape)
    mid = midspan_shapes(k.size)
    sign = np.rint(mid)                     # exactly 0, +-1: a mode alone (even modes: 0)
    coef = np.abs(sign) * math.sqrt(2.0) * (np.sqrt(k) + c / math.sqrt(m)) / m
    period = 2 * math.pi / math.sqrt(k[0] / m)
    chunk = max(1, math.ceil(period / dt))
    n_max = math.ceil(TAIL_PERIODS_MAX * period / dt)
    tail, tau_best, modes = 0.0, 0.0, np.array(modes, float)
    q, v, j = np.asarray(q0, float), np.asarray(v0, float), 0
    while j < n_max:
        bound = coef * np.sqrt(0.5 * m * v ** 2 + 0.5 * k * q ** 2)
        if bound.sum() <= max(best, tail) and np.all(bound <= modes):
            break
        jj = np.arange(j + 1, min(j + chunk, n_max) + 1)
        qs, vs, acc = free_vibration(q0, v0, (jj * dt)[:, None], m, c, k)
        total = np.abs(acc @ mid)           # as the dataset's midspan_acceleration
        i = int(np.argmax(total))
        if total[i] > tail:
            tail, tau_best = float(total[i]), float(jj[i] * dt)
        modes = np.maximum(modes, np.max(np.abs(acc * sign), axis=0))
        q, v, j = qs[-1], vs[-1], int(jj[-1])
    return tail, tau_best, modes


def comfort(ser: dict, dt: float, completed: bool) -> dict:
    """ISO 2631-1 W_k weighted rms and Sperling Wz of the car-body vertical acceleration
    (:func:`~maglev_ctrl.physics.comfort.ride_comfort`) at the centre (``u_v_acc``) and above
    the front and rear magnets (``body_accel_at_magnet`` of magnet 1 and K, eq 15), over the
    whole record; None for a run that stopped early (a shorter record is not comparable:
    the weighted rms and Wz depend on its length) or a non-finite record."""
    series = {"": ser["u_v_acc"], "_front": ser["body_accel_at_magnet"][:, 0],
              "_rear": ser["body_accel_at_magnet"][:, -1]}
    out = {}
    for where, acc in series.items():
        ok = completed and acc.size > 0 and bool(np.all(np.isfinite(acc)))
        rc = ride_comfort(acc, dt) if ok else {}
        out[f"iso2631_awz_rms{where}_m_s2"] = rc.get("iso2631_awz_rms_m_s2")
        out[f"sperling_wz{where}"] = rc.get("sperling_wz")
    return out


def actuator(voltage: np.ndarray, current: np.ndarray, limit_V: float) -> dict:
    """Peaks of the coil voltage, current and electrical power ``|V i|`` over magnets and the
    whole record, and the fraction of the steps (samples after t = 0) at which any magnet's
    ``|V| >= limit_V (1 - SATURATION_RTOL)`` (0 for an infinite limit; NaN with no step).
    ``voltage``, ``current``: (time, magnet) in V and A."""
    V, i = np.abs(np.asarray(voltage, float)), np.abs(np.asarray(current, float))
    steps = V[1:]
    if steps.shape[0] == 0:
        frac = float("nan")
    elif not math.isfinite(limit_V):
        frac = 0.0
    else:
        frac = float(np.mean(np.any(steps >= limit_V * (1 - SATURATION_RTOL), axis=1)))
    return {"voltage_peak_V": float(np.max(V)), "current_peak_A": float(np.max(i)),
            "power_peak_W": float(np.max(V * i)), "saturated_fraction": frac}
