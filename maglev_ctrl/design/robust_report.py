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
from .robust_result import RobustDesign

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


def _loop_figures(d: RobustDesign, folder: Path) -> list[str]:
    """Bode (sigma of L, S) and Nyquist (characteristic loci) at the worst point."""
    from ..physics.model import Model

    w = _worst(d)
    model = envelope_model(Model(d.params), d.modes_per_span - d.params.guideway.modes_per_span)
    dp = design_plant(model, w.speed_kmh, w.position, d.gains)
    omega = design_grid([dp], n=3000, lo=1e-1, hi=1e5)
    L = loop_gain(open_loop_responses(dp, omega), omega, d.gains)
    S = np.linalg.inv(np.eye(dp.K)[None] + L)
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    sv = np.linalg.svd(L, compute_uv=False)
    ax[0].loglog(omega, sv[:, 0], label="sigma_max(L)")
    ax[0].loglog(omega, sv[:, -1], label="sigma_min(L)")
    ax[0].axhline(1.0, color="k", lw=0.5)
    for wc in (w.worst_omega_rad_s,):
        ax[0].axvline(wc, color="r", ls=":", label="smallest disk margin")
    ax[0].legend()
    ss = np.linalg.svd(S, compute_uv=False)[:, 0]
    ax[1].loglog(omega, ss, label="sigma_max(S)")
    ax[1].axhline(1.6, color="r", ls="--", label="Ms bound 1.6")
    ax[1].set_xlabel("omega (rad/s)")
    ax[1].legend()
    ax[0].set_title(f"robust design at {w.speed_kmh:g} km/h, "
                    f"{'approach' if w.position is None else f'x/L = {w.position:.3g}'}: "
                    f"PM {fmt(w.pm_deg, '.3g')} deg, DM {fmt(w.delay_margin_s, '.3g', 1e3)} ms")
    names = [save_figure(fig, folder, "bode_worst.png")]
    fig, ax = plt.subplots(figsize=(7, 7))
    loci = np.array([np.linalg.eigvals(m) for m in L])
    for j in range(loci.shape[1]):
        ax.plot(loci[:, j].real, loci[:, j].imag, lw=0.8)
    t = np.linspace(0, 2 * math.pi, 400)
    a = d.constraints[2]["bound"]
    lo, hi = disk_gain_range(a)
    # the critical points -1/f of every factor f in the disk: real intercepts -1/lo, -1/hi
    c, rad = -(1 / lo + 1 / hi) / 2, (1 / lo - 1 / hi) / 2
    ax.plot(c + rad * np.cos(t), rad * np.sin(t), "r--",
            label=f"critical disk of alpha = {a:g} (gains {lo:.2g}-{hi:.2g})")
    ax.plot([-1], [0], "k+")
    ax.plot(np.cos(t), np.sin(t), "k:", lw=0.5)
    ax.set_xlim(-4, 2)
    ax.set_ylim(-3, 3)
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title("characteristic loci of L(jw) at the worst point")
    names.append(save_figure(fig, folder, "nyquist_worst.png"))
    return names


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
             fmt(c["achieved"], ".4g"), c["where"], "yes" if c["satisfied"] else
             f"**no** (by {fmt(-c['slack'], '.3g')} {c['unit']})",
             fmt(ref[c["name"]]["achieved"], ".4g"), "yes" if ref[c["name"]]["satisfied"] else "no"]
            for c in d.constraints]
    return md_table(["constraint", "bound", "robust", "worst at", "met", "Z-N", "Z-N met"], rows)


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
    with atomic_folder(Path(out)) as tmp:
        figs = _loop_figures(d, tmp)
        data = d.to_json()
        data["comparison"] = comparison_json(d.comparison)
        (tmp / "design.json").write_text(json.dumps(json_clean(data), indent=2) + "\n")
        (tmp / "design_report.md").write_text(report_markdown(d, figs))
    return figs
