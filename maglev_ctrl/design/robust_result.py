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

__all__ = ["RobustDesign", "summarise_constraints"]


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

    @property
    def feasible(self) -> bool:
        return all(c["satisfied"] for c in self.constraints)

    def binding(self) -> list[dict]:
        """The violated constraints, or (all met) the one with the smallest relative slack."""
        bad = [c for c in self.constraints if not c["satisfied"]]
        return bad or [min(self.constraints, key=lambda c: c["slack_relative"])]

    def designed_params(self) -> prm.Parameters:
        """The parameter set with the designed gains (``--write-params``)."""
        return self.params.replace(**{f"controller.{k}": float(v) for k, v in self.gains.items()})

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
            "comfort": self.comfort}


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
             "balanced disk margin, all magnets together (mu upper bound)"),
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


def _num(v, key):
    """NaN (an unstable point) counts as the worst value of the constraint."""
    if v is None or not math.isfinite(v):
        return -math.inf if key != "max_real_eig" and key != "ms" else math.inf
    return float(v)


def _where(p: PointResult) -> str:
    at = "approach" if p.position is None else f"x/L = {p.position:.3g}"
    return f"{p.speed_kmh:g} km/h, {at}"
