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
from functools import cached_property, partial

import casadi as ca
import numpy as np
import scipy.linalg

from ..errors import ParameterError
from . import aero as aero_mod
from . import irregularity as irr
from . import plant
from .inputs import SIZE as N_INPUTS
from .inputs import RunInputs
from .layout import VEHICLE_DOFS, Layout  # noqa: F401  (re-exported: model.Layout)
from .parameters import Parameters
from .structure import structural_key

__all__ = ["Layout", "Model", "VEHICLE_DOFS", "mode_shape_function", "window_shape_function",
           "kmh", "N_INPUTS", "schedule_band", "scheduled_gains", "require_one_gain_set"]



def kmh(speed_kmh: float) -> float:
    """km/h to m/s."""
    return speed_kmh / 3.6


def schedule_band(controller, speed_kmh: float) -> int | None:
    """The band of the controller's gain schedule a run at ``speed_kmh`` (km/h) uses: the
    number of switch speeds <= it (a switch speed opens the upper band); None: no schedule."""
    v = controller.schedule_speeds_kmh
    return None if not v else sum(1 for s in v if s <= speed_kmh)


def scheduled_gains(controller, speed_kmh: float) -> dict:
    """kp, ki, gap_gain, gap_rate_gain of a run at ``speed_kmh`` (km/h): the schedule band's
    (:func:`schedule_band`; units of the scalar fields), else the scalar gains."""
    c, i = controller, schedule_band(controller, speed_kmh)
    if i is None:
        return dict(kp=c.kp, ki=c.ki, gap_gain=c.gap_gain, gap_rate_gain=c.gap_rate_gain)
    return {k: float(getattr(c, f"schedule_{k}")[i])
            for k in ("kp", "ki", "gap_gain", "gap_rate_gain")}


def require_one_gain_set(controller, what: str) -> None:
    """Refuse (ParameterError) a controller with a gain schedule for ``what``, an analysis
    of one gain set (the Z-N tuning, the stability study, the modal convergence study):
    its gains would otherwise be mixed between bands."""
    if controller.schedule_speeds_kmh:
        raise ParameterError(
            f"controller.schedule_speeds_kmh = {list(controller.schedule_speeds_kmh)}: {what} "
            "analyses one gain set; give a parameter file without a gain schedule (one "
            "band's gains as controller.kp, ki, gap_gain, gap_rate_gain)",
            argument="params")


def mode_shape_function(span_length: float, n_modes: int) -> ca.Function:
    """``mode_shapes(xi) -> (phi[n], dphi_dx[n])``: sin(n pi xi/L) and its slope, zero off-span.

    ``xi`` is the local coordinate of one span (0 at its left support); outside
    ``0 <= xi < L`` both outputs are zero (the Heaviside window of eqs 1 and 12). The
    higher modes come from sin and cos of pi xi / L by the angle-sum rule (a third of the
    transcendental calls with three modes; equal to the direct sines to a few 1e-15, a
    test for up to 8 modes).
    """
    xi = ca.SX.sym("xi")
    phi, dphi = _shapes(xi, _on_span(xi, span_length), span_length, n_modes)
    return ca.Function("mode_shapes", [xi], [phi, dphi], ["xi"], ["phi", "dphi_dx"])


def _on_span(xi, span_length: float):
    """``0 <= xi < L``: the point is on the span (SX)."""
    return ca.logic_and(xi >= 0, xi < span_length)


def _shapes(xi, on, span_length: float, n_modes: int):
    """sin(n pi xi/L) and n pi/L cos(n pi xi/L), n = 1..n_modes (SX columns), zero where
    ``on`` is false (:func:`mode_shape_function`)."""
    theta = math.pi * xi / span_length
    # zero off-span from the first mode on (the generated code then skips sin and cos there)
    s, c = [ca.if_else(on, ca.sin(theta), 0)], [ca.if_else(on, ca.cos(theta), 0)]
    for _ in range(1, n_modes):   # sin, cos of (n + 1) theta by the angle-sum rule: 2 sin/cos
        s.append(s[-1] * c[0] + c[-1] * s[0])           # a point instead of 2 n (round-off)
        c.append(c[-1] * c[0] - s[-2] * s[0])
    k = ca.DM(np.arange(1, n_modes + 1) * math.pi / span_length)
    return ca.vertcat(*s), k * ca.vertcat(*c)


def window_shape_function(span_length: float, n_modes: int, offsets, n_window: int,
                          n_spans: int, modal: bool) -> ca.Function:
    """``window_shapes([x_mid; s]) -> [vec Phi; vec dPhi]``: the mode-shape rows of the
    Newmark step's forcing (:func:`~maglev_ctrl.solvers.newmark.model_rhs`) with the frame
    midpoint at ``x_mid`` (m, x = 0 at the left support of span 1) and the window starting
    at span ``s`` (0-based). ``Phi[k, j nm + n - 1]`` = :func:`mode_shape_function`'s
    ``phi[n]`` of magnet ``k`` (at ``x_mid + offsets[k]``) on window span ``j`` (local
    coordinate ``x_k - (s + j) L``), zero where the magnet is off that span or the span is
    rigid (outside ``0 .. n_spans - 1``, or ``modal`` false); ``dPhi`` the slopes, 1/m.

    A magnet is on one span of the window at most, so sin and cos are evaluated once per
    magnet, at the span it is on: the same expressions as :func:`mode_shape_function` at
    the same local coordinate (the same numbers), half the transcendental calls of
    evaluating every window span (two spans)."""
    u = ca.SX.sym("u", 2)
    x_mid, s = u[0], u[1]
    K, nm, L = len(offsets), n_modes, span_length
    Phi, dPhi = ca.SX.zeros(K, n_window * nm), ca.SX.zeros(K, n_window * nm)
    if modal:
        for k, d in enumerate(np.asarray(offsets, float)):
            x = x_mid + float(d)
            xi = [x - (s + j) * L for j in range(n_window)]
            on = [ca.logic_and(_on_span(xi[j], L),
                               ca.logic_and(s + j >= 0, s + j < n_spans)) for j in range(n_window)]
            here, anywhere = xi[-1], on[-1]
            for j in reversed(range(n_window - 1)):     # the span the magnet is on
                here, anywhere = ca.if_else(on[j], xi[j], here), ca.logic_or(on[j], anywhere)
            phi, dphi = _shapes(here, anywhere, L, nm)
            for j in range(n_window):
                Phi[k, j * nm:(j + 1) * nm] = ca.if_else(on[j], phi, 0).T
                dPhi[k, j * nm:(j + 1) * nm] = ca.if_else(on[j], dphi, 0).T
    return ca.Function("window_shapes", [u], [ca.vertcat(ca.vec(Phi), ca.vec(dPhi))],
                       ["u"], ["shapes"])


def pade_delay(tau: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of the ``[order/order]`` Pade approximant of the delay
    ``exp(-s tau)`` (tau s > 0, order >= 1): the coefficients of Golub and van Loan's
    Algorithm 11.3.1 (as ``control.pade`` computes them, same operations), realised in the
    controllable canonical form (as ``scipy.signal.tf2ss``, which ``control.tf2ss`` uses
    without Slycot). The same matrices, bit for bit, as python-control's (test), without
    importing it (1-2 s) into every process that builds a model, and the same whether
    Slycot is installed or not (``control.tf2ss`` realises otherwise with it)."""
    num, den = [0.0] * (order + 1), [0.0] * (order + 1)
    num[-1] = den[-1] = 1.0
    cn = cd = 1.0
    for k in range(1, order + 1):
        cn *= -tau * (order - k + 1) / (2 * order - k + 1) / k
        cd *= tau * (order - k + 1) / (2 * order - k + 1) / k
        num[order - k], den[order - k] = cn, cd
    num = np.array([x / den[0] for x in num])
    den = np.array([x / den[0] for x in den])
    A = np.vstack([-den[1:][None, :], np.eye(order - 1, order)])
    B = np.eye(order, 1)
    C = num[None, 1:] - np.outer(num[:1], den[1:])
    return A, B, C, num[:1].reshape(1, 1)


def _modal_damping(g, modal_mass: float, modal_stiffness: np.ndarray,
                   omega: np.ndarray) -> np.ndarray:
    """Modal damping coefficient c_n of each mode (N s/m) under ``guideway.damping_model``:
    'mass' c L/2 (the paper's c per unit length, eq 11 times L/2); 'rayleigh' C = a M + b K,
    c_n = a m_n + b k_n; 'modal' c_n = 2 zeta_n omega_n m_n (docs/model.md s.8)."""
    if g.damping_model == "mass":
        return np.full(len(omega), g.damping_Ns_m2 * g.span_length_m / 2.0)
    if g.damping_model == "rayleigh":
        a, b = g.rayleigh_coefficients()
        return a * modal_mass + b * modal_stiffness
    zeta = np.asarray(g.modal_damping_ratio, dtype=float)       # one value, or one per mode
    zeta = np.full(len(omega), zeta[0]) if len(zeta) == 1 else zeta[:len(omega)]
    return 2.0 * zeta * omega * modal_mass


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
        self.layout = Layout.of(params)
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
        self.modal_stiffness = g.flexural_rigidity_Nm2 * (n * math.pi / L) ** 4 * L / 2.0
        self.omega_modes = np.sqrt(self.modal_stiffness / self.modal_mass)  # rad/s
        self.modal_damping = _modal_damping(g, self.modal_mass, self.modal_stiffness,
                                            self.omega_modes)  # N s/m, per mode
        # Pade realisation of the loop delay (one per magnet)
        c = params.controller
        if self.layout.pade_order:
            A, B, C, D = pade_delay(c.loop_delay_s, c.pade_order)
            # balance the companion form (its entries span tau^-n): same transfer function,
            # states of comparable size, a well-conditioned Newton matrix
            A_, T = scipy.linalg.matrix_balance(A, permute=False)
            Ti = np.linalg.inv(T)
            self.delay_ss = (A_, Ti @ B, C @ T, D)
        else:
            self.delay_ss = None
        self.mode_shapes = mode_shape_function(L, g.modes_per_span)
        self._functions: dict = {}

    @property
    def modal_damping_ratio(self) -> np.ndarray:
        """zeta_n = c_n / (2 (m L/2) omega_n) of each girder mode (mode 1 first), from the
        model's own modal constants."""
        return self.modal_damping / (2.0 * self.modal_mass * self.omega_modes)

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
    def structural_key(self) -> str:
        """:func:`~maglev_ctrl.physics.structure.structural_key` of the parameters: models
        with the same key share one compiled Newmark step and, at the same run inputs, one
        trim."""
        return structural_key(self.params)

    @cached_property
    def rail_irregularity_fast(self) -> irr.HermiteProfile:
        """The same profile, tabulated once for fast numerical evaluation along a run."""
        return irr.tabulated(*self.rail_table_args(), grid=self.rail_irregularity_grid)

    def rail_table_args(self) -> tuple:
        """``(Irregularity, x_start m, x_lo m, x_hi m, spacing m)`` of
        :attr:`rail_irregularity_fast` (:func:`~maglev_ctrl.physics.irregularity.tabulated`):
        :attr:`rail_irregularity`'s profile on the route with the magnets' extent either
        side, 50 points a shortest wavelength, evaluated by :attr:`rail_irregularity_grid`."""
        g, s = self.params.guideway, self.params.simulation
        extent = float(self.offsets.max() - self.offsets.min())
        lo = self.x_front_start - extent - 1.0
        hi = g.n_spans * g.span_length_m + s.departure_m + extent + 1.0
        return (self.params.irregularity, self.x_front_start, lo, hi,
                self.params.irregularity.wavelength_min_m / 50.0)

    @property
    def rail_irregularity_grid(self):
        """``grid(x0, h, n) -> (r, dr/dx)``: :attr:`rail_irregularity` at the uniform grid
        ``x0 + h * arange(n)`` (m), by :func:`~maglev_ctrl.physics.irregularity.on_grid`
        (the same profile, equal to round-off)."""
        return partial(irr.on_grid, self.params.irregularity, self.x_front_start)

    def mass_diagonal(self, n_spans: int | None = None) -> np.ndarray:
        """Diagonal of M for ``q`` (kg, kg m^2, then modal masses m L/2) for ``n_spans`` spans
        (default: the window)."""
        n = self.layout.n_window if n_spans is None else n_spans
        return np.concatenate([self.mass_vehicle, np.full(n * self.layout.n_modes, self.modal_mass)])

    def run_inputs(self, speed_kmh: float, aero_on: bool | None = None, dt: float | None = None,
                   gains: dict | None = None) -> RunInputs:
        """The run-time inputs from the parameters, with ``speed_kmh`` (km/h), the aero switch,
        the step (s) and ``gains`` (any of kp, ki, kd, gap_gain, gap_rate_gain) overriding.
        The controller's gains at that speed: its schedule's band (:func:`scheduled_gains`),
        or the scalar gains without a schedule."""
        c, s = self.params.controller, self.params.simulation
        allowed = ("kp", "ki", "kd", "gap_gain", "gap_rate_gain")
        unknown = sorted(set(gains or {}) - set(allowed))
        if unknown:
            raise ParameterError(f"unknown gain {unknown[0]!r}: allowed " + ", ".join(allowed),
                                 argument="gains")
        gains = dict(dict(scheduled_gains(c, speed_kmh), kd=c.kd), **(gains or {}))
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
        """Vehicle, magnets, controller, delay, aero (:func:`~.plant.core_function`)."""
        return plant.core_function(self)

    @cached_property
    def girder(self) -> ca.Function:
        """Modal girder equations of the spans in the window (:func:`~.plant.girder_function`)."""
        return self.girder_function(self.layout.n_window)

    @cached_property
    def plant(self) -> ca.Function:
        """The coupled plant on the window of spans (:func:`~.plant.plant_function`)."""
        return self.plant_function(self.layout.n_window)

    @cached_property
    def plant_all_spans(self) -> ca.Function:
        """The coupled plant with every span of the guideway (the reference integrator's)."""
        return self.plant_function(self.params.guideway.n_spans)

    def girder_function(self, n_spans: int, n_loads: int | None = None) -> ca.Function:
        """:func:`~.plant.girder_function` for ``n_spans`` spans and ``n_loads`` loads."""
        return plant.girder_function(self, n_spans, n_loads)

    def plant_function(self, n_spans: int) -> ca.Function:
        """:func:`~.plant.plant_function` coupling the vehicle with ``n_spans`` spans."""
        return plant.plant_function(self, n_spans)

    def residual_scales(self, p) -> tuple:
        """Row scales of the collocation residual (:func:`~.plant.residual_scales`)."""
        return plant.residual_scales(self, p)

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
