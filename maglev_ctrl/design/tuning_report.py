"""The tuning sheet: ``zn.json``, ``zn_report.md`` and its figures, from a :class:`Tuning`.

:func:`write` puts them in a folder atomically (a temporary folder first, then moved:
nothing half-written); :func:`report_markdown` is the sheet's text.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..files import atomic_folder, json_clean
from ..render import closing_sections, fmt, md_table, pyplot, save_figure
from .crossings import RULES
from .tuning import Tuning

__all__ = ["write", "report_markdown", "over_girder_table", "modal_convergence_table"]


def _figures(t: Tuning, folder: Path) -> list[str]:
    """Every figure of the sheet that the tuning has data for; returns the file names."""
    names = [_root_locus(t, folder)]
    if t.margins is not None:
        names += [_bode(t.margins, folder), _nyquist(t.margins, folder)]
        if t.responses:
            names.append(_responses(t.responses, folder))
        if t.nonlinear:
            names.append(_nonlinear_trace(t.nonlinear, folder))
    return names


def _root_locus(t: Tuning, folder: Path) -> str:
    """Closed-loop eigenvalues over the P sweep, crossings marked."""
    up = t.ultimate
    fig, ax = pyplot().subplots(figsize=(7, 5))
    ks = up.sweep["gains"]
    sel = np.linspace(0, len(ks) - 1, min(len(ks), 600)).astype(int)
    pts = np.concatenate([up.sweep["eigenvalues"][i] for i in sel])
    kk = np.concatenate([np.full(len(up.sweep["eigenvalues"][i]), ks[i]) for i in sel])
    sc = ax.scatter(pts.real, pts.imag, c=np.log10(kk), s=2, cmap="viridis")
    for c in up.crossings:
        ax.plot([0, 0], [c.omega, -c.omega], "rx", ms=9)
        ax.annotate(f"{c.gain:.3g} ({c.kind[:5]}.)", (0, c.omega), fontsize=7,
                    xytext=(5, 5), textcoords="offset points")
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlim(-60, 30)
    ax.set_ylim(-1200, 1200)
    ax.set_xlabel("Re s (1/s)")
    ax.set_ylabel("Im s (rad/s)")
    ax.set_title("Closed-loop eigenvalues over the Kp sweep (x: axis crossings)")
    fig.colorbar(sc, label="log10 Kp (V m/A)")
    fig.tight_layout()
    return save_figure(fig, folder, "root_locus.png")


def _bode(m, folder: Path) -> str:
    """Bode of the characteristic loci of L = -C P."""
    fig, (a1, a2) = pyplot().subplots(2, 1, sharex=True, figsize=(7, 6))
    mag = np.sort(np.abs(m.loci), axis=1)
    a1.loglog(m.omega / (2 * np.pi), mag, lw=0.8)
    a1.axhline(1, color="k", lw=0.5)
    a1.set_ylabel("|l_i(jw)|")
    ph = np.degrees(np.angle(m.loci))
    a2.semilogx(m.omega / (2 * np.pi), ph, ".", ms=1)
    a2.axhline(-180, color="r", lw=0.5)
    a2.axhline(180, color="r", lw=0.5)
    a2.set_ylabel("arg l_i (deg)")
    a2.set_xlabel("frequency (Hz)")
    a1.set_title("Bode: characteristic loci of the return ratio L = -C P (tuned gains)")
    fig.tight_layout()
    return save_figure(fig, folder, "bode.png")


def _nyquist(m, folder: Path) -> str:
    """Nyquist of the characteristic loci with the critical point."""
    fig, ax = pyplot().subplots(figsize=(6, 6))
    for j in range(m.loci.shape[1]):
        lj = m.loci[:, j]
        ax.plot(lj.real, lj.imag, ".", ms=1)
    ax.plot([-1], [0], "r+", ms=14, mew=2, label="critical point -1")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), "k:", lw=0.5)
    ax.set_xlim(-4, 2)
    ax.set_ylim(-3, 3)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.legend()
    ax.set_title("Nyquist: characteristic loci of L(jw), w > 0")
    fig.tight_layout()
    return save_figure(fig, folder, "nyquist.png")


def _responses(responses: dict, folder: Path) -> str:
    """Linear step and disturbance responses of the mean gap."""
    fig, axs = pyplot().subplots(1, 2, figsize=(10, 4))
    for ax, (key, title) in zip(axs, (("reference", "1 % step of the flux reference"),
                                      ("disturbance", "step force 5 % of the weight on the frame"))):
        tt, yy = responses[key]
        ax.plot(tt, yy * 1e3)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mean gap change (mm)")
        ax.set_title(title)
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    return save_figure(fig, folder, "responses.png")


def _nonlinear_trace(nl, folder: Path) -> str:
    """The gaps of the nonlinear verification run with their bounds."""
    fig, ax = pyplot().subplots(figsize=(8, 4))
    ax.plot(nl.time, nl.gap * 1e3, lw=0.6)
    for b in nl.bounds_m:
        ax.axhline(b * 1e3, color="r", ls="--", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("gap h_k (mm)")
    ax.set_title(f"Nonlinear run with the tuned gains, {nl.speed_kmh:g} km/h, "
                 f"aero {'on' if nl.aero else 'off'} (all magnets)")
    fig.tight_layout()
    return save_figure(fig, folder, "nonlinear_check.png")


def report_markdown(t: Tuning, figures: list[str], figure_folder: str = "") -> str:
    """The tuning sheet's Markdown: plant, loop, critical point, gains, margins, the
    nonlinear check, the paper's Table 3 side by side, assumptions and figures."""
    d = t.to_json()
    L = []
    L.append("# Ziegler-Nichols tuning sheet: EMS maglev levitation loop\n")
    L.append(f"Verdict: **{VERDICT_TEXT[t.verdict]}**. Rule: `{t.rule}`.\n")
    L += [f"* {r}" for r in t.verdict_reasons] + [""]
    L.append("## Plant and operating point\n")
    L.append(f"* Vehicle: {t.params.vehicle.n_magnets} magnets, car length "
             f"{t.params.vehicle.length_m:g} m, weight {t.plant.weight_N / 1e3:.1f} kN; "
             f"nominal gap h0 = {t.params.magnet.nominal_gap_m * 1e3:g} mm, i0 = "
             f"{t.params.magnet.nominal_current_A:g} A, R0 = {t.params.magnet.coil_resistance_ohm:g} Ohm.")
    L.append(f"* Operating point: {t.plant.speed_kmh:g} km/h, {t.plant.at}, aero "
             f"{'on' if t.plant.aero else 'off'}; trimmed gaps "
             f"{float(np.min(t.plant.trim.h)) * 1e3:.3f}-{float(np.max(t.plant.trim.h)) * 1e3:.3f} mm.")
    ol = np.linalg.eigvals(t.plant.A)
    L.append(f"* Linear plant: {t.plant.A.shape[0]} states, open-loop eigenvalues with Re > 0: "
             + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in ol[ol.real > 1e-9]) + ".\n")
    L += _loop_and_critical_point(t, d)
    L += _rule_and_gains(t)
    L += _margins(t)
    L += _other_points(t)
    L += _over_girder(t)
    L += _modal_convergence(t)
    L += _nonlinear(t)
    L += _paper_side_by_side(t)
    L += _verdict_rules(t)
    L += closing_sections(d["assumptions"], figures, figure_folder)
    return "\n".join(L)


VERDICT_TEXT = {"passed": "PASSED", "passed_with_warnings": "PASSED with warnings",
                "failed": "FAILED"}


def _over_girder(t) -> list[str]:
    if not t.over_girder:
        return []
    return ["## Over the girder\n"] + over_girder_table(t.over_girder)


def over_girder_table(points) -> list[str]:
    """Per modes-per-span count and speed: the frozen positions over a girder (Markdown)."""
    L = [
         "The tuned loop with the vehicle frozen at positions x/L = 0 ... 1 along an interior "
         "span (steady aerodynamic load of each speed). Max Re is over the closed-loop modes "
         "coupled to the vehicle (a girder no magnet is on only decays); the margins are the "
         "thinnest over the stable positions. Every point is in the JSON output (`over_girder`).\n"]
    rows = []
    for (nm, v) in sorted({(p.modes_per_span, p.speed_kmh) for p in points}):
        pts = [p for p in points if p.modes_per_span == nm and p.speed_kmh == v
               and not p.error]
        w = max(pts, key=lambda p: p.max_real_eig)
        st = [p for p in pts if p.stable]
        mode = (f"{w.mode.frequency_hz:.1f} Hz, zeta {w.mode.damping_ratio:+.2%}"
                + (f" (girder mode {w.girder_mode})" if w.girder_mode else ""))
        rows.append([nm, f"{v:g}", f"{len(st)} / {len(pts)}", f"{w.max_real_eig:+.3g}",
                     f"{w.position:.3g}", mode,
                     fmt(min((p.gm_upper for p in st), default=None), ".3g"),
                     fmt(max((p.gm_lower for p in st), default=None), ".3g"),
                     fmt(min((p.pm_deg for p in st), default=None), ".3g"),
                     fmt(min((p.delay_margin_s for p in st), default=None), ".3g", 1e3),
                     fmt(max((p.ms for p in st), default=None), ".3g")])
    L += md_table(["modes per span", "speed (km/h)", "stable positions", "max Re (1/s)",
                   "at x/L", "least damped coupled mode", "gm upper (min)", "gm lower (max)",
                   "PM (deg, min)", "DM (ms, min)", "Ms (max)"], rows)
    return L + [""]


def _modal_convergence(t) -> list[str]:
    rows = t.modal_convergence()
    if len(rows) < 2:
        return []
    return ["## Modal convergence\n"] + modal_convergence_table(rows)


def modal_convergence_table(rows) -> list[str]:
    """The modal-convergence rows (:func:`~maglev_ctrl.design.over_girder.modal_convergence`)
    as Markdown."""
    L = ["The over-girder check repeated with one more girder mode per span: a verdict that "
         "changes with the next mode rests on the modal truncation.\n"]
    L += md_table(["modes per span", "unstable points", "max Re (1/s)", "PM min (deg)",
                   "Ms max", "stability changed"],
                  [[r["modes_per_span"], f"{r['unstable']} / {r['points']}",
                    f"{r['max_real_eig']:+.3g}", fmt(r["pm_deg_min"], ".3g"),
                    fmt(r["ms_max"], ".3g"),
                    "-" if "stability_changed" not in r else
                    ("**yes**" if r["stability_changed"] else "no")] for r in rows])
    return L + [""]


def _verdict_rules(t) -> list[str]:
    v = t.params.verdict
    return ["## Verdict rules\n",
            "* **FAILED**: Ziegler-Nichols does not apply, or the tuned loop is unstable at the "
            "tuning point, at another operating point, at a frozen position over a girder (with "
            "the model's modes per span or one more), or the nonlinear check fails (with the "
            f"model's amplifier or with a {v.check_voltage_limit_V:g} V one).",
            f"* **PASSED with warnings**: stable everywhere, but somewhere Ms > {v.ms_max:g}, "
            f"PM < {v.pm_min_deg:g} deg, upper gain margin < {v.gm_upper_min:g}, lower gain "
            f"margin > {v.gm_lower_max:g} or delay margin < {v.delay_margin_min_fraction:g} x "
            "the loop delay, or the amplifier is saturated more than "
            f"{v.saturation_max_fraction:.0%} of the time (the thresholds are `[verdict]` "
            "parameters).",
            "* **PASSED**: neither.", ""]


def _loop_and_critical_point(t, d) -> list[str]:
    L = []
    up = t.ultimate
    L.append("## Loop\n")
    L.append(f"{d['loop']}. Swept gain: {d['swept_gain']}.\n")
    L.append("## Critical point\n")
    L.append("| gain Kp (V m/A) | omega (rad/s) | period (s) | kind | unstable eigenvalues before -> after | freq.-domain residual |")
    L.append("|---|---|---|---|---|---|")
    for cr in up.crossings:
        L.append(f"| {cr.gain:.5g} | {cr.omega:.4g} | {fmt(cr.period_s)} | {cr.kind} | "
                 f"{cr.n_before} -> {cr.n_after} | {cr.freq_residual:.1e} |")
    L.append("")
    L.append("Stable windows: " + ", ".join(f"({w[0]:.4g}, {fmt(w[1])})" for w in up.windows)
             + (". " if up.windows else "none. "))
    L.append(up.reason + ".\n")
    if up.applicable:
        L.append(f"**K_cr = {up.K_cr:.5g} V m/A, T_cr = {up.T_cr * 1e3:.4g} ms** "
                 f"(f = {1 / up.T_cr:.4g} Hz).\n")
        L.append("`control.margin()` on this plant would return one crossing only; the tuner "
                 "takes every crossing from the closed-loop eigenvalues (physics-notes s.4).\n")
    return L


def _rule_and_gains(t) -> list[str]:
    L = []
    up = t.ultimate
    L.append("## Rule and gains\n")
    if t.gains:
        a, ti, td = RULES[t.rule]
        L.append(f"{t.rule}: Kp = {a:.4g} K_cr" + (f", Ti = {ti:.4g} T_cr" if ti else "")
                 + (f", Td = {td:.4g} T_cr" if td else "") + ".\n")
        L.append(f"| Kp (V m/A) | Ki (V m/(A s)) | Kd (V m s/A) |\n|---|---|---|\n| "
                 f"{t.gains['kp']:.5g} | {t.gains['ki']:.5g} | {t.gains['kd']:.5g} |\n")
        inside = up.window[0] < t.gains["kp"] < up.window[1]
        L.append(f"Kp lies {'inside' if inside else 'OUTSIDE'} the design window.\n")
    else:
        L.append("No gains: Ziegler-Nichols does not apply here (see above).\n")
    return L


def _margins(t) -> list[str]:
    L = []
    if t.margins:
        m = t.margins
        L.append("## Margins of the tuned loop\n")
        L.append("| closed-loop max Re (1/s) | gain margin lower | gain margin upper | phase margin (deg) | delay margin (ms) | Ms |")
        L.append("|---|---|---|---|---|---|")
        L.append(f"| {m.max_real_eig:.4g} | {m.gm_lower:.4g} | {m.gm_upper:.4g} | "
                 f"{m.pm_deg:.3g} | {m.delay_margin_s * 1e3:.3g} | {m.ms:.3g} |\n")
        L.append("Gain margins are factors on the whole controller (the loop is stable between "
                 "them); phase and delay margins are common to every channel.\n")
    return L


def _other_points(t) -> list[str]:
    L = []
    if t.other_points:
        L.append("### The same gains at other operating points\n")
        L.append("| speed (km/h) | where | aero | closed-loop max Re (1/s) | gm lower | gm upper | PM (deg) | delay margin (ms) | Ms |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in t.other_points:
            if "error" in r:
                L.append(f"| {r['speed_kmh']:g} | {r['at']} | {'on' if r['aero'] else 'off'} | "
                         f"no trim: {r['error']} | | | | | |")
                continue
            L.append(f"| {r['speed_kmh']:g} | {r['at']} | {'on' if r['aero'] else 'off'} | "
                     f"{r['max_real_eig']:.4g} | {r['gm_lower']:.3g} | {r['gm_upper']:.3g} | "
                     f"{r['pm_deg']:.3g} | {r['delay_margin_s'] * 1e3:.3g} | {r['ms']:.3g} |")
        worst = min((r for r in t.other_points if "error" not in r),
                    key=lambda r: min(1 / max(r["gm_lower"], 1e-12), r["gm_upper"]), default=None)
        if worst is not None:
            L.append("")
            L.append(f"Thinnest: {worst['speed_kmh']:g} km/h, {worst['at']}: the loop is stable for "
                     f"controller factors {worst['gm_lower']:.3g}-{worst['gm_upper']:.3g} only. "
                     "Over a girder the vehicle-girder coupling (the girder's modes in the loop) "
                     "eats into the margins of a design tuned on the rigid approach.\n")
    return L


def _nonlinear(t) -> list[str]:
    if not t.nonlinear:
        return []
    L = ["## Nonlinear verification\n"]
    for n in (t.nonlinear, t.nonlinear_limited):
        if n is None:
            continue
        amp = ("an ideal amplifier" if n.voltage_limit_V == float("inf")
               else f"a {n.voltage_limit_V:g} V amplifier (saturated {n.saturated_fraction:.0%} "
                    "of the time)")
        L.append(f"Run over {t.params.guideway.n_spans} spans at {n.speed_kmh:g} km/h, aero "
                 f"{'on' if n.aero else 'off'}, with irregularity and {amp}: gaps "
                 f"{n.gap_min * 1e3:.2f}-{n.gap_max * 1e3:.2f} mm (bounds "
                 f"{n.bounds_m[0] * 1e3:g}-{n.bounds_m[1] * 1e3:g} mm), car-body "
                 f"a_v,max {n.a_v_max:.3g} m/s^2, peak coil voltage {n.voltage_peak_V:.4g} V: "
                 f"**{'passed' if n.passed else 'FAILED'}**"
                 + (f" ({n.message})" if n.message else "") + ".\n")
    return L

def _paper_side_by_side(t) -> list[str]:
    L = []
    if t.paper:
        L.append("## The paper's Table 3 side by side\n")
        L.append("Table 3: K_cr = 0.095, T_cr = 0.15 s, Kp = 0.043, Ki = 0.34 (Kp = 0.45 K_cr, "
                 "Ki = 0.54 K_cr/T_cr).\n")
        L.append("| model | crossings (Kp: period) | stable windows | K_cr | T_cr (s) | Table 3 gains: max Re (1/s) |")
        L.append("|---|---|---|---|---|---|")
        for r in t.paper:
            cr = "; ".join(f"{x['gain']:.4g}: {fmt(x['period_s'], '.3g')} s"
                           for x in r.get("crossings", [])) or "-"
            wins = ", ".join(f"({w[0]:.3g}, {fmt(w[1], '.3g') if w[1] is not None else 'inf'})"
                             for w in r.get("stable_windows", [])) or "none"
            neutral = " (and a neutral pole at s = 0)" if r.get("neutral_pole_at_zero") else ""
            L.append(f"| {r['case']} | {cr} | {wins} | {fmt(r['K_cr'])} | {fmt(r['T_cr'])} | "
                     f"{r['table3_max_real_eig']:.3g}{neutral} |")
        L.append("")
        L.append("Table 3 is not reproducible from the paper's own equations: with its printed "
                 "signs the P loop has only a *lower* critical gain (stable above it, with a "
                 "period of seconds), and Table 3's gains leave unstable poles; with physical "
                 "signs no gain of the flux-only law levitates the vehicle. T_cr = 0.15 s is "
                 "almost exactly the girder's first period (1/6.48 Hz = 0.154 s), which suggests "
                 "Yau's oscillation was a vehicle-girder mode. No interpretation found here makes "
                 "Table 3 come out.\n")
    return L



def write(t: Tuning, out: Path) -> list[str]:
    """zn.json, zn_report.md and figures into ``out`` (atomically: a temp folder, then moved);
    returns the figure file names."""
    with atomic_folder(Path(out)) as tmp:
        figs = _figures(t, tmp)
        data = t.to_json()
        (tmp / "zn.json").write_text(json.dumps(json_clean(data), indent=2) + "\n")
        (tmp / "zn_report.md").write_text(report_markdown(t, figs))
    return figs
