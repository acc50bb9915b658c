"""The plant's equations as CasADi Functions, built from a :class:`~maglev_ctrl.physics.model.Model`.

``core`` is the vehicle with its magnets, flux circuits, controller, loop delay and the
aerodynamic loads (eqs 3-8, 13 with the errata of physics-notes s.2); ``girder_function`` the
modal girder equations of a window of spans (eqs 10-12); ``plant_function`` couples them. The
model keeps each one (``Model.core``, ``Model.plant``...): nothing else states the physics.
Sign conventions are in :mod:`~maglev_ctrl.physics.model`.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..errors import ParameterError
from . import aero as aero_mod
from .inputs import SIZE as N_INPUTS
from .inputs import RunInputs

__all__ = ["core_function", "girder_function", "has_actuator_limits", "plant_function",
           "residual_scales"]


def _gap(model, qv, vv, w, wdot, r, rdot):
    """Gap h_k and its rate, eq 8 with errata 1-2 (physics-notes s.2); ``paper_literal``:
    eq 8 as printed (the gap opens when the frame rises, no girder deflection)."""
    h0 = model.params.magnet.nominal_gap_m
    d = ca.DM(model.offsets)
    rise = qv[0] + d * qv[1]
    drise = vv[0] + d * vv[1]
    if model.params.simulation.paper_literal:
        return h0 + rise + r, drise + rdot
    return h0 - rise + r - w, -drise + rdot - wdot


def _controller(model, y, h, dh, u, ri):
    """Eq 7 with the gap-dependent flux reference (physics-notes s.3), the optional filtered
    derivative and the Pade loop delay: (flux error e, coil voltage V, filter and delay
    rates)."""
    P, lay = model.params, model.layout
    K = lay.n_magnets
    gamma, z = y[:K], y[K:2 * K]
    h0 = P.magnet.nominal_gap_m
    gamma_ref = model.gamma0 + ri.gap_gain * (h - h0) + ri.gap_rate_gain * dh
    e = gamma_ref - gamma
    v_cmd = model.V0 + ri.kp * e + ri.ki * z + u
    ydot_filter = []
    if lay.derivative:   # Kd s / (1 + s Tf) on the flux error: x_f' = (e - x_f) / Tf
        tf = P.controller.derivative_filter_s
        xf = y[2 * K:3 * K]
        v_cmd = v_cmd + ri.kd * (e - xf) / tf
        ydot_filter = [(e - xf) / tf]
    ydot_delay = []
    if model.delay_ss is None:
        return e, v_cmd, ydot_filter, ydot_delay
    A, B, C, D = (ca.DM(m) for m in model.delay_ss)
    xd = ca.reshape(y[2 * K + lay.n_deriv:], lay.pade_order, K)
    volt = []
    for k in range(K):
        ydot_delay.append(A @ xd[:, k] + B * v_cmd[k])
        volt.append(C @ xd[:, k] + D * v_cmd[k])
    return e, ca.vertcat(*volt), ydot_filter, ydot_delay


def has_actuator_limits(params) -> bool:
    """Whether the model has the amplifier's limits (docs/model.md, "Actuator limits"): a
    finite ``magnet.voltage_limit_V`` or ``magnet.current_limit_A``. With both inf the coil
    sees the delayed command (eq 6 with an ideal amplifier) and nothing below is built."""
    mg = params.magnet
    return math.isfinite(mg.voltage_limit_V) or math.isfinite(mg.current_limit_A)


def _check_limits(params) -> None:
    """The amplifier must hold the static operating point: V_max > V0 = R0 i0, i_max > i0."""
    mg = params.magnet
    v0 = mg.coil_resistance_ohm * mg.nominal_current_A
    if not mg.voltage_limit_V > v0:
        raise ParameterError(f"magnet.voltage_limit_V = {mg.voltage_limit_V:g} is out of range: "
                             f"allowed > V0 = R0 i0 = {v0:g} V (the static coil voltage)")
    if not mg.current_limit_A > mg.nominal_current_A:
        raise ParameterError(f"magnet.current_limit_A = {mg.current_limit_A:g} is out of range: "
                             f"allowed > i0 = magnet.nominal_current_A = "
                             f"{mg.nominal_current_A:g} A")


def _amplifier(model, V_cmd):
    """The amplifier's output: the delayed command saturated, ``clip(V_cmd, -V_max, V_max)``
    (V); exactly ``+-V_max`` when saturated, ``V_cmd`` itself with ``V_max = inf``."""
    vmax = model.params.magnet.voltage_limit_V
    if not math.isfinite(vmax):
        return V_cmd
    return ca.fmin(ca.fmax(V_cmd, -vmax), vmax)


def _chopper(model, V, gamma, h, dh, current, ri):
    """Eq 6 through a two-quadrant chopper (V of either sign, i >= 0, optional i <= i_max):
    the flux rate and the voltage across the coil.

    ``free = (V - R0 i) / Gamma0`` is eq 6. The current cannot go negative: the rate is
    ``max(free, -gamma / tau_c)`` with ``tau_c = dt / 2``, which differs from ``free`` only
    when the flux would reach zero within half a step; with the one-step rule of weight
    ``g >= 1/2`` (``y1 = y0 + dt ((1 - g) y0' + g y1')``) it keeps ``gamma >= 0`` at every
    step exactly and holds ``gamma = 0`` while ``V`` would drive it negative (the diodes
    block). The current limit clamps the rate the same way against ``gamma_max = i_max / h``
    (rate ``<= gamma_max' + (gamma_max - gamma) / tau_c``), never below the rate of the most
    negative voltage ``-V_max``. The coil voltage is ``V + Gamma0 (rate - free)``: ``V``
    exactly unless a clamp acts (0 while the current is held at zero).
    """
    mg = model.params.magnet
    free = (V - mg.coil_resistance_ohm * current) / model.Gamma0
    rate_c = 2.0 / ri.dt_s                   # 1 / tau_c, 1/s
    rate = ca.fmax(free, -rate_c * gamma)    # i >= 0
    if math.isfinite(mg.current_limit_A):
        imax = mg.current_limit_A
        gmax = imax / h
        hold = -imax * dh / h ** 2 + rate_c * (gmax - gamma)
        if math.isfinite(mg.voltage_limit_V):
            hold = ca.fmax(hold, (-mg.voltage_limit_V - mg.coil_resistance_ohm * current)
                           / model.Gamma0)
        rate = ca.fmin(rate, hold)
    return rate, V + model.Gamma0 * (rate - free)


def _integral_rate(model, e, V, V_cmd, ri):
    """Eq 7's integral with back-calculation anti-windup: ``z' = e + (V - V_cmd) / (Ki T_t)``
    (A/m), ``V`` the coil voltage the amplifier delivers, ``V_cmd`` the delayed command;
    ``T_t = controller.antiwindup_tracking_s`` (inf: ``z' = e``). Zero correction when
    ``V = V_cmd`` and when ``Ki = 0`` (no integral term to wind up)."""
    tt = model.params.controller.antiwindup_tracking_s
    if not math.isfinite(tt):
        return e
    track = (V - V_cmd) / (ca.fmax(ri.ki, 1e-9) * tt)
    return e + ca.if_else(ri.ki > 0, track, 0)


def _vehicle_forces(model, qv, vv, G, ri):
    """Right-hand side of the vehicle's heave and pitch equations (eqs 3-4 with total
    quantities, errata 3-4) with the aerodynamic loads of eq 13 (erratum 5: on the car body
    unless ``aero.applied_to = 'frame'``)."""
    P = model.params
    v = P.vehicle
    u_b, th_b, u_v, th_v = qv[0], qv[1], qv[2], qv[3]
    du_b, dth_b, du_v, dth_v = vv[0], vv[1], vv[2], vv[3]
    d = ca.DM(model.offsets)
    on_frame = P.simulation.paper_literal or P.aero.applied_to == "frame"
    th_aero, du_aero = (th_b, du_b) if on_frame else (th_v, du_v)
    alpha = th_aero
    if P.aero.heave_induced_angle:
        alpha = alpha - du_aero / ca.fmax(ri.speed_m_s, 1e-3)
    lift, moment = aero_mod.loads(P.aero, model.table, ri.speed_m_s, alpha, ri.aero_on)
    l = v.length_m
    kh, ch = v.suspension_stiffness_N_m2 * l, v.suspension_damping_Ns_m2 * l
    kt, ct = v.suspension_stiffness_N_m2 * l ** 3 / 12, v.suspension_damping_Ns_m2 * l ** 3 / 12
    f_heave = -ch * (du_b - du_v) - kh * (u_b - u_v)
    f_pitch = -ct * (dth_b - dth_v) - kt * (th_b - th_v)
    return ca.vertcat(
        f_heave + ca.sum1(G) - model.weight_N + (lift if on_frame else 0),
        f_pitch + ca.dot(d, G) + (moment if on_frame else 0),
        -f_heave + (0 if on_frame else lift),
        -f_pitch + (0 if on_frame else moment),
    )


def core_function(model) -> ca.Function:
    """The plant: forces on the vehicle DOFs, first-order rates, and magnet quantities.

    ``core(qv[4], vv[4], y, w[K], wdot[K], r[K], rdot[K], u[K], p) ->
    (Fv[4], ydot, G[K], h[K], V[K], i[K], e[K])``

    * ``Fv``: right-hand side of ``M_v qv'' = Fv`` (eqs 3-4 with errata 3-5): suspension,
      magnet forces, weight, aerodynamic loads; N and N m.
    * ``ydot``: eq 6 (flux), eq 7 (integral of the flux error; with actuator limits the
      anti-windup of :func:`_integral_rate`), derivative filter, Pade delay states.
    * ``G`` magnet forces (eq 5, N, up on the frame, down on the rail), ``h`` gaps (m),
      ``V`` coil voltages after the delay (V; with actuator limits the voltage the
      amplifier applies: the delayed command saturated, see :func:`_chopper`), ``i = gamma
      h`` currents (A), ``e`` the flux error ``gamma_ref - gamma`` the controller acts on
      (A/m).

    ``w, wdot``: girder deflection under the magnets, downward positive, and its total
    time derivative; ``r, rdot``: rail irregularity under the magnets and its total time
    derivative (both m, m/s); ``u``: an external voltage command added to the
    controller's (V; zero in runs, the input of the linearised loop).
    """
    lay = model.layout
    K = lay.n_magnets
    qv, vv = ca.SX.sym("qv", 4), ca.SX.sym("vv", 4)
    y = ca.SX.sym("y", lay.n_first)
    w, wdot = ca.SX.sym("w", K), ca.SX.sym("wdot", K)
    r, rdot = ca.SX.sym("r", K), ca.SX.sym("rdot", K)
    u = ca.SX.sym("u", K)
    p = ca.SX.sym("p", N_INPUTS)
    ri = RunInputs.of(p)
    gamma = y[:K]
    h, dh = _gap(model, qv, vv, w, wdot, r, rdot)
    # magnet force, eq 5: G = kappa0 (i/h)^2 = kappa0 gamma^2
    G = model.kappa0 * gamma ** 2
    e, V, ydot_filter, ydot_delay = _controller(model, y, h, dh, u, ri)
    # flux circuit, eq 6: Gamma0 d(i/h)/dt + R0 i = V,  i = gamma h
    current = gamma * h
    dz = e                                   # eq 7: z' = e
    if has_actuator_limits(model.params):    # docs/model.md "Actuator limits"
        _check_limits(model.params)
        V_cmd = V
        dgamma, V = _chopper(model, _amplifier(model, V_cmd), gamma, h, dh, current, ri)
        dz = _integral_rate(model, e, V, V_cmd, ri)
    else:                                    # the ideal amplifier: V reaches the coil
        dgamma = (V - model.params.magnet.coil_resistance_ohm * current) / model.Gamma0
    Fv = _vehicle_forces(model, qv, vv, G, ri)
    ydot = ca.vertcat(dgamma, dz, *ydot_filter, *ydot_delay)
    return ca.Function("core", [qv, vv, y, w, wdot, r, rdot, u, p],
                       [Fv, ydot, G, h, V, current, e],
                       ["qv", "vv", "y", "w", "wdot", "r", "rdot", "u", "p"],
                       ["Fv", "ydot", "G", "h", "V", "i", "e"])


#: the largest w_n dt of a girder mode that is pre-warped (:func:`period_match_factors`)
PERIOD_MATCH_MAX_WDT = 1.0


def period_match_factors(model, p) -> tuple:
    """The factors ``(psi_n^2, psi_n)`` on each girder mode's stiffness and damping that
    make Newmark's discrete oscillation of the mode have the mode's own frequency, or
    ``(1, 1)`` when ``RunInputs.period_match`` is 0 (linearisation, IDAS, plain Newmark).

    Newmark with gamma = 1/2 turns an undamped mode of angular frequency w' into a discrete
    oscillation of frequency W with ``cos(W dt) = 1 - (w' dt)^2 / (2 (1 + beta (w' dt)^2))``.
    Asking W = w_n (x = w_n dt, s = sin^2(x / 2)) gives ``(w' dt)^2 = 4 s / (1 - 4 beta s)``,
    so ``psi_n^2 = (w'/w_n)^2 = 4 s / (x^2 (1 - 4 beta s))`` (``tan^2(x/2) / (x/2)^2`` for
    beta = 1/4): the period error is gone. For a forced mode (the trapezoidal rule is the
    bilinear map s -> (2/dt)(z - 1)/(z + 1), jW -> j (2/dt) tan(W dt / 2)) the stiffness
    ``psi_n^2 k_n`` with the damping ``psi_n c_n`` makes the discrete acceleration response
    ``a / F`` exact at the mode's resonance, in magnitude and phase (docs/model.md s.4).
    Modes with ``w_n dt >= 1`` (fewer than 6.3 steps per period: unresolved whatever is
    done, and the pre-warped static deflection ``1 / psi_n^2`` would be more than 9 % off)
    and steps with ``w_n dt < 1e-6`` keep ``(1, 1)``, and so does every mode when
    ``simulation.newmark_gamma`` is not 1/2 (the relation above is gamma = 1/2's).
    ``p``: the run-time input vector.
    """
    ri = RunInputs.of(p)
    beta = model.params.simulation.newmark_beta
    if model.params.simulation.newmark_gamma != 0.5:
        one = ca.DM.ones(len(model.omega_modes))
        return one, one
    x = ca.DM(model.omega_modes) * ri.dt_s
    sn = ca.sin(x / 2) ** 2
    psi2 = 4 * sn / (x ** 2 * (1 - 4 * beta * sn))
    ok = ca.logic_and(ca.logic_and(x > 1e-6, x < PERIOD_MATCH_MAX_WDT), ri.period_match != 0)
    psi2 = ca.if_else(ok, psi2, 1.0)
    return psi2, ca.sqrt(psi2)


def period_match_handover(model, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(psi_n^2, psi_n)`` of :func:`period_match_factors` as numbers for a Newmark run at
    ``dt`` s with ``simulation.girder_period_match`` on, else None. A pre-warped mode's
    discrete state is ``(q / psi^2, v / psi)`` of the physical one at its resonance (and
    ``q / psi^2`` statically), so a span handed to the closed-form free vibration (true
    stiffness) starts from ``(psi^2 q, psi v)``."""
    if not model.params.simulation.girder_period_match or not len(model.omega_modes):
        return None
    kf, cf = period_match_factors(model, RunInputs(dt_s=float(dt), period_match=1.0).vector())
    return np.asarray(kf, float).ravel(), np.asarray(cf, float).ravel()


def girder_function(model, n_spans: int, n_loads: int | None = None) -> ca.Function:
    """Modal girder equations (eqs 10-12) of ``n_spans`` spans under ``n_loads`` point
    loads (default: the K magnets).

    ``girder(qg, vg, G[K], Phi[K x ng], dPhi[K x ng], p) -> (Fg[ng], w[K], wdot[K])``

    ``Fg`` is the right-hand side of ``(m L/2) qg'' = Fg = Phi^T G - c_n qg' -
    (EI (n pi/L)^4 L/2) qg`` (eq 11 times L/2; ``c_n = Model.modal_damping``, c L/2 for the
    paper's mass-proportional damping, see ``guideway.damping_model``); ``w = Phi qg`` the
    deflection under the magnets (down positive) and ``wdot = Phi qg' + v dPhi qg`` its
    total rate; ``w`` and ``wdot`` do not depend on ``G``.
    ``Phi[k, j n]`` is the n-th mode shape of window span j at magnet k (zero when the
    magnet is not on that span or the span is rigid), ``dPhi`` its slope d/dx.
    """
    K = model.layout.n_magnets if n_loads is None else n_loads
    ng = n_spans * model.layout.n_modes
    qg, vg = ca.SX.sym("qg", ng), ca.SX.sym("vg", ng)
    G = ca.SX.sym("G", K)
    Phi, dPhi = ca.SX.sym("Phi", K, ng), ca.SX.sym("dPhi", K, ng)
    p = ca.SX.sym("p", N_INPUTS)
    kf, cf = period_match_factors(model, p)
    kn = ca.DM(np.tile(model.modal_stiffness, n_spans)) * ca.repmat(kf, n_spans, 1)
    cn = ca.DM(np.tile(model.modal_damping, n_spans)) * ca.repmat(cf, n_spans, 1)
    Fg = Phi.T @ G - cn * vg - kn * qg
    w = Phi @ qg
    wdot = Phi @ vg + RunInputs.of(p).speed_m_s * (dPhi @ qg)
    return ca.Function("girder", [qg, vg, G, Phi, dPhi, p], [Fg, w, wdot],
                       ["qg", "vg", "G", "Phi", "dPhi", "p"], ["Fg", "w", "wdot"])


def plant_function(model, n_spans: int) -> ca.Function:
    """Coupled vehicle + ``n_spans`` girders: ``M q'' = F``, ``y' = g``.

    ``plant(q, v, y, Phi, dPhi, r, rdot, u, p) -> (F[n2], ydot, G, h, V, i, e)``: the one
    right-hand side every integrator and the linearisation use (``u``: see :attr:`core`).
    """
    lay = model.layout
    K, ng = lay.n_magnets, n_spans * lay.n_modes
    q, v = ca.SX.sym("q", 4 + ng), ca.SX.sym("v", 4 + ng)
    y = ca.SX.sym("y", lay.n_first)
    girder = model.girder_function(n_spans)
    Phi, dPhi = ca.SX.sym("Phi", K, ng), ca.SX.sym("dPhi", K, ng)
    r, rdot = ca.SX.sym("r", K), ca.SX.sym("rdot", K)
    u = ca.SX.sym("u", K)
    p = ca.SX.sym("p", N_INPUTS)
    _, w, wdot = girder(q[4:], v[4:], ca.SX.zeros(K), Phi, dPhi, p)
    Fv, ydot, G, h, V, i, e = model.core(q[:4], v[:4], y, w, wdot, r, rdot, u, p)
    Fg, _, _ = girder(q[4:], v[4:], G, Phi, dPhi, p)
    F = ca.vertcat(Fv, Fg)
    return ca.Function("plant", [q, v, y, Phi, dPhi, r, rdot, u, p], [F, ydot, G, h, V, i, e],
                       ["q", "v", "y", "Phi", "dPhi", "r", "rdot", "u", "p"],
                       ["F", "ydot", "G", "h", "V", "i", "e"])


def residual_scales(model, p: ca.SX) -> tuple:
    """Row scales that make the collocation residual dimensionless (docs/model.md).

    Force rows / G0, moment rows / (G0 l/2), girder rows / G0; first-order rows are
    rates: times (gamma_N dt) they are the state error of one step, divided by gamma0
    (flux), V0/(Ki + R0 h0 / 1 s) (integral) and V0 (delay states).
    """
    lay = model.layout
    half = model.params.vehicle.length_m / 2
    mech = np.concatenate([[1 / model.G0, 1 / (model.G0 * half), 1 / model.G0,
                            1 / (model.G0 * half)], np.full(lay.n_girder, 1 / model.G0)])
    K = lay.n_magnets
    ki = RunInputs.of(p).ki
    R0h0 = model.V0 / model.gamma0
    first = ca.vertcat(ca.DM.ones(K) / model.gamma0, ca.DM.ones(K) * (ki + R0h0) / model.V0,
                       ca.DM.ones(lay.n_deriv) / model.gamma0, ca.DM.ones(lay.n_delay) / model.V0)
    return ca.DM(mech), first
