"""The reference integrator: the whole model (every span) as one ODE, integrated by IDAS.

It integrates the same ``Model.plant_function`` as the Newmark step, with every span at once
and the mode shapes and irregularity as symbolic functions of time, with SUNDIALS IDAS at
tight tolerances. :func:`reference_ode` is also what the benchmarks hand to scipy.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..physics.model import N_INPUTS, Model
from ..physics.inputs import RunInputs
from .failure import first_failure
from .route import Route

__all__ = ["reference_ode", "reference_initial_state", "reference_state_scale", "run_idas"]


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
    ps = ca.SX.sym("p", N_INPUTS)
    speed = RunInputs.of(ps).speed_m_s
    xk = route.x_mid0 + speed * t + ca.DM(model.offsets)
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
    r, rdot = ca.vertcat(*rr), speed * ca.vertcat(*drdx)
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
    x0[:4] = eq.qv
    x0[2 * n2:] = eq.y
    return x0


def reference_state_scale(model: Model, eq: dict) -> np.ndarray:
    """Typical magnitudes of the reference state (positions ~ mm, fluxes ~ 1e3 A/m), so that
    one relative/absolute tolerance pair fits every component."""
    n2 = 4 + model.params.guideway.n_spans * model.layout.n_modes
    return np.concatenate([np.full(n2, 1e-3), np.full(n2, 1e-2), np.abs(eq.y) + 1.0])


def run_idas(model: Model, route: Route, p: RunInputs, eq, rtol: float) -> dict:
    N, nm = model.params.guideway.n_spans, model.layout.n_modes
    ode, out_fun, n2 = reference_ode(model, route)
    xs = reference_state_scale(model, eq)
    xsc, t, ps = ca.SX.sym("xs", len(xs)), ca.SX.sym("t"), ca.SX.sym("p", N_INPUTS)
    dae = {"x": xsc, "p": ps, "t": t, "ode": ode(xsc * ca.DM(xs), t, ps) / ca.DM(xs)}
    n_steps = route.n_steps
    tgrid = np.arange(n_steps + 1) * route.dt
    opts = {"abstol": rtol * 1e-3, "reltol": rtol, "max_num_steps": 1000000}
    F_int = ca.integrator("reference", "idas", dae, 0.0, tgrid, opts)
    x0 = reference_initial_state(model, eq)
    pv = p.vector()
    sol = np.asarray(F_int(x0=x0 / xs, p=pv)["xf"]) * xs[:, None]
    sol = np.hstack([x0[:, None], sol]) if sol.shape[1] == n_steps else sol
    acc_v, G_v, h_v, V_v, i_v = (np.asarray(a) for a in
                                 out_fun.map(sol.shape[1])(sol, tgrid[None, :], pv))
    girder = np.stack([sol[4:n2].reshape(N, nm, -1), sol[n2 + 4:2 * n2].reshape(N, nm, -1),
                       acc_v[4:].reshape(N, nm, -1)])
    out = np.vstack([G_v, h_v, V_v, i_v])
    idx, err = first_failure(model, h_v, None, tgrid)
    T = sol.shape[1] if idx is None else max(idx, 1)
    return dict(time=tgrid[:T], qv=sol[:4, :T], vv=sol[n2:n2 + 4, :T], av=acc_v[:4, :T],
                y=sol[2 * n2:, :T], girder=girder[..., :T], out=out[:, :T],
                diag=np.zeros((2, T)), error=err)


