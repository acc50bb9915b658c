"""Time one closed-loop run three ways on the same model, side by side, and print ratios.

    python benchmarks/bench_simulate.py [--speed 700] [--dt 1e-3] [--quick]

1. our Newmark-consistent collocation (CasADi mapaccum over one step Function);
2. SUNDIALS IDAS through CasADi on the same equations (every span, symbolic forcing);
3. scipy.integrate.solve_ivp(method="Radau") on the same CasADi right-hand side and its
   exact Jacobian -- what a user without this toolkit would write.

"Equal accuracy": a tight IDAS run (rtol 1e-9, output every dt/4) is the truth; for IDAS and Radau the script
walks down the tolerance until both a_v,max (eq 15) and the departure-girder midspan a_max
are at least as accurate as the Newmark run's, and times that run. Figures are printed, not
asserted (timings do not belong in tests).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import time
from collections import Counter

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from maglev_ctrl import Model, paper, simulate
from maglev_ctrl.physics import trim as _trim
from maglev_ctrl.physics.model import Model as _Model
from maglev_ctrl.solvers import newmark_run as _run
from maglev_ctrl.solvers import simulate as _sim
from maglev_ctrl.solvers.newmark import NewmarkIntegrator, newmark_for
from maglev_ctrl.solvers.reference import (reference_initial_state, reference_ode,
                                           reference_state_scale)
from maglev_ctrl.solvers.route import Route
from maglev_ctrl.solvers.newmark_run import step_inputs


def metrics_from_states(model, route, p, sol_t, sol_x):
    """a_v,max and departure a_mid,max of a reference-form trajectory (x = [q, v, y])."""
    _, out, n2 = reference_ode(model, route)
    acc = np.asarray(out.map(len(sol_t))(sol_x, sol_t[None, :], p)[0])
    a_body = acc[2][None, :] + model.offsets[:, None] * acc[3][None, :]
    nm = model.layout.n_modes
    N = model.params.guideway.n_spans
    mid = np.sin(np.arange(1, nm + 1) * np.pi / 2)
    a_mid = mid @ acc[4 + (N - 1) * nm:4 + N * nm]
    return float(np.max(np.abs(a_body))), float(np.max(np.abs(a_mid)))


def _best(fun, reps=7):
    """Best wall time of ``reps`` calls of ``fun()`` after one warm-up, s."""
    fun()
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - t0)
    return best


#: where a run's time goes: label -> (owner, attribute) timed inside simulate
PHASES = {"step (in the run)": (NewmarkIntegrator, "run_steps"),
          "step inputs": (_run, "step_inputs"), "checks": (_run, "first_failure"),
          "histories": (_run, "newmark_histories"), "dataset + summary": (_sim, "_assemble"),
          "trim": (_Model, "equilibrium")}
#: the same split before issue 12's overhead work (700 km/h, 1 ms, best of 15 warm runs,
#: machine shared), us/step; its "step inputs" were the whole forcing, mode shapes included
#: (now computed inside the step)
BEFORE = {"step (in the run)": 8.2, "step inputs": 2.4, "checks": 0.7, "histories": 1.47,
          "dataset + summary": 1.17, "trim": 0.52, "rest": 0.4, "all-in": 14.8,
          "step alone": 7.4}


@contextlib.contextmanager
def _timing():
    """Wrap each of :data:`PHASES` to add its wall time to the Counter yielded, s."""
    spent, saved = Counter(), []

    def timed(label, fun):
        def wrapper(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fun(*args, **kw)
            finally:
                spent[label] += time.perf_counter() - t0
        return wrapper

    for label, (owner, name) in PHASES.items():
        saved.append((owner, name, getattr(owner, name)))
        setattr(owner, name, timed(label, saved[-1][2]))
    try:
        yield spent
    finally:
        for owner, name, fun in saved:
            setattr(owner, name, fun)


def run_split(model, speed, dt, reps=15) -> dict:
    """us/step of each phase of the fastest of ``reps`` warm runs (and "rest", "all-in")."""
    best = None
    for _ in range(reps):
        with _timing() as spent:
            s = simulate(model, speed, aero=True, dt=dt).raise_if_failed().summary
        if best is None or s.wall_time_s < best[0]:
            best = (s.wall_time_s, dict(spent), s.steps)
    wall, spent, steps = best
    out = {k: spent.get(k, 0.0) / steps * 1e6 for k in PHASES}
    out["rest"] = wall / steps * 1e6 - sum(out.values())
    out["all-in"] = wall / steps * 1e6
    return out


def _report_split(model, speed, dt, per_step, step_alone) -> None:
    """Print :func:`run_split` beside :data:`BEFORE`; ``step_alone()``: s per step."""
    split = run_split(model, speed, dt)
    # the step alone once more right after (a shared machine's load varies): the faster
    per_step = min(per_step, step_alone())
    print(f"  where a run's time goes (best of 15 warm runs), us/step; before the overhead work "
          f"(700 km/h, 1 ms) beside; step alone {per_step * 1e6:.1f}:")
    for k, v in split.items():
        print(f"    {k:20s} {v:6.2f}   (before {BEFORE[k]:5.2f})")
    print(f"    all-in / step alone {split['all-in'] / (per_step * 1e6):.2f} "
          f"(before {BEFORE['all-in'] / BEFORE['step alone']:.2f}: {BEFORE['all-in']} / "
          f"{BEFORE['step alone']})")


def run_radau(model, speed_kmh, dt, rtol):
    pi = model.run_inputs(speed_kmh, aero_on=True, dt=dt)
    p = pi.vector()
    route = Route(model, pi.speed_m_s, pi.dt_s)
    eq = model.equilibrium(pi)
    ode, _, _ = reference_ode(model, route)
    x, t = ca.SX.sym("x", ode.size1_in(0)), ca.SX.sym("t")
    rhs = ca.Function("rhs", [t, x], [ode(x, t, p)])
    jac = ca.Function("radau_jacobian", [t, x], [ca.densify(ca.jacobian(ode(x, t, p), x))])
    x0 = reference_initial_state(model, eq)
    atol = rtol * 1e-3 * reference_state_scale(model, eq)
    tgrid = np.arange(route.n_steps + 1) * route.dt
    t0 = time.perf_counter()
    sol = solve_ivp(lambda tt, xx: np.asarray(rhs(tt, xx)).ravel(), (0, tgrid[-1]), x0,
                    method="Radau", t_eval=tgrid, rtol=rtol, atol=atol,
                    jac=lambda tt, xx: np.asarray(jac(tt, xx)))
    wall = time.perf_counter() - t0
    av, am = metrics_from_states(model, route, p, sol.t, sol.y)
    return dict(wall=wall, a_v_max=av, a_mid=am, nfev=sol.nfev, njev=sol.njev, ok=sol.success)


def _step_alone(model, speed, dt) -> float:
    """us/step of the compiled step alone (mode shapes inside it) at ``speed`` and ``dt``:
    1024 steps in one call on the run's own inputs (window at span 1, the rear magnet on
    it), best of 7."""
    nw = newmark_for(model)
    pi = model.run_inputs(speed, aero_on=True, dt=dt)
    route = Route(model, pi.speed_m_s, pi.dt_s)
    t = np.arange(1, route.n_steps + 1) * dt
    tt = t[np.flatnonzero(route.rear_span(t) == 0)[0]:][:1024]
    u = step_inputs(route, tt, 0)
    X0 = nw.rest_state(model.equilibrium(pi))
    return _best(lambda: nw.run_steps(X0, u, pi.vector()), reps=15) / len(tt) * 1e6


def _report_step_loop(model, speed, dt) -> None:
    """The chunk's steps by the C loop (``solvers.step_loop``, what a run uses) beside
    CasADi's ``mapaccum`` of the same compiled step (the path without it), on the same
    1024 steps, best of 15 each, alternated; and what building the ``mapaccum`` costs."""
    nw = newmark_for(model)
    if nw.step_loop is None:
        print("  step loop: none (compilation off)")
        return
    pi = model.run_inputs(speed, aero_on=True, dt=dt)
    route = Route(model, pi.speed_m_s, pi.dt_s)
    t = np.arange(1, route.n_steps + 1) * dt
    tt = t[np.flatnonzero(route.rear_span(t) == 0)[0]:][:1024]
    u, X0 = step_inputs(route, tt, 0), nw.rest_state(model.equilibrium(pi))
    t0 = time.perf_counter()
    nw.step_fast.mapaccum("bench_1024", len(tt), [0], [0])
    build = time.perf_counter() - t0
    loop = nw.step_loop
    timed = {"loop": [], "mapaccum": []}
    for _ in range(3):
        timed["loop"].append(_best(lambda: nw.run_steps(X0, u, pi.vector()), reps=5))
        nw.__dict__["step_loop"] = None                  # the path without the loop
        timed["mapaccum"].append(_best(lambda: nw.run_steps(X0, u, pi.vector()), reps=5))
        nw.__dict__["step_loop"] = loop
    a, b = (min(v) / len(tt) * 1e6 for v in (timed["loop"], timed["mapaccum"]))
    print(f"  {len(tt)} steps: C loop {a:.2f} us/step, mapaccum {b:.2f} us/step "
          f"(mapaccum / loop {b / a:.2f}); building the {len(tt)}-step mapaccum "
          f"{build * 1e3:.0f} ms (once per chunk size, structure and process)")


def _report_sweep_runs(model) -> None:
    """All-in cost per step of the runs a study's sweep makes (``record=False``: summary
    only) at the study's 0.5 ms, beside the full record, over the speed range: against the
    step alone at the same speed and step, and against the step's own time in those runs.
    Repeated runs find their trim kept (as a sweep's seeds after the first); "trim solved"
    is the first seed's run."""
    print("  a study's runs at dt 0.5 ms (best of 9 warm runs), us/step; all-in / step alone "
          "(same speed and dt) and all-in / the step's time in the run (target 1.3):")
    for v in (150.0, 400.0, 700.0):
        alone = _step_alone(model, v, 5e-4)
        row = [f"step alone {alone:5.2f}"]
        for record in (True, False):
            best = None
            for _ in range(9):
                with _timing() as spent:
                    s = simulate(model, v, aero=True, dt=5e-4, record=record).summary
                if best is None or s.wall_time_s < best[0]:
                    best = (s.wall_time_s, spent["step (in the run)"], s.steps)
            wall, in_run, steps = best
            all_in = wall / steps * 1e6
            row.append(f"{'record' if record else 'summary only'} {all_in:5.2f} "
                       f"({all_in / alone:.2f}x alone, {wall / in_run:.2f}x in-run step)")
        # a new seed's first run of a (speed, aero): its trim solved, not found kept
        walls = []
        for _ in range(9):
            _trim._trims.clear()
            walls.append(simulate(model, v, aero=True, dt=5e-4, record=False).summary)
        first = min(walls, key=lambda s: s.wall_time_s)
        row.append(f"trim solved {first.wall_time_s / first.steps * 1e6:5.2f} "
                   f"({first.wall_time_s / first.steps * 1e6 / alone:.2f}x)")
        print(f"    {v:5.0f} km/h: " + ", ".join(row))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=700.0, help="km/h")
    ap.add_argument("--dt", type=float, default=1e-3, help="Newmark step and output grid, s")
    ap.add_argument("--quick", action="store_true", help="skip the Radau tolerance walk")
    args = ap.parse_args()

    t0 = time.perf_counter()
    model = Model(paper())
    nw = newmark_for(model)
    _ = nw.step
    print(f"model + step build: {time.perf_counter() - t0:.2f} s")

    cold = simulate(model, args.speed, aero=True, dt=args.dt).raise_if_failed().summary
    warm = min((simulate(model, args.speed, aero=True, dt=args.dt).raise_if_failed().summary
                for _ in range(7)), key=lambda s: s.wall_time_s)
    steps = warm.steps
    # the pure stepping cost: the accumulated step Function alone, on one core
    pi = model.run_inputs(args.speed, aero_on=True, dt=args.dt)
    route = Route(model, pi.speed_m_s, pi.dt_s)
    tt = np.arange(1, 1025) * pi.dt_s + 1.0
    per_step = _step_alone(model, args.speed, args.dt) * 1e-6
    forcing = _best(lambda: step_inputs(route, tt, 0)) / 1024
    all_in = warm.wall_time_s / steps
    print(f"Newmark at {args.speed:g} km/h, dt {args.dt * 1e3:g} ms: {steps} steps, "
          f"cold {cold.wall_time_s:.3f} s, warm {warm.wall_time_s:.3f} s, Newton iterations "
          f"<= {warm.newton_iterations_max}")
    print(f"  step Function alone (mode shapes inside it) {per_step * 1e6:.1f} us/step (this "
          f"morning 22.3, target 10); all-in {all_in * 1e6:.1f} us/step (this morning 44.2), "
          f"all-in / step {all_in / per_step:.2f} (target 1.3)")
    print(f"  all-in split: step {per_step * 1e6:.1f} + its inputs {forcing * 1e6:.1f} + "
          f"checks, histories, summary {(all_in - per_step - forcing) * 1e6:.1f} us/step")
    _report_step_loop(model, args.speed, args.dt)
    _report_split(model, args.speed, args.dt, per_step,
                  lambda: _step_alone(model, args.speed, args.dt) * 1e-6)
    _report_sweep_runs(model)

    t1 = time.perf_counter()
    # the truth is sampled 4x finer than dt so that its maxima do not miss peaks
    truth = simulate(model, args.speed, aero=True, dt=args.dt / 4, integrator="idas",
                     reference_tol=1e-9).raise_if_failed().summary
    print(f"truth: IDAS rtol 1e-9, output every dt/4, in {time.perf_counter() - t1:.1f} s: a_v,max "
          f"{truth.a_v_max:.5f} m/s^2, a_mid,max {truth.a_mid_max_departure:.4f} m/s^2")

    def errors(av, am):
        return abs(av / truth.a_v_max - 1), abs(am / truth.a_mid_max_departure - 1)

    e_nm = errors(warm.a_v_max, warm.a_mid_max_departure)
    print(f"Newmark errors: a_v,max {e_nm[0]:.3%}, a_mid,max {e_nm[1]:.3%}")

    rows = [("Newmark (ours)", warm.wall_time_s, e_nm)]
    for div in (2, 4):
        s = simulate(model, args.speed, aero=True, dt=args.dt / div).raise_if_failed().summary
        e = errors(s.a_v_max, s.a_mid_max_departure)
        rows.append((f"Newmark dt/{div}", s.wall_time_s, e))
    def walk(name, tols, run):
        """The loosest tolerance at least as accurate as Newmark on both figures; when none
        is (the alternative samples its peaks on the same dt grid, which limits it), the
        fastest one, marked as less accurate: Newmark is then faster *and* more accurate."""
        tried = []
        for rtol in tols:
            wall, e, note = run(rtol)
            print(f"  {name} rtol {rtol:g}: {wall:.2f} s{note}, errors {e[0]:.3%}, {e[1]:.3%}")
            tried.append((rtol, wall, e))
            if e[0] <= e_nm[0] and e[1] <= e_nm[1]:
                return rows.append((f"{name} rtol {rtol:g}", wall, e))
        rtol, wall, e = min(tried, key=lambda x: x[1])
        rows.append((f"{name} rtol {rtol:g} (less accurate)", wall, e))

    def idas(rtol):
        s = simulate(model, args.speed, aero=True, dt=args.dt, integrator="idas",
                     reference_tol=rtol).summary
        return s.wall_time_s, errors(s.a_v_max, s.a_mid_max_departure), ""

    def radau(rtol):
        r = run_radau(model, args.speed, args.dt, rtol)
        return r["wall"], errors(r["a_v_max"], r["a_mid"]), f" ({r['nfev']} f, {r['njev']} J)"

    walk("IDAS", (1e-3, 1e-4, 1e-5, 1e-6, 1e-7), idas)
    if not args.quick:
        walk("solve_ivp Radau", (1e-3, 1e-4, 1e-5, 1e-6), radau)
    print("\nat equal or better accuracy than Newmark at dt = {:g} ms, or the fastest marked less "
          "accurate (this morning: Radau 53x, IDAS 10x, targets 100x and 20x):".format(args.dt * 1e3))
    print(f"{'integrator':32s} {'wall s':>8s} {'x Newmark':>10s} {'err a_v':>8s} {'err a_mid':>9s}")
    for name, wall, e in rows:
        print(f"{name:32s} {wall:8.3f} {wall / warm.wall_time_s:10.1f} {e[0]:8.3%} {e[1]:9.3%}")


if __name__ == "__main__":
    main()
