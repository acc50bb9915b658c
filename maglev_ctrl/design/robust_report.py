"""The robust design's report: ``design.json``, ``design_report.md`` and its figures, from a
:class:`~maglev_ctrl.design.robust_design.RobustDesign` (written atomically)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..files import atomic_folder, json_clean
from ..render import fmt, md_table, pyplot, save_figure
from .disk import disk_gain_range, disk_phase_deg
from .envelope import (
    GAIN_KEYS,
    design_grid,
    design_plant,
    envelope_model,
    loop_gain,
    open_loop_responses,
)
from .loop_plots import (
    LoopView,
    bode_axes,
    crossover_phases,
    margin_text,
    nyquist_figure,
    track_loci,
)
from .robust_result import RobustDesign, multi_loop_interval

__all__ = ["report_markdown", "write"]

COMPARISON_KEYS = ("gap_min", "gap_max", "a_v_max", "iso2631_awz_rms_m_s2", "sperling_wz",
                   "voltage_peak_V", "saturated_fraction", "completed")


def comparison_json(rows: list[dict]) -> dict:
    """``{speed: {design: {gap_min, ...}}}`` (design.json ``comparison``)."""
    out: dict = {}
    for r in rows:
        out.setdefault(f"{r['speed_kmh']:g}", {})[r["design"]] = {
            k: r[k] for k in (*COMPARISON_KEYS, "contact", "status")}
    return out


def _worst(d: RobustDesign):
    """The envelope point with the smallest multi-loop disk margin."""
    return min(d.envelope, key=lambda p: p.disk_margin_multi)


def _bound(d: RobustDesign, name: str) -> float | None:
    """The bound of the hard constraint ``name`` (None: not among the constraints)."""
    return next((c["bound"] for c in d.constraints if c["name"] == name), None)


def _loop_figures(d: RobustDesign, folder: Path) -> list[str]:
    """Bode (characteristic loci of L with the margins marked, sigma_max(S) with the Ms
    bound) and Nyquist (the loci, the encirclements of -1, the critical disk) at the worst
    point (:mod:`~maglev_ctrl.design.loop_plots` draws both as in the tuning sheet)."""
    from ..physics.model import Model

    w = _worst(d)
    model = envelope_model(Model(d.params), d.modes_per_span - d.params.guideway.modes_per_span)
    dp = design_plant(model, w.speed_kmh, w.position, d.gains)
    # from 1e-3 rad/s: the encirclement count needs the integrators' asymptote (loop_plots)
    omega = design_grid([dp], n=3000, lo=1e-3, hi=1e5)
    L = loop_gain(open_loop_responses(dp, omega), omega, d.gains)
    S = np.linalg.inv(np.eye(dp.K)[None] + L)
    loci = np.linalg.eigvals(L)
    ol = np.linalg.eigvals(dp.A)
    view = LoopView(omega, loci, w.gm_lower, w.gm_upper, w.pm_deg, w.delay_margin_s,
                    _distinct_sorted(c[0] for c in crossover_phases(omega, track_loci(loci))),
                    int(np.sum((ol.real > 1e-9) & (np.abs(ol) >= 1e-9))),
                    (dp.K if d.gains["ki"] else 0) + int(np.sum(np.abs(ol) < 1e-9)))
    where = (f"robust design at the worst envelope point, {w.speed_kmh:g} km/h, "
             f"{'approach' if w.position is None else f'x/L = {w.position:.3g}'}")
    plt = pyplot()
    fig, ax = plt.subplots(3, 1, figsize=(9, 10), sharex=True,
                           gridspec_kw=dict(height_ratios=[3, 2.4, 1.6]))
    bode_axes(ax[0], ax[1], view)
    ax[0].set_title(f"Bode: characteristic loci of L = -C P, {where}\n{margin_text(view)}",
                    fontsize=9)
    ax[1].set_xlabel("")
    ss = np.linalg.svd(S, compute_uv=False)[:, 0]
    f = omega / (2 * math.pi)
    ax[2].loglog(f, ss, label=f"sigma_max(S), S = (I + L)^-1: peak Ms = {fmt(w.ms, '.3g')}")
    ms = _bound(d, "ms")
    if ms is not None:
        ax[2].axhline(ms, color="r", ls="--", label=f"Ms bound {ms:g}")
    ax[2].axvline(w.worst_omega_rad_s / (2 * math.pi), color="m", ls=":",
                  label=f"smallest disk margin (all magnets) {fmt(w.disk_margin_multi, '.3f')} at "
                        f"{fmt(w.worst_omega_rad_s / (2 * math.pi), '.3g')} Hz")
    ax[2].set_xlabel("frequency f = w / 2 pi (Hz)")
    ax[2].set_ylabel("sigma_max(S) (-)")
    ax[2].grid(True, lw=0.3)
    ax[2].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    names = [save_figure(fig, folder, "bode_worst.png")]
    fig = nyquist_figure(view, f"Nyquist: characteristic loci of L = -C P, {where}")
    a = _bound(d, "disk_margin_multi")
    if a is not None:
        zoom = fig.axes[1]
        lo, hi = disk_gain_range(a)
        # the critical points -1/f of every factor f in the disk: real intercepts -1/lo, -1/hi
        c, rad = -(1 / lo + 1 / hi) / 2, (1 / lo - 1 / hi) / 2
        t = np.linspace(0, 2 * math.pi, 400)
        zoom.plot(c + rad * np.cos(t), rad * np.sin(t), "r--", lw=0.8,
                  label=f"critical disk of alpha = {a:g} (gains {lo:.2g}-{hi:.2g})")
        zoom.legend(fontsize=7, loc="lower left")
    names.append(save_figure(fig, folder, "nyquist_worst.png"))
    return names


def _distinct_sorted(values, rel: float = 1e-6) -> list[float]:
    """Sorted values with near-duplicates (relative ``rel``) merged."""
    out: list[float] = []
    for v in sorted(values):
        if not out or abs(v - out[-1]) > rel * abs(v):
            out.append(float(v))
    return out


def _envelope_table(points) -> list[str]:
    rows = [[fmt(p.speed_kmh, "g"), "approach" if p.position is None else fmt(p.position, ".3g"),
             fmt(p.max_real_eig, ".3g"), fmt(p.disk_margin, ".3f"), fmt(p.disk_margin_multi, ".3f"),
             fmt(p.gm_lower, ".3f"), fmt(p.gm_upper, ".3f"), fmt(p.pm_deg, ".3g"),
             fmt(p.delay_margin_s, ".3g", 1e3), fmt(p.ms, ".3g")] for p in points]
    return md_table(["km/h", "at (x/L)", "max Re (1/s)", "disk (loop)", "disk (all)",
                     "gm lower", "gm upper", "PM (deg)", "DM (ms)", "Ms"], rows)


def _constraints_table(d: RobustDesign) -> list[str]:
    ref = {c["name"]: c for c in d.constraints_reference}
    rows = [[c["description"], f"{c['sense']} {fmt(c['bound'], '.4g')} {c['unit']}",
             _achieved(c), c["where"], "yes" if c["satisfied"] else
             f"**no** (by {fmt(-c['slack'], '.3g')} {c['unit']})",
             fmt(ref[c["name"]]["achieved"], ".4g"), "yes" if ref[c["name"]]["satisfied"] else "no"]
            for c in d.constraints]
    return md_table(["constraint", "bound", "robust", "worst at", "met", "Z-N", "Z-N met"], rows)


def _achieved(c: dict) -> str:
    """The achieved value; the all-magnets disk margin as both bounds when known."""
    iv = c.get("alpha_interval")
    if iv is None:
        return fmt(c["achieved"], ".4g")
    gap = c["alpha_interval_detail"]["relative_gap"]
    return (f"[{iv[0]:.5f}, {iv[1]:.5f}] ("
            + (f"exact: bounds agree to {abs(gap):.1g}" if c["alpha_interval_detail"]["exact"]
               else f"gap {gap:.2g}") + ")")


def _add_multi_interval(d: RobustDesign) -> None:
    """The all-magnets disk margin row gets both bounds of the margin at its worst point
    (``alpha_interval`` = [1 / mu upper, 1 / mu lower], robust_result.multi_loop_interval)."""
    row = next((c for c in d.constraints if c["name"] == "disk_margin_multi"), None)
    if row is None or not row["achieved"] or "alpha_interval" in row:
        return
    iv = multi_loop_interval(d)
    row.update(alpha_interval=[iv["alpha_lower"], iv["alpha_upper"]], alpha_interval_detail=iv,
               description="disk margin, all magnets: alpha in [lo, hi] (lo = 1 / mu upper "
                           "bound: the constraint; hi = 1 / mu lower bound at the worst point)")


def _comparison_table(rows: list[dict]) -> list[str]:
    body = [[fmt(r["speed_kmh"], "g"), r["design"],
             f"{fmt(r['gap_min'], '.2f', 1e3)}-{fmt(r['gap_max'], '.2f', 1e3)}",
             fmt(r["a_v_max"], ".3g"), fmt(r["iso2631_awz_rms_m_s2"], ".3g"),
             fmt(r["sperling_wz"], ".3g"), fmt(r["voltage_peak_V"], ".4g"),
             fmt(r["saturated_fraction"], ".3f"), "yes" if r["contact"] else "no",
             "yes" if r["completed"] else "no"] for r in rows]
    return md_table(["km/h", "design", "gap (mm)", "a_v,max (m/s^2)", "ISO a_wz rms (m/s^2)",
                     "Sperling Wz", "peak V (V)", "saturated", "contact", "completed"], body)


def _voltage_section(d: RobustDesign) -> list[str]:
    """The amplifier requirement, its finding, the bound and the fronts."""
    v = d.voltage
    if not v:
        return []
    lines = ["", "## Amplifier\n",
             (f"Requirement: surrogate voltage rms <= {fmt(v['cap_V'], '.4g')} V at every "
              f"objective speed ({v['limit_V']:g} V amplifier at {v['sigma']:g} sigma; "
              f"calibration: {v['calibration']}). "
              + ("**Met.**" if v["met"] else "**Not met** with the other constraints: "
                 + "; ".join(f"at {r['speed_kmh']:g} km/h the smallest rms this structure "
                             f"reaches is {fmt(r.get('floor_V'), '.4g')} V, "
                             f"{fmt(r.get('missed_by_V'), '.3g')} V over"
                             for r in v["per_speed"] if not r["met"])
                 + (f". Fall-back: the voltage-weighted design (rho_V = "
                    f"{v['fallback_rho_v']:g}) keeps the other constraints."
                    if v.get("fallback_rho_v") else "")) + "\n")]
    lines += md_table(["km/h", "robust V rms (V)", "cap (V)", "met",
                       "bound: V rms (V)", "with u = 0: output rms", "gap rms (mm)"],
                      [[fmt(r["speed_kmh"], "g"), fmt(r["voltage_rms_V"], ".4g"),
                        fmt(r["cap_V"], ".4g"), "yes" if r["met"] else "**no**",
                        fmt(b["voltage_rms_V"], "g"), fmt(b["output_rms"], ".3g"),
                        fmt(b["gap_rms_m"], ".3g", 1e3)]
                       for r, b in zip(v["per_speed"], v["bound"], strict=True)])
    lines += ["", ("Bound over every linear controller (any structure, any measurements): the "
                   "plant equations hold at each frequency for every stable closed loop, and "
                   "u = 0 (a constant coil voltage holds the flux, hence the force) already "
                   "meets the output and gap figures above, so no disturbance needs voltage; "
                   "what the designs use is the price of their feedback (the open loop's slow "
                   f"instability, {fmt(v['bound'][0]['open_loop_max_real'], '.3g')} 1/s, is "
                   "all that must be fed back).")]
    if d.front:
        lines += ["", "### Voltage-comfort front (hard constraints met)\n"]
        lines += md_table(["km/h", "point", "cap (V)", "V rms (V)", "output rms", "gap rms (mm)",
                           "Kp", "Ki", "g_h", "g_d", "feasible"],
                          [[fmt(f["speed_kmh"], "g"), f["point"], fmt(f["cap_V"], ".4g"),
                            fmt(f["voltage_rms_V"], ".4g"), fmt(f["output_rms"], ".4g"),
                            fmt(f["gap_rms_m"], ".3g", 1e3)]
                           + [fmt(f["gains"][k], ".4g") for k in GAIN_KEYS]
                           + ["yes" if f["feasible"] else "no"] for f in d.front])
    return lines


def _comfort_section(d: RobustDesign) -> list[str]:
    """The per-speed comfort requirement: Z-N's nonlinear ISO rms, the surrogate's
    calibration, the row's target, what the design reaches, and each unattainable speed's
    floor (robust_design._Comfort)."""
    c = d.comfort
    if not c:
        return []
    bad = [r for r in c["per_speed"] if not r["attainable"]]
    lines = ["", "## Comfort requirement per speed\n",
             ("Row at each speed: surrogate ISO rms <= (1 - "
              f"{c['margin']:g}) kappa x Z-N's nonlinear ISO rms, kappa = surrogate / nonlinear "
              "of the design's own runs (its last calibration). "
              + ("**Met at every speed.**" if not bad else "**Not attainable** with the other "
                 "constraints at " + ", ".join(
                     f"{r['speed_kmh']:g} km/h (the smallest surrogate this structure reaches "
                     "there with the hard constraints and the amplifier requirement met is "
                     f"{fmt(r['floor_surrogate'], '.4g')}, about "
                     f"{fmt(r['floor_nonlinear_estimate'], '.4g')} m/s^2 nonlinear against Z-N's "
                     f"{fmt(r['zn_nonlinear'], '.4g')}: "
                     f"{fmt(100 * (r['floor_nonlinear_estimate'] / r['zn_nonlinear'] - 1), '.2g')}"
                     " % above)" for r in bad if r["floor_nonlinear_estimate"])
                 + "; the row is held at that floor + "
                 f"{100 * c['floor_slack']:g} %: as close to Z-N as the structure gets.")
              + "\n")]
    lines += md_table(["km/h", "Z-N nonlinear ISO (m/s^2)", "kappa", "row target (surrogate)",
                       "robust surrogate", "attainable", "floor (surrogate)"],
                      [[fmt(r["speed_kmh"], "g"), fmt(r["zn_nonlinear"], ".4g"),
                        fmt(r["kappa"], ".3f"), fmt(r["target_surrogate"], ".4g"),
                        fmt(r["surrogate"], ".4g"), "yes" if r["attainable"] else "**no**",
                        fmt(r["floor_surrogate"], ".4g")] for r in c["per_speed"]])
    return lines


def _schedule_section(d: RobustDesign) -> list[str]:
    """The gain schedule: each speed band's gains, speeds and hard constraints (the report's
    other sections are the highest band's; docs/design.md, "Gain schedule")."""
    if not d.bands:
        return []
    sw = list(d.schedule_kmh)
    edges = [0.0, *sw]
    lines = ["", "## Gain schedule\n",
             (f"Switch speeds {', '.join(f'{v:g}' for v in sw)} km/h (a run at a switch speed "
              "uses the upper band). Each band is designed on its own speeds: its envelope is "
              "the envelope speeds in the band, its comparison speeds and the switch speeds "
              "that bound it; the comfort rows, the steady gap offset and the amplifier cap "
              "hold at every speed of it above 0. The sections below the schedule are the "
              "highest band's.\n")]
    rows = []
    for i, b in enumerate(d.bands):
        rng = (f"{edges[i]:g}-{sw[i]:g}" if i < len(sw) else f">= {edges[i]:g}")
        bad = [r for r in b.comfort.get("per_speed", []) if not r["attainable"]]
        rows.append([str(i), rng, ", ".join(f"{v:g}" for v in b.speeds_kmh),
                     *[fmt(b.gains[k], ".5g") for k in GAIN_KEYS],
                     "yes" if all(c["satisfied"] for c in b.constraints) else "**no**",
                     "yes" if b.voltage.get("met", True) else "**no**",
                     "yes" if not bad else "**no** at " + ", ".join(
                         f"{r['speed_kmh']:g}" for r in bad)])
    lines += md_table(["band", "km/h", "envelope km/h", "Kp", "Ki", "g_h", "g_d",
                       "hard constraints", "amplifier", "comfort rows"], rows)
    for i, b in enumerate(d.bands):
        lines += ["", f"### Band {i}: constraints over its envelope\n"] + _constraints_table(b)
    return lines


def acceptance_lines(d: RobustDesign) -> list[str]:
    """The nonlinear acceptance per speed: the robust run completes without contact, with
    saturation at most 1 % of the time, and its ISO rms at most Z-N's where Z-N completes."""
    by = {(r["speed_kmh"], r["design"]): r for r in d.comparison}
    out = []
    for v in sorted({r["speed_kmh"] for r in d.comparison}):
        rb, zn = by.get((v, "robust")), by.get((v, "zn"))
        if rb is None:
            continue
        checks = [("completes", bool(rb["completed"])),
                  ("saturated <= 1 %", (rb["saturated_fraction"] or 0.0) <= 0.01)]
        if zn is not None and zn["completed"]:
            checks.append(("ISO <= Z-N", rb["completed"] and rb["iso2631_awz_rms_m_s2"]
                           <= zn["iso2631_awz_rms_m_s2"]))
        bad = [c for c, ok in checks if not ok]
        out.append(f"* {v:g} km/h: " + ("met" if not bad else "**not met**: " + ", ".join(bad))
                   + (f" (ISO {fmt(rb['iso2631_awz_rms_m_s2'], '.3g')} vs Z-N "
                      f"{fmt(zn['iso2631_awz_rms_m_s2'], '.3g')})" if zn else ""))
    return out


def report_markdown(d: RobustDesign, figures: list[str]) -> str:
    g, r = d.gains, d.reference
    lines = ["# Robust levitation design\n",
             (f"Objective: `{d.objective_kind}` (surrogate, docs/design.md), envelope: rigid "
             f"approach and {d.positions} frozen positions over a girder at "
             f"{', '.join(f'{v:g}' for v in d.speeds_kmh)} km/h, {d.modes_per_span} girder modes "
             f"per span ({d.params.guideway.damping_model} damping), "
             f"{d.params.controller.loop_delay_s * 1e3:g} ms loop delay (Pade "
             f"{d.params.controller.pade_order}).\n"),
             "## Gains\n"]
    lines += md_table(["gain", "Z-N (reference)", "robust"],
                      [[k, fmt(r[k], ".5g"), fmt(g[k], ".5g")] for k in g])
    lines += _schedule_section(d)
    verdict = ("every hard constraint is met at every envelope point" if d.feasible else
               "**not every constraint can be met**: " + "; ".join(
                   f"{c['name']} {fmt(c['achieved'], '.4g')} against {c['sense']} "
                   f"{fmt(c['bound'], '.4g')} (at {c['where']})" for c in d.binding()))
    if d.voltage and not d.voltage["met"]:
        verdict += ("; **the amplifier requirement is not met** (section Amplifier: the "
                    "voltage floor of each speed, the fall-back, the fronts)")
    binding = d.binding()[0]
    lines += ["", (f"Result: {verdict}. Binding: `{binding['name']}` (worst at "
              f"{binding['where']}). Disk margin {d.constraints[1]['bound']:g} covers gains "
              f"{disk_gain_range(d.constraints[1]['bound'])[0]:.3g}-"
              f"{disk_gain_range(d.constraints[1]['bound'])[1]:.3g} and phases +-"
              f"{disk_phase_deg(d.constraints[1]['bound']):.3g} deg.\n"),
              "## Constraints\n"] + _constraints_table(d)
    o = d.objective
    lines += ["", "## Objective (linear surrogate)\n",
              (f"J = {fmt(o['value'], '.4g')} (Z-N: {fmt(o['value_reference'], '.4g')}): the "
               "mean over the speeds of (output rms / Z-N's surrogate output rms)^2"
               + (f" + rho_V (V rms / {fmt(d.voltage.get('cap_V'), '.4g')} V)^2, rho_V = "
                  f"{o['rho_v']:g}" if o["rho_v"] else "") + ".\n")]
    lines += md_table(["km/h", "robust output rms", "robust V rms (V)", "Z-N output rms",
                       "Z-N V rms (V)"],
                      [[fmt(a["speed_kmh"], "g"), fmt(a["output_rms"], ".4g"),
                        fmt(a["voltage_rms_V"], ".4g"), fmt(b["output_rms"], ".4g"),
                        fmt(b["voltage_rms_V"], ".4g")]
                       for a, b in zip(o["per_speed"], o["per_speed_reference"], strict=True)])
    lines += _comfort_section(d)
    lines += _voltage_section(d)
    lines += ["", "## Every envelope point (robust gains)\n"] + _envelope_table(d.envelope)
    lines += ["", "## Every envelope point (Z-N gains)\n"] + _envelope_table(d.envelope_reference)
    if d.comparison:
        lines += ["", "## Nonlinear runs, Z-N vs robust\n",
                  (f"{d.modes_per_span} girder modes per span, "
                  f"{d.params.verdict.check_voltage_limit_V:g} V amplifier, irregularity "
                  f"{'on' if d.params.irregularity.enabled else 'off'}, aero "
                  f"{'on' if d.params.aero.enabled else 'off'}.\n")]
        lines += _comparison_table(d.comparison) + [""] + acceptance_lines(d)
    lines += ["", "## Optimiser\n"]
    lines += md_table(["start", "iterations", "feasible", "objective", "smallest constraint",
                       "wall (s)"],
                      [[s.start, s.iterations, "yes" if s.feasible else "no",
                        fmt(s.objective, ".4g"), fmt(s.min_constraint, ".3g"),
                        fmt(s.wall_s, ".3g")] for s in d.starts])
    lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in d.timings.items()), ""]
    lines += ["## Figures\n"] + [f"![{f}]({f})\n" for f in figures]
    return "\n".join(lines) + "\n"


def write(d: RobustDesign, out: Path) -> list[str]:
    """design.json, design_report.md and the figures into ``out`` (atomically)."""
    _add_multi_interval(d)
    with atomic_folder(Path(out)) as tmp:
        figs = _loop_figures(d, tmp)
        data = d.to_json()
        data["comparison"] = comparison_json(d.comparison)
        (tmp / "design.json").write_text(json.dumps(json_clean(data), indent=2) + "\n")
        (tmp / "design_report.md").write_text(report_markdown(d, figs))
    return figs
