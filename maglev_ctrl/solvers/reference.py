"""The reference integrator: the whole model (every span) as one ODE, integrated by IDAS.

It integrates the same ``Model.plant_function`` as the Newmark step, with every span at once
and the mode shapes and irregularity as symbolic functions of time, with SUNDIALS IDAS at
tight tolerances. :func:`reference_ode` is also what the benchmarks hand to scipy.
"""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np

from ..errors import ConvergenceError, NumericalError, captured_output, quoted
from ..physics.inputs import RunInputs
from ..physics.model import N_INPUTS, VEHICLE_DOFS, Model
from .failure import InterruptWatch, first_failure, interrupted_error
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


def run_idas(model: Model, route: Route, p: RunInputs, eq, rtol: float, *,
             progress=None) -> dict:
    """The reference run's trajectory dict (as :func:`~maglev_ctrl.solvers.simulate.
    simulate` assembles it) at relative tolerance ``rtol`` (absolute 1e-3 of it, on the
    scaled state).

    IDAS integrates :data:`IDAS_CHUNK` output steps per call (restarting from the last
    state), so that each chunk is checked (:func:`~maglev_ctrl.solvers.failure.
    first_failure`), ``progress(steps)`` moves and a Ctrl-C keeps what was done. When IDAS
    fails inside a chunk, the chunk is redone one output step at a time to find the step:
    NaN found by CasADi is a NumericalError naming the state, another IDAS failure a
    ConvergenceError; CasADi's printed warnings are quoted in the message, not shown.
    """
    progress = progress or (lambda steps: None)
    ode, out_fun, n2 = reference_ode(model, route)
    xs = reference_state_scale(model, eq)
    n_steps, dt = route.n_steps, route.dt
    size = math.ceil(n_steps / max(1, math.ceil(n_steps / IDAS_CHUNK))) if n_steps else 1
    F_int = _chunk_integrator(ode, xs, dt, size, rtol)
    names = _reference_names(model, n2)
    pv = p.vector()
    x0 = reference_initial_state(model, eq)
    cols, outs, failure, k, out_maps = [x0[:, None]], [], None, 0, {}
    with InterruptWatch(defer=False) as watch, np.errstate(all="ignore"):
        try:
            while k < n_steps and failure is None:
                c = min(size, n_steps - k)
                sol, failure = _advance(F_int, ode, xs, cols[-1][:, -1], pv, k, c, dt, rtol,
                                        names, watch)
                T = sol.shape[1]
                if T:
                    tk = (k + 1 + np.arange(T)) * dt
                    if T not in out_maps:     # one mapped Function per chunk length
                        out_maps[T] = out_fun.map(T)
                    acc, G, h, V, i = (np.asarray(a) for a in
                                       out_maps[T](sol, tk[None, :], pv))
                    out = np.vstack([G, h, V, i])
                    idx, err = first_failure(model, h, None, tk, step0=k, t_before=k * dt,
                                             channels=((names[0], sol), (names[1], out)))
                    T = T if idx is None else idx
                    cols.append(sol[:, :T])
                    outs.append((acc[:, :T], out[:, :T]))
                    failure = err or failure
                progress(T)
                k += T
        except BaseException as exc:
            if not watch.interrupted(exc):
                raise
    if failure is None and watch.signum is not None:
        done = sum(c.shape[1] for c in cols) - 1
        failure = interrupted_error(watch.signum, done, n_steps, dt)
    return _reference_trajectory(model, eq, out_fun, pv, np.hstack(cols), outs, n2, dt,
                                 failure)


#: output steps per IDAS call (each restarts IDAS: about 1 % more work per restart)
IDAS_CHUNK = 512
#: IDAS internal steps per output step at most (or one per microsecond of the output step)
MAX_STEPS_PER_OUTPUT = 20000


def _chunk_integrator(ode, xs: np.ndarray, dt: float, size: int, rtol: float):
    """IDAS over ``size`` output steps of ``dt`` from ``t = t0`` (an input: ``p = [p; t0]``)
    on the scaled state ``x / xs``."""
    xsc, t, ps, t0 = (ca.SX.sym("xs", len(xs)), ca.SX.sym("t"), ca.SX.sym("p", N_INPUTS),
                      ca.SX.sym("t0"))
    dae = {"x": xsc, "p": ca.vertcat(ps, t0), "t": t,
           "ode": ode(xsc * ca.DM(xs), t + t0, ps) / ca.DM(xs)}
    # internal steps per output step at most: ~5-25 are needed at rtol 1e-9; a NaN makes
    # IDAS retry until this limit (1e6 used to take minutes there)
    opts = {"abstol": rtol * 1e-3, "reltol": rtol,
            "max_num_steps": max(MAX_STEPS_PER_OUTPUT, math.ceil(dt / 1e-6))}
    return ca.integrator("reference", "idas", dae, 0.0, np.arange(1, size + 1) * dt, opts)


def _advance(F_int, ode, xs, x, pv, k: int, c: int, dt: float, rtol: float, names, watch):
    """``c`` output steps from state ``x`` at step ``k``: ``(states (n, <= c), error)``; on
    an IDAS failure the steps before it and the error (:func:`_locate`)."""
    with captured_output() as printed:
        try:
            sol = np.asarray(F_int(x0=x / xs, p=np.append(pv, k * dt))["xf"])
            return sol[:, :c] * xs[:, None], None
        except RuntimeError as exc:
            if watch.interrupted(exc):
                raise
            first = str(exc)
    one = _chunk_integrator(ode, xs, dt, 1, rtol)
    return _locate(one, xs, x, pv, k, c, dt, names, watch, printed.getvalue() + first)


def _locate(one, xs, x, pv, k: int, c: int, dt: float, names, watch, said: str):
    """Redo the failed chunk one output step at a time: the states before the failing step
    and its error (NumericalError for NaN found by CasADi, else ConvergenceError)."""
    done = []
    for j in range(c):
        with captured_output() as printed:
            try:
                x = np.asarray(one(x0=x / xs, p=np.append(pv, (k + j) * dt))["xf"])[:, 0] * xs
                done.append(x)
                continue
            except RuntimeError as exc:
                if watch.interrupted(exc):
                    raise
                said = printed.getvalue() + str(exc)
        break
    step, t0 = k + len(done) + 1, (k + len(done)) * dt
    sol = np.array(done).T if done else np.zeros((len(xs), 0))
    kept = f"the run stopped, results up to t = {t0:.4f} s kept"
    bad = re.search(r"(NaN|Inf) detected for output (\w+), at (?:nonzero index \d+ )?\(row "
                    r"(\d+)", said)
    if bad:
        row = int(bad.group(3))
        name = (f"d/dt {names[0][row]}" if bad.group(2) == "ode" and row < len(names[0])
                else f"{bad.group(2)} row {row + 1}")
        warned = re.search(r'WARNING\("([^"]*)"\)', said)
        return sol, NumericalError(
            f"non-finite value at t = {t0 + dt:.4f} s (step {step}): IDAS met {bad.group(1)} "
            f"in {name} (CasADi: {quoted(warned.group(1) if warned else said, 160)}); {kept}",
            t0 + dt, step, name)
    flag = re.search(r'returned "(\w+)"', said)
    return sol, ConvergenceError(
        f"IDAS could not integrate step {step} (t = {t0:.4f} to {t0 + dt:.4f} s): "
        f"{flag.group(1) if flag else quoted(said, 160)}; {kept}", step, t0 + dt, math.nan)


def _reference_names(model: Model, n2: int) -> tuple[list, list]:
    """Names of the reference state ``x = [q, v, y]`` (every span) and of ``[G, h, V, i]``."""
    lay, N = model.layout, model.params.guideway.n_spans
    q = list(VEHICLE_DOFS) + [f"q_s{j + 1}_{n + 1}" for j in range(N) for n in range(lay.n_modes)]
    mag = range(1, lay.n_magnets + 1)
    state = q + [f"{a}'" for a in q] + lay.first_order_names()
    out = ([f"G_{k} (magnet force)" for k in mag] + [f"h_{k} (gap)" for k in mag]
           + [f"V_{k} (coil voltage)" for k in mag] + [f"i_{k} (coil current)" for k in mag])
    return state, out


def _reference_trajectory(model: Model, eq, out_fun, pv, sol: np.ndarray, outs: list,
                          n2: int, dt: float, failure) -> dict:
    """The trajectory dict from the states (t = 0 first) and the chunks' outputs."""
    N, nm = model.params.guideway.n_spans, model.layout.n_modes
    acc0, G0, h0, V0, i0 = (np.asarray(a) for a in out_fun(sol[:, 0], 0.0, pv))
    acc_v = np.hstack([acc0] + [a for a, _ in outs])
    out = np.hstack([np.vstack([G0, h0, V0, i0])] + [o for _, o in outs])
    T = sol.shape[1]
    tgrid = np.arange(T) * dt
    girder = np.stack([sol[4:n2].reshape(N, nm, -1), sol[n2 + 4:2 * n2].reshape(N, nm, -1),
                       acc_v[4:].reshape(N, nm, -1)])
    return dict(time=tgrid, qv=sol[:4], vv=sol[n2:n2 + 4], av=acc_v[:4],
                y=sol[2 * n2:], girder=girder, out=out, diag=np.zeros((2, T)), error=failure)
