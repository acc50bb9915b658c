"""The robust-design workflow: envelope, optimisation, exact check, the amplifier's trade-off,
nonlinear comparison.

:func:`robust_design` returns a :class:`RobustDesign` (what ``maglev-ctrl design`` writes,
:mod:`~maglev_ctrl.design.robust_report`); :func:`nonlinear_comparison` runs the Z-N and the
robust gains through the nonlinear model side by side. See docs/design.md.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import MaglevError
from ..physics import parameters as prm
from ..physics.model import Model, scheduled_gains
from .envelope import (
    DEFAULT_POSITIONS,
    design_plant,
    envelope,
    envelope_model,
    evaluate,
    gains_of,
)
from .robust import (
    COMFORT_MARGIN,
    OBJECTIVES,
    Objective,
    comfort_rows,
    default_starts,
    optimise,
    stack_rows,
)
from .robust_constraints import STEADY_GAP_OFFSET_M, Constraints
from .robust_front import _Part, pareto_front, passive_response, voltage_floor
from .robust_result import RobustDesign, summarise_constraints

__all__ = [
    "COMPARISON_SPEEDS_KMH",
    "FRONT_SPEEDS_KMH",
    "VOLTAGE_SIGMA",
    "RobustDesign",
    "nonlinear_comparison",
    "robust_design",
    "single_threaded_blas",
    "summarise_constraints",
]

#: the speeds of the nonlinear comparison and of the objective (km/h)
COMPARISON_SPEEDS_KMH = (20.0, 100.0, 300.0, 500.0, 700.0)
#: the speeds of the voltage-comfort front (km/h)
FRONT_SPEEDS_KMH = (300.0, 700.0)
#: the amplifier requirement: surrogate voltage rms <= limit / VOLTAGE_SIGMA at every
#: objective speed, set for issue 11's acceptance (saturated at most 1 % of the time).
#: Calibrated on nonlinear runs (docs/design.md, s.2): without a limit the level exceeded 1 %
#: of the time is 3.1-3.2 times the rms and the surrogate's rms is 4-13 % above the runs'
#: (1 % at about 143 V); with the 440 V amplifier, gains capped at 120 / 130 / 140 / 150 /
#: 160 V saturate 0 / 0.1 / 0.7 / 1.2 / 1.9 % of the time at 700 km/h. 3.3 (133 V) keeps
#: a margin of 2 or more on that fraction (the first version: 4, 110 V)
VOLTAGE_SIGMA = 3.3
#: a speed whose comfort requirement cannot be met keeps its row this fraction above the
#: smallest surrogate value the structure reaches there (its floor)
FLOOR_SLACK = 0.01
#: the feasibility phase with comfort rows: aim at half the floor's slack, stop once feasible
_COMFORT_RESTORE = {"restore_target": FLOOR_SLACK / 2, "restore_stop": 0.0}
#: the voltage weight of the fall-back design when the amplifier requirement cannot be met
FALLBACK_RHO_V = 100.0


@contextlib.contextmanager
def single_threaded_blas():
    """OpenBLAS on one thread inside the block, restored after. The design's matrices are
    8 x 8 to 64 x 64: a second BLAS thread only spins, and on a shared 2-core machine it
    burnt 5-10 times the CPU time of the constraint evaluations (measured). Finds the loaded
    OpenBLAS libraries of numpy and scipy in ``/proc/self/maps``; a no-op where there are
    none or they lack the thread-count functions."""
    import ctypes

    import numpy  # noqa: F401  (load the libraries first)
    import scipy.linalg  # noqa: F401

    restore = []
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower()
                            and ".so" in ln.split()[-1]})
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "", ):
            get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None)
            put = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                restore.append((put, int(get())))
                put(1)
                break
    try:
        yield
    finally:
        for put, n in restore:
            put(n)


@dataclass
class _Settings:
    """What one design is asked for (robust_design's arguments, checked)."""

    kind: str
    speeds: list
    positions: int
    objective_speeds: list
    max_gap_offset_m: float
    voltage_limit_V: float
    voltage_sigma: float
    max_passes: int
    front: bool
    comfort: bool = True

    @property
    def cap_V(self) -> float:
        return self.voltage_limit_V / self.voltage_sigma


def _check(objective, speeds_kmh, objective_speeds_kmh, max_gap_offset_m, voltage_sigma):
    if objective not in OBJECTIVES:
        raise MaglevError(f"objective = {objective!r}: choose one of {', '.join(OBJECTIVES)}",
                          argument="objective")
    speeds = sorted({float(v) for v in speeds_kmh})
    if not speeds or speeds[0] < 0 or speeds[-1] > 2000 or not any(v > 0 for v in speeds):
        raise MaglevError(f"speeds_kmh = {speeds_kmh!r}: give speeds in [0, 2000] km/h, at "
                          "least one above 0 (the objective's)", argument="speeds_kmh")
    obj_speeds = sorted({float(v) for v in objective_speeds_kmh} | {v for v in speeds if v > 0})
    if obj_speeds[0] <= 0 or obj_speeds[-1] > 2000:
        raise MaglevError(f"objective_speeds_kmh = {objective_speeds_kmh!r}: speeds in "
                          "(0, 2000] km/h", argument="objective_speeds_kmh")
    if not 1e-4 <= max_gap_offset_m <= 0.1:
        raise MaglevError(f"max_gap_offset_m = {max_gap_offset_m!r} is out of range: allowed "
                          "1e-4 to 0.1 m", argument="max_gap_offset_m")
    if not 1.0 <= voltage_sigma <= 10.0:
        raise MaglevError(f"voltage_sigma = {voltage_sigma!r} is out of range: allowed 1 to 10",
                          argument="voltage_sigma")
    return speeds, obj_speeds


def robust_design(params: prm.Parameters, *, objective: str = "comfort",
                  speeds_kmh=(0.0, 300.0, 500.0, 700.0), positions: int = DEFAULT_POSITIONS,
                  extra_modes: int = 1, starts: dict | None = None, max_passes: int = 4,
                  max_gap_offset_m: float = STEADY_GAP_OFFSET_M,
                  voltage_sigma: float = VOLTAGE_SIGMA,
                  objective_speeds_kmh=COMPARISON_SPEEDS_KMH, front: bool = True,
                  comfort_rows: bool = True, schedule_kmh=(), progress=None) -> RobustDesign:
    """The robust design of the controller of ``params`` (module docstring, docs/design.md).

    ``speeds_kmh``: the envelope's speeds; ``positions``: frozen positions over a girder;
    ``extra_modes``: girder modes per span added to the model's for the envelope (1: a
    verdict must survive one more mode); ``starts``: name -> theta (default
    :func:`~maglev_ctrl.design.robust.default_starts`); ``max_gap_offset_m``: the steady gap
    offset requirement (m); ``voltage_sigma``: the amplifier requirement, surrogate voltage
    rms <= ``verdict.check_voltage_limit_V / voltage_sigma`` at every objective speed
    (``objective_speeds_kmh`` and the envelope's speeds > 0); ``front``: compute the
    voltage-output fronts at :data:`FRONT_SPEEDS_KMH` (always when the requirement is not
    met); ``comfort_rows``: the per-speed comfort requirement (surrogate at most the Z-N
    gains' nonlinear ISO rms at each objective speed, :class:`_Comfort`; comfort objective
    only); ``schedule_kmh``: switch speeds (km/h) of a gain schedule, one gain set designed
    per speed band on that band's speeds (:mod:`~maglev_ctrl.design.robust_schedule`;
    empty: one gain set)."""
    if len(schedule_kmh):
        from .robust_schedule import scheduled_design

        return scheduled_design(
            robust_design, params, schedule_kmh, speeds_kmh=speeds_kmh,
            objective_speeds_kmh=objective_speeds_kmh, front_speeds_kmh=FRONT_SPEEDS_KMH,
            progress=progress, objective=objective,
            positions=positions, extra_modes=extra_modes, starts=starts, max_passes=max_passes,
            max_gap_offset_m=max_gap_offset_m, voltage_sigma=voltage_sigma, front=front,
            comfort_rows=comfort_rows)
    speeds, obj_speeds = _check(objective, speeds_kmh, objective_speeds_kmh, max_gap_offset_m,
                                voltage_sigma)
    c = params.controller
    ref = {"kp": c.kp, "ki": c.ki, "gap_gain": c.gap_gain, "gap_rate_gain": c.gap_rate_gain}
    if min(ref.values()) <= 0:
        raise MaglevError("the reference gains (controller.kp, ki, gap_gain, gap_rate_gain) "
                          "must all be > 0 (the design works on their logarithms)",
                          argument="params")
    st = _Settings(objective, speeds, positions, obj_speeds, float(max_gap_offset_m),
                   params.verdict.check_voltage_limit_V, float(voltage_sigma), max_passes, front,
                   bool(comfort_rows) and objective == "comfort")
    step = progress or (lambda msg: None)
    with single_threaded_blas():
        return _design(params, ref, st, extra_modes, dict(starts or default_starts()), step)


def _design(params, ref, st: _Settings, extra_modes, starts, step) -> RobustDesign:
    t_all = time.perf_counter()
    timings = {"linearisations_s": 0.0, "optimisation_s": 0.0}
    model = envelope_model(Model(params), extra_modes)
    comfort = None
    if st.comfort:
        step("nonlinear runs of the reference (Z-N) gains: the comfort targets")
        t0 = time.perf_counter()
        comfort = _Comfort(params, extra_modes, st.objective_speeds, nonlinear_comparison(
            params, {"zn": ref}, speeds_kmh=st.objective_speeds, extra_modes=extra_modes))
        timings["nonlinear_runs_s"] = time.perf_counter() - t0
    found = _search(model, params, ref, st, starts, step, timings, comfort)
    g, obj = found["gains"], found["objective"]
    t0 = time.perf_counter()
    voltage = _voltage_finding(model, params, st, found, step)
    timings["amplifier_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fronts = None
    if st.front or not voltage["met"]:
        step("voltage-comfort fronts at "
             + ", ".join(f"{v:g}" for v in _front_speeds(found)) + " km/h (worker processes)")
        fronts = _start_fronts(params, extra_modes, ref, st, found)
    step("exact margins at every envelope point")
    t1 = time.perf_counter()
    dps = envelope(model, g, speeds_kmh=st.speeds, positions=st.positions)
    env_rb = [evaluate(dp, g) for dp in dps]
    dps_ref = envelope(model, ref, speeds_kmh=st.speeds, positions=st.positions)
    env_ref = [evaluate(dp, ref) for dp in dps_ref]
    timings["margins_s"] = time.perf_counter() - t1
    front = [] if fronts is None else _collect_fronts(fronts, model, params, ref, st, found)
    timings["fronts_s"] = time.perf_counter() - t0     # overlaps the margins
    bounds = {"steady_gap_offset_m": st.max_gap_offset_m}
    offset = Constraints(dps, ref, n=20, bounds=bounds, offset_plants=_approach(
        model, g, st.objective_speeds)).steady_gap_offset(g)
    offset_ref = Constraints(dps_ref, ref, n=20, bounds=bounds, offset_plants=_approach(
        model, ref, st.objective_speeds)).steady_gap_offset(ref)
    tau = params.controller.loop_delay_s
    summary = {"kind": st.kind, "speeds_kmh": st.objective_speeds,
               "value": obj.value(obj.theta(g)), "value_reference": obj.value(obj.theta(ref)),
               "a_ref": obj.a_ref.tolist(), "a_ref_is": "Z-N's surrogate at each speed",
               "rho_v": obj.rho_v, "per_speed": obj.per_speed(g),
               "per_speed_reference": obj.per_speed(ref)}
    timings["total_s"] = time.perf_counter() - t_all
    return RobustDesign(params, g, ref, st.kind, st.speeds, st.positions, model.layout.n_modes,
                        env_rb, env_ref, summarise_constraints(env_rb, tau, offset, bounds),
                        summarise_constraints(env_ref, tau, offset_ref, bounds), summary,
                        found["runs"], found["passes"], voltage, front, timings,
                        comfort=({} if comfort is None else comfort.summary(obj, g)))


def _plants(model, g, st: _Settings):
    """The envelope about the trim of ``g`` and the approach plants of the objective speeds
    (the envelope's own where they coincide)."""
    dps = envelope(model, g, speeds_kmh=st.speeds, positions=st.positions)
    have = {d.speed_kmh: d for d in dps if d.position is None}
    return dps, [have.get(v) or design_plant(model, v, None, g) for v in st.objective_speeds]


def _objective(model, params, ref, st: _Settings, plants, a_ref=None, kind=None):
    obj = Objective(plants, params.irregularity, ref, model=model, kind=kind or st.kind,
                    voltage_limit_V=st.voltage_limit_V, rho_v=0.0,
                    voltage_sigma=st.voltage_sigma)
    if a_ref is None:                 # each speed relative to Z-N's surrogate there
        a_ref = [a["output_rms"] for a in obj.per_speed(ref)]
    obj.set_reference(a_ref)
    return obj


def _voltage_rows(obj, st: _Settings):
    if not math.isfinite(st.voltage_limit_V):
        return None
    return lambda th: obj.voltage_rows(th, st.cap_V)


class _Comfort:
    """The per-speed comfort requirement (docs/design.md, s.1): at each objective speed the
    surrogate ``y_v <= (1 - COMFORT_MARGIN) kappa_v z_v``, ``z_v`` the Z-N gains' nonlinear
    ISO rms there (no row where that run did not complete), ``kappa_v`` the surrogate over
    the nonlinear ISO rms of the current gains (their own runs before each pass after the
    first: the surrogate's error at that speed, 0.86-0.88 at 20 km/h, 0.93 at 100 km/h
    measured). A speed the structure cannot meet with the other constraints (the smallest
    surrogate it reaches there, its *floor*, is above the target) keeps its row at
    ``floor (1 + FLOOR_SLACK)``: as close to Z-N as the structure gets."""

    def __init__(self, params, extra_modes, speeds, zn_runs):
        by = {r["speed_kmh"]: r for r in zn_runs}
        self.params, self.extra_modes, self.speeds = params, extra_modes, list(speeds)
        self.zn_runs = zn_runs
        self.zn = np.array([by[v]["iso2631_awz_rms_m_s2"] if by[v]["completed"] else math.nan
                            for v in self.speeds])
        self.kappa = np.full(len(self.speeds), math.nan)
        self.floor = np.full(len(self.speeds), math.nan)
        self.calibrations: list = []

    def calibrate(self, obj, g, step) -> None:
        step("nonlinear runs of the current gains: the surrogate's calibration")
        runs = nonlinear_comparison(self.params, {"candidate": g}, speeds_kmh=self.speeds,
                                    extra_modes=self.extra_modes)
        y = np.array([p["output_rms"] for p in obj.per_speed(g)])
        nl = np.array([r["iso2631_awz_rms_m_s2"] if r["completed"] else math.nan for r in runs])
        self.kappa = y / nl
        self.calibrations.append({"gains": dict(g), "surrogate": y.tolist(),
                                  "nonlinear": nl.tolist(), "kappa": self.kappa.tolist(),
                                  "saturated": [r["saturated_fraction"] for r in runs]})

    def targets(self) -> np.ndarray:
        """The rows' targets (surrogate units; NaN: no row)."""
        t = (1 - COMFORT_MARGIN) * self.kappa * self.zn
        return np.where(np.isfinite(self.floor), np.fmax(t, self.floor * (1 + FLOOR_SLACK)), t)

    def rows(self, obj):
        return None if np.all(np.isnan(self.kappa)) else comfort_rows(obj, self.targets())

    def relax(self, obj, cons, theta, vrows, step, floor=None) -> None:
        """The floor of every speed whose row ``theta`` violates (SLSQP on that speed's
        surrogate alone, the hard and amplifier constraints met), or ``floor`` there."""
        y = obj.rms(theta)[0]
        for i in np.nonzero(np.isfinite(self.targets()) & (y > self.targets()))[0]:
            if floor is not None:
                self.floor[i] = floor
                continue
            step(f"comfort floor at {self.speeds[i]:g} km/h")
            r = optimise(_Part(obj, i, "y", obj.a_ref[i]), cons, theta, extra=vrows,
                         start=f"comfort floor {self.speeds[i]:g} km/h")
            self.floor[i] = float(obj.rms(r.theta)[0][i]) if r.feasible else math.inf

    def summary(self, obj, g) -> dict:
        y, t = [p["output_rms"] for p in obj.per_speed(g)], self.targets()
        rows = []
        for i, v in enumerate(self.speeds):
            unmet = bool(np.isfinite(self.floor[i]))
            rows.append({"speed_kmh": v, "zn_nonlinear": _num(self.zn[i]),
                         "kappa": _num(self.kappa[i]), "target_surrogate": _num(t[i]),
                         "surrogate": y[i], "attainable": not unmet,
                         "floor_surrogate": _num(self.floor[i]),
                         "floor_nonlinear_estimate": _num(self.floor[i] / self.kappa[i])})
        return {"margin": COMFORT_MARGIN, "floor_slack": FLOOR_SLACK, "per_speed": rows,
                "calibrations": self.calibrations, "reference_runs": self.zn_runs}


def _num(x) -> float | None:
    return float(x) if math.isfinite(x) else None


def _search(model, params, ref, st: _Settings, starts, step, timings, comfort=None) -> dict:
    """The passes: linearise about the trim of the current gains, optimise from each start
    (then from the best), until the gains settle. When the amplifier requirement cannot be
    met with the others, the voltage-weighted fall-back design takes over (that pass and the
    following ones). ``comfort`` (:class:`_Comfort`): its rows join from the second pass,
    calibrated on the nonlinear runs of the current gains before each pass."""
    g, results, theta, a_ref, fallback = dict(ref), [], None, None, None
    todo = dict(starts)
    for n_pass in range(1, st.max_passes + 1):
        step(f"pass {n_pass}: linearising the envelope about the trim of {_fmt(g)}")
        t0 = time.perf_counter()
        dps, plants = _plants(model, g, st)
        cons = Constraints(dps, ref, bounds={"steady_gap_offset_m": st.max_gap_offset_m},
                           offset_plants=plants)
        obj = _objective(model, params, ref, st, plants, a_ref)
        a_ref = obj.a_ref                       # Z-N's surrogate on the first pass' trim
        timings["linearisations_s"] += time.perf_counter() - t0
        if comfort is not None and fallback is None and n_pass > 1:
            t0 = time.perf_counter()
            comfort.calibrate(obj, g, step)
            timings["nonlinear_runs_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if fallback is not None:
            obj.set_reference(a_ref, rho_v=fallback)
        vrows = None if fallback is not None else _voltage_rows(obj, st)
        crows = None if comfort is None or fallback is not None else comfort.rows(obj)
        rk = {} if crows is None else _COMFORT_RESTORE
        runs = [optimise(obj, cons, th0, start=name, extra=stack_rows(vrows, crows), **rk)
                for name, th0 in _announce(todo, n_pass, step)]
        best = _best(runs)
        if not best.feasible and crows is not None:
            comfort.relax(obj, cons, best.theta, vrows, step)
            runs.append(optimise(obj, cons, best.theta, start=f"pass {n_pass}, comfort floors",
                                 extra=stack_rows(vrows, comfort.rows(obj)),
                                 **_COMFORT_RESTORE))
            best = _best(runs)
            if not best.feasible:           # the floors conflict: no row where violated
                comfort.relax(obj, cons, best.theta, None, step, floor=math.inf)
                runs.append(optimise(obj, cons, best.theta, start=f"pass {n_pass}, rows dropped",
                                     extra=stack_rows(vrows, comfort.rows(obj)),
                                     **_COMFORT_RESTORE))
                best = _best(runs)
        if not best.feasible and vrows is not None:
            step(f"pass {n_pass}: the amplifier requirement is not met: voltage-weighted design")
            obj.set_reference(a_ref, rho_v=FALLBACK_RHO_V)
            alt = optimise(obj, cons, best.theta, start=f"fall-back (rho_V {FALLBACK_RHO_V:g})")
            runs.append(alt)
            if alt.feasible:
                best, fallback = alt, FALLBACK_RHO_V
            else:
                obj.set_reference(a_ref, rho_v=0.0)
        timings["optimisation_s"] += time.perf_counter() - t0
        results += runs
        moved = theta is None or np.max(np.abs(best.theta - theta)) > 1e-3
        theta, g = best.theta, obj.gains(best.theta)
        if not moved and (comfort is None or n_pass > 1):
            break
        todo = {f"pass {n_pass + 1} (best of pass {n_pass})": best.theta}
    return {"gains": g, "theta": theta, "objective": obj, "constraints": cons,
            "runs": results, "passes": n_pass, "fallback": fallback, "best": best,
            "a_ref": a_ref}


def _announce(todo: dict, n_pass: int, step):
    for name, th0 in todo.items():
        step(f"pass {n_pass}: optimising from {name}")
        yield name, th0


def _best(runs):
    return min(runs, key=lambda r: (not r.feasible, r.objective if r.feasible
                                    else -r.min_constraint))


def _voltage_finding(model, params, st: _Settings, found, step) -> dict:
    """The amplifier requirement at the design and, when it is not met, the voltage floor of
    every objective speed over it (the smallest rms this structure reaches with the other
    constraints met) and by how much the requirement misses."""
    obj, g = found["objective"], found["gains"]
    rows = [{"speed_kmh": p["speed_kmh"], "voltage_rms_V": p["voltage_rms_V"],
             "cap_V": st.cap_V, "met": p["voltage_rms_V"] <= st.cap_V * (1 + 1e-6)}
            for p in obj.per_speed(g)]
    out = {"limit_V": st.voltage_limit_V, "sigma": st.voltage_sigma, "cap_V": st.cap_V,
           "met": all(r["met"] for r in rows), "per_speed": rows,
           "fallback_rho_v": found["fallback"],
           "calibration": "nonlinear runs without a limit: peak 3.5-4.1 x rms, level exceeded "
                          "1 % of the time 3.1-3.2 x rms; surrogate rms 4-13 % above the "
                          "runs'; with the 440 V amplifier, gains at 130 / 140 / 150 V "
                          "saturate 0.1 / 0.7 / 1.2 % of the time at 700 km/h"}
    plants = _approach(model, g, st.objective_speeds)
    for r, plant in zip(rows, plants, strict=True):
        if not r["met"]:
            step(f"voltage floor at {r['speed_kmh']:g} km/h")
            one = _single(model, params, st, found, plant)
            vmin, _, ok = voltage_floor(one, found["constraints"], found["theta"], 0)
            r.update(floor_V=vmin, floor_feasible=ok, missed_by_V=vmin - st.cap_V)
    out["bound"] = [passive_response(model, dp, params.irregularity) for dp in plants]
    return out


def _approach(model, g, speeds):
    return [design_plant(model, v, None, g) for v in speeds]


def _single(model, params, st: _Settings, found, plant):
    """The objective of one speed (its Z-N normalisation), for the voltage floors."""
    obj = found["objective"]
    return _objective(model, params, obj.ref, st, [plant],
                      a_ref=obj.a_ref[obj.speeds.index(plant.speed_kmh)])


def _front_speeds(found) -> list[float]:
    return [v for v in FRONT_SPEEDS_KMH if v in found["objective"].speeds]


def _front(model, params, ref, st: _Settings, gains, theta, a_ref, v, cons=None) -> list:
    """The voltage-output front at ``v`` km/h (:func:`~maglev_ctrl.design.robust_front.
    pareto_front`) on the envelope about the trim of ``gains`` (``cons``, or rebuilt)."""
    if cons is None:
        dps, plants = _plants(model, gains, st)
        cons = Constraints(dps, ref, bounds={"steady_gap_offset_m": st.max_gap_offset_m},
                           offset_plants=plants)
    plant = design_plant(model, v, None, gains)
    one = _objective(model, params, ref, st, [plant], a_ref=a_ref)
    gap = _objective(model, params, ref, st, [plant], kind="gap")
    caps = [st.cap_V] if math.isfinite(st.cap_V) else []
    return pareto_front(one, gap, cons, theta, 0, caps)


def _front_task(params, extra_modes, ref, st: _Settings, gains, theta, a_ref, v) -> list:
    """:func:`_front` in a worker process (the model and the envelope built there)."""
    with single_threaded_blas():
        model = envelope_model(Model(params), extra_modes)
        return _front(model, params, ref, st, gains, theta, a_ref, v)


def _start_fronts(params, extra_modes, ref, st: _Settings, found):
    """One worker process per front speed (they run while this process checks the margins):
    ``(pool, [(speed, future)])``, or None when no pool can be started (then serial)."""
    import multiprocessing as mp
    import threading
    from concurrent.futures import ProcessPoolExecutor

    speeds = _front_speeds(found)
    obj = found["objective"]
    method = ("fork" if "fork" in mp.get_all_start_methods() and threading.active_count() == 1
              else "spawn")
    try:
        pool = ProcessPoolExecutor(max_workers=max(len(speeds), 1),
                                   mp_context=mp.get_context(method))
        return pool, [(v, pool.submit(_front_task, params, extra_modes, ref, st,
                                      found["gains"], found["theta"],
                                      obj.a_ref[obj.speeds.index(v)], v)) for v in speeds]
    except (OSError, RuntimeError, ValueError):
        return None, [(v, None) for v in speeds]


def _collect_fronts(started, model, params, ref, st: _Settings, found) -> list[dict]:
    """The fronts of :func:`_start_fronts`, each computed here instead if its worker failed."""
    from concurrent.futures.process import BrokenProcessPool

    pool, futures = started
    obj, out = found["objective"], []
    try:
        for v, fut in futures:
            got = None
            if fut is not None:
                try:
                    got = fut.result()
                except (BrokenProcessPool, OSError, EOFError):
                    got = None
            if got is None:
                got = _front(model, params, ref, st, found["gains"], found["theta"],
                             obj.a_ref[obj.speeds.index(v)], v)
            out += got
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
    return out


def _fmt(g: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in g.items())


def nonlinear_comparison(params: prm.Parameters, designs: dict, *,
                         speeds_kmh=COMPARISON_SPEEDS_KMH, extra_modes: int = 1,
                         progress=None, known=()) -> list[dict]:
    """Each design (name -> gains) through the nonlinear model at each speed: the envelope's
    girder modes (the model's + ``extra_modes``), the amplifier of
    ``verdict.check_voltage_limit_V``, irregularity and aero as in ``params``. One row per
    speed and design: gap range, a_v,max, ISO 2631-1 weighted rms, Sperling Wz, peak
    voltage, saturated fraction, contact, completed. ``known``: rows already run (the same
    parameters; e.g. ``RobustDesign.comfort["reference_runs"]``), reused by speed and
    design name. A design given as a ``Controller`` section (e.g. ``RobustDesign.
    designed_params().controller``) runs with its gains at each speed, a schedule's band's
    (``physics.model.scheduled_gains``)."""
    from ..solvers.simulate import simulate

    P = params.replace(**{"guideway.modes_per_span": params.guideway.modes_per_span + extra_modes,
                          "magnet.voltage_limit_V": params.verdict.check_voltage_limit_V})
    have = {(r["speed_kmh"], r["design"]): r for r in known}
    model = None
    rows = []
    for v in speeds_kmh:
        for name, g in designs.items():
            if (float(v), name) in have:
                rows.append(have[(float(v), name)])
                continue
            model = model or Model(P)
            if progress:
                progress(f"nonlinear run, {name} at {v:g} km/h")
            run = simulate(model, float(v), gains=gains_of(
                scheduled_gains(g, float(v)) if isinstance(g, prm.Controller) else g),
                record=False)
            s = run.summary
            rows.append({"speed_kmh": float(v), "design": name, "gap_min": s.gap_min,
                             "gap_max": s.gap_max, "a_v_max": s.a_v_max,
                             "iso2631_awz_rms_m_s2": s.iso2631_awz_rms_m_s2,
                             "sperling_wz": s.sperling_wz, "voltage_peak_V": s.voltage_peak_V,
                             "saturated_fraction": s.saturated_fraction,
                             "contact": s.status == "ContactError", "completed": run.error is None,
                             "status": s.status, "wall_time_s": s.wall_time_s})
    return rows
