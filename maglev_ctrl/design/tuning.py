"""The tuning workflow: linearise, find the ultimate point, apply the rule, verify.

:func:`tune` runs the whole Ziegler-Nichols workflow on one parameter set and returns a
:class:`Tuning` (the tuning sheet's content; :mod:`~maglev_ctrl.design.tuning_report` writes
it). :func:`paper_comparison` reproduces what the paper's own equations give for Table 3.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import partial

import control
import numpy as np

from ..errors import MaglevError
from ..physics import parameters as prm
from ..physics.model import Model
from .crossings import RULES, UltimatePoint, apply_rule, ultimate_point
from .jobs import Job, run_jobs, start_jobs
from .linearise import LinearPlant, linearize
from .loop import Loop, close_loop, closed_loop_eigenvalues
from .margins import Margins, margins, margins_kept, operating_key
from .over_girder import (DESIGN_SPEEDS_KMH, GirderPoint, girder_stage, girder_tasks,
                          modal_convergence, more_modes)
from .verdict import girder_failures, judge, margin_shortfalls

__all__ = ["Tuning", "tune", "paper_comparison", "step_responses", "nonlinear_check",
           "margins_elsewhere", "elsewhere_tasks", "assumptions", "NonlinearCheck"]


@dataclass
class Tuning:
    params: prm.Parameters
    plant: LinearPlant
    loop: Loop
    ultimate: UltimatePoint
    rule: str
    gains: dict | None
    margins: Margins | None
    closed_loop_eigs: np.ndarray | None
    nonlinear: NonlinearCheck | None
    #: the same run with the amplifier of ``verdict.check_voltage_limit_V`` (None: not run)
    nonlinear_limited: NonlinearCheck | None = None
    paper: list = field(default_factory=list)
    responses: dict | None = None
    other_points: list = field(default_factory=list)
    over_girder: list[GirderPoint] = field(default_factory=list)  #: with n and n + 1 modes
    verdict: str = "failed"                  #: passed | passed_with_warnings | failed
    verdict_reasons: list = field(default_factory=list)

    def modal_convergence(self) -> list[dict]:
        """:func:`~maglev_ctrl.design.over_girder.modal_convergence` of the over-girder check."""
        return modal_convergence(self.over_girder)

    def tuned_params(self) -> prm.Parameters:
        """The parameters with the tuned gains (for ``--write-params``)."""
        if not self.gains:
            raise MaglevError("no gains to write: " + self.ultimate.reason)
        return self.params.replace(**{"controller.kp": self.gains["kp"],
                                      "controller.ki": self.gains["ki"],
                                      "controller.kd": self.gains["kd"]})

    def to_json(self) -> dict:
        up = self.ultimate
        return dict(
            loop=self.loop.name,
            swept_gain=(("Kp (Ki = Kd = 0)" if self.loop.swept == "kp" else
                         f"{self.loop.swept} (others at {self.loop.base})") + " on "
                        + ("all magnets" if self.loop.channels is None
                           else f"magnets {[c + 1 for c in self.loop.channels]}")),
            operating_point=dict(speed_kmh=self.plant.speed_kmh, at=self.plant.at,
                                 aero=self.plant.aero),
            crossings=[c.to_json() for c in up.crossings],
            stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None] for w in up.windows],
            design_window=None if up.window is None else
            [up.window[0], up.window[1] if math.isfinite(up.window[1]) else None],
            applicable=up.applicable, reason=up.reason, K_cr=up.K_cr, T_cr=up.T_cr,
            omega_cr=up.omega_cr, rule=self.rule,
            Kp=None if not self.gains else self.gains["kp"],
            Ki=None if not self.gains else self.gains["ki"],
            Kd=None if not self.gains else self.gains["kd"],
            units=dict(K_cr="V m/A", Kp="V m/A", Ki="V m/(A s)", Kd="V m s/A", T_cr="s"),
            closed_loop_max_real_eig=None if self.closed_loop_eigs is None
            else float(self.closed_loop_eigs.real.max()),
            margins=None if self.margins is None else self.margins.to_json(),
            margins_other_operating_points=self.other_points,
            nonlinear_check=None if self.nonlinear is None else self.nonlinear.to_json(),
            nonlinear_check_limited=None if self.nonlinear_limited is None
            else self.nonlinear_limited.to_json(),
            paper_comparison=self.paper,
            over_girder=[p.to_json() for p in self.over_girder],
            modal_convergence=self.modal_convergence(),
            verdict=self.verdict, verdict_reasons=self.verdict_reasons,
            verdict_thresholds=dataclasses.asdict(self.params.verdict),
            assumptions=assumptions(self.params, self.plant),
        )


#: what the default loop's name says about the flux reference
_CLOSED = "gap-feedback reference closed"


def _has_gap_feedback(c) -> bool:
    return c.gap_gain != 0.0 or c.gap_rate_gain != 0.0


def gap_feedback_text(c) -> str:
    """The flux reference of the controller section ``c`` in words: with gap feedback
    (g_h, g_d) or, with g_h = g_d = 0, the constant gamma0 of the paper's flux-only law."""
    if not _has_gap_feedback(c):
        return ("constant flux reference gamma0 (g_h = g_d = 0: no gap feedback, the paper's "
                "flux-only law)")
    return (f"flux reference with gap feedback g_h = {c.gap_gain:g} A/m per m, g_d = "
            f"{c.gap_rate_gain:g} A s/m per m")


def _design_case(c) -> str:
    """The paper comparison's row name of this design: "this design (gap feedback + loop
    delay), " or what it lacks of the two."""
    parts = ["gap feedback" if _has_gap_feedback(c) else "no gap feedback"]
    parts += ["loop delay"] if c.loop_delay_s > 0 else []
    return f"this design ({' + '.join(parts)}), "


def described_loop(loop: Loop, params: prm.Parameters) -> Loop:
    """``loop`` with a name that does not claim a gap-feedback reference the parameters do
    not have (g_h = g_d = 0)."""
    if _has_gap_feedback(params.controller) or _CLOSED not in loop.name:
        return loop
    return dataclasses.replace(loop, name=loop.name.replace(
        _CLOSED, "no gap feedback (g_h = g_d = 0: constant flux reference, the paper's law)"))


def assumptions(params: prm.Parameters, plant: LinearPlant) -> list[str]:
    c = params.controller
    out = [
        f"linearised about the trimmed equilibrium at {plant.speed_kmh:g} km/h on the "
        f"{'rigid approach' if plant.at == 'approach' else 'midspan of a girder (mode shapes frozen there)'}"
        f", aero {'on' if plant.aero else 'off'}",
        f"loop delay {c.loop_delay_s * 1e3:g} ms as a Pade approximant of order {c.pade_order}"
        if c.loop_delay_s > 0 else "no loop delay (the paper's assumption 4)",
        gap_feedback_text(c) + " inside the plant (physics-notes s.3)",
        "decentralised controller: the same PI(D) on every magnet; the ultimate-gain sweep "
        "changes Kp on the swept channels with Ki = Kd = 0",
        "phase and delay margins are common to all channels (characteristic loci of L = -C P)",
        "the positive loop sign of eq 7 (V = V0 + Kp e + ...) is taken into account: "
        "L = -C P, critical point -1",
    ]
    out.append(f"a derivative term (PID rules only) is filtered, Kd s / (1 + T_f s), T_f = "
               f"{c.derivative_filter_s:g} s, in the linear loop and the nonlinear model alike")
    if params.simulation.paper_literal:
        out.append("paper_literal: eq 8 gap sign, aero on the frame, no girder deflection in the gap")
    return out


def step_responses(plant: LinearPlant, loop: Loop, gains: dict, tf: float, t_end: float = 1.0):
    """Linear closed-loop responses of the mean gap (m): a 1 % step of the flux reference
    on every magnet, and a step force of 5 % of the weight on the levitation frame."""
    ctrl = loop.controller(plant.K, gains["kp"], gains["ki"], gains["kd"], tf)
    Acl = close_loop(plant, ctrl)
    n, K = plant.A.shape[0], plant.K
    nc = Acl.shape[0] - n
    Bc, Dc = np.asarray(ctrl.B), np.asarray(ctrl.D)
    gamma0 = plant.trim.y[:K].mean()
    b_ref = np.concatenate([plant.B @ Dc @ np.ones(K), Bc @ np.ones(K)]) * 0.01 * gamma0
    M_frame = plant.frame_mass_kg
    weight = plant.weight_N
    b_dist = np.zeros(n + nc)
    n2 = len(plant.trim.q)
    b_dist[n2] = 0.05 * weight / M_frame
    Ch = np.concatenate([plant.C[K:].mean(axis=0), np.zeros(nc)])[None, :]
    t = np.linspace(0, t_end, 2001)
    out = {}
    for name, b in (("reference", b_ref), ("disturbance", b_dist)):
        sys = control.ss(Acl, b[:, None], Ch, np.zeros((1, 1)))
        r = control.step_response(sys, T=t)
        out[name] = (np.asarray(r.time), np.asarray(r.outputs).ravel())
    return out


def tune(params: prm.Parameters, *, rule: str = "zn-pi", speed_kmh: float = 0.0,
         at: str = "approach", loop: Loop | None = None, check_speed_kmh: float | None = 300.0,
         check_aero: bool = True, window_containing: float | None = None,
         with_paper: bool = True, positions: int = 17,
         girder_speeds_kmh=DESIGN_SPEEDS_KMH, progress=None, parallel: bool = True) -> Tuning:
    """The whole tuning workflow (see module docstring); ``check_speed_kmh=None`` skips the
    nonlinear run. The tuned loop is checked at ``positions`` frozen positions over a girder
    at each of ``girder_speeds_kmh``, with the model's modes per span and with one more
    (``positions=0``: not checked), and judged by :mod:`~maglev_ctrl.design.verdict`.
    ``parallel``: the independent checks (other operating points, over-girder points,
    nonlinear runs, the paper's equations) are shared with one forked process
    (:func:`run_jobs`: the same numbers as computed here alone)."""
    if rule not in RULES:
        raise MaglevError(f"rule = {rule!r} does not exist: choose one of {', '.join(RULES)}",
                          argument="rule")
    from ..physics.model import require_one_gain_set

    require_one_gain_set(params.controller, "the Ziegler-Nichols tuning")
    step = progress or (lambda msg: None)
    loop = described_loop(loop or Loop(), params)
    # the paper's equations need no gains: started first (a child computes them meanwhile)
    paper = start_jobs([Job("the paper's equations side by side" if i == 0 else "",
                            [(("paper", i), partial(_paper_row, params, name, over))])
                        for i, (name, over) in enumerate(_paper_cases() if with_paper else [])],
                       parallel=parallel)
    try:
        model = Model(params)
        step("linearising")
        plant = linearize(model, speed_kmh, at)
        step("sweeping the proportional gain")
        up = ultimate_point(plant, loop, window_containing=window_containing)
        tuning = Tuning(params, plant, loop, up, rule, None, None, None, None)
        jobs: list[Job] = []
        if up.applicable:
            jobs += _verify(tuning, model, check_speed_kmh, check_aero, positions,
                            girder_speeds_kmh, step)
        got = run_jobs(jobs, parallel=parallel, progress=step)
        got.update(paper.finish(step))
    finally:
        paper.cancel()
    _collect(tuning, got)
    if with_paper and tuning.gains:
        tuning.paper.append(_design_row(params, tuning))
    tuning.verdict, tuning.verdict_reasons = _judge(tuning)
    return tuning


def _verify(t: Tuning, model: Model, check_speed_kmh, check_aero, positions, girder_speeds,
            step) -> list[Job]:
    """Gains from the rule and the checks at the tuning point into ``t``; the other checks
    as jobs (:func:`_collect` puts their results into ``t``), the longest first."""
    params, plant, loop, up = t.params, t.plant, t.loop, t.ultimate
    tf = params.controller.derivative_filter_s
    t.gains = gains = apply_rule(t.rule, up.K_cr, up.T_cr)
    t.closed_loop_eigs = closed_loop_eigenvalues(plant, loop, gains["kp"], gains["ki"],
                                                 gains["kd"], tf)
    step("margins")
    t.margins = margins(plant, loop, gains["kp"], gains["ki"], gains["kd"], tf)
    t.responses = step_responses(plant, loop, gains, tf)
    jobs = []
    if check_speed_kmh is not None:
        # a PID's derivative filter is a state of the nonlinear model only when kd > 0
        check_model = (model if not gains["kd"] or model.layout.derivative
                       else Model(params.replace(**{"controller.kd": gains["kd"]})))
        jobs.append(Job(f"nonlinear check at {check_speed_kmh:g} km/h", [(("nonlinear",), partial(
            nonlinear_check, check_model, gains, check_speed_kmh, check_aero))]))
        limit = params.verdict.check_voltage_limit_V
        if math.isfinite(limit) and limit < check_model.params.magnet.voltage_limit_V:
            jobs.append(Job(f"nonlinear check with a {limit:g} V amplifier", [(
                ("nonlinear_limited",), partial(_limited_check, check_model, limit, gains,
                                                check_speed_kmh, check_aero))]))
    cache: dict = {}          # margins per operating point, shared with the over-girder check
    others = elsewhere_tasks(model, loop, gains, tf, plant, cache)
    girder = []
    if positions:
        for m in (model, more_modes(model)):
            tasks = girder_tasks(m, gains, speeds_kmh=girder_speeds, positions=positions,
                                 loop=loop, cache=cache)
            girder += [(girder_stage(m, v) if i % positions == 0 else "", operating_key(
                m, v, s, True), task) for i, (v, s, task) in enumerate(tasks)]
    # a point of the other operating points that is an over-girder point too (midspan at
    # 0, 300, 700 km/h) is one job: its margins are computed once
    twins = {key: i for i, (_, key, _) in enumerate(girder)}
    stage = "margins at other operating points"
    for i, (key, task) in enumerate(others):
        job = Job("" if i else stage, [(("other", i), task)])
        if key in twins:
            j = twins.pop(key)
            job.tasks.append((("girder", j), girder[j][2]))
        jobs.append(job)
    jobs += [] if others else [Job(stage, [])]
    jobs += [Job(msg, [(("girder", j), task)]) for j, (msg, key, task) in enumerate(girder)
             if key in twins]
    t.over_girder = [None] * len(girder)
    t.other_points = [None] * len(others)
    return jobs


def _limited_check(check_model: Model, limit: float, gains: dict, speed_kmh: float,
                   aero: bool) -> NonlinearCheck:
    """The nonlinear check with the verdict's amplifier limit (V)."""
    limited = Model(check_model.params.replace(**{"magnet.voltage_limit_V": limit}))
    return nonlinear_check(limited, gains, speed_kmh, aero)


def _collect(t: Tuning, got: dict) -> None:
    """The jobs' results (slot -> value) into ``t``."""
    for slot, value in got.items():
        if slot[0] == "nonlinear":
            t.nonlinear = value
        elif slot[0] == "nonlinear_limited":
            t.nonlinear_limited = value
        elif slot[0] == "paper":
            t.paper.append((slot[1], value))
        else:
            getattr(t, "other_points" if slot[0] == "other" else "over_girder")[slot[1]] = value
    t.paper = [row for _, row in sorted(t.paper, key=lambda r: r[0])]


def _judge(t: Tuning) -> tuple[str, list[str]]:
    """The verdict by the rules of :mod:`~maglev_ctrl.design.verdict`."""
    if not t.ultimate.applicable:
        return "failed", ["Ziegler-Nichols does not apply: " + t.ultimate.reason]
    failures = []
    if t.margins.max_real_eig >= 0:
        failures.append(f"the tuned loop is unstable at the tuning point (max Re "
                        f"{t.margins.max_real_eig:+.3g} 1/s)")
    failures += [f"unstable at {r['speed_kmh']:g} km/h, {r['at']} (max Re "
                 f"{r['max_real_eig']:+.3g} 1/s)" for r in t.other_points
                 if "error" not in r and r["max_real_eig"] >= 0]
    failures += girder_failures(t.over_girder)
    for nl in (t.nonlinear, t.nonlinear_limited):
        if nl is not None and not nl.passed:
            amp = "" if math.isinf(nl.voltage_limit_V) else f" with a {nl.voltage_limit_V:g} V amplifier"
            failures.append(f"the nonlinear check at {nl.speed_kmh:g} km/h{amp} failed ("
                            f"{nl.message or 'a gap left its bounds'})")
    where = f"the tuning point ({t.plant.speed_kmh:g} km/h, {t.plant.at})"
    rows = [(where, t.margins.to_json())]
    rows += [(f"{r['speed_kmh']:g} km/h, {r['at']}", r) for r in t.other_points
             if "error" not in r and r["max_real_eig"] < 0]
    rows += [(f"x/L = {p.position:.3g} over the girder at {p.speed_kmh:g} km/h "
              f"({p.modes_per_span} modes per span)", p.to_json())
             for p in t.over_girder if p.stable]
    shortfalls = margin_shortfalls(rows, t.params.verdict, t.params.controller.loop_delay_s)
    lim, cap = t.nonlinear_limited, t.params.verdict.saturation_max_fraction
    if lim is not None and lim.passed and lim.saturated_fraction > cap:
        shortfalls.append(
            f"the {lim.voltage_limit_V:g} V amplifier is saturated {lim.saturated_fraction:.0%} "
            f"of the time at {lim.speed_kmh:g} km/h (accepted: {cap:.0%}); without a limit the "
            f"design asks for {t.nonlinear.voltage_peak_V:.4g} V peak")
    return judge(failures, shortfalls)


OTHER_POINTS = ((0.0, "approach", False), (0.0, "midspan", False), (300.0, "approach", True),
                (300.0, "midspan", True), (700.0, "approach", True), (700.0, "midspan", True))


def margins_elsewhere(model: Model, loop: Loop, gains: dict, tf: float,
                      plant: LinearPlant, cache: dict | None = None) -> list[dict]:
    """The tuned loop's margins at the operating points it will meet: standstill, 300 and
    700 km/h (aero on), on the rigid approach and centred on a girder. Points equal to the
    tuning point or without a trim are skipped / reported as such. ``cache``: margins kept
    per operating point (:func:`~maglev_ctrl.design.margins.margins_kept`)."""
    return [task() for _, task in elsewhere_tasks(model, loop, gains, tf, plant, cache)]


def elsewhere_tasks(model: Model, loop: Loop, gains: dict, tf: float, plant: LinearPlant,
                    cache: dict | None = None) -> list[tuple]:
    """The rows of :func:`margins_elsewhere` as ``(operating key, task)``: ``task()``
    computes one row (independent of the others)."""
    return [(operating_key(model, v, at, aero), partial(_elsewhere_row, model, loop, gains, tf,
                                                        v, at, aero, cache))
            for v, at, aero in OTHER_POINTS
            # the tuning point itself (no aero load at rest) is not repeated
            if not (v == plant.speed_kmh and at == plant.at and (aero == plant.aero or v == 0.0))]


def _elsewhere_row(model: Model, loop: Loop, gains: dict, tf: float, v: float, at: str,
                   aero: bool, cache: dict | None) -> dict:
    row = dict(speed_kmh=v, at=at, aero=aero)
    try:
        pl = linearize(model, v, at, aero=aero)
    except MaglevError as exc:
        row["error"] = str(exc)
        return row
    row.update(margins_kept(cache, operating_key(model, v, at, aero), pl, loop, gains["kp"],
                            gains["ki"], gains["kd"], tf).to_json())
    return row


@dataclass
class NonlinearCheck:
    """A closed-loop run of the nonlinear model with the tuned gains (the sheet's last check)."""

    speed_kmh: float            #: speed of the run, km/h
    aero: bool                  #: aerodynamic loads on
    gap_min: float              #: smallest gap, m
    gap_max: float              #: largest gap, m
    a_v_max: float              #: car-body a_v,max (eq 15), m/s^2
    bounds_m: list              #: [0.5 h0, 1.5 h0], m: the gaps must stay inside
    passed: bool                #: completed with every gap inside the bounds
    status: str                 #: the run's status ("ok" or the error class)
    message: str                #: the run's error message, if any
    voltage_limit_V: float = float("inf")   #: the amplifier's limit in this run, V
    voltage_peak_V: float = float("nan")    #: max |coil voltage|, V
    saturated_fraction: float = 0.0         #: fraction of the time any magnet is saturated
    time: np.ndarray = field(repr=False, default=None)   #: time of the gap trace, s
    gap: np.ndarray = field(repr=False, default=None)    #: gap trace (time x magnet), m

    def to_json(self) -> dict:
        return dict(speed_kmh=self.speed_kmh, aero=self.aero, gap_min=self.gap_min,
                    gap_max=self.gap_max, a_v_max=self.a_v_max, bounds_m=self.bounds_m,
                    passed=self.passed, status=self.status, message=self.message,
                    voltage_limit_V=self.voltage_limit_V, voltage_peak_V=self.voltage_peak_V,
                    saturated_fraction=self.saturated_fraction)


def nonlinear_check(model: Model, gains: dict, speed_kmh: float, aero: bool) -> NonlinearCheck:
    """A closed-loop run of the nonlinear model with the tuned gains over the guideway.

    Passes when it completes and every gap stays within [0.5 h0, 1.5 h0].
    """
    from ..solvers.simulate import simulate

    run = simulate(model, speed_kmh, aero=aero, gains=gains)
    h0 = model.params.magnet.nominal_gap_m
    s = run.summary
    passed = (run.error is None and 0.5 * h0 <= s.gap_min and s.gap_max <= 1.5 * h0)
    return NonlinearCheck(speed_kmh=speed_kmh, aero=aero, gap_min=s.gap_min, gap_max=s.gap_max,
                          a_v_max=s.a_v_max, bounds_m=[0.5 * h0, 1.5 * h0], passed=bool(passed),
                          status=s.status, message=s.message,
                          voltage_limit_V=model.params.magnet.voltage_limit_V,
                          voltage_peak_V=s.voltage_peak_V, saturated_fraction=s.saturated_fraction,
                          time=run.dataset.time.values, gap=run.dataset.gap.values)


def paper_comparison(params: prm.Parameters, design: Tuning | None = None) -> list[dict]:
    """What the paper's Table 3 gains (Kp 0.043, Ki 0.34) and its K_cr = 0.095, T_cr = 0.15 s
    look like in (a) the printed equations, (b) the physically consistent model with the
    paper's flux-only law, (c) this design."""
    rows = [_paper_row(params, name, over) for name, over in _paper_cases()]
    if design is not None and design.gains:
        rows.append(_design_row(params, design))
    return rows


def _paper_cases() -> list[tuple[str, dict]]:
    """(row name, parameter overrides) of the paper's equations' rows."""
    base = dict(**{"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0,
                   "controller.kp": 0.043, "controller.ki": 0.34, "controller.kd": 0.0})
    return [
        ("paper's printed equations (paper_literal, flux PI only, no loop delay)",
         dict(base, **{"simulation.paper_literal": True, "controller.loop_delay_s": 0.0})),
        ("physical signs, flux PI only (g_h = g_d = 0), no loop delay",
         dict(base, **{"controller.loop_delay_s": 0.0})),
        ("physical signs, flux PI only (g_h = g_d = 0), with the loop delay", dict(base)),
    ]


def _paper_row(params: prm.Parameters, name: str, over: dict) -> dict:
    """One row of :func:`paper_comparison`: the ultimate point and the Table 3 gains'
    closed loop of ``params`` with ``over``."""
    p = params.replace(**over)
    plant = linearize(Model(p), 0.0, "approach", aero=False)
    up = ultimate_point(plant)
    ev = closed_loop_eigenvalues(plant, Loop(), 0.043, 0.34)
    near0 = ev[np.abs(ev) < 1e-6]
    return dict(
        case=name, crossings=[c.to_json() for c in up.crossings],
        stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None] for w in up.windows],
        K_cr=up.K_cr, T_cr=up.T_cr, applicable=up.applicable, reason=up.reason,
        table3_max_real_eig=float(ev.real.max()),
        table3_stable=bool(ev.real.max() < -1e-7),
        neutral_pole_at_zero=bool(len(near0) > 0))


def _design_row(params: prm.Parameters, design: Tuning) -> dict:
    """The row of :func:`paper_comparison` of this design (the Table 3 gains on its loop)."""
    row = dict(
        case=_design_case(params.controller) + design.rule,
        crossings=[c.to_json() for c in design.ultimate.crossings],
        stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None]
                        for w in design.ultimate.windows],
        K_cr=design.ultimate.K_cr, T_cr=design.ultimate.T_cr, applicable=True,
        table3_max_real_eig=float(closed_loop_eigenvalues(design.plant, design.loop, 0.043,
                                                          0.34).real.max()),
        table3_stable=False, reason=design.ultimate.reason)
    row["table3_stable"] = row["table3_max_real_eig"] < -1e-7
    return row
