"""Closed-form checks of the model: a constant force crossing one simply supported span.

The girder of :class:`~maglev_ctrl.model.Model` (its ``girder_function``, mode shapes and
modal matrices) is driven by one constant downward force P moving at speed v over span 1
and integrated with the same Newmark-consistent collocation as the vehicle runs. The
closed form is the modal solution (Fryba 1972; Yang, Yau and Wu 2004) of

    q_n'' + (c/m) q_n' + w_n^2 q_n = (2 P / (m L)) sin(W_n t),   W_n = n pi v / L,

from rest, while the force is on the span (0 <= t <= L/v), then free vibration (c/m is
2 zeta_n w_n under the 'modal' and 'rayleigh' models of ``guideway.damping_model``).
The midspan deflection is w(L/2, t) = sum_n q_n(t) sin(n pi / 2), downward positive.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import xarray as xr

from .newmark import NewmarkIntegrator
from .route import free_vibration
from ..physics.model import N_INPUTS, Model, kmh
from ..physics.parameters import Guideway

__all__ = ["moving_force_closed_form", "moving_force"]


def moving_force_closed_form(guideway: Guideway, speed_kmh: float, force_N: float,
                             t: np.ndarray) -> np.ndarray:
    """Modal coordinates q_n(t) (shape (len(t), n)) of span 1 under the moving force, m.

    Computed from the guideway parameters alone (independent of :class:`Model`):
    w_n^2 = EI (n pi/L)^4 / m; damping c/m per unit length ('mass'), else 2 zeta_n w_n with
    zeta_n = modal_damping_ratio or a / (2 w_n) + b w_n / 2 ('rayleigh'; validated
    under-critical, so the damped frequency w_n sqrt(1 - zeta_n^2) is real).
    """
    g = guideway
    v, L = kmh(speed_kmh), g.span_length_m
    n = np.arange(1, g.modes_per_span + 1)
    m = g.mass_per_length_kg_m * L / 2                      # modal mass of sin(n pi x/L)
    k = g.flexural_rigidity_Nm2 * (n * math.pi / L) ** 4 * L / 2
    wn = np.sqrt(k / m)
    if g.damping_model == "mass":
        c = np.full(len(n), g.damping_Ns_m2 * L / 2)        # the paper's c per unit length
    else:                                                   # from the modal ratios zeta_n < 1
        if g.damping_model == "rayleigh":
            a, b = g.rayleigh_coefficients()
            ratios = a / (2 * wn) + b * wn / 2
        else:
            z = g.modal_damping_ratio
            ratios = np.array([z[0] if len(z) == 1 else z[i] for i in range(len(n))])
        c = 2 * m * wn * ratios
    zeta = c / (2 * m * wn)
    wd = wn * np.sqrt(1 - zeta ** 2)
    Wn = n * math.pi * v / L
    F0 = force_N / m                      # = 2 P / (m_per_length L)
    H = F0 / (wn ** 2 - Wn ** 2 + 2j * zeta * wn * Wn)      # steady-state complex amplitude

    def forced(tt):
        tt = np.asarray(tt)[:, None]
        qp = np.imag(H * np.exp(1j * Wn * tt))
        vp = np.imag(1j * Wn * H * np.exp(1j * Wn * tt))
        c1 = -np.imag(H)                                     # q(0) = 0
        c2 = (-np.real(Wn * H) + zeta * wn * c1) / wd        # q'(0) = 0
        env = np.exp(-zeta * wn * tt)
        qh = env * (c1 * np.cos(wd * tt) + c2 * np.sin(wd * tt))
        vh = env * (-zeta * wn * (c1 * np.cos(wd * tt) + c2 * np.sin(wd * tt))
                    + wd * (-c1 * np.sin(wd * tt) + c2 * np.cos(wd * tt)))
        return qp + qh, vp + vh

    t = np.asarray(t, dtype=float)
    t_exit = L / v
    q = np.zeros((len(t), len(n)))
    on = t <= t_exit
    q[on] = forced(t[on])[0]
    if np.any(~on):
        q_e, v_e = (a[0] for a in forced(np.array([t_exit])))
        q[~on] = free_vibration(q_e, v_e, (t[~on] - t_exit)[:, None], m, c, k)[0]
    return q


def moving_force(model: Model, speed_kmh: float, force_N: float, *, dt: float | None = None,
                 free_time_s: float | None = None) -> xr.Dataset:
    """Span 1 alone under a constant force P (N, downward) moving at ``speed_kmh``.

    Integrated with the Newmark-consistent collocation on the model's girder equations;
    t = 0 when the force enters span 1; the run goes on ``free_time_s`` (default: two
    first-mode periods) after the force leaves. Returns a Dataset with
    ``midspan_deflection`` (m, down positive) and ``midspan_deflection_closed_form``.
    """
    P = model.params
    g, s = P.guideway, P.simulation
    dt = s.dt_s if dt is None else dt
    v, L, nm = kmh(speed_kmh), g.span_length_m, g.modes_per_span
    if free_time_s is None:
        free_time_s = 2 * 2 * math.pi / model.omega_modes[0]
    n_steps = int(math.ceil((L / v + free_time_s) / dt))
    girder = model.girder_function(1, n_loads=1)
    q, qd = ca.SX.sym("q", nm), ca.SX.sym("v", nm)
    y = ca.SX.sym("y", 0)
    f = ca.SX.sym("f", 2 * nm)               # mode shapes and slopes at the force
    p = ca.SX.sym("p", N_INPUTS)
    Fg, w, _ = girder(q, qd, ca.DM([force_N]), f[:nm].T, f[nm:].T, p)
    rhs = ca.Function("girder_rhs", [q, qd, y, f, p], [Fg, ca.SX(0, 1), w])
    scale = abs(force_N) if force_N else model.G0
    nw = NewmarkIntegrator(rhs, np.full(nm, model.modal_mass),
                           lambda _p: (ca.DM.ones(nm) / scale, ca.DM(0, 1)),
                           s.newmark_beta, s.newmark_gamma, s.max_newton_iter)
    t = np.arange(1, n_steps + 1) * dt
    phi, dphi = model.mode_shapes(v * t[None, :])
    fseq = np.vstack([np.asarray(phi), np.asarray(dphi)])
    pvec = model.run_inputs(speed_kmh, aero_on=False, dt=dt).vector()
    Xs, diag, _ = nw.run_steps(np.zeros(nw.nX), fseq, pvec)
    time = np.concatenate([[0.0], t])
    qn = np.hstack([np.zeros((nm, 1)), Xs[:nm]]).T
    mid = np.sin(np.arange(1, nm + 1) * math.pi / 2)
    exact = moving_force_closed_form(P.guideway, speed_kmh, force_N, time) @ mid
    attrs = dict(units="m", long_name="midspan deflection of span 1, downward positive")
    ds = xr.Dataset(
        {"midspan_deflection": ("time", qn @ mid, attrs),
         "midspan_deflection_closed_form": ("time", exact, dict(attrs, long_name="closed-form modal solution (Fryba)"))},
        coords={"time": ("time", time, dict(units="s", long_name="time since the force entered span 1"))},
        attrs=dict(speed_kmh=float(speed_kmh), force_N=float(force_N), dt_s=float(dt),
                   modes=int(nm), exit_time_s=float(L / v)))
    err = float(np.max(np.abs(ds.midspan_deflection - exact)))
    ds.attrs["max_error_m"] = err
    peak = float(np.max(np.abs(exact)))
    ds.attrs["max_error_rel_peak"] = err / peak if peak > 0 else (0.0 if err == 0 else math.inf)
    return ds
