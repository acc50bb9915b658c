"""The result of the robust design: :class:`RobustDesign` (what ``maglev-ctrl design``
writes, :mod:`~maglev_ctrl.design.robust_report`) and the summary of its hard constraints
(:func:`summarise_constraints`). Computed by :mod:`~maglev_ctrl.design.robust_design`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..physics import parameters as prm
from .envelope import CONSTRAINT_BOUNDS, GAIN_KEYS, PointResult
from .robust import OptimiserResult
from .robust_constraints import STEADY_GAP_OFFSET_M

__all__ = ["RobustDesign", "multi_loop_interval", "summarise_constraints"]


@dataclass
class RobustDesign:
    """The robust design and everything the report needs (units in docs/design.md)."""

    params: prm.Parameters
    gains: dict                         #: kp, ki, gap_gain, gap_rate_gain
    reference: dict                     #: the Z-N gains of the parameter set
    objective_kind: str
    speeds_kmh: list
    positions: int
    modes_per_span: int                 #: of the envelope model
    envelope: list[PointResult]         #: the robust gains, exact, every point
    envelope_reference: list[PointResult]
    constraints: list[dict]
    constraints_reference: list[dict]
    objective: dict
    starts: list[OptimiserResult]
    passes: int
    voltage: dict = field(default_factory=dict)   #: the amplifier requirement and finding
    front: list = field(default_factory=list)     #: voltage-output fronts (robust_front)
    timings: dict = field(default_factory=dict)
    comparison: list = field(default_factory=list)
    #: the per-speed comfort requirement: targets, calibration, floors (robust_design._Comfort)
    comfort: dict = field(default_factory=dict)
    #: a gain schedule (robust_schedule): the switch speeds (km/h) and one design per speed
    #: band, lowest first; this design is then the highest band's (its ``gains``)
    schedule_kmh: tuple = ()
    bands: list = field(default_factory=list)

    @property
    def feasible(self) -> bool:
        """Every hard constraint met (of every band with a schedule)."""
        return all(c["satisfied"] for b in (self.bands or [self]) for c in b.constraints)

    def gains_at(self, speed_kmh: float) -> dict:
        """The designed gains of a run at ``speed_kmh`` (km/h): its schedule band's (a
        switch speed opens the upper band, as ``physics.model.schedule_band``)."""
        if not self.bands:
            return dict(self.gains)
        return dict(self.bands[sum(1 for s in self.schedule_kmh if s <= speed_kmh)].gains)

    def binding(self) -> list[dict]:
        """The violated constraints, or (all met) the one with the smallest relative slack."""
        bad = [c for c in self.constraints if not c["satisfied"]]
        return bad or [min(self.constraints, key=lambda c: c["slack_relative"])]

    def designed_params(self) -> prm.Parameters:
        """The parameter set with the designed gains (``--write-params``): with a schedule its
        switch speeds and each band's gains, the scalar gains the highest band's."""
        out = {f"controller.{k}": float(v) for k, v in self.gains.items()}
        if self.bands:
            out["controller.schedule_speeds_kmh"] = tuple(float(v) for v in self.schedule_kmh)
            out.update({f"controller.schedule_{k}": tuple(float(b.gains[k]) for b in self.bands)
                        for k in GAIN_KEYS})
        return self.params.replace(**out)

    def to_json(self) -> dict:
        return {
            "gains": self.gains, "reference_gains": self.reference,
            "units": {"kp": "V m/A", "ki": "V m/(A s)", "gap_gain": "A/m per m",
                       "gap_rate_gain": "A s/m per m", "max_real_eig": "1/s", "delay_margin_s": "s"},
            "envelope": [p.to_json() for p in self.envelope],
            "envelope_reference": [p.to_json() for p in self.envelope_reference],
            "envelope_model": {"modes_per_span": self.modes_per_span, "positions": self.positions,
                                "speeds_kmh": self.speeds_kmh,
                                "damping_model": self.params.guideway.damping_model},
            "constraints": self.constraints, "constraints_reference": self.constraints_reference,
            "feasible": self.feasible, "binding": [c["name"] for c in self.binding()],
            "objective": self.objective, "voltage": self.voltage, "front": self.front,
            "starts": [{"start": s.start, "gains0": _gains(self.reference, s.theta0),
                         "gains": _gains(self.reference, s.theta), "objective": s.objective,
                         "min_constraint": s.min_constraint, "iterations": s.iterations,
                         "active_points": s.active_points, "rounds": s.rounds,
                         "success": s.success, "message": s.message, "wall_s": s.wall_s}
                        for s in self.starts],
            "passes": self.passes, "timings": self.timings, "comparison": self.comparison,
            "comfort": self.comfort, **({"schedule": self.schedule_json()} if self.bands else {})}

    def schedule_json(self) -> dict:
        """design.json ``schedule``: the switch speeds and, per band (lowest first), its speed
        range, gains, envelope and objective speeds, hard constraints, amplifier and comfort
        rows (docs/design.md, "Gain schedule")."""
        edges = [0.0, *self.schedule_kmh, None]
        return {"switch_speeds_kmh": list(self.schedule_kmh),
                "switch_speed_band": "upper (a run at a switch speed uses the upper band)",
                "bands": [{"band": i, "from_kmh": edges[i], "below_kmh": edges[i + 1],
                           "gains": b.gains, "envelope_speeds_kmh": b.speeds_kmh,
                           "objective_speeds_kmh": b.objective.get("speeds_kmh"),
                           "feasible": all(c["satisfied"] for c in b.constraints),
                           "constraints": b.constraints,
                           "voltage": b.voltage.get("per_speed"),
                           "comfort": b.comfort.get("per_speed"), "passes": b.passes,
                           "timings": b.timings} for i, b in enumerate(self.bands)]}


def _gains(ref: dict, theta) -> dict:
    return {k: float(ref[k] * math.exp(t)) for k, t in zip(GAIN_KEYS, theta, strict=True)}


def summarise_constraints(points: list[PointResult], loop_delay_s: float,
                          steady_offset_m: float, bounds: dict | None = None) -> list[dict]:
    """Each hard constraint: its bound, the worst value over ``points`` and where, whether it
    holds and by how much (``slack`` in the constraint's units, ``slack_relative`` over the
    bound)."""
    b = {**CONSTRAINT_BOUNDS, "steady_gap_offset_m": STEADY_GAP_OFFSET_M, **(bounds or {})}
    dm_min = b["delay_margin_factor"] * loop_delay_s
    spec = (("max_real_eig", "<=", b["max_real_eig"], "1/s", "vehicle-coupled closed-loop max Re"),
            ("disk_margin", ">=", b["disk_margin"], "-", "balanced disk margin, loop at a time"),
            ("disk_margin_multi", ">=", b["disk_margin_multi"], "-",
             "balanced disk margin, all magnets together (lower bound: 1 / mu upper bound)"),
            ("delay_margin_s", ">=", dm_min, "s", "delay margin (common delay) >= the loop delay"),
            ("ms", "<=", b["ms"], "-", "peak sensitivity Ms"))
    out = []
    for key, sense, bound, unit, text in spec:
        vals = [(_num(getattr(p, key), key), p) for p in points]
        worst, where = (max if sense == "<=" else min)(vals, key=lambda v: v[0])
        slack = bound - worst if sense == "<=" else worst - bound
        unstable = not math.isfinite(worst)       # the loop is unstable there: no margin
        out.append({"name": key, "description": text, "sense": sense, "bound": bound, "unit": unit,
                        "achieved": None if unstable else worst,
                        "where": _where(where) + (" (unstable)" if unstable else ""),
                        "satisfied": bool(slack >= 0),
                        "slack": slack, "slack_relative": slack / abs(bound)})
    slack = b["steady_gap_offset_m"] - steady_offset_m
    out.append({"name": "steady_gap_offset_m", "description": "steady gap offset under the "
                    "aerodynamic load (a design requirement added here)", "sense": "<=",
                    "bound": b["steady_gap_offset_m"], "unit": "m", "achieved": steady_offset_m,
                    "where": "largest over the envelope", "satisfied": bool(slack >= 0),
                    "slack": slack, "slack_relative": slack / b["steady_gap_offset_m"]})
    return out


def multi_loop_interval(d) -> dict:
    """Both bounds of the all-magnets disk margin at the envelope point of ``d`` (a
    :class:`RobustDesign`) where its lower bound is smallest, re-linearised there as
    ``envelope.evaluate`` does (its default grid; :func:`~maglev_ctrl.design.disk.
    refined_multi_bounds`): the true margin there, and so the envelope's smallest, is at
    most ``alpha_upper``; ``exact`` when the two agree to ``disk.EXACT_RTOL``."""
    import numpy as np

    from ..physics.model import Model
    from .disk import EXACT_RTOL, refined_multi_bounds
    from .envelope import Responses, design_grid, design_plant, envelope_model, loop_gain

    w = min(d.envelope, key=lambda p: p.disk_margin_multi)
    model = envelope_model(Model(d.params), d.modes_per_span - d.params.guideway.modes_per_span)
    dp = design_plant(model, w.speed_kmh, w.position, d.gains)
    fast = Responses(dp)

    def S_at(x):
        return np.linalg.inv(np.eye(dp.K)[None] + loop_gain(fast(x), x, d.gains))

    lo, hi, om = refined_multi_bounds(S_at, design_grid([dp], n=1000, lo=1e-2, hi=1e5))
    gap = (hi - lo) / lo
    return {"alpha_lower": lo, "alpha_upper": hi, "relative_gap": gap,
            "exact": bool(abs(gap) <= EXACT_RTOL), "omega_rad_s": om, "where": _where(w)}


def _num(v, key):
    """NaN (an unstable point) counts as the worst value of the constraint."""
    if v is None or not math.isfinite(v):
        return -math.inf if key != "max_real_eig" and key != "ms" else math.inf
    return float(v)


def _where(p: PointResult) -> str:
    at = "approach" if p.position is None else f"x/L = {p.position:.3g}"
    return f"{p.speed_kmh:g} km/h, {at}"
