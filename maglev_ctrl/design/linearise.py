"""Linearisation of the one model about its trimmed equilibrium, as python-control systems.

The plant is the model with its controller's PI (and D) part removed: the loop is open at
the voltage command ``u`` (V, added to ``V0``, one per magnet) and its output is the flux
error ``e = gamma_ref - gamma`` (A/m) the PI acts on, with the gap-feedback reference
(``g_h``, ``g_d``) and the loop delay (Pade) inside the plant. The matrices are CasADi
Jacobians of ``Model.plant`` -- the same function the integrators use; nothing here restates
the physics.

    x' = A x + B u,   [e; h] = C x + D u,   x = [q, q', gamma, x_delay]

The controller closes the loop with *positive* sign, u = C(s) e (eq 7: V = V0 + Kp e + ...),
so the return ratio in the usual negative-feedback convention is L(s) = -C(s) P(s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import control
import numpy as np

from ..errors import MaglevError
from ..physics.model import N_INPUTS, Model
from ..physics.trim import Trim

__all__ = ["LinearPlant", "linearize", "OPERATING_POINTS", "linearisation_function",
           "open_loop_symbols", "operating_point", "check_equilibrium"]

OPERATING_POINTS = ("approach", "midspan")


@dataclass
class LinearPlant:
    """The open-loop plant at one operating point.

    ``sys``: :class:`control.StateSpace` with inputs ``u_k`` (V), outputs ``e_k`` (A/m) then
    ``h_k`` (m). ``x0``: the operating point (``[q, q', gamma, x_delay]``); ``trim``: the
    model's :class:`~maglev_ctrl.physics.trim.Trim`; ``K``: number of magnets. The other
    fields describe the plant for reports: the loop delay (s) and its Pade order, the
    gap-feedback gains inside the plant, the paper-literal switch, the levitation-frame mass
    (kg), the vehicle weight (N), half the car length (m) and the nominal gap h0 (m); a
    textbook plant built by hand may leave them at their defaults.
    """

    sys: control.StateSpace
    state_names: list[str]
    input_names: list[str]
    output_names: list[str]
    x0: np.ndarray
    trim: Trim
    speed_kmh: float
    at: str
    aero: bool
    K: int
    delay_s: float = 0.0
    pade_order: int = 0
    gap_gain: float = 0.0
    gap_rate_gain: float = 0.0
    paper_literal: bool = False
    frame_mass_kg: float = math.nan
    weight_N: float = math.nan
    half_length_m: float = 1.0
    h0: float = math.nan

    @property
    def info(self) -> dict:
        """The plant's description as written in ``linear.json``."""
        return dict(delay_s=self.delay_s, pade_order=self.pade_order, gap_gain=self.gap_gain,
                    gap_rate_gain=self.gap_rate_gain, paper_literal=self.paper_literal,
                    trim_gap_m=[float(v) for v in self.trim.h],
                    trim_u_V=[float(v) for v in self.trim.u])

    @property
    def A(self) -> np.ndarray:
        return np.asarray(self.sys.A)

    @property
    def B(self) -> np.ndarray:
        return np.asarray(self.sys.B)

    @property
    def C(self) -> np.ndarray:
        return np.asarray(self.sys.C)

    @property
    def D(self) -> np.ndarray:
        return np.asarray(self.sys.D)

    @property
    def Ce(self) -> np.ndarray:
        """Rows of C for the flux errors (the loop's outputs)."""
        return self.C[:self.K]

    def to_json(self, model: Model | None = None) -> dict:
        """The plant as written in ``linear.json``; with the ``model`` it was linearised
        from, ``girder_modes``: each girder mode's frequency (Hz) and damping ratio from the
        model's modal constants (``Model.omega_modes``, ``Model.modal_damping_ratio``)."""
        data = dict(
            speed_kmh=self.speed_kmh, at=self.at, aero=self.aero,
            states=self.state_names, inputs=self.input_names, outputs=self.output_names,
            A=self.A.tolist(), B=self.B.tolist(), C=self.C.tolist(), D=self.D.tolist(),
            open_loop_eigenvalues=[[float(z.real), float(z.imag)] for z in np.linalg.eigvals(self.A)],
            units=dict(states="SI (m, rad, m/s, rad/s, A/m, V)", inputs="V", outputs="A/m, m"),
            info=self.info)
        if model is not None:
            modes = zip(model.omega_modes, model.modal_damping_ratio, strict=True)
            data["girder_modes"] = [
                dict(mode=n + 1, frequency_hz=float(w / (2 * math.pi)), damping_ratio=float(z))
                for n, (w, z) in enumerate(modes)]
        return data


def _mode_shapes_at(model: Model, at) -> tuple[np.ndarray, np.ndarray]:
    """Phi, dPhi of the window for a vehicle parked on the approach (``"approach"``: rigid
    rail), or with its midpoint at ``x / L = at`` (a float in [0, 1]; ``"midspan"`` = 0.5) of
    an interior span whose neighbours are girders too. The window's first span is the one
    under the rear magnet, as in a run."""
    lay = model.layout
    K, nm = lay.n_magnets, lay.n_modes
    Phi = np.zeros((K, lay.n_girder))
    dPhi = np.zeros((K, lay.n_girder))
    if at == "approach" or model.params.guideway.model == "rigid":
        return Phi, dPhi
    s = 0.5 if at == "midspan" else float(at)
    L = model.params.guideway.span_length_m
    x = s * L + model.offsets                       # magnets, from the span's left support
    first = math.floor(float(x.min()) / L + 1e-12)  # span under the rear magnet
    for w in range(lay.n_window):
        xi = x - (first + w) * L
        phi, dphi = model.mode_shapes(xi[None, :])
        Phi[:, w * nm:(w + 1) * nm] = np.asarray(phi).T
        dPhi[:, w * nm:(w + 1) * nm] = np.asarray(dphi).T
    return Phi, dPhi


def plant_state_indices(model: Model) -> np.ndarray:
    """Indices into ``y`` of the plant's first-order states: the fluxes and the delay states
    (the controller's own states, integrals and derivative filters, are left out)."""
    lay = model.layout
    K = lay.n_magnets
    return np.r_[np.arange(K), 2 * K + lay.n_deriv + np.arange(lay.n_delay)]


def linearisation_function(model: Model):
    """``linearisation(x, u, u_trim, Phi, dPhi, p) -> (A, B, C, D, x', [e; h])``, built once
    per model (kept on it) from ``Model.plant``: the open loop's Jacobians at any state."""
    return model.cached("linearisation", lambda: _build_linearisation(model))


def open_loop_symbols(model: Model) -> dict:
    """The open loop of ``Model.plant`` in the plant state ``x = [q, q', y_plant]`` (SX):
    the symbols ``x, u, u_trim, r, rd, Phi, dPhi, p`` and the expressions ``xdot``, ``acc``
    (the second-order accelerations), ``e`` (flux errors) and ``h`` (gaps). The one
    statement of the linearised plant that :func:`linearisation_function` and the robust
    design's Jacobians (:mod:`~maglev_ctrl.design.envelope`) differentiate."""
    lay = model.layout
    K, n2 = lay.n_magnets, lay.n_second
    keep_y = plant_state_indices(model)
    sym = dict(x=ca.SX.sym("x", 2 * n2 + len(keep_y)), u=ca.SX.sym("u", K),
               u_trim=ca.SX.sym("u_trim", K), r=ca.SX.sym("r", K), rd=ca.SX.sym("rd", K),
               Phi=ca.SX.sym("Phi", K, lay.n_girder), dPhi=ca.SX.sym("dPhi", K, lay.n_girder),
               p=ca.SX.sym("p", N_INPUTS))
    x = sym["x"]
    y = ca.SX.zeros(lay.n_first)
    for j, idx in enumerate(keep_y):
        y[int(idx)] = x[2 * n2 + j]
    F, ydot, _, h, _, _, e = model.plant(x[:n2], x[n2:2 * n2], y, sym["Phi"], sym["dPhi"],
                                         sym["r"], sym["rd"], sym["u"] + sym["u_trim"],
                                         sym["p"])
    acc = F / ca.DM(model.mass_diagonal())
    return dict(sym, xdot=ca.vertcat(x[n2:2 * n2], acc, ydot[keep_y.tolist()]), acc=acc,
                e=e, h=h)


def _build_linearisation(model: Model):
    s = open_loop_symbols(model)
    zK = ca.DM.zeros(model.layout.n_magnets)
    xdot, out = s["xdot"], ca.vertcat(s["e"], s["h"])
    outs = [ca.jacobian(xdot, s["x"]), ca.jacobian(xdot, s["u"]), ca.jacobian(out, s["x"]),
            ca.jacobian(out, s["u"]), xdot, out]
    args = [s["x"], s["u"], s["u_trim"], s["Phi"], s["dPhi"], s["p"]]
    # the rail is straight at a linearisation (r = r' = 0): substituted, not an input
    outs = ca.substitute(outs, [s["r"], s["rd"]], [zK, zK])
    return ca.Function("linearisation", args, outs)


def operating_point(model: Model, p, at) -> tuple:
    """``(Phi, dPhi, trim, x0)`` of the closed loop's trimmed equilibrium with run inputs
    ``p`` at ``at`` ("approach", "midspan" or x/L over a girder): the frozen mode shapes
    and slopes at the magnets, the :class:`~maglev_ctrl.physics.trim.Trim` and the plant
    state ``x0 = [q, 0, y_plant]`` about which the plant is linearised."""
    Phi, dPhi = _mode_shapes_at(model, at)
    trim = model.trim(p, Phi, integral=True)
    x0 = np.concatenate([trim.q, np.zeros(model.layout.n_second),
                         trim.y[plant_state_indices(model)]])
    return Phi, dPhi, trim, x0


def check_equilibrium(xd0, n2: int, where: str = "the operating point") -> None:
    """MaglevError unless the plant's state derivative ``xd0`` at the trim vanishes
    (velocities exactly, the rest to 1e-6)."""
    xd0 = np.asarray(xd0).ravel()
    if np.max(np.abs(xd0[:n2])) > 0 or not np.allclose(xd0[n2:], 0, atol=1e-6):
        raise MaglevError(f"{where} is not an equilibrium (max |x'| = "
                          f"{np.max(np.abs(xd0)):.3g})")


def linearize(model: Model, speed_kmh: float = 0.0, at: str = "approach", *,
              aero: bool | None = None, gains: dict | None = None) -> LinearPlant:
    """Linearise the open-loop plant about the closed loop's trimmed equilibrium.

    Parameters
    ----------
    model : the :class:`~maglev_ctrl.model.Model`
    speed_kmh : speed (km/h); enters through the steady aerodynamic load and the
        aerodynamic stiffness dC/dalpha, and through v dPhi/dx in the gap rate
    at : ``"approach"`` (rigid rail), ``"midspan"`` (vehicle centred on a girder) or a
        position x/L in [0, 1] of the vehicle midpoint over an interior girder; over a girder
        the mode shapes are frozen at that position (a quasi-static linearisation)
    aero : aerodynamic loads on/off (default ``aero.enabled``)
    gains : overrides of the gap-feedback gains ``gap_gain``, ``gap_rate_gain`` (part of the
        plant); the PI gains do not enter the plant
    """
    position = isinstance(at, (int, float)) and not isinstance(at, bool)
    if not position and at not in OPERATING_POINTS:
        raise MaglevError(f"at = {at!r}: choose one of {', '.join(OPERATING_POINTS)} or a "
                          "position x/L in [0, 1] over a girder",
                          argument="at")
    if position and not 0.0 <= at <= 1.0:
        raise MaglevError(f"at = {at!r} is out of range: a position x/L over a girder is in "
                          "[0, 1]", argument="at")
    if not (0.0 <= speed_kmh <= 2000.0) or not math.isfinite(speed_kmh):
        raise MaglevError(f"speed_kmh = {speed_kmh!r} is out of range: allowed >= 0 and <= 2000 "
                          "(km/h)", argument="speed_kmh")
    lay = model.layout
    K, n2 = lay.n_magnets, lay.n_second
    p = model.run_inputs(speed_kmh, aero_on=aero, gains=gains)
    Phi, dPhi, trim, x0 = operating_point(model, p, at)
    keep_y = plant_state_indices(model)
    p_open = p.open_loop().vector()             # Kp = Ki = Kd = 0: the PI is outside
    jac = linearisation_function(model)
    A, B, C, D, xd0, out0 = (np.asarray(a) for a in jac(x0, np.zeros(K), trim.u, Phi, dPhi,
                                                         p_open))
    check_equilibrium(xd0, n2)
    qn = lay.second_order_names()
    yn = lay.first_order_names()
    states = qn + [f"d{n}" for n in qn] + [yn[int(i)] for i in keep_y]
    inputs = [f"u_{k + 1}" for k in range(K)]
    outputs = [f"e_{k + 1}" for k in range(K)] + [f"h_{k + 1}" for k in range(K)]
    sys = control.ss(A, B, C, D, states=states, inputs=inputs, outputs=outputs,
                     name=f"maglev_{at if isinstance(at, str) else f'x{at:g}'}_{speed_kmh:g}kmh"
                     .replace(".", "p").replace("-", "m"))
    P = model.params
    return LinearPlant(sys, states, inputs, outputs, x0, trim, float(speed_kmh), at, p.aero, K,
                       delay_s=P.controller.loop_delay_s, pade_order=lay.pade_order,
                       gap_gain=float(p.gap_gain), gap_rate_gain=float(p.gap_rate_gain),
                       paper_literal=P.simulation.paper_literal,
                       frame_mass_kg=float(model.mass_vehicle[0]), weight_N=float(model.weight_N),
                       half_length_m=P.vehicle.length_m / 2, h0=P.magnet.nominal_gap_m)
