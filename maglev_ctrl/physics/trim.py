"""The trimmed (static) equilibrium of the closed loop, from the model's own plant function.

The vehicle is at rest over a guideway whose mode shapes at the magnets are ``Phi`` (the
rigid approach by default), with the steady aerodynamic lift and moment of the run's speed
(the paper's assumption of a trimmed start). The residual is written with the loop open at
the voltage command ``u``; the controller's steady command is then ``V0 + u``: with integral
action ``e = 0`` (and ``z = u / Ki``), without it ``u = Kp e``. Newton (CasADi's ``newton``
rootfinder, built once per model) solves it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, fields, replace

import casadi as ca
import numpy as np

from ..errors import EquilibriumError, captured_output, quoted
from .inputs import SIZE as N_INPUTS
from .inputs import RunInputs

__all__ = ["Trim", "trim"]


@dataclass(frozen=True)
class Trim:
    """A trimmed equilibrium. Arrays per magnet are front first.

    ``q``: second-order DOFs (vehicle, then window girder modal coordinates; m, rad);
    ``y``: first-order states (fluxes A/m, integrals z = u / Ki, derivative filters, delay
    states); ``u``: steady voltage above V0 the controller supplies (V); ``G`` magnet forces
    (N), ``h`` gaps (m), ``V`` coil voltages (V), ``i`` currents (A), ``e`` flux errors (A/m).
    """

    q: np.ndarray
    y: np.ndarray
    u: np.ndarray
    G: np.ndarray
    h: np.ndarray
    V: np.ndarray
    i: np.ndarray
    e: np.ndarray

    @property
    def qv(self) -> np.ndarray:
        """The vehicle DOFs ``[u_b, theta_b, u_v, theta_v]`` (m, rad)."""
        return self.q[:4]


def _residual(model, integral: bool, fix_frame: bool) -> ca.Function:
    """Residual of the closed-loop equilibrium, written with the loop open at ``u``.

    Unknowns ``x = [q, gamma, x_filter, x_delay, u]`` (without ``u_b, theta_b`` when
    ``fix_frame``).
    """
    lay = model.layout
    K, n2, nd = lay.n_magnets, lay.n_second, lay.n_deriv
    nq = n2 - 2 if fix_frame else n2
    x = ca.SX.sym("x", nq + K + nd + lay.n_delay + K)
    p = ca.SX.sym("p", N_INPUTS)
    Phi = ca.SX.sym("Phi", K, lay.n_girder)
    q = ca.vertcat(ca.SX.zeros(2), x[:nq]) if fix_frame else x[:nq]
    gamma = x[nq:nq + K]
    rest = x[nq + K:nq + K + nd + lay.n_delay]
    u = x[nq + K + nd + lay.n_delay:]
    y = ca.vertcat(gamma, ca.SX.zeros(K), rest)
    ri = RunInputs.of(p)
    zK = ca.SX.zeros(K)
    F, ydot, *_, e = model.plant(q, ca.SX.zeros(n2), y, Phi, ca.SX.zeros(K, lay.n_girder),
                                 zK, zK, u, ri.open_loop().vector())
    mech, first = model.residual_scales(p)
    Fs = F * mech
    ctrl = e / model.gamma0 if integral else (u - ri.kp * e) / model.V0
    res = ca.vertcat(Fs[2:] if fix_frame else Fs, ydot[:K] / model.gamma0,
                     ydot[2 * K:] * first[2 * K:] * 1e-3, ctrl)
    return ca.Function("trim_residual", [x, p, Phi], [res, F])


def _solver(model, integral: bool, fix_frame: bool):
    def build():
        rf = _residual(model, integral, fix_frame)
        ins = rf.mx_in()
        g = ca.Function("trim_g", ins, [rf(*ins)[0]])
        return (ca.rootfinder("trim", "newton", g,
                              {"abstol": 1e-13, "max_iter": 60, "error_on_fail": False}), rf)

    return model.cached(("trim", integral, fix_frame), build)


def trim(model, p: RunInputs, Phi: np.ndarray | None = None, integral: bool | None = None) -> Trim:
    """Static (trimmed) equilibrium of the closed loop at ``p``'s speed and gains.

    ``Phi``: mode shapes at the magnets (K x window modes; default zeros: the rigid
    approach). ``integral`` (default ``Ki > 0``): the PI's integrator holds the flux error at
    zero. Raises EquilibriumError when none exists: with the paper's flux-only law (g_h = 0)
    and integral action every flux is held at gamma0, so the magnets cannot carry a steady
    aerodynamic load and the levitation height is indeterminate (physics-notes s.3); the
    frame is then placed at u_b = theta_b = 0 by convention. The message says which
    condition failed (forces, flux rates, gaps, flux error, non-finite loads); what CasADi
    prints while solving (NaN warnings) is quoted in it, not shown.

    Kept per process (the last :data:`TRIMS_KEPT`), keyed by what it depends on: models
    that differ only in the irregularity (a sweep's seeds) share it; each call returns its
    own copy of the arrays.
    """
    lay = model.layout
    K = lay.n_magnets
    Phi = np.zeros((K, lay.n_girder)) if Phi is None else np.asarray(Phi, float)
    integral = bool(p.ki > 0) if integral is None else integral
    key = (model.structural_key, p.vector().tobytes(), integral, Phi.shape, Phi.tobytes())
    if key in _trims:
        _trims.move_to_end(key)
    else:
        _trims[key] = _solve(model, p, Phi, integral)
        while len(_trims) > TRIMS_KEPT:
            _trims.popitem(last=False)
    found = _trims[key]
    return replace(found, **{f.name: getattr(found, f.name).copy() for f in fields(found)})


#: trims kept per process (:func:`trim`): every (speed, aero, gains) of a sweep's structure
TRIMS_KEPT = 512
_trims: OrderedDict = OrderedDict()


def _solve(model, p: RunInputs, Phi: np.ndarray, integral: bool) -> Trim:
    """:func:`trim` without the cache."""
    lay = model.layout
    K, n2, nd = lay.n_magnets, lay.n_second, lay.n_deriv
    fix_frame = integral and p.gap_gain == 0.0
    with np.errstate(all="ignore"):     # an overflowing table is named below, not warned
        solver, rf = _solver(model, integral, fix_frame)
    guess = model.initial_guess()
    y0 = guess["y"]
    nq = n2 - 2 if fix_frame else n2
    x0 = np.concatenate([guess["q"][n2 - nq:], y0[:K], y0[2 * K:], guess["u"]])
    pv = p.vector()
    _check_finite_start(model, p, rf, x0, Phi)
    with captured_output() as printed:
        x = np.asarray(solver(x0, pv, Phi)).ravel()
        F = np.asarray(rf(x, pv, Phi)[1]).ravel()
    q = np.concatenate([np.zeros(2), x[:nq]]) if fix_frame else x[:nq]
    gamma = x[nq:nq + K]
    rest = x[nq + K:nq + K + nd + lay.n_delay]
    u = x[nq + K + nd + lay.n_delay:]
    z = u / p.ki if (integral and p.ki > 0) else np.zeros(K)
    y = np.concatenate([gamma, z, rest])
    if fix_frame and max(abs(F[0]), abs(F[1]) / model.params.vehicle.length_m) > 1e-9 * model.weight_N:
        raise EquilibriumError(
            "no static equilibrium: with controller.gap_gain = 0 (the paper's flux-only "
            "law) every flux is held at gamma0, so the magnets cannot carry the steady "
            f"aerodynamic load ({F[0]:.4g} N, {F[1]:.4g} N m unbalanced); run with aero off "
            "or gap feedback")
    zK = np.zeros(K)
    with captured_output() as printed_plant:
        F, ydot, G, h, V, i, e = (np.asarray(a).ravel() for a in model.plant(
            q, np.zeros(n2), y, Phi, np.zeros_like(Phi), zK, zK, zK, pv))
    why = _unbalanced(model, p, integral, x, F, ydot, h, V, e)
    if why:
        said = quoted(printed.getvalue() + printed_plant.getvalue())
        raise EquilibriumError(f"no static equilibrium found at {p.speed_kmh:g} km/h: {why}"
                               + (f" (CasADi: {said})" if said else ""))
    return Trim(q=q, y=y, u=u, G=G, h=h, V=V, i=i, e=e)


def _check_finite_start(model, p: RunInputs, rf, x0, Phi) -> None:
    """EquilibriumError naming the first non-finite force or rate at the start guess (an
    overflowing aerodynamic table, a gain of 1e308) before Newton meets it."""
    with np.errstate(all="ignore"), captured_output():
        res, F = (np.asarray(a).ravel() for a in rf(x0, p.vector(), Phi))
    if np.all(np.isfinite(res)):
        return
    names = model.layout.second_order_names()
    k = int(np.argmax(~np.isfinite(F))) if not np.all(np.isfinite(F)) else None
    where = (f"the force on {names[k]} is {F[k]:g} N" if k is not None and k < len(names)
             else f"residual row {int(np.argmax(~np.isfinite(res))) + 1} is not finite")
    cause = _aero_overflow(model, p) if p.aero else ""
    raise EquilibriumError(f"no static equilibrium at {p.speed_kmh:g} km/h: at the start "
                           f"guess {where}{cause}")


def _aero_overflow(model, p: RunInputs) -> str:
    """": the aerodynamic loads overflow (...)" when eq 13 with the table is not finite at
    this speed (a coefficient, a slope between rows or the load itself beyond 1.8e308)."""
    a, tab = model.params.aero, model.table
    with np.errstate(all="ignore"):
        qdyn = 0.5 * a.air_density_kg_m3 * float(p.speed_m_s) ** 2 * a.frontal_area_m2 * a.scale
        coef = np.concatenate([tab.c_y, tab.c_m])
        slopes = np.concatenate([np.diff(tab.c_y), np.diff(tab.c_m)]) / np.tile(np.diff(tab.alpha_deg), 2)
        ok = np.all(np.isfinite(slopes)) and np.all(np.isfinite(coef * qdyn * max(a.reference_height_m, 1.0)))
    if ok:
        return ""
    return (f": the aerodynamic loads overflow (aero.table '{tab.source}': coefficients up to "
            f"{np.max(np.abs(coef)):.3g}, aero.scale = {a.scale:g})")


def _unbalanced(model, p: RunInputs, integral: bool, x, F, ydot, h, V, e) -> str:
    """Why the converged trim is not an equilibrium of the closed loop ("" if it is)."""
    K = model.layout.n_magnets
    if not np.all(np.isfinite(x)):
        return "Newton diverged (non-finite unknowns)"
    f_max, f_tol = float(np.max(np.abs(F))), 1e-8 * model.weight_N
    if not f_max <= f_tol:
        return (f"unbalanced force {f_max:.3g} N (accepted {f_tol:.3g} N), smallest gap "
                f"{np.min(h):.4g} m: the steady aerodynamic load may exceed what the magnets "
                "can carry")
    if np.any(h <= 0):
        return f"a gap closes (smallest gap {np.min(h):.4g} m)"
    rate, rate_tol = np.abs(ydot[:K]), 1e-9 * model.gamma0
    if not np.all(rate <= rate_tol):
        k = int(np.argmax(np.where(np.isfinite(rate), rate, np.inf)))
        return (f"the forces balance (unbalanced {f_max:.3g} N) but the fluxes do not settle: "
                f"dgamma/dt = {ydot[k]:.3g} A/(m s) at magnet {k + 1} (accepted "
                f"{rate_tol:.3g}), coil voltage {V[k]:.4g} V: controller.kp = {p.kp:g} V m/A "
                f"turns the trim's round-off flux error {e[k]:.3g} A/m into {p.kp * e[k]:.3g} V "
                "of unsteady command (a smaller controller.kp)")
    if integral and not np.max(np.abs(e)) <= 1e-9 * model.gamma0:
        return (f"the flux error {np.max(np.abs(e)):.3g} A/m does not vanish although the "
                "integral action must hold it at zero")
    return ""
