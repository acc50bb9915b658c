"""The one nonlinear model of vehicle, magnets, controller, guideway and aerodynamics (CasADi).

Everything that integrates, linearises or studies the plant calls the CasADi functions built
here; nothing else states the physics. See ``docs/model.md`` for the derivation and the sign
conventions; equation numbers are the paper's.

Coordinates and signs
---------------------
* ``u_b, theta_b`` levitation frame, ``u_v, theta_v`` car body: heave upward positive from the
  static position, pitch nose-up positive (front rises), so a point at ``d`` ahead of the
  midpoint rises by ``u + d theta``. ``d_k`` (> 0 ahead) are the magnet offsets.
* girder deflection ``w`` downward positive (eq 1: the magnet force G_k pulls the rail down),
  modal coordinates ``q_jn`` of eq 10 with mode shapes ``sin(n pi xi / L)`` in the span's
  local coordinate ``xi`` (erratum 6).
* rail irregularity ``r`` upward positive (rail elevation).
* gap (magnet below the rail, EMS):  h_k = h0 - (u_b + d_k theta_b) + r(x_k) - w(x_k)
  (errata 1-2; ``paper_literal``: h_k = h0 + (u_b + d_k theta_b) + r(x_k), eq 8 as printed).

State of the model
------------------
* second-order DOFs ``q = [u_b, theta_b, u_v, theta_v, q_girder...]`` with constant diagonal
  mass matrix ``M``; the girder DOFs are those of the spans in a *window* that moves with the
  vehicle (the spans under the magnets); spans outside it carry no magnet and vibrate freely;
* first-order states ``y = [gamma_1..K, z_1..K, x_delay...]``: flux gamma_k = i_k/h_k (eq 6),
  flux-error integral z_k (eq 7), Pade states of the loop delay.

The magnet positions, hence the mode-shape values at the magnets, and the irregularity under
them are functions of time only; integrators pass them in (``Phi``, ``dPhi``, ``r``, ``rdot``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.linalg

from ..errors import ParameterError
from . import aero as aero_mod
from . import irregularity as irr
from .inputs import SIZE as N_INPUTS
from .inputs import RunInputs
from .parameters import Parameters

__all__ = ["Layout", "Model", "VEHICLE_DOFS", "mode_shape_function", "kmh", "N_INPUTS"]

VEHICLE_DOFS = ("u_b", "theta_b", "u_v", "theta_v")


def kmh(speed_kmh: float) -> float:
    """km/h to m/s."""
    return speed_kmh / 3.6


def mode_shape_function(span_length: float, n_modes: int) -> ca.Function:
    """``mode_shapes(xi) -> (phi[n], dphi_dx[n])``: sin(n pi xi/L) and its slope, zero off-span.

    ``xi`` is the local coordinate of one span (0 at its left support); outside
    ``0 <= xi < L`` both outputs are zero (the Heaviside window of eqs 1 and 12).
    """
    xi = ca.SX.sym("xi")
    n = ca.DM(np.arange(1, n_modes + 1))
    on = ca.logic_and(xi >= 0, xi < span_length)
    phi = ca.if_else(on, ca.sin(n * math.pi * xi / span_length), 0)
    dphi = ca.if_else(on, (n * math.pi / span_length) * ca.cos(n * math.pi * xi / span_length), 0)
    return ca.Function("mode_shapes", [xi], [phi, dphi], ["xi"], ["phi", "dphi_dx"])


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


class Model:
    """CasADi functions of the plant for one parameter set.

    Structural parameters (masses, stiffnesses, geometry, tables, delay) are constants of the
    functions; the run-time inputs ``p`` (:class:`~maglev_ctrl.physics.inputs.RunInputs`:
    speed, step, gains, aero switch, tolerance) are an input, so one build serves every speed
    and every gain.

    Functions that other modules build on the model (the linearisation, the trim solver, the
    Newmark step) are kept on it with :meth:`cached`: built on first use, once per model.
    """

    def __init__(self, params: Parameters):
        self.params = params
        v, g, mg = params.vehicle, params.guideway, params.magnet
        self.offsets = np.array(params.magnet_offsets_m)
        extent = float(self.offsets.max() - self.offsets.min())
        n_window = int(math.floor(extent / g.span_length_m)) + 2
        c = params.controller
        self.layout = Layout(v.n_magnets, g.modes_per_span, n_window,
                             c.pade_order if c.loop_delay_s > 0 else 0, c.kd > 0)
        self.table = aero_mod.load_table(params.aero.table)
        self.G0 = params.magnet_force0_N
        self.kappa0 = params.kappa0
        self.gamma0 = params.gamma0
        self.Gamma0 = 2.0 * self.kappa0  # eq 6
        self.V0 = mg.coil_resistance_ohm * mg.nominal_current_A
        l = v.length_m
        self.mass_vehicle = np.array([
            v.frame_mass_per_length_kg_m * l + v.n_magnets * v.magnet_mass_kg,
            v.frame_mass_per_length_kg_m * l ** 3 / 12 + v.magnet_mass_kg * np.sum(self.offsets ** 2),
            v.body_mass_per_length_kg_m * l,
            v.body_mass_per_length_kg_m * l ** 3 / 12,
        ])
        self.weight_N = params.weight_per_length_N_m * l
        L = g.span_length_m
        n = np.arange(1, g.modes_per_span + 1)
        self.modal_mass = g.mass_per_length_kg_m * L / 2.0
        self.modal_damping = g.damping_Ns_m2 * L / 2.0
        self.modal_stiffness = g.flexural_rigidity_Nm2 * (n * math.pi / L) ** 4 * L / 2.0
        self.omega_modes = np.sqrt(self.modal_stiffness / self.modal_mass)  # rad/s
        # Pade realisation of the loop delay (a control.StateSpace, one per magnet)
        if self.layout.pade_order:
            import control

            num, den = control.pade(c.loop_delay_s, c.pade_order)
            ss = control.tf2ss(control.tf(num, den))
            # balance the companion form (its entries span tau^-n): same transfer function,
            # states of comparable size, a well-conditioned Newton matrix
            A_, T = scipy.linalg.matrix_balance(np.asarray(ss.A), permute=False)
            Ti = np.linalg.inv(T)
            self.delay_ss = (A_, Ti @ np.asarray(ss.B), np.asarray(ss.C) @ T, np.asarray(ss.D))
        else:
            self.delay_ss = None
        self.mode_shapes = mode_shape_function(L, g.modes_per_span)
        self._functions: dict = {}

    def cached(self, key, build):
        """``build()`` on first use for ``key``, then the same object (CasADi Functions and
        the integrators built on this model)."""
        fun = self._functions.get(key)
        if fun is None:
            fun = self._functions[key] = build()
        return fun

    # ---------------------------------------------------------------------------------------
    @property
    def x_front_start(self) -> float:
        """Front-magnet position at t = 0 (x = 0: left support of span 1), m."""
        return -self.params.simulation.approach_m

    @cached_property
    def rail_irregularity(self) -> ca.Function:
        """``rail_irregularity(x) -> (r, dr/dx)``: the eq 14 profile, ramping in at the front
        magnet's start position (so a trimmed start sees none)."""
        return irr.profile_function(self.params.irregularity, self.x_front_start)

    @cached_property
    def rail_irregularity_fast(self) -> irr.HermiteProfile:
        """The same profile, tabulated once for fast numerical evaluation along a run."""
        g, s = self.params.guideway, self.params.simulation
        extent = float(self.offsets.max() - self.offsets.min())
        lo = self.x_front_start - extent - 1.0
        hi = g.n_spans * g.span_length_m + s.departure_m + extent + 1.0
        return irr.HermiteProfile(self.rail_irregularity, lo, hi,
                                  self.params.irregularity.wavelength_min_m / 50.0)

    def mass_diagonal(self, n_spans: int | None = None) -> np.ndarray:
        """Diagonal of M for ``q`` (kg, kg m^2, then modal masses m L/2) for ``n_spans`` spans
        (default: the window)."""
        n = self.layout.n_window if n_spans is None else n_spans
        return np.concatenate([self.mass_vehicle, np.full(n * self.layout.n_modes, self.modal_mass)])

    def run_inputs(self, speed_kmh: float, aero_on: bool | None = None, dt: float | None = None,
                   gains: dict | None = None) -> RunInputs:
        """The run-time inputs from the parameters, with ``speed_kmh`` (km/h), the aero switch,
        the step (s) and ``gains`` (any of kp, ki, kd, gap_gain, gap_rate_gain) overriding."""
        c, s = self.params.controller, self.params.simulation
        allowed = ("kp", "ki", "kd", "gap_gain", "gap_rate_gain")
        unknown = sorted(set(gains or {}) - set(allowed))
        if unknown:
            raise ParameterError(f"unknown gain {unknown[0]!r}: allowed " + ", ".join(allowed),
                                 argument="gains")
        gains = dict(dict(kp=c.kp, ki=c.ki, gap_gain=c.gap_gain, gap_rate_gain=c.gap_rate_gain,
                          kd=c.kd), **(gains or {}))
        if gains["kd"] and not self.layout.derivative:
            raise ParameterError("a derivative gain needs a model built with controller.kd > 0 "
                                 "(it adds the derivative-filter states)", argument="gains")
        on = self.params.aero.enabled if aero_on is None else aero_on
        return RunInputs(speed_m_s=kmh(speed_kmh), dt_s=s.dt_s if dt is None else dt,
                         kp=gains["kp"], ki=gains["ki"], gap_gain=gains["gap_gain"],
                         gap_rate_gain=gains["gap_rate_gain"], aero_on=1.0 if on else 0.0,
                         tol=s.unbalanced_tol, kd=gains["kd"])

    # ---------------------------------------------------------------------------------------
    @cached_property
    def core(self) -> ca.Function:
        """The plant: forces on the vehicle DOFs, first-order rates, and magnet quantities.

        ``core(qv[4], vv[4], y, w[K], wdot[K], r[K], rdot[K], u[K], p) ->
        (Fv[4], ydot, G[K], h[K], V[K], i[K], e[K])``

        * ``Fv``: right-hand side of ``M_v qv'' = Fv`` (eqs 3-4 with errata 3-5): suspension,
          magnet forces, weight, aerodynamic loads; N and N m.
        * ``ydot``: eq 6 (flux), eq 7 (integral of the flux error), Pade delay states.
        * ``G`` magnet forces (eq 5, N, up on the frame, down on the rail), ``h`` gaps (m),
          ``V`` coil voltages after the delay (V), ``i = gamma h`` currents (A), ``e`` the
          flux error ``gamma_ref - gamma`` the controller acts on (A/m).

        ``w, wdot``: girder deflection under the magnets, downward positive, and its total
        time derivative; ``r, rdot``: rail irregularity under the magnets and its total time
        derivative (both m, m/s); ``u``: an external voltage command added to the
        controller's (V; zero in runs, the input of the linearised loop).
        """
        P = self.params
        K, lay = self.layout.n_magnets, self.layout
        v = P.vehicle
        literal = P.simulation.paper_literal
        qv, vv = ca.SX.sym("qv", 4), ca.SX.sym("vv", 4)
        y = ca.SX.sym("y", lay.n_first)
        w, wdot = ca.SX.sym("w", K), ca.SX.sym("wdot", K)
        r, rdot = ca.SX.sym("r", K), ca.SX.sym("rdot", K)
        u = ca.SX.sym("u", K)
        p = ca.SX.sym("p", N_INPUTS)
        ri = RunInputs.of(p)
        speed, kp, ki, gh, gd, aero_on, kd = (ri.speed_m_s, ri.kp, ri.ki, ri.gap_gain,
                                               ri.gap_rate_gain, ri.aero_on, ri.kd)
        u_b, th_b, u_v, th_v = qv[0], qv[1], qv[2], qv[3]
        du_b, dth_b, du_v, dth_v = vv[0], vv[1], vv[2], vv[3]
        d = ca.DM(self.offsets)
        gamma, z = y[:K], y[K:2 * K]
        h0 = P.magnet.nominal_gap_m

        # gap, eq 8 with errata 1-2 (physics-notes s.2)
        rise = u_b + d * th_b
        drise = du_b + d * dth_b
        if literal:
            h = h0 + rise + r
            dh = drise + rdot
        else:
            h = h0 - rise + r - w
            dh = -drise + rdot - wdot
        # magnet force, eq 5: G = kappa0 (i/h)^2 = kappa0 gamma^2
        G = self.kappa0 * gamma ** 2
        # controller, eq 7 + gap-dependent flux reference (physics-notes s.3)
        gamma_ref = self.gamma0 + gh * (h - h0) + gd * dh
        e = gamma_ref - gamma
        v_cmd = self.V0 + kp * e + ki * z + u
        ydot_filter = []
        if lay.derivative:   # Kd s / (1 + s Tf) on the flux error: x_f' = (e - x_f) / Tf
            tf = P.controller.derivative_filter_s
            xf = y[2 * K:3 * K]
            v_cmd = v_cmd + kd * (e - xf) / tf
            ydot_filter = [(e - xf) / tf]
        ydot_delay = []
        if self.delay_ss is not None:
            A, B, C, D = (ca.DM(m) for m in self.delay_ss)
            xd = ca.reshape(y[2 * K + lay.n_deriv:], lay.pade_order, K)
            volt = []
            for k in range(K):
                ydot_delay.append(A @ xd[:, k] + B * v_cmd[k])
                volt.append(C @ xd[:, k] + D * v_cmd[k])
            V = ca.vertcat(*volt)
        else:
            V = v_cmd
        # flux circuit, eq 6: Gamma0 d(i/h)/dt + R0 i = V,  i = gamma h
        current = gamma * h
        dgamma = (V - P.magnet.coil_resistance_ohm * current) / self.Gamma0
        # aerodynamics, eq 13 (erratum 5: on the car body unless applied_to = 'frame')
        on_frame = literal or P.aero.applied_to == "frame"
        th_aero, du_aero = (th_b, du_b) if on_frame else (th_v, du_v)
        alpha = th_aero
        if P.aero.heave_induced_angle:
            alpha = alpha - du_aero / ca.fmax(speed, 1e-3)
        lift, moment = aero_mod.loads(P.aero, self.table, speed, alpha, aero_on)
        # vehicle, eqs 3-4 with total quantities (errata 3-4)
        l = v.length_m
        kh, ch = v.suspension_stiffness_N_m2 * l, v.suspension_damping_Ns_m2 * l
        kt, ct = v.suspension_stiffness_N_m2 * l ** 3 / 12, v.suspension_damping_Ns_m2 * l ** 3 / 12
        f_heave = -ch * (du_b - du_v) - kh * (u_b - u_v)
        f_pitch = -ct * (dth_b - dth_v) - kt * (th_b - th_v)
        Fv = ca.vertcat(
            f_heave + ca.sum1(G) - self.weight_N + (lift if on_frame else 0),
            f_pitch + ca.dot(d, G) + (moment if on_frame else 0),
            -f_heave + (0 if on_frame else lift),
            -f_pitch + (0 if on_frame else moment),
        )
        ydot = ca.vertcat(dgamma, e, *ydot_filter, *ydot_delay)
        return ca.Function("core", [qv, vv, y, w, wdot, r, rdot, u, p],
                           [Fv, ydot, G, h, V, current, e],
                           ["qv", "vv", "y", "w", "wdot", "r", "rdot", "u", "p"],
                           ["Fv", "ydot", "G", "h", "V", "i", "e"])

    @cached_property
    def girder(self) -> ca.Function:
        """Modal girder equations of the spans in the window (see :meth:`girder_function`)."""
        return self.girder_function(self.layout.n_window)

    @cached_property
    def plant(self) -> ca.Function:
        """The coupled plant on the window of spans (see :meth:`plant_function`)."""
        return self.plant_function(self.layout.n_window)

    @cached_property
    def plant_all_spans(self) -> ca.Function:
        """The coupled plant with every span of the guideway (the reference integrator's)."""
        return self.plant_function(self.params.guideway.n_spans)

    def girder_function(self, n_spans: int, n_loads: int | None = None) -> ca.Function:
        """Modal girder equations (eqs 10-12) of ``n_spans`` spans under ``n_loads`` point
        loads (default: the K magnets).

        ``girder(qg, vg, G[K], Phi[K x ng], dPhi[K x ng], p) -> (Fg[ng], w[K], wdot[K])``

        ``Fg`` is the right-hand side of ``(m L/2) qg'' = Fg = Phi^T G - (c L/2) qg' -
        (EI (n pi/L)^4 L/2) qg`` (eq 11 times L/2); ``w = Phi qg`` the deflection under the
        magnets (down positive) and ``wdot = Phi qg' + v dPhi qg`` its total rate; ``w`` and
        ``wdot`` do not depend on ``G``.
        ``Phi[k, j n]`` is the n-th mode shape of window span j at magnet k (zero when the
        magnet is not on that span or the span is rigid), ``dPhi`` its slope d/dx.
        """
        K = self.layout.n_magnets if n_loads is None else n_loads
        ng = n_spans * self.layout.n_modes
        qg, vg = ca.SX.sym("qg", ng), ca.SX.sym("vg", ng)
        G = ca.SX.sym("G", K)
        Phi, dPhi = ca.SX.sym("Phi", K, ng), ca.SX.sym("dPhi", K, ng)
        p = ca.SX.sym("p", N_INPUTS)
        kn = ca.DM(np.tile(self.modal_stiffness, n_spans))
        Fg = Phi.T @ G - self.modal_damping * vg - kn * qg
        w = Phi @ qg
        wdot = Phi @ vg + RunInputs.of(p).speed_m_s * (dPhi @ qg)
        return ca.Function("girder", [qg, vg, G, Phi, dPhi, p], [Fg, w, wdot],
                           ["qg", "vg", "G", "Phi", "dPhi", "p"], ["Fg", "w", "wdot"])

    def plant_function(self, n_spans: int) -> ca.Function:
        """Coupled vehicle + ``n_spans`` girders: ``M q'' = F``, ``y' = g``.

        ``plant(q, v, y, Phi, dPhi, r, rdot, u, p) -> (F[n2], ydot, G, h, V, i, e)``: the one
        right-hand side every integrator and the linearisation use (``u``: see :attr:`core`).
        """
        lay = self.layout
        K, ng = lay.n_magnets, n_spans * lay.n_modes
        q, v = ca.SX.sym("q", 4 + ng), ca.SX.sym("v", 4 + ng)
        y = ca.SX.sym("y", lay.n_first)
        girder = self.girder_function(n_spans)
        Phi, dPhi = ca.SX.sym("Phi", K, ng), ca.SX.sym("dPhi", K, ng)
        r, rdot = ca.SX.sym("r", K), ca.SX.sym("rdot", K)
        u = ca.SX.sym("u", K)
        p = ca.SX.sym("p", N_INPUTS)
        _, w, wdot = girder(q[4:], v[4:], ca.SX.zeros(K), Phi, dPhi, p)
        Fv, ydot, G, h, V, i, e = self.core(q[:4], v[:4], y, w, wdot, r, rdot, u, p)
        Fg, _, _ = girder(q[4:], v[4:], G, Phi, dPhi, p)
        F = ca.vertcat(Fv, Fg)
        return ca.Function("plant", [q, v, y, Phi, dPhi, r, rdot, u, p], [F, ydot, G, h, V, i, e],
                           ["q", "v", "y", "Phi", "dPhi", "r", "rdot", "u", "p"],
                           ["F", "ydot", "G", "h", "V", "i", "e"])

    # ---------------------------------------------------------------------------------------
    def residual_scales(self, p: ca.SX) -> tuple:
        """Row scales that make the collocation residual dimensionless (docs/model.md).

        Force rows / G0, moment rows / (G0 l/2), girder rows / G0; first-order rows are
        rates: times (gamma_N dt) they are the state error of one step, divided by gamma0
        (flux), V0/(Ki + R0 h0 / 1 s) (integral) and V0 (delay states).
        """
        lay = self.layout
        half = self.params.vehicle.length_m / 2
        mech = np.concatenate([[1 / self.G0, 1 / (self.G0 * half), 1 / self.G0,
                                1 / (self.G0 * half)], np.full(lay.n_girder, 1 / self.G0)])
        K = lay.n_magnets
        ki = RunInputs.of(p).ki
        R0h0 = self.V0 / self.gamma0
        first = ca.vertcat(ca.DM.ones(K) / self.gamma0, ca.DM.ones(K) * (ki + R0h0) / self.V0,
                           ca.DM.ones(lay.n_deriv) / self.gamma0, ca.DM.ones(lay.n_delay) / self.V0)
        return ca.DM(mech), first

    # ---------------------------------------------------------------------------------------
    def initial_guess(self) -> dict:
        """The aero-off equilibrium on a rigid rail: at rest, gamma = gamma0, z = 0 (exact)."""
        lay = self.layout
        K = lay.n_magnets
        y = np.zeros(lay.n_first)
        y[:K] = self.gamma0
        if self.delay_ss is not None:
            A, B, _, _ = self.delay_ss
            xd = -np.linalg.solve(A, B[:, 0] * self.V0)
            y[2 * K + lay.n_deriv:] = np.tile(xd, K)
        return dict(q=np.zeros(lay.n_second), y=y, u=np.zeros(K))

    def trim(self, p: RunInputs, Phi: np.ndarray | None = None, integral: bool | None = None):
        """The trimmed equilibrium (:func:`~maglev_ctrl.physics.trim.trim`)."""
        from .trim import trim

        return trim(self, p, Phi, integral)

    def equilibrium(self, p: RunInputs):
        """The trimmed start of a run: :meth:`trim` on the rigid approach."""
        return self.trim(p)
