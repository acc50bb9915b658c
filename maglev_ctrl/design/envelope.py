"""The operating envelope of a levitation design and its hard constraints at every point.

An *envelope point* is the one model linearised about its trim (the loop open at the voltage
command, as in :mod:`~maglev_ctrl.design.linearise`) at one speed (the steady aerodynamic
load of that speed in the trim, its slopes in the Jacobian) and one vehicle position: the
rigid approach, or the vehicle's midpoint frozen at ``x / L`` over an interior girder. What
the robust design needs beyond a :class:`~maglev_ctrl.design.linearise.LinearPlant` is kept
in a :class:`DesignPlant`:

* the flux error with the gap-feedback reference *removed* (``Ce0``: ``gamma0 - gamma``)
  and, separately, the gap deviation ``Ch`` and the gap rate ``Cdh`` the reference is made
  of, so that ``e = (Ce0 + g_h Ch + g_d Cdh) x`` for any ``g_h, g_d`` (exact: the model's
  reference ``gamma0 + g_h (h - h0) + g_d h'`` is linear in both gains);
* the rail irregularity under each magnet, ``r_k`` and its time rate ``r_k'``, as a
  disturbance input ``w = [r; r']`` (``E``, and the direct terms ``Fe0, Fh, Fdh``);
* the car-body vertical acceleration at its centre (``Ca``, ``Fa``: what ISO 2631-1 weighs).

All matrices are CasADi Jacobians of ``Model.plant`` (nothing here restates the physics).
The trim depends on ``g_h`` when a steady aerodynamic load acts (the gaps settle at
``h0 + (gamma - gamma0) / g_h``), so a :class:`DesignPlant` is linearised about the trim of
the gains it was built with (``gains``).

**Hard constraints** at each point, for gains ``(kp, ki, g_h, g_d)`` (:func:`evaluate`):

* ``max_real_eig``: the largest real part over the closed-loop modes *coupled to the
  vehicle*: a mode whose eigenvector has a share below ``UNCOUPLED_SHARE`` (1e-8) outside the
  girder states is a girder no magnet is on (it decays at its own rate whatever the gains
  are) and is left out, as in :mod:`~maglev_ctrl.design.modes`;
* ``disk_margin``: the balanced (skew 0) disk margin loop-at-a-time (each magnet's loop
  broken at the voltage command with the others closed: ``alpha_k = 1 / max_w |S_kk - 1/2|``,
  ``S = (I + L)^-1``) and for all magnets together (``disk_margin_multi``: simultaneous,
  independent perturbations of every loop, ``1 / mu(S - I/2)`` with ``mu`` bounded above by
  the D-scaled largest singular value, :mod:`~maglev_ctrl.design.disk`);
* the gain, phase and delay margins and Ms as :func:`~maglev_ctrl.design.margins.margins`
  defines them (Ms: ``max_w sigma_max(S)``; delay margin: a delay common to all channels).

Every maximum over frequency is located between the grid points and every locus crossing
solved (:func:`evaluate`), on the frequency responses of :class:`Responses` (the point's
eigendecomposition, its constant parts cached).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import MaglevError
from ..physics.model import Model
from ..physics.trim import Trim
from .disk import refine_peak, refined_disk_margins
from .freqresp import ModalResponse, direct_response
from .linearise import (LinearPlant, check_equilibrium, open_loop_symbols, operating_point,
                        plant_state_indices)
from .margins import gain_window
from .modes import UNCOUPLED_SHARE

__all__ = [
    "CONSTRAINT_BOUNDS",
    "DEFAULT_POSITIONS",
    "GAIN_KEYS",
    "DesignPlant",
    "PointResult",
    "closed_loop_matrix",
    "coupled_max_real",
    "design_grid",
    "design_plant",
    "envelope",
    "envelope_model",
    "evaluate",
    "gains_of",
    "loop_gain",
]

#: the designed gains, in this order everywhere (kp V m/A, ki V m/(A s), g_h A/m per m,
#: g_d A s/m per m)
GAIN_KEYS = ("kp", "ki", "gap_gain", "gap_rate_gain")
#: frozen positions over a girder by default
DEFAULT_POSITIONS = 9
#: the hard constraints (issue 11): bound and sense
CONSTRAINT_BOUNDS = {"max_real_eig": -0.5,       # 1/s, vehicle-coupled modes, <=
                         "disk_margin": 0.67,        # loop-at-a-time, >=
                         "disk_margin_multi": 0.67,  # all magnets together, >=
                         "delay_margin_factor": 1.0,  # delay margin / loop delay, >=
                         "ms": 1.6}                  # peak sensitivity, <=


def gains_of(g) -> dict:
    """The four designed gains from a dict (missing g_h, g_d: error) or a sequence."""
    if isinstance(g, dict):
        return {k: float(g[k]) for k in GAIN_KEYS}
    return dict(zip(GAIN_KEYS, (float(v) for v in g), strict=True))


@dataclass
class DesignPlant:
    """One envelope point: the open loop and its disturbance and comfort channels.

    ``x' = A x + B u + E w``, ``e0 = Ce0 x + Fe0 w``, ``dh = Ch x + Fh w`` (gap deviation, m),
    ``h' = Cdh x + Fdh w`` (m/s), ``a = Ca x + Fa w`` (car-body centre, m/s^2); ``u`` the
    voltage command above V0 (V), ``w = [r_1..K, r'_1..K]`` (m, m/s). ``girder``: mask of
    the girder states; ``offsets``: magnet positions ahead of the vehicle midpoint (m).
    """

    speed_kmh: float
    at: str                       #: "approach" or "girder"
    position: float | None        #: x / L over the girder (None on the approach)
    modes_per_span: int
    K: int
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    Ce0: np.ndarray
    Ch: np.ndarray
    Cdh: np.ndarray
    Fe0: np.ndarray
    Fh: np.ndarray
    Fdh: np.ndarray
    Ca: np.ndarray
    Fa: np.ndarray
    state_names: list
    girder: np.ndarray
    offsets: np.ndarray
    trim: Trim
    gains: dict                   #: the gains whose trim this is
    delay_s: float
    pade_order: int
    h0: float
    delay_ss: tuple | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        where = "approach" if self.position is None else f"x/L = {self.position:.3g}"
        return f"{self.speed_kmh:g} km/h, {where}"

    def Ce(self, g: dict) -> np.ndarray:
        """Rows of the flux error ``e`` with the gap-feedback gains of ``g``."""
        return self.Ce0 + g["gap_gain"] * self.Ch + g["gap_rate_gain"] * self.Cdh

    def Fe(self, g: dict) -> np.ndarray:
        return self.Fe0 + g["gap_gain"] * self.Fh + g["gap_rate_gain"] * self.Fdh

    def linear_plant(self, g: dict) -> LinearPlant:
        """A :class:`LinearPlant` with the gap feedback of ``g`` (for ``margins``)."""
        import control

        K = self.K
        C = np.vstack([self.Ce(g), self.Ch])
        sys = control.ss(self.A, self.B, C, np.zeros((2 * K, K)))
        return LinearPlant(sys, list(self.state_names), [f"u_{k + 1}" for k in range(K)],
                           [f"e_{k + 1}" for k in range(K)] + [f"h_{k + 1}" for k in range(K)],
                           np.zeros(self.A.shape[0]), self.trim, self.speed_kmh,
                           "approach" if self.position is None else self.position,
                           self.speed_kmh > 0, K, delay_s=self.delay_s,
                           pade_order=self.pade_order, gap_gain=g["gap_gain"],
                           gap_rate_gain=g["gap_rate_gain"], h0=self.h0)


def _jacobian_function(model: Model):
    """``J(x, u_trim, Phi, dPhi, p) -> (A, B, E, Ce0, Fe0, Ch, Fh, Cdh, Fdh, Ca, Fa, x')``,
    built once per model from ``Model.plant`` (``p`` with Kp = Ki = Kd = g_h = g_d = 0)."""

    def build():
        K = model.layout.n_magnets
        s = open_loop_symbols(model)
        x, u, u_trim, r, rd, Phi, dPhi, p = (s[k] for k in ("x", "u", "u_trim", "r", "rd",
                                                           "Phi", "dPhi", "p"))
        xdot, acc, e = s["xdot"], s["acc"], s["e"]
        # e = gamma0 + g_h (h - h0) + g_d h' - gamma: its derivatives in g_h, g_d are the
        # gap deviation and the gap rate, as the model computes them
        from ..physics.inputs import FIELDS
        i_gh, i_gd = FIELDS.index("gap_gain"), FIELDS.index("gap_rate_gain")
        dev, rate = ca.jacobian(e, p[i_gh]), ca.jacobian(e, p[i_gd])
        w = ca.vertcat(r, rd)
        outs = [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(xdot, w)]
        for sig in (e, dev, rate):
            outs += [ca.jacobian(sig, x), ca.jacobian(sig, w)]
        outs += [ca.jacobian(acc[2], x), ca.jacobian(acc[2], w), xdot,
                 ca.jacobian(e, u)]
        zero = ca.DM.zeros(K)
        fun = ca.Function("design_jacobians", [x, u, u_trim, r, rd, Phi, dPhi, p], outs)
        return lambda *a: fun(a[0], zero, a[1], zero, zero, *a[2:])

    return model.cached("design_jacobians", build)


def design_plant(model: Model, speed_kmh: float, position: float | None, gains: dict, *,
                 aero: bool = True) -> DesignPlant:
    """The envelope point at ``speed_kmh`` (km/h; aero on at speed unless ``aero`` is False)
    on the approach (``position=None``) or frozen at ``x / L = position`` over a girder,
    linearised about the trim of ``gains`` (kp, ki, gap_gain, gap_rate_gain)."""
    g = gains_of(gains)
    at = "approach" if position is None else float(position)
    if position is not None and not 0.0 <= position <= 1.0:
        raise MaglevError(f"position = {position!r} is out of range: x/L in [0, 1]",
                          argument="positions")
    lay = model.layout
    K, n2 = lay.n_magnets, lay.n_second
    p = model.run_inputs(speed_kmh, aero_on=aero and speed_kmh > 0,
                         gains={"kp": g["kp"], "ki": g["ki"], "gap_gain": g["gap_gain"],
                                    "gap_rate_gain": g["gap_rate_gain"]})
    Phi, dPhi, trim, x0 = operating_point(model, p, at)
    p0 = p.open_loop().replace(gap_gain=0.0, gap_rate_gain=0.0).vector()
    out = [np.asarray(m) for m in _jacobian_function(model)(x0, trim.u, Phi, dPhi, p0)]
    A, B, E, Ce0, Fe0, Ch, Fh, Cdh, Fdh, Ca, Fa, xd0, De = out
    check_equilibrium(xd0, n2, f"the operating point at {speed_kmh:g} km/h")
    assert not np.any(De), "the flux error has no direct term in the voltage command"
    qn = lay.second_order_names()
    yn = lay.first_order_names()
    names = qn + [f"d{n}" for n in qn] + [yn[int(i)] for i in plant_state_indices(model)]
    girder = np.array([n.startswith(("q_w", "dq_w")) for n in names])
    P = model.params
    return DesignPlant(float(speed_kmh), "approach" if position is None else "girder",
                       None if position is None else float(position), lay.n_modes, K,
                       A, B, E, Ce0, Ch, Cdh, Fe0, Fh, Fdh, Ca, Fa, names, girder,
                       np.asarray(model.offsets, float), trim, g, P.controller.loop_delay_s,
                       lay.pade_order, P.magnet.nominal_gap_m, model.delay_ss)


def envelope_model(model: Model, extra_modes: int = 1) -> Model:
    """The model of the envelope: ``model`` with ``extra_modes`` more girder modes per span
    (default one: a verdict must survive one more mode, docs/design.md)."""
    if extra_modes == 0:
        return model
    P = model.params
    return Model(P.replace(**{"guideway.modes_per_span": P.guideway.modes_per_span
                              + extra_modes}))


def envelope(model: Model, gains: dict, *, speeds_kmh=(0.0, 300.0, 500.0, 700.0),
             positions: int = DEFAULT_POSITIONS, aero: bool = True,
             progress=None) -> list[DesignPlant]:
    """Every envelope point: the rigid approach and ``positions`` frozen positions x/L =
    0 ... 1 over a girder, at each of ``speeds_kmh``, linearised about the trim of ``gains``
    on ``model`` (its modes per span and damping)."""
    if positions < 2:
        raise MaglevError(f"positions = {positions}: at least 2 (x/L = 0 and 1)",
                          argument="positions")
    out = []
    for v in speeds_kmh:
        if progress:
            progress(f"linearising at {v:g} km/h")
        out.append(design_plant(model, float(v), None, gains, aero=aero))
        out += [design_plant(model, float(v), float(s), gains, aero=aero)
                for s in np.linspace(0.0, 1.0, positions)]
    return out


# ------------------------------------------------------------------------------------------
def closed_loop_matrix(dp: DesignPlant, g: dict) -> np.ndarray:
    """State matrix of the loop closed with the PI ``u = kp e + ki z``, ``z' = e`` on every
    magnet and the gap feedback of ``g``; states ``[plant, z_1..K]``."""
    Ce = dp.Ce(g)
    K = dp.K
    return np.block([[dp.A + g["kp"] * dp.B @ Ce, g["ki"] * dp.B],
                     [Ce, np.zeros((K, K))]])


def coupled_max_real(dp: DesignPlant, g: dict) -> tuple[float, complex]:
    """(largest real part over the vehicle-coupled closed-loop modes (1/s), that eigenvalue)."""
    ev, vec = np.linalg.eig(closed_loop_matrix(dp, g))
    mask = np.r_[dp.girder, np.zeros(dp.K, bool)]
    share = np.linalg.norm(vec[~mask], axis=0) / np.linalg.norm(vec, axis=0)
    ev = ev[share >= UNCOUPLED_SHARE]
    j = int(np.argmax(ev.real))
    return float(ev[j].real), complex(ev[j])


def design_grid(dps: list[DesignPlant], n: int = 400, lo: float = 1e-1,
                hi: float = 3e4) -> np.ndarray:
    """Frequencies (rad/s) on which the frequency-domain constraints are evaluated: a log
    grid plus every lightly damped open-loop pole's frequency and its half-power points."""
    extra = []
    for dp in dps:
        lam = np.linalg.eigvals(dp.A)
        lam = lam[(lam.imag > lo) & (lam.imag < hi)]
        zeta = -lam.real / np.abs(lam)
        for w, z in zip(lam.imag, zeta, strict=True):
            if z < 0.1:
                extra += [w * (1 - z), w, w * (1 + z)]
    return np.unique(np.r_[np.logspace(np.log10(lo), np.log10(hi), n), extra])


def open_loop_responses(dp: DesignPlant, omega: np.ndarray) -> tuple:
    """``(P0, Ph, Pdh)``, each (len(w), K, K): the responses of ``e0``, the gap deviation and
    the gap rate to the voltage commands; the loop gain is ``-c(jw) (P0 + g_h Ph + g_d Pdh)``.
    Direct solves of ``(jw I - A) X = B`` (see :class:`Responses` for the fast form)."""
    out = direct_response(dp.A, dp.B, np.vstack([dp.Ce0, dp.Ch, dp.Cdh]), omega)
    K = dp.K
    return out[:, :K], out[:, K:2 * K], out[:, 2 * K:]


class Responses:
    """:func:`open_loop_responses` of one point at any frequencies, from the balanced
    eigendecomposition computed once (:class:`~maglev_ctrl.design.freqresp.ModalResponse`:
    about 80 times faster than the solves on a 4000-point grid, checked when built; a nearly
    defective ``A`` keeps the direct solves, :attr:`direct`)."""

    def __init__(self, dp: DesignPlant):
        self.K = dp.K
        self.modal = ModalResponse(dp.A, dp.B, np.vstack([dp.Ce0, dp.Ch, dp.Cdh]))
        self.direct = self.modal.direct

    def __call__(self, omega) -> tuple:
        """``(P0, Ph, Pdh)`` at ``omega`` (rad/s; an array, or a scalar: arrays of length 1)."""
        out = self.modal(omega)
        K = self.K
        return out[:, :K], out[:, K:2 * K], out[:, 2 * K:]


def loop_gain(resp: tuple, omega: np.ndarray, g: dict) -> np.ndarray:
    """The return ratio ``L(jw) = -C(jw) P(jw)`` (negative-feedback convention), (w, K, K)."""
    P0, Ph, Pdh = resp
    c = g["kp"] + g["ki"] / (1j * omega)
    return -c[:, None, None] * (P0 + g["gap_gain"] * Ph + g["gap_rate_gain"] * Pdh)


@dataclass
class PointResult:
    """The hard-constraint values of a design at one envelope point (JSON row)."""

    speed_kmh: float
    at: str
    position: float | None
    modes_per_span: int
    max_real_eig: float           #: 1/s, vehicle-coupled modes
    disk_margin: float            #: balanced, loop-at-a-time (smallest over the magnets)
    disk_margin_multi: float      #: balanced, all magnets at once (mu upper bound)
    gm_lower: float
    gm_upper: float
    pm_deg: float
    delay_margin_s: float
    ms: float
    worst_omega_rad_s: float = math.nan   #: where the multi-loop disk margin is smallest

    def to_json(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in self.__dict__.items()}


def evaluate(dp: DesignPlant, gains: dict, omega: np.ndarray | None = None) -> PointResult:
    """Every hard constraint of ``gains`` at the point ``dp``, by the definitions of
    :func:`~maglev_ctrl.design.margins.margins` with every extremum over frequency located,
    not sampled: on ``omega`` (default a 1000-point grid from 1e-2 to 1e5 rad/s plus the
    open-loop pole frequencies), the disk margins (:func:`~maglev_ctrl.design.disk.
    refined_disk_margins`) and Ms refined between the grid points, the phase and delay
    margins at the loci's crossings of ``|l| = 1`` solved to 1e-12 in ``log w``; the gain
    margins from the closed-loop eigenvalues (``margins.gain_window``)."""
    g = gains_of(gains)
    mre, _ = coupled_max_real(dp, g)
    nan = math.nan
    base = {"speed_kmh": dp.speed_kmh, "at": dp.at, "position": dp.position,
                "modes_per_span": dp.modes_per_span, "max_real_eig": mre}
    if mre >= 0:
        return PointResult(**base, disk_margin=0.0, disk_margin_multi=0.0, gm_lower=1.0,
                           gm_upper=1.0, pm_deg=nan, delay_margin_s=nan, ms=nan)
    if omega is None:
        omega = design_grid([dp], n=1000, lo=1e-2, hi=1e5)
    fast = Responses(dp)

    def L_at(x):
        return loop_gain(fast(x), x, g)

    def S_at(x):
        return np.linalg.inv(np.eye(dp.K)[None] + L_at(x))

    (dm_loop, _), (dm_multi, w_worst) = refined_disk_margins(S_at, omega)
    _, ms = refine_peak(lambda x: np.linalg.svd(S_at(x), compute_uv=False)[:, 0], omega,
                        np.linalg.svd(S_at(omega), compute_uv=False)[:, 0])
    pm, dm = _phase_delay_margins(L_at, omega)
    gm_lo, gm_hi = gain_window(lambda a: np.linalg.eigvals(
        closed_loop_matrix(dp, dict(g, kp=a * g["kp"], ki=a * g["ki"]))))
    return PointResult(**base, disk_margin=float(dm_loop), disk_margin_multi=float(dm_multi),
                       gm_lower=float(gm_lo), gm_upper=float(gm_hi), pm_deg=pm,
                       delay_margin_s=dm, ms=float(ms), worst_omega_rad_s=float(w_worst))


def _phase_delay_margins(L_at, omega: np.ndarray) -> tuple[float, float]:
    """Phase (deg) and delay (s) margins of a phase or delay common to every channel, as in
    :func:`~maglev_ctrl.design.margins.margins`: at each crossing of ``|l_j| = 1`` by the
    ``j``-th smallest characteristic locus of ``L(jw)`` (bracketed on ``omega``, solved by
    Brent in ``log w``), ``pm = 180 - |angle l|`` and ``dm = ((angle l - pi) mod 2 pi) / w``."""
    from scipy.optimize import brentq

    mags = np.sort(np.abs(np.linalg.eigvals(L_at(omega))), axis=1)
    pm = dm = math.inf
    for j in range(mags.shape[1]):
        s = mags[:, j] - 1.0

        def f(z, j=j):
            return float(np.sort(np.abs(np.linalg.eigvals(L_at(np.exp([z]))[0])))[j] - 1.0)

        for i in np.nonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)[0]:
            z = brentq(f, math.log(omega[i]), math.log(omega[i + 1]), xtol=1e-12)
            w = math.exp(z)
            lam = np.linalg.eigvals(L_at(np.array([w]))[0])
            theta = float(np.angle(lam[np.argmin(np.abs(np.abs(lam) - 1))]))
            pm = min(pm, abs(math.degrees(math.pi - abs(theta))))
            dm = min(dm, ((theta - math.pi) % (2 * math.pi)) / w)
    return float(pm), float(dm)

