"""The tuning sheet: ``zn.json``, ``zn_report.md`` and its figures, from a :class:`Tuning`.

:func:`write` puts them in a folder atomically (a temporary folder first, then moved:
nothing half-written); :func:`report_markdown` is the sheet's text.
"""

from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path

import numpy as np

from ..files import atomic_folder, json_clean
from ..render import closing_sections, fmt, md_table, pyplot, save_figure
from .crossings import RULES
from .jobs import Job, run_jobs
from .loop_plots import LoopView, bode_figure, nyquist_figure
from .tuning import Tuning

__all__ = ["write", "report_markdown", "over_girder_table", "modal_convergence_table"]


def _figures(t: Tuning, folder: Path, parallel: bool = False) -> list[str]:
    """Every figure of the sheet that the tuning has data for; returns the file names. With
    ``parallel`` (:func:`write`'s default) the figures are drawn by this process and a forked
    one (:func:`run_jobs`; the same files); without, all here (their Figure objects pass
    through this process's ``save_figure``)."""
    draw = [partial(_root_locus, t, folder)]
    if t.margins is not None:
        draw += [partial(_bode, t, folder), partial(_nyquist, t, folder)]
        if t.responses:
            draw.append(partial(_responses, t, folder))
        if t.nonlinear:
            draw.append(partial(_nonlinear_trace, t.nonlinear, folder))
    # the Bode figure (its tight layout) takes longest: drawn first
    order = sorted(range(len(draw)), key=lambda i: i != 1)
    got = run_jobs([Job("", [(i, draw[i])]) for i in order], parallel=parallel)
    return [got[i] for i in range(len(draw))]


#: marker, colour and legend text of a crossing of each kind (root locus)
_KIND_STYLE = {
    "stabilising": ("<", "tab:green", "stabilising crossing: poles enter the left half-plane "
                    "as Kp grows"),
    "destabilising": (">", "tab:red", "destabilising crossing: poles enter the right "
                      "half-plane as Kp grows"),
}


def _root_locus(t: Tuning, folder: Path) -> str:
    """Closed-loop eigenvalues over the P sweep (colour: log10 Kp; Im on a symmetric-log
    axis so that crossings from 1 to 10^4 rad/s are apart), each crossing marked by kind
    and numbered, the numbers explained in a table beside the plot."""
    up = t.ultimate
    fig = pyplot().figure(figsize=(11, 6))
    ax = fig.add_axes([0.08, 0.1, 0.5, 0.82])
    ks = up.sweep["gains"]
    sel = np.linspace(0, len(ks) - 1, min(len(ks), 600)).astype(int)
    pts = np.concatenate([up.sweep["eigenvalues"][i] for i in sel])
    kk = np.concatenate([np.full(len(up.sweep["eigenvalues"][i]), ks[i]) for i in sel])
    sc = ax.scatter(pts.real, pts.imag, c=np.log10(kk), s=2, cmap="viridis")
    seen, rows, prev, j = set(), [], None, 0
    for n, c in enumerate(up.crossings, 1):
        mk, col, text = _KIND_STYLE[c.kind]
        ax.plot([0, 0], [c.omega, -c.omega], mk, color=col, ms=9, mec="k", mew=0.5,
                label=text if c.kind not in seen else None, zorder=4)
        seen.add(c.kind)
        # labels of crossings at nearly one frequency side by side, not on top of each other
        j = j + 1 if prev is not None and abs(math.log1p(c.omega) - math.log1p(prev)) < 0.15 else 0
        prev = c.omega
        ax.annotate(f"{n}", (0, c.omega), xytext=(10 + 14 * j, -3), textcoords="offset points",
                    fontsize=8, color=col, fontweight="bold")
        rows.append(f"{n:>2}  {c.gain:10.4g}  {c.omega:9.4g}  {c.kind[:5]:<5}  "
                    f"{c.n_before:>2} -> {c.n_after:<2}")
    if up.applicable:
        ax.plot([], [], " ", label=f"design window Kp in ({up.window[0]:.4g}, {up.window[1]:.4g}); "
                f"K_cr = {up.K_cr:.4g} V m/A, w_cr = {up.omega_cr:.4g} rad/s")
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlim(-60, 30)
    top = max([1200.0] + [1.3 * c.omega for c in up.crossings])
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set_ylim(-top, top)
    ax.set_xlabel("Re s (1/s)")
    ax.set_ylabel("Im s (rad/s, symmetric log beyond 10)")
    ax.set_title("Closed-loop eigenvalues over the Kp sweep (Ki = Kd = 0)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    fig.colorbar(sc, ax=ax, label="log10 Kp (V m/A)", pad=0.02)
    head = " #  Kp (V m/A)  w (rad/s)  kind   unstable"
    fig.text(0.7, 0.92, "Imaginary-axis crossings\n\n" + "\n".join([head, *rows]),
             family="monospace", fontsize=8, va="top")
    tuned = (f"{t.rule}: Kp = {t.gains['kp']:.4g} V m/A (Ki = {t.gains['ki']:.4g})\n"
             if t.gains else "no gains: Ziegler-Nichols does not apply\n")
    fig.text(0.7, 0.1, tuned + "stabi = stabilising, desta = destabilising;\nunstable: "
             "closed-loop eigenvalues with Re > 0\nbefore -> after the crossing", fontsize=7,
             va="bottom")
    return save_figure(fig, folder, "root_locus.png")


def _view(t: Tuning) -> LoopView:
    """The tuned loop's characteristic loci and margins as the loop figures draw them: the
    open-loop poles of L = -C P in the right half-plane are the plant's, its poles at
    s = 0 the controller's integrators (and any of the plant's)."""
    m, K = t.margins, t.plant.K
    ol = np.linalg.eigvals(t.plant.A)
    at0 = int(np.sum(np.abs(ol) < 1e-9))
    n_int = sum(1 for g in t.loop.channel_gains(K, t.gains["kp"], t.gains["ki"], t.gains["kd"])
                if g[1] != 0.0)
    return LoopView(m.omega, m.loci, m.gm_lower, m.gm_upper, m.pm_deg, m.delay_margin_s,
                    m.crossover_rad_s, int(np.sum((ol.real > 1e-9) & (np.abs(ol) >= 1e-9))),
                    n_int + at0)


def _bode(t: Tuning, folder: Path) -> str:
    """Bode of the characteristic loci of L = -C P with the margins marked (loop_plots)."""
    fig = bode_figure(_view(t), f"Bode: characteristic loci of the return ratio L = -C P, "
                                f"{t.rule} gains, {t.plant.speed_kmh:g} km/h, {t.plant.at}")
    return save_figure(fig, folder, "bode.png")


def _nyquist(t: Tuning, folder: Path) -> str:
    """Nyquist of the characteristic loci: encirclements of -1 and the margins (loop_plots)."""
    fig = nyquist_figure(_view(t), f"Nyquist: characteristic loci of L = -C P, {t.rule} "
                                   f"gains, {t.plant.speed_kmh:g} km/h, {t.plant.at}")
    return save_figure(fig, folder, "nyquist.png")


def _responses(t: Tuning, folder: Path) -> str:
    """Linear step and disturbance responses of the mean gap, the step's direction and
    sign convention stated, the steady offset annotated with its value and its cause (the
    flux PI integrates the flux error, the gap enters through the proportional g_h only)."""
    pl = t.plant
    g0 = float(np.mean(pl.trim.y[:pl.K]))
    cases = (("reference", "flux reference +1 % (step up: more force, the frame rises)",
              0.01, "0.01 gamma0 / g_h"),
             ("disturbance", "force +5 % of the weight, upward, on the levitation frame",
              0.025, "(0.05 / 2) gamma0 / g_h  (force ~ gamma^2)"))
    fig, axs = pyplot().subplots(1, 2, figsize=(12, 4.8))
    for ax, (key, title, frac, formula) in zip(axs, cases):
        tt, yy = t.responses[key]
        ax.plot(tt, yy * 1e3, label="mean gap change, linear closed loop")
        end = float(yy[-1])
        ax.axhline(end * 1e3, color="r", ls="--", lw=0.8,
                   label=f"value at t = {tt[-1]:g} s: {end * 1e3:+.3g} mm")
        note = (f"steady offset {end * 1e3:+.3g} mm: the PI drives the flux error\n"
                "gamma_ref - gamma to zero, and the gap enters gamma_ref only\n"
                "through the proportional g_h (no integral of the gap error)")
        if pl.gap_gain:
            note += (f";\nflux balance: -{formula} = {-frac * g0 / pl.gap_gain * 1e3:+.3g} mm\n"
                     f"(gamma0 = {g0:.4g} A/m, g_h = {pl.gap_gain:.4g} A/m per m)")
        ax.annotate(note, (tt[-1], end * 1e3), xytext=(0.97, 0.5), textcoords="axes fraction",
                    ha="right", va="center", fontsize=7,
                    bbox=dict(fc="w", ec="0.6", lw=0.5),
                    arrowprops=dict(arrowstyle="->", color="0.4", lw=0.6))
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mean gap change h - h0 (mm; > 0: gap opens)")
        ax.set_title(title, fontsize=9)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Linear responses of the tuned loop ({t.rule}, {pl.speed_kmh:g} km/h, "
                 f"{pl.at}): the gap closes (< 0) when the frame rises", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, folder, "responses.png")


def _nonlinear_trace(nl, folder: Path) -> str:
    """The gaps of the nonlinear verification run with their pass/fail bounds labelled."""
    fig, ax = pyplot().subplots(figsize=(10, 4.5))
    lo, hi = nl.bounds_m
    h0 = (lo + hi) / 2
    ax.axhline(lo * 1e3, color="r", ls="--", lw=0.9,
               label=f"lower bound 0.5 h0 = {lo * 1e3:g} mm (the check fails below)")
    ax.axhline(hi * 1e3, color="m", ls="--", lw=0.9,
               label=f"upper bound 1.5 h0 = {hi * 1e3:g} mm (the check fails above)")
    ax.axhline(h0 * 1e3, color="k", lw=0.5, ls=":", label=f"h0 = {h0 * 1e3:g} mm (nominal)")
    gap = np.asarray(nl.gap).reshape(len(nl.time), -1)
    cmap = pyplot().get_cmap("viridis")
    for k in range(gap.shape[1]):
        ax.plot(nl.time, gap[:, k] * 1e3, lw=0.6, color=cmap(k / max(gap.shape[1] - 1, 1)),
                label=f"gap h_{k + 1}, magnet {k + 1}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("gap h_k (mm)")
    ax.set_ylim(lo * 1e3 - 0.1 * h0 * 1e3, hi * 1e3 + 0.1 * h0 * 1e3)
    verdict = "PASSED" if nl.passed else f"FAILED ({nl.status})"
    ax.set_title(f"Nonlinear run with the tuned gains, {nl.speed_kmh:g} km/h, aero "
                 f"{'on' if nl.aero else 'off'}: gaps {nl.gap_min * 1e3:.3g}-"
                 f"{nl.gap_max * 1e3:.3g} mm, {verdict}", fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, ncol=2, loc="center left", bbox_to_anchor=(1.01, 0.5))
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



def write(t: Tuning, out: Path, parallel: bool = True) -> list[str]:
    """zn.json, zn_report.md and figures into ``out`` (atomically: a temp folder, then moved);
    returns the figure file names. ``parallel``: the figures are drawn on two processes."""
    with atomic_folder(Path(out)) as tmp:
        figs = _figures(t, tmp, parallel)
        data = t.to_json()
        (tmp / "zn.json").write_text(json.dumps(json_clean(data), indent=2) + "\n")
        (tmp / "zn_report.md").write_text(report_markdown(t, figs))
    return figs
