"""Time integration of the one model: Newmark-consistent collocation, and an IDAS reference.

Newmark-consistent collocation (the paper's predictor / corrector / equilibrium check)
-----------------------------------------------------------------------------------
Second-order DOFs ``q`` (vehicle, girder modes of the spans under the vehicle) follow
Newmark-beta, first-order states ``y`` (fluxes, flux-error integrals, delay states) the
one-step rule with the same weight gamma (trapezoidal for gamma = 1/2):

    q1 = q0 + dt v0 + dt^2 ((1/2 - beta) a0 + beta a1)
    v1 = v0 + dt ((1 - gamma) a0 + gamma a1)
    y1 = y0 + dt ((1 - gamma) y'0 + gamma y'1)

The unknowns ``(a1, y'1)`` solve, together, the residuals collocated at t1:
``M a1 - F(q1, v1, y1, t1) = 0`` and ``y'1 - g(q1, v1, y1, t1) = 0``, by Newton from the
predictor ``(a0, y'0)``. Newton stops when the RMS of the scaled residual (the unbalanced
forces as a fraction of the static magnet force G0, see ``Model.residual_scales``) is below
``simulation.unbalanced_tol``. The step is one CasADi Function (speed, step and gains are
inputs), built once per model and reused; a run is a handful of ``mapaccum`` calls over it.

Spans are independent simple beams: only the spans under the magnets (a window of
``layout.n_window`` spans that moves with the vehicle) are integrated with the vehicle;
a span the vehicle has left vibrates freely, which is evaluated in closed form, and a span
it has not reached is at rest.

The reference (``integrator="idas"``) integrates the same ``Model.plant_function`` with every
span at once, mode shapes and irregularity as symbolic functions of time, with SUNDIALS IDAS
at tight tolerances.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import xarray as xr

from .errors import ContactError, ConvergenceError, MaglevError
from .model import CONTROL_INPUTS, Model, VEHICLE_DOFS

__all__ = ["Route", "NewmarkIntegrator", "simulate", "RunResult", "free_vibration", "reference_ode",
           "reference_initial_state", "reference_state_scale"]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Route:
    """Where the magnets are: positions along the guideway as functions of time.

    x = 0 is the left support of span 1; the front magnet starts ``approach_m`` before it;
    the run ends when the rear magnet is ``departure_m`` past the last span.
    """

    model: Model
    speed_m_s: float
    dt: float

    @property
    def x_mid0(self) -> float:
        """Frame midpoint at t = 0, m."""
        return self.model.x_front_start - float(self.model.offsets.max())

    @property
    def x_end_rear(self) -> float:
        g = self.model.params.guideway
        return g.n_spans * g.span_length_m + self.model.params.simulation.departure_m

    @property
    def n_steps(self) -> int:
        dist = self.x_end_rear - (self.x_mid0 + float(self.model.offsets.min()))
        return int(math.ceil(dist / (self.speed_m_s * self.dt) - 1e-9))

    def magnet_positions(self, t: np.ndarray) -> np.ndarray:
        """x_k(t), shape (K, len(t)), m."""
        return self.x_mid0 + self.speed_m_s * np.asarray(t)[None, :] + self.model.offsets[:, None]

    def rear_span(self, t: np.ndarray) -> np.ndarray:
        """Index (0-based, may be < 0 or >= N) of the span under the rear magnet."""
        L = self.model.params.guideway.span_length_m
        return np.floor(self.magnet_positions(t).min(axis=0) / L + 1e-12).astype(int)

    def forcing(self, t: np.ndarray, first_span: np.ndarray, n_spans: int) -> dict:
        """Mode shapes at the magnets for spans ``first_span + 0..n_spans-1`` and the rail.

        Returns Phi, dPhi of shape (len(t), K, n_spans * n_modes) and r, rdot of shape
        (len(t), K). Rigid spans (approach, departure, ``guideway.model = 'rigid'``) get zeros.
        """
        m = self.model
        g = m.params.guideway
        L, nm, K = g.span_length_m, g.modes_per_span, m.layout.n_magnets
        x = self.magnet_positions(t)                                  # (K, T)
        spans = first_span[None, :] + np.arange(n_spans)[:, None]     # (S, T)
        xi = x[None, :, :] - spans[:, None, :] * L                    # (S, K, T)
        phi, dphi = m.mode_shapes(xi.reshape(1, -1))       # evaluated column by column
        phi = np.asarray(phi).reshape(nm, n_spans, K, len(t))
        dphi = np.asarray(dphi).reshape(nm, n_spans, K, len(t))
        flexible = (spans >= 0) & (spans < g.n_spans) & (g.model == "modal")   # (S, T)
        phi = phi * flexible[None, :, None, :]
        dphi = dphi * flexible[None, :, None, :]
        # -> (T, K, S*nm) with the mode index fastest inside each span block
        Phi = np.transpose(phi, (3, 2, 1, 0)).reshape(len(t), K, n_spans * nm)
        dPhi = np.transpose(dphi, (3, 2, 1, 0)).reshape(len(t), K, n_spans * nm)
        r, drdx = m.rail_irregularity_fast(x)
        return dict(Phi=Phi, dPhi=dPhi, r=r.T, rdot=(self.speed_m_s * drdx).T)


def free_vibration(q0, v0, tau, m, c, k):
    """Free vibration of ``m q'' + c q' + k q = 0`` from (q0, v0) at tau = 0, closed form.

    Arrays broadcast: ``q0, v0, c, k`` of shape (modes,), ``tau`` (T, 1) >= 0.
    Returns (q, v, a), each (T, modes). Under- and over-damped (not critically damped).
    """
    disc = np.sqrt((c / (2 * m)) ** 2 - k / m + 0j)
    l1, l2 = -c / (2 * m) + disc, -c / (2 * m) - disc
    c1 = (v0 - l2 * q0) / (l1 - l2)
    c2 = q0 - c1
    e1, e2 = np.exp(l1 * tau), np.exp(l2 * tau)
    q = c1 * e1 + c2 * e2
    v = c1 * l1 * e1 + c2 * l2 * e2
    a = c1 * l1 ** 2 * e1 + c2 * l2 ** 2 * e2
    return q.real, v.real, a.real


# ----------------------------------------------------------------------------------------------
class NewmarkIntegrator:
    """A Newmark-consistent collocation step for ``M q'' = F(q, q', y, f, p)``, ``y' = g(...)``.

    ``rhs(q, v, y, f, p) -> (F, g, out)`` is a CasADi Function (``f``: the per-step forcing
    at t1, ``p``: the run-time vector of :data:`~maglev_ctrl.model.CONTROL_INPUTS`), ``mass``
    the constant diagonal of M. ``scales(p) -> (mech, first)`` make the residual rows
    dimensionless.

    ``step(X, f, p) -> (X1, diag, out)`` with ``X = [q, v, a, y, y']`` at t0;
    ``diag = [Newton iterations, RMS scaled residual]``; ``out`` is ``rhs``'s third output
    at the converged t1. Built once; :meth:`accumulated` gives ``mapaccum`` over it.
    """

    def __init__(self, rhs: ca.Function, mass: np.ndarray, scales, beta: float, gamma: float,
                 max_iter: int, linear_solver: str = "qr"):
        self.rhs, self.mass, self.scales = rhs, np.asarray(mass, float), scales
        self.linear_solver = linear_solver
        self.beta, self.gamma, self.max_iter = beta, gamma, max_iter
        self.n2 = rhs.size1_in(0)
        self.n1 = rhs.size1_in(2)
        self.nf = rhs.size1_in(3)
        self.nout = rhs.size1_out(2)
        self.nX = 3 * self.n2 + 2 * self.n1
        self._accum: dict[int, ca.Function] = {}

    @classmethod
    def for_model(cls, model: Model) -> "NewmarkIntegrator":
        """The vehicle + window-girder step of a model (forcing: vec Phi, vec dPhi, r, rdot)."""
        lay = model.layout
        K, ng = lay.n_magnets, lay.n_girder
        q, v = ca.SX.sym("q", lay.n_second), ca.SX.sym("v", lay.n_second)
        y = ca.SX.sym("y", lay.n_first)
        f = ca.SX.sym("f", 2 * K * ng + 2 * K)
        p = ca.SX.sym("p", len(CONTROL_INPUTS))
        Phi = ca.reshape(f[:K * ng], K, ng)
        dPhi = ca.reshape(f[K * ng:2 * K * ng], K, ng)
        r, rdot = f[2 * K * ng:2 * K * ng + K], f[2 * K * ng + K:]
        F, g, G, h, V, i, _ = model.plant(q, v, y, Phi, dPhi, r, rdot, ca.DM.zeros(K), p)
        rhs = ca.Function("vehicle_rhs", [q, v, y, f, p], [F, g, ca.vertcat(G, h, V, i)])
        s = model.params.simulation
        return cls(rhs, model.mass_diagonal(), model.residual_scales, s.newmark_beta,
                   s.newmark_gamma, s.max_newton_iter)

    @cached_property
    def step(self) -> ca.Function:
        beta, gam = self.beta, self.gamma
        n2, n1 = self.n2, self.n1
        X = ca.SX.sym("X", self.nX)
        f = ca.SX.sym("f", self.nf)
        p = ca.SX.sym("p", len(CONTROL_INPUTS))
        w = ca.SX.sym("w", n2 + n1)
        q0, v0, a0 = X[:n2], X[n2:2 * n2], X[2 * n2:3 * n2]
        y0, yd0 = X[3 * n2:3 * n2 + n1], X[3 * n2 + n1:]
        dt = p[1]
        a1, yd1 = w[:n2], w[n2:]
        q1 = q0 + dt * v0 + dt ** 2 * ((0.5 - beta) * a0 + beta * a1)
        v1 = v0 + dt * ((1 - gam) * a0 + gam * a1)
        y1 = y0 + dt * ((1 - gam) * yd0 + gam * yd1)
        F, g, out = self.rhs(q1, v1, y1, f, p)
        mech_scale, first_scale = self.scales(p)
        res = ca.vertcat((ca.DM(self.mass) * a1 - F) * mech_scale,
                         (yd1 - g) * first_scale * (gam * dt))
        nres = n2 + n1
        rnorm = ca.norm_2(res) / math.sqrt(nres)
        rfun = ca.Function("collocation_residual", [w, X, f, p], [res, rnorm])
        # one Newton iteration: w <- w - J(w)^-1 r(w), then the residual at the new w
        jfun = ca.Function("collocation_jacobian", [w, X, f, p], [ca.jacobian(res, w)])
        wM, rM, nM = ca.MX.sym("w", nres), ca.MX.sym("r_in", nres), ca.MX.sym("n_in")
        XM, fM, pM = ca.MX.sym("X", self.nX), ca.MX.sym("f", self.nf), ca.MX.sym("p", len(CONTROL_INPUTS))
        if self.linear_solver == "symbolic":
            r_in = ca.SX.sym("r_in", nres)
            w_upd = ca.Function("w_upd", [w, X, f, p, r_in], [w - ca.solve(ca.jacobian(res, w), r_in)])
            w_new = w_upd(wM, XM, fM, pM, rM)
        else:
            w_new = wM - ca.solve(jfun(wM, XM, fM, pM), rM, self.linear_solver)
        r_new, n_new = rfun(w_new, XM, fM, pM)
        update = ca.Function("newton_update", [wM, rM, nM, XM, fM, pM], [w_new, r_new, n_new])
        keep = ca.Function("newton_keep", [wM, rM, nM, XM, fM, pM], [wM, rM, nM])
        newton = ca.Function.conditional("newton_iteration", [keep], update)
        post = ca.Function("advance", [w, X, f, p], [ca.vertcat(q1, v1, a1, y1, yd1), out])
        # MX: the Newton iterations unrolled; once converged, the rest are skipped at no cost
        Xm, fm = ca.MX.sym("X", self.nX), ca.MX.sym("f", self.nf)
        pm = ca.MX.sym("p", len(CONTROL_INPUTS))
        wm = ca.vertcat(Xm[2 * n2:3 * n2], Xm[3 * n2 + n1:])      # predictor: a1 = a0, y'1 = y'0
        rm, norm = rfun(wm, Xm, fm, pm)
        count = 0
        for _ in range(self.max_iter):
            flag = norm > pm[7]
            wm, rm, norm = newton(flag, wm, rm, norm, Xm, fm, pm)
            count = count + flag
        X1, outm = post(wm, Xm, fm, pm)
        return ca.Function("newmark_step", [Xm, fm, pm], [X1, ca.vertcat(count, norm), outm],
                           ["X", "f", "p"], ["X1", "diag", "out"])

    @cached_property
    def step_fast(self) -> ca.Function:
        """:attr:`step` compiled to machine code (CasADi C code generation + gcc -O2), or
        :attr:`step` itself when compilation is off (``MAGLEV_CTRL_COMPILE=0``) or fails."""
        from .codegen import compiled

        return compiled(self.step)

    def accumulated(self, n: int) -> ca.Function:
        """``n`` steps in one call (``mapaccum`` over :attr:`step_fast`), cached by ``n``."""
        if n not in self._accum:
            self._accum[n] = self.step_fast.mapaccum(f"newmark_{n}", n, [0], [0])
        return self._accum[n]

    def run_steps(self, X0: np.ndarray, f: np.ndarray, p: np.ndarray):
        """Advance ``f.shape[1]`` steps from ``X0``; calls power-of-two mapaccum chunks."""
        n = f.shape[1]
        Xs, diags, outs = [], [], []
        X = X0
        start = 0
        for bit in reversed(range(max(n, 1).bit_length())):
            size = 1 << bit
            if n - start >= size:
                Xo, d, o = self.accumulated(size)(X, f[:, start:start + size], p)
                Xo, d, o = np.asarray(Xo), np.asarray(d), np.asarray(o)
                Xs.append(Xo), diags.append(d), outs.append(o)
                X = Xo[:, -1]
                start += size
        if not Xs:
            return np.zeros((self.nX, 0)), np.zeros((2, 0)), np.zeros((self.nout, 0))
        return np.hstack(Xs), np.hstack(diags), np.hstack(outs)


# ----------------------------------------------------------------------------------------------
@dataclass
class RunResult:
    """A run's named time series (``dataset``), its ``summary`` and, if it stopped early, the
    ``error`` (ContactError / ConvergenceError); the dataset then holds what was computed."""

    dataset: xr.Dataset
    summary: dict
    error: MaglevError | None = None

    def raise_if_failed(self) -> "RunResult":
        if self.error is not None:
            raise self.error
        return self


_shared: dict[str, NewmarkIntegrator] = {}


def newmark_for(model: Model) -> NewmarkIntegrator:
    """The Newmark integrator of a model, built on first use and kept with the model.

    Models whose parameters differ only in what the step receives as inputs or forcing (the
    irregularity profile and seed, the speed, the step, the gains) share one integrator, so
    a sweep over speeds or seeds builds the step Function once per process.
    """
    nw = model.__dict__.get("_newmark")
    if nw is None:
        key = structural_key(model.params)
        nw = _shared.get(key)
        if nw is None:
            nw = _shared[key] = NewmarkIntegrator.for_model(model)
        model.__dict__["_newmark"] = nw
    return nw


def structural_key(params) -> str:
    """The parameters that shape the step Function, as text (irregularity, speed, dt and
    gains removed: they reach the step as inputs)."""
    from .parameters import Irregularity, dumps

    c = params.controller
    neutral = params.replace(
        irregularity=Irregularity(),
        **{"simulation.speed_kmh": 300.0, "simulation.dt_s": 1e-3,
           "simulation.unbalanced_tol": 1e-6, "controller.kp": 1.0, "controller.ki": 1.0,
           "controller.kd": 1.0 if c.kd > 0 else 0.0, "controller.gap_gain": 1.0,
           "controller.gap_rate_gain": 1.0, "aero.enabled": True})
    return dumps(neutral)


def simulate(model: Model, speed_kmh: float | None = None, aero: bool | None = None,
             dt: float | None = None, integrator: str = "newmark", gains: dict | None = None,
             reference_tol: float = 1e-9) -> RunResult:
    """One closed-loop run over the guideway at constant speed, from the trimmed equilibrium.

    Parameters
    ----------
    model : the :class:`Model` (built once, reused across runs)
    speed_kmh : speed, km/h (default ``simulation.speed_kmh``)
    aero : aerodynamic loads on/off (default ``aero.enabled``)
    dt : time step / output interval, s (default ``simulation.dt_s``)
    integrator : ``"newmark"`` (the collocation) or ``"idas"`` (SUNDIALS IDAS reference)
    gains : override of ``kp, ki, gap_gain, gap_rate_gain``
    reference_tol : relative tolerance of the IDAS reference (absolute: 1e-3 of it)
    """
    P = model.params
    speed_kmh = P.simulation.speed_kmh if speed_kmh is None else speed_kmh
    p = model.p_vector(speed_kmh, aero, dt, gains)
    route = Route(model, p[0], p[1])
    t_wall = _time.perf_counter()
    eq = model.equilibrium(p)
    if integrator == "newmark":
        traj = _run_newmark(model, route, p, eq)
    elif integrator == "idas":
        traj = _run_idas(model, route, p, eq, reference_tol)
    else:
        raise MaglevError(f"integrator = {integrator!r}: choose 'newmark' or 'idas'")
    ds, summary, error = _assemble(model, route, p, traj, integrator)
    summary["wall_time_s"] = _time.perf_counter() - t_wall
    ds.attrs["wall_time_s"] = summary["wall_time_s"]
    return RunResult(ds, summary, error)


def _first_failure(model: Model, h: np.ndarray, diag: np.ndarray | None, t: np.ndarray):
    """Index of the first step with contact or non-convergence, and the error (or None)."""
    hmin = model.params.magnet.contact_gap_m
    tol = model.params.simulation.unbalanced_tol
    bad_gap = np.any(~np.isfinite(h) | (h <= hmin), axis=0)
    bad_newton = (np.zeros(h.shape[1], bool) if diag is None
                  else ~np.isfinite(diag[1]) | (diag[1] > tol))
    bad = bad_gap | bad_newton
    if not bad.any():
        return None, None
    n = int(np.argmax(bad))
    if bad_gap[n]:
        k = int(np.nanargmin(np.where(np.isfinite(h[:, n]), h[:, n], -np.inf)))
        return n, ContactError(
            f"magnet-rail contact at t = {t[n]:.4f} s: magnet {k + 1} gap {h[k, n] * 1e3:.3f} mm "
            f"<= magnet.contact_gap_m = {hmin * 1e3:g} mm; the run stopped, results up to "
            f"t = {t[n - 1] if n else 0.0:.4f} s kept", float(t[n]), k + 1, float(h[k, n]))
    return n, ConvergenceError(
        f"Newton did not converge at step {n + 1} (t = {t[n]:.4f} s): scaled residual "
        f"{diag[1, n]:.3g} > simulation.unbalanced_tol = {tol:g} after "
        f"{int(diag[0, n])} iterations; results up to the previous step kept",
        n + 1, float(t[n]), float(diag[1, n]))


def _run_newmark(model: Model, route: Route, p: np.ndarray, eq: dict) -> dict:
    nw = newmark_for(model)
    lay = model.layout
    n2, n1, K, ng, nm = nw.n2, nw.n1, lay.n_magnets, lay.n_girder, lay.n_modes
    n_steps = route.n_steps
    t = np.arange(1, n_steps + 1) * route.dt
    rear = route.rear_span(t)
    # X0 = [q, v, a, y, y'] at rest in the trimmed equilibrium
    X = np.zeros(nw.nX)
    X[:4] = eq["qv"]
    X[3 * n2:3 * n2 + n1] = eq["y"]
    s0 = int(route.rear_span(np.array([0.0]))[0])
    released = []           # (span index, time, q, v) of spans the vehicle has left
    segments = []           # (first step, first window span, X history, diag, out)
    window0 = s0
    n = 0
    failure = None
    while n < n_steps:
        s = int(rear[n])
        if s != window0:  # the rear magnet moved onto the next span: shift the window
            for shift in range(s - window0):
                j = window0 + shift
                qg, vg = X[4:4 + nm].copy(), X[n2 + 4:n2 + 4 + nm].copy()
                released.append((j, n * route.dt, qg, vg))
                for base in (0, n2, 2 * n2):
                    blk = X[base + 4:base + 4 + ng].copy()
                    X[base + 4:base + 4 + ng] = np.concatenate([blk[nm:], np.zeros(nm)])
            window0 = s
        m_end = n + int(np.argmax(rear[n:] != s)) if np.any(rear[n:] != s) else n_steps
        tt = t[n:m_end]
        fr = route.forcing(tt, np.full(len(tt), s), lay.n_window)
        f = np.concatenate([fr["Phi"].transpose(0, 2, 1).reshape(len(tt), -1),
                            fr["dPhi"].transpose(0, 2, 1).reshape(len(tt), -1),
                            fr["r"], fr["rdot"]], axis=1).T
        Xs, diag, out = nw.run_steps(X, f, p)
        idx, err = _first_failure(model, out[K:2 * K], diag, tt)
        if err is not None:
            Xs, diag, out = Xs[:, :idx], diag[:, :idx], out[:, :idx]
            failure = err
        segments.append((n, s, Xs, diag, out))
        if failure is not None or Xs.shape[1] == 0:
            n += Xs.shape[1]
            break
        X = Xs[:, -1].copy()
        n = m_end
    n_done = n
    # ---- assemble global histories (index 0: t = 0) ------------------------------------------
    N = model.params.guideway.n_spans
    T = n_done + 1
    time = np.arange(T) * route.dt
    Xall = np.zeros((nw.nX, T))
    Xall[:4, 0] = eq["qv"]
    Xall[3 * n2:3 * n2 + n1, 0] = eq["y"]
    diag_all = np.zeros((2, T))
    out_all = np.zeros((4 * K, T))
    out_all[:, 0] = np.concatenate([eq["G"], eq["h"], eq["V"], eq["i"]])
    qg_all = np.zeros((3, N, nm, T))           # q, v, a of every span's modes
    for (n0, s, Xs, diag, out) in segments:
        sl = slice(n0 + 1, n0 + 1 + Xs.shape[1])
        Xall[:, sl], diag_all[:, sl], out_all[:, sl] = Xs, diag, out
        for iw in range(lay.n_window):
            j = s + iw
            if 0 <= j < N:
                for c, base in enumerate((0, n2, 2 * n2)):
                    qg_all[c, j, :, sl] = Xs[base + 4 + iw * nm:base + 4 + (iw + 1) * nm]
    mgd = model.params.guideway
    for (j, t_rel, qg, vg) in released:
        if not (0 <= j < N) or mgd.model != "modal":
            continue
        k_rel = int(round(t_rel / route.dt))
        tau = (time[k_rel:] - t_rel)[:, None]
        qf, vf, af = free_vibration(qg, vg, tau, model.modal_mass, model.modal_damping,
                                    model.modal_stiffness)
        qg_all[0, j, :, k_rel:], qg_all[1, j, :, k_rel:], qg_all[2, j, :, k_rel:] = qf.T, vf.T, af.T
    return dict(time=time, qv=Xall[:4], vv=Xall[n2:n2 + 4], av=Xall[2 * n2:2 * n2 + 4],
                y=Xall[3 * n2:3 * n2 + n1], girder=qg_all, out=out_all, diag=diag_all,
                error=failure)


def reference_ode(model: Model, route: Route):
    """The whole model (every span) as one explicit ODE x' = ode(x, t, p) for the reference
    integrators (IDAS, scipy): ``x = [q, v, y]``, mode shapes and irregularity as symbolic
    functions of time, accelerations ``F / M`` from the same ``Model.plant_function``.

    Returns ``(ode, out, n2)``: CasADi Functions ``ode(x, t, p) -> x'`` and
    ``out(x, t, p) -> (a, G, h, V, i)``, and the number of second-order DOFs.
    """
    lay = model.layout
    N = model.params.guideway.n_spans
    K, nm, n1 = lay.n_magnets, lay.n_modes, lay.n_first
    ng = N * nm
    n2 = 4 + ng
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", 2 * n2 + n1)
    ps = ca.SX.sym("p", len(CONTROL_INPUTS))
    xk = route.x_mid0 + ps[0] * t + ca.DM(model.offsets)
    L = model.params.guideway.span_length_m
    Phi = ca.SX.zeros(K, ng)
    dPhi = ca.SX.zeros(K, ng)
    if model.params.guideway.model == "modal":
        for k in range(K):
            for j in range(N):
                phi, dphi = model.mode_shapes(xk[k] - j * L)
                Phi[k, j * nm:(j + 1) * nm] = phi.T
                dPhi[k, j * nm:(j + 1) * nm] = dphi.T
    rr, drdx = zip(*(model.rail_irregularity(xk[k]) for k in range(K)))
    r, rdot = ca.vertcat(*rr), ps[0] * ca.vertcat(*drdx)
    q, v, y = x[:n2], x[n2:2 * n2], x[2 * n2:]
    F, g, G, h, V, i, _ = model.plant_all_spans(q, v, y, Phi, dPhi, r, rdot, ca.DM.zeros(K), ps)
    acc = F / ca.DM(model.mass_diagonal(N))
    ode = ca.Function("reference_ode", [x, t, ps], [ca.vertcat(v, acc, g)], ["x", "t", "p"], ["xdot"])
    out = ca.Function("reference_out", [x, t, ps], [acc, G, h, V, i])
    return ode, out, n2


def reference_initial_state(model: Model, eq: dict) -> np.ndarray:
    """``x = [q, v, y]`` of :func:`reference_ode` at the trimmed equilibrium."""
    n2 = 4 + model.params.guideway.n_spans * model.layout.n_modes
    x0 = np.zeros(2 * n2 + model.layout.n_first)
    x0[:4] = eq["qv"]
    x0[2 * n2:] = eq["y"]
    return x0


def reference_state_scale(model: Model, eq: dict) -> np.ndarray:
    """Typical magnitudes of the reference state (positions ~ mm, fluxes ~ 1e3 A/m), so that
    one relative/absolute tolerance pair fits every component."""
    n2 = 4 + model.params.guideway.n_spans * model.layout.n_modes
    return np.concatenate([np.full(n2, 1e-3), np.full(n2, 1e-2), np.abs(eq["y"]) + 1.0])


def _run_idas(model: Model, route: Route, p: np.ndarray, eq: dict, rtol: float) -> dict:
    N, nm = model.params.guideway.n_spans, model.layout.n_modes
    ode, out_fun, n2 = reference_ode(model, route)
    xs = reference_state_scale(model, eq)
    xsc, t, ps = ca.SX.sym("xs", len(xs)), ca.SX.sym("t"), ca.SX.sym("p", len(CONTROL_INPUTS))
    dae = {"x": xsc, "p": ps, "t": t, "ode": ode(xsc * ca.DM(xs), t, ps) / ca.DM(xs)}
    n_steps = route.n_steps
    tgrid = np.arange(n_steps + 1) * route.dt
    opts = {"abstol": rtol * 1e-3, "reltol": rtol, "max_num_steps": 1000000}
    F_int = ca.integrator("reference", "idas", dae, 0.0, tgrid, opts)
    x0 = reference_initial_state(model, eq)
    sol = np.asarray(F_int(x0=x0 / xs, p=p)["xf"]) * xs[:, None]
    sol = np.hstack([x0[:, None], sol]) if sol.shape[1] == n_steps else sol
    acc_v, G_v, h_v, V_v, i_v = (np.asarray(a) for a in
                                 out_fun.map(sol.shape[1])(sol, tgrid[None, :], p))
    girder = np.stack([sol[4:n2].reshape(N, nm, -1), sol[n2 + 4:2 * n2].reshape(N, nm, -1),
                       acc_v[4:].reshape(N, nm, -1)])
    out = np.vstack([G_v, h_v, V_v, i_v])
    idx, err = _first_failure(model, h_v, None, tgrid)
    T = sol.shape[1] if idx is None else max(idx, 1)
    return dict(time=tgrid[:T], qv=sol[:4, :T], vv=sol[n2:n2 + 4, :T], av=acc_v[:4, :T],
                y=sol[2 * n2:, :T], girder=girder[..., :T], out=out[:, :T],
                diag=np.zeros((2, T)), error=err)


def _assemble(model: Model, route: Route, p: np.ndarray, traj: dict, integrator: str):
    P = model.params
    K, N = model.layout.n_magnets, P.guideway.n_spans
    nm = model.layout.n_modes
    out = traj["out"]
    G, h, V, i = out[:K], out[K:2 * K], out[2 * K:3 * K], out[3 * K:]
    av = traj["av"]
    a_body = av[2][None, :] + model.offsets[:, None] * av[3][None, :]    # eq 15
    mid = np.sin(np.arange(1, nm + 1) * math.pi / 2)                      # mode shapes at L/2
    gq, ga = traj["girder"][0], traj["girder"][2]
    w_mid = np.einsum("jnt,n->jt", gq, mid)
    a_mid = np.einsum("jnt,n->jt", ga, mid)
    time = traj["time"]
    mag = np.arange(1, K + 1)
    spans = np.arange(1, N + 1)
    dims_m, dims_s = ("time", "magnet"), ("time", "span")
    data = {
        "gap": (dims_m, h.T, dict(units="m", long_name="levitation gap h_k")),
        "flux": (dims_m, traj["y"][:K].T, dict(units="A/m", long_name="flux variable gamma_k = i_k/h_k")),
        "voltage": (dims_m, V.T, dict(units="V", long_name="coil voltage V_k (after the loop delay)")),
        "current": (dims_m, i.T, dict(units="A", long_name="coil current i_k")),
        "magnet_force": (dims_m, G.T, dict(units="N", long_name="magnet force G_k (up on the vehicle)")),
        "body_accel_at_magnet": (dims_m, a_body.T, dict(units="m/s^2", long_name="car-body vertical acceleration above magnet k, eq 15")),
        "midspan_displacement": (dims_s, w_mid.T, dict(units="m", long_name="girder midspan deflection, downward positive")),
        "midspan_acceleration": (dims_s, a_mid.T, dict(units="m/s^2", long_name="girder midspan acceleration, downward positive")),
        "newton_iterations": (("time",), traj["diag"][0], dict(units="1", long_name="Newton iterations of the step ending here")),
        "unbalanced": (("time",), traj["diag"][1], dict(units="1", long_name="RMS scaled residual after Newton (fraction of G0)")),
    }
    units = dict(u_b="m", theta_b="rad", u_v="m", theta_v="rad")
    for k, name in enumerate(VEHICLE_DOFS):
        data[name] = (("time",), traj["qv"][k], dict(units=units[name], long_name=f"{name} (up / nose-up positive)"))
        data[f"{name}_acc"] = (("time",), av[k], dict(units=units[name] + "/s^2", long_name=f"acceleration of {name}"))
    ds = xr.Dataset(data, coords=dict(
        time=("time", time, dict(units="s", long_name="time since the trimmed start")),
        magnet=("magnet", mag, dict(long_name="magnet number, front first")),
        span=("span", spans, dict(long_name="span number")),
        magnet_offset=("magnet", model.offsets, dict(units="m", long_name="d_k, ahead of the frame midpoint"))))
    error = traj["error"]
    speed_kmh = float(p[0] * 3.6)
    ds.attrs.update(speed_kmh=speed_kmh, aero=int(p[6]), integrator=integrator, dt_s=float(p[1]),
                    kp=float(p[2]), ki=float(p[3]), gap_gain=float(p[4]), gap_rate_gain=float(p[5]),
                    status="ok" if error is None else type(error).__name__,
                    message="" if error is None else str(error))
    summary = dict(
        speed_kmh=speed_kmh, aero=bool(p[6]), integrator=integrator, dt=float(p[1]),
        steps=int(len(time) - 1),
        a_v_max=float(np.max(np.abs(a_body))) if a_body.size else float("nan"),
        a_mid_max_departure=float(np.max(np.abs(a_mid[N - 1]))) if a_mid.size else float("nan"),
        gap_min=float(np.min(h)), gap_max=float(np.max(h)),
        newton_iterations_max=int(np.max(traj["diag"][0])) if integrator == "newmark" else None,
        unbalanced_max=float(np.max(traj["diag"][1])) if integrator == "newmark" else None,
        status="ok" if error is None else type(error).__name__,
        message="" if error is None else str(error),
    )
    return ds, summary, error
