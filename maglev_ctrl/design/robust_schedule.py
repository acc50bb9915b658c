"""A robust design scheduled on speed: one gain set per speed band (docs/design.md, "Gain
schedule").

The switch speeds ``s_1 < ... < s_n`` (km/h) cut the speeds into ``n + 1`` bands; a run at
``v`` uses band ``i`` = the number of switch speeds <= ``v`` (a switch speed opens the upper
band, as :func:`~maglev_ctrl.physics.model.schedule_band`). Each band is designed by the
single-set workflow (:func:`~maglev_ctrl.design.robust_design.robust_design`, nothing
restated) on that band's speeds: its envelope is the envelope speeds in the band, the
objective speeds in the band and the switch speeds that bound it (every speed a band is
compared at, and its edges, have their hard constraints checked: 0, 20, 100 and 150 km/h
for a band below 150 km/h, 150, 300, 500, 700 km/h above), and, as in the single-set design,
every envelope speed above 0 is an objective speed too: the comfort rows, the steady gap
offset and the amplifier cap there. The result is the highest band's
:class:`~maglev_ctrl.design.robust_result.RobustDesign` with every band in ``bands``.
"""

from __future__ import annotations

import math
import time

from ..errors import MaglevError

__all__ = ["MAX_SWITCHES", "check_schedule", "band_of", "scheduled_design"]

#: most switch speeds a schedule may have (each band is a full design)
MAX_SWITCHES = 4


def check_schedule(schedule_kmh) -> tuple[float, ...]:
    """The switch speeds (km/h) checked: 1 to :data:`MAX_SWITCHES` values in (0, 2000],
    strictly ascending; MaglevError naming ``schedule_kmh``."""
    try:
        vals = tuple(float(v) for v in schedule_kmh)
    except (TypeError, ValueError):
        vals = ()
    ok = (1 <= len(vals) <= MAX_SWITCHES and all(math.isfinite(v) and 0 < v <= 2000 for v in vals)
          and all(b > a for a, b in zip(vals, vals[1:])))
    if not ok:
        raise MaglevError(f"schedule_kmh = {schedule_kmh!r}: give 1 to {MAX_SWITCHES} switch "
                          "speeds in (0, 2000] km/h, strictly ascending", argument="schedule_kmh")
    return vals


def band_of(schedule_kmh, speed_kmh: float) -> int:
    """The band of a run at ``speed_kmh`` (km/h): the number of switch speeds <= it."""
    return sum(1 for s in schedule_kmh if s <= speed_kmh)


def band_speeds(schedule_kmh, speeds_kmh, objective_speeds_kmh) -> list[tuple[list, list]]:
    """Per band (lowest first) ``(envelope speeds, objective speeds)``: the envelope's speeds
    in the band, the band's objective speeds and its edges (the switch speeds that bound it:
    a band is used up to just below its upper switch speed, so its gains are checked there
    too), and the objective speeds in the band; a band without an objective speed is refused
    (nothing to design it for)."""
    out, n = [], len(schedule_kmh)
    for i in range(n + 1):
        obj = sorted(float(v) for v in objective_speeds_kmh if band_of(schedule_kmh, v) == i)
        edges = {float(schedule_kmh[j]) for j in (i - 1, i) if 0 <= j < n}
        env = sorted({float(v) for v in speeds_kmh if band_of(schedule_kmh, v) == i}
                     | set(obj) | edges)
        if not obj:
            raise MaglevError(f"schedule_kmh = {list(schedule_kmh)!r}: speed band {i} has no "
                              "objective (comparison) speed "
                              f"({', '.join(f'{v:g}' for v in objective_speeds_kmh)} km/h) to "
                              "design it for", argument="schedule_kmh")
        out.append((env, obj))
    return out


def scheduled_design(design, params, schedule_kmh, *, speeds_kmh, objective_speeds_kmh,
                     front_speeds_kmh=(), progress=None, **kw):
    """One design per band by ``design`` (the single-set ``robust_design``, called with the
    band's ``speeds_kmh`` and ``objective_speeds_kmh`` and the other keywords ``kw``; its
    fronts only in a band with one of ``front_speeds_kmh`` among its comparison speeds); the
    highest band's result with ``schedule_kmh`` and ``bands`` set."""
    t0 = time.perf_counter()
    switches = check_schedule(schedule_kmh)
    front = kw.pop("front", True)
    step = progress or (lambda msg: None)
    bands = []
    for i, (env, obj) in enumerate(band_speeds(switches, speeds_kmh, objective_speeds_kmh)):
        lo = 0.0 if i == 0 else switches[i - 1]
        hi = f"below {switches[i]:g}" if i < len(switches) else "and above"
        step(f"speed band {i} ({lo:g} km/h {hi}): envelope {', '.join(f'{v:g}' for v in env)} "
             f"km/h (comparison speeds {', '.join(f'{v:g}' for v in obj)})")
        bands.append(design(params, speeds_kmh=env, objective_speeds_kmh=obj,
                            front=front and any(v in front_speeds_kmh for v in obj),
                            progress=lambda m, i=i: step(f"[band {i}] {m}"), **kw))
    top = bands[-1]
    top.schedule_kmh, top.bands = switches, bands
    top.timings = dict(top.timings, schedule_total_s=time.perf_counter() - t0)
    return top
