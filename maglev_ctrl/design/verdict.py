"""The tuning sheet's verdict, by stated rules.

* **failed**: Ziegler-Nichols does not apply, or the tuned loop is unstable at the tuning
  point, at another operating point, at any frozen position over a girder (with the model's
  modes per span or with one more), or the nonlinear check fails;
* **passed_with_warnings**: stable everywhere, but a margin misses a threshold of
  ``params.verdict`` (Ms, phase margin, upper and lower gain margins, delay margin as a
  fraction of the loop delay) somewhere;
* **passed**: neither.

``verdict_reasons`` says, in sentences, every failure and shortfall with where it happens;
for an unstable girder position it names the mode, its frequency and damping ratio and what
would fix it.
"""

from __future__ import annotations

from collections import defaultdict

__all__ = ["VERDICTS", "judge", "girder_failures", "margin_shortfalls"]

VERDICTS = ("passed", "passed_with_warnings", "failed")


def girder_failures(points) -> list[str]:
    """One sentence per modes-per-span count with unstable positions over the girder: where
    (speeds, how many positions), the worst mode (frequency, growth rate, damping ratio, the
    girder mode it is nearest) and what would fix it."""
    groups = defaultdict(list)
    for p in points:
        if not p.error and p.max_real_eig >= 0:
            groups[p.modes_per_span].append(p)
    out = []
    for nm, bad in sorted(groups.items()):
        speeds = sorted({p.speed_kmh for p in bad})
        counts = ", ".join(
            f"{sum(1 for p in bad if p.speed_kmh == v)} of "
            f"{sum(1 for p in points if p.modes_per_span == nm and p.speed_kmh == v)} positions "
            f"at {v:g} km/h" for v in speeds)
        w = max(bad, key=lambda p: p.max_real_eig)
        m = w.mode
        near = (f" (girder mode {w.girder_mode}: {w.girder_mode_hz:.1f} Hz, open-loop damping "
                f"ratio {w.girder_mode_damping:.2%})" if w.girder_mode else "")
        out.append(
            f"with {nm} girder modes per span the loop is unstable over the girder ({counts}): "
            f"a mode at {m.frequency_hz:.1f} Hz{near} grows at up to {w.max_real_eig:+.3g} 1/s "
            f"(damping ratio {m.damping_ratio:+.2%}, x/L = {w.position:.3g}, {w.speed_kmh:g} "
            "km/h), a vehicle-guideway self-excited vibration; more damping of that girder mode "
            "(guideway.damping_model = 'modal'), a lower loop bandwidth (smaller Kp) or a "
            "controller roll-off below that frequency would remove it")
    return out


def margin_shortfalls(rows, thresholds, loop_delay_s: float) -> list[str]:
    """Sentences for each threshold a stable point misses: ``rows`` are ``(where, margins
    dict)`` with gm_lower, gm_upper, pm_deg, delay_margin_s, ms."""
    t = thresholds
    dm_min = t.delay_margin_min_fraction * loop_delay_s
    # (key, bound, +1: larger is worse / -1: smaller is worse, text of the worst value)
    checks = (("ms", t.ms_max, +1, lambda v: f"Ms {v:.3g} > {t.ms_max:g}"),
              ("pm_deg", t.pm_min_deg, -1, lambda v: f"phase margin {v:.3g} deg < "
                                                     f"{t.pm_min_deg:g} deg"),
              ("gm_upper", t.gm_upper_min, -1, lambda v: f"upper gain margin {v:.3g} < "
                                                         f"{t.gm_upper_min:g}"),
              ("gm_lower", t.gm_lower_max, +1, lambda v: f"lower gain margin {v:.3g} > "
                                                         f"{t.gm_lower_max:g}"),
              ("delay_margin_s", dm_min, -1,
               lambda v: f"delay margin {v * 1e3:.3g} ms < {t.delay_margin_min_fraction:g} x "
                         f"the {loop_delay_s * 1e3:g} ms loop delay"))
    out = []
    for key, bound, sign, text in checks:
        hits = [(where, m[key]) for where, m in rows if sign * (m[key] - bound) > 0]
        if hits:
            where, worst = max(hits, key=lambda h: sign * h[1])
            out.append(f"{text(worst)} at {where}" + (
                f" ({len(hits)} of {len(rows)} points miss it)" if len(hits) > 1 else ""))
    return out


def judge(failures: list[str], shortfalls: list[str]) -> tuple[str, list[str]]:
    """``(verdict, reasons)`` from the failures and the margin shortfalls."""
    if failures:
        return "failed", failures + shortfalls
    if shortfalls:
        return "passed_with_warnings", shortfalls
    return "passed", ["stable at every operating point and every position over the girder "
                      "checked, with every margin within the thresholds of [verdict]"]
