"""The paper study's rendering: the text of ``report.md`` and its figures.

This module owns how the paper study looks: :func:`report_markdown` (the report's
Markdown) and :func:`write_figures` (Fig. 5 the rail irregularity, Figs. 6-7 a_v,max and
the departure girder's a_max against speed, and the aero-on / aero-off ratio). It computes
nothing: every number comes from :mod:`~maglev_ctrl.studies.paper` and is only formatted
or drawn here. Writing the files (atomically) is the caller's; figures are saved into the
folder it passes.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from ..physics.parameters import NOT_IN_PAPER
from ..render import closing_sections, fmt, md_table, pyplot, save_figure
from .paper_verdicts import table_effect

__all__ = ["report_markdown", "write_figures", "step_warning"]


# ---- figures ----------------------------------------------------------------------------------

def _fig5_irregularity(d: dict, folder: Path) -> str:
    """The profile under the vehicle's path (span supports grey) and its PSD against eq 14."""
    fig, (a1, a2) = pyplot().subplots(2, 1, figsize=(8, 7))
    a1.plot(d["x"], d["r"] * 1e3, lw=0.6)
    for xs in d["supports"]:
        a1.axvline(xs, color="0.8", lw=0.5)
    a1.set_xlabel("x along the guideway (m; span supports grey)")
    a1.set_ylabel("rail irregularity r (mm, up)")
    a1.set_title(f"Fig. 5: rail irregularity (eq 14, seed {d['seed']}, rms "
                 f"{d['rms'] * 1e3:.2f} mm)")
    a2.loglog(d["omega"], d["psd_sampled"], label="sampled (Welch, mean of 20 seeds)")
    a2.loglog(d["omega"], d["psd_eq14"], "k--", label="eq 14")
    a2.set_xlabel("spatial frequency Omega (rad/m)")
    a2.set_ylabel("PSD (m^2 / (rad/m))")
    a2.legend()
    fig.tight_layout()
    return save_figure(fig, folder, "fig5_irregularity.png")


def _seed_count(n) -> str:
    """"8 seeds" or "7-8 seeds" (the completed seeds per speed)."""
    n = [int(k) for k in n if k > 0] or [0]
    lo, hi = min(n), max(n)
    return f"{hi} seed{'s' if hi != 1 else ''}" if lo == hi else f"{lo}-{hi} seeds"


def _ensemble_curve(ax, c: dict, style: str, label: str):
    """The ensemble mean of ``c`` (:func:`~maglev_ctrl.studies.paper_ensemble.spread`) and,
    with more than one seed, its 5-95 % band shaded; returns the mean's line."""
    many = max(c["n"], default=0) > 1
    line, = ax.plot(c["speeds"], c["mean"], style, ms=3, lw=1,
                    label=f"{label}: mean of {_seed_count(c['n'])}" if many else label)
    if many:
        ax.fill_between(c["speeds"], c["p5"], c["p95"], color=line.get_color(), alpha=0.2,
                        lw=0, label=f"{label}: 5-95 % of the seeds")
    return line


def _step_note(step: dict | None, *keys: tuple) -> str:
    """The time step and the step errors at it of the figure quantities ``keys`` ((quantity,
    aero) of ``step["errors"]``, :func:`~maglev_ctrl.studies.paper_checks.step_errors`) in
    one line; "" without ``step``."""
    if not step:
        return ""
    parts = []
    for q, aero in keys:
        e = (step.get("errors") or {}).get((q, aero))
        what = _FIG_QTY.get(q, q) + (" ratio" if aero == "ratio" else "")
        if e is None:
            parts.append(f"{what}: not checked")
        elif e.get("error") is None:
            parts.append(f"{what}: undetermined (report.md, Step size)")
        else:
            parts.append(f"{what}: {e['error']:.2%} (largest, at {e['speed_kmh']:g} km/h)")
    return (f"dt = {step['dt_s'] * 1e3:g} ms; step error at dt (against the Richardson "
            f"extrapolation of dt/2, dt/4):" + ("\n" if len(parts) > 1 else " ")
            + "; ".join(parts))


_FIG_QTY = {"a_v_max": "a_v,max", "a_mid_max_departure": "girder a_max"}


def _fig_vs_speed(curves: dict, excitations: list, name: str, title: str, ylabel: str,
                  folder: Path, failed: dict | None = None, note: str = "") -> str:
    """A response against speed, aero off and on (ensemble mean, 5-95 % band over the
    seeds), with the computed speeds at which the magnet-passing frequency k v / d meets a
    girder mode, and the speeds of failed runs (``failed``: aero -> speeds km/h; left out of
    the statistics) marked on the axis; ``note``: a second title line (:func:`_step_note`)."""
    fig, ax = pyplot().subplots(figsize=(8, 4.5))
    for aero, style in (("off", "o-"), ("on", "s-")):
        line = _ensemble_curve(ax, curves[aero], style, f"aero {aero}")
        bad = (failed or {}).get(aero) or []
        if bad:
            ax.plot(bad, [0.02] * len(bad), "x", color=line.get_color(), ms=8, mew=2,
                    transform=ax.get_xaxis_transform(),
                    label=f"aero {aero}: run failed (report.md, Failed runs)")
    for j, e in enumerate(excitations):
        ax.axvline(e["speed_kmh"], color="0.6", ls=":", lw=0.8,
                   label="k v / d = f_n (magnet passing meets girder mode n)" if j == 0 else None)
        ax.annotate(f"{e['formula']}", (e["speed_kmh"], 1.0), xycoords=("data", "axes fraction"),
                    xytext=(2, -10), textcoords="offset points", fontsize=7, rotation=90,
                    va="top", color="0.4")
    ax.set_xlabel("speed v (km/h)")
    ax.set_ylabel(ylabel)
    ax.set_title(title + (f"\n{note}" if note else ""), fontsize=10 if not note else 8)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, folder, name)


def _fig_aero_ratio(ratios: dict, variants: list, folder: Path, note: str = "") -> str:
    """aero-on / aero-off of the car body and the girder, and of the table variants;
    ``note``: a last title line (:func:`_step_note`)."""
    fig, ax = pyplot().subplots(figsize=(9, 5))
    for var, label in (("a_v_max", "car body a_v,max"), ("a_mid_max_departure", "girder a_max")):
        _ensemble_curve(ax, ratios[var], "o-", f"{label} (paired per seed)")
    for variant, speeds, ratio in variants:
        ax.plot(speeds, ratio, "x--", lw=0.8, label=f"a_v,max, {variant}")
    ax.axhline(1, color="k", lw=0.5)
    ax.set_xlabel("speed v (km/h)")
    ax.set_ylabel("aero-on / aero-off (-)")
    ax.set_title("Aero-on / aero-off ratio per speed of the car-body a_v,max and the "
                 "departure-girder midspan a_max\n(paired per seed: the same irregularity with "
                 "and without the aerodynamic loads; crosses: a_v,max with each aerodynamic "
                 "table variant)" + (f"\n{note}" if note else ""), fontsize=8)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, folder, "fig_aero_ratio.png")


def write_figures(data: dict, folder: Path, parallel: bool = False) -> list[str]:
    """Figs. 5-7 and the aero ratio into ``folder``; returns their file names. ``parallel``
    (the study's): drawn by this process and a forked one
    (:func:`~maglev_ctrl.design.jobs.run_jobs`: the same files); without, all here.

    ``data`` (from :mod:`~maglev_ctrl.studies.paper`): ``irregularity`` (Fig. 5: ``x``,
    ``r`` m, ``supports`` m, ``seed``, ``rms`` m, ``omega`` rad/m, ``psd_sampled`` and
    ``psd_eq14`` m^2/(rad/m)), ``curves`` (var -> aero -> ``spread`` dict: speeds km/h,
    mean, p5, p95 m/s^2, n seeds used), ``excitations``, ``ratios`` (var -> the same of the
    per-seed aero-on / aero-off ratios),
    ``variants`` ((name, speeds km/h, a_v,max ratios) of each aerodynamic table),
    ``failed`` (aero -> speeds km/h of the failed runs, NaN in the curves; optional) and
    ``step`` (optional: ``dt_s`` the sweep's time step, s, and ``errors`` the step-size
    check's :func:`~maglev_ctrl.studies.paper_checks.step_errors`, (quantity, aero) ->
    entry with the relative ``error`` or None): Figs. 6-7 and the ratio state them.
    """
    from ..design.jobs import Job, run_jobs

    draw = [partial(_fig5_irregularity, data["irregularity"], folder)]
    step = data.get("step")
    for var, name, title, ylabel in (
            ("a_v_max", "fig6_av_max.png", "Fig. 6: car-body a_v,max (eq 15) vs speed",
             "a_v,max (m/s^2)"),
            ("a_mid_max_departure", "fig7_a_mid_max.png",
             "Fig. 7: departure-girder midspan a_max vs speed", "a_max (m/s^2)")):
        draw.append(partial(_fig_vs_speed, data["curves"][var], data["excitations"], name,
                            title, ylabel, folder, data.get("failed"),
                            note=_step_note(step, (var, "any"))))
    draw.append(partial(_fig_aero_ratio, data["ratios"], data["variants"], folder,
                        note=_step_note(step, ("a_v_max", "ratio"),
                                        ("a_mid_max_departure", "ratio"))))
    # drawn by this process and a forked one (the same files), the same order of names
    got = run_jobs([Job("", [(i, f)]) for i, f in enumerate(draw)], parallel=parallel)
    return [got[i] for i in range(len(draw))]


# ---- report.md ----------------------------------------------------------------------------------

def _seed_list(seeds: list) -> str:
    if not seeds:
        return "?"
    return (f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}"
            if seeds == list(range(seeds[0], seeds[-1] + 1)) else ", ".join(map(str, seeds)))


def _header(params, speeds, quick: bool, dt: float, ensemble: dict | None) -> list[str]:
    g = params.guideway
    seeds = (ensemble or {}).get("seeds") or [params.irregularity.seed]
    few = (ensemble or {}).get("fewer_seeds") or {}
    n = len(seeds)
    fewer = (f" The sensitivity sweeps use seed{'s' if len(few['sensitivity']) > 1 else ''} "
             f"{_seed_list(few['sensitivity'])}, the step-size check and the re-checks seed "
             f"{seeds[0]} only (wall time: each seed is a full sweep)." if few and n > 1 else "")
    return ["# The paper study: aerodynamic response of the EMS maglev vehicle on flexible girders\n",
            f"{'Quick look (coarse grid)' if quick else 'Full grid'}: speeds "
            f"{float(speeds.min()):g}-{float(speeds.max()):g} km/h "
            f"({speeds.size} speeds) x aero on/off x {n} irregularity seed{'s' if n > 1 else ''} "
            f"({_seed_list(seeds)}), {g.n_spans} spans "
            f"({g.n_spans * g.span_length_m:g} m), dt = {dt * 1e3:g} ms.{fewer}\n"]


def _controller(tuning, tuned) -> list[str]:
    c = tuned.controller
    return ["## Controller\n",
            f"Ziegler-Nichols PI on the linearised plant at standstill (see `zn_report.md`): "
            f"K_cr = {tuning.ultimate.K_cr:.4g} V m/A, T_cr = {tuning.ultimate.T_cr * 1e3:.3g} ms "
            f"-> Kp = {c.kp:.4g} V m/A, Ki = {c.ki:.4g} V m/(A s); gap feedback g_h = "
            f"{c.gap_gain:g} A/m per m, g_d = {c.gap_rate_gain:g} A s/m per m; loop delay "
            f"{c.loop_delay_s * 1e3:g} ms (Pade {c.pade_order}). The paper's own Table 3 gains "
            "do not levitate the vehicle in a consistent model (`zn_report.md`, last table).\n"]


_STATE_CELL = {"holds": "**yes**", "does not hold": "**no**", "undetermined": "**undetermined**"}


def _state(v: dict) -> str:
    """A verdict's state (older verdicts: from ``holds``)."""
    return v.get("state") or ("holds" if v["holds"] else "does not hold")


def _margin_cell(v: dict) -> str:
    m, e = v.get("margin"), v.get("step_error")
    m = "-" if m is None or m == float("inf") else fmt(m, ".2%")
    return f"{m} / {fmt(e, '.2%')}"


def _claims(verdicts: list[dict]) -> list[str]:
    crit = verdicts[0].get("statistical_criterion") if verdicts else None
    L = ["## The paper's claims, checked\n",
         "A claim holds when every condition of its criterion passes, does not hold when one "
         "fails, and is **undetermined** when none fails but one is unknown: it needs a failed "
         "run, its interval straddles the threshold, or its margin (the smallest relative "
         "change of its figure that would flip it, measured from the interval end nearest the "
         "threshold) is smaller than that figure's step error at the study's dt (from the "
         "step-size check).\n"]
    if crit:
        L.append(f"**Statistical criterion** ({verdicts[0].get('seeds', 1)} seeds): {crit}.\n")
    L += md_table(["#", "claim", "holds here?", "criterion", "evidence",
                   "margin / step error"],
                  [[v["claim"], v["text"], _STATE_CELL[_state(v)], v["criterion"], v["evidence"],
                    _margin_cell(v)] for v in verdicts])
    L.append("")
    L += [f"Claim {v['claim']} is **undetermined**: {v['reason']}.\n" for v in verdicts
          if _state(v) == "undetermined"]
    L += [f"Claim {v['claim']}: {v['note']}\n" for v in verdicts if v.get("note")]
    return L


def _ratio_cell(b: dict) -> str:
    ci = (f" [{b['ci_lo']:.4f}, {b['ci_hi']:.4f}]" if b.get("seeds", 1) > 1 and "ci_lo" in b
          else "")
    used = (f", {b['seeds']} of {b['seeds_total']} seeds" if b.get("seeds_total", 1) > 1
            else "")
    return f"{b['mean_ratio']:.4f}{ci} ({b['min_ratio']:.3f}-{b['max_ratio']:.3f}{used})"


def _bands(bands: list[tuple], ensemble: dict | None = None) -> list[str]:
    n = (ensemble or {}).get("n_seeds", 1)
    L = ["## Aero-on / aero-off per 100 km/h band\n",
         ("Per seed, the aero-on / aero-off ratio of each speed (paired: the same irregularity "
          "with and without aero) is averaged over the band; the table gives the mean of these "
          f"per-seed band means with its {ensemble['method']} in brackets, the range over the "
          "band's speeds of the seed-mean ratio, and the seeds used (a seed with a failed run "
          "in the band is left out).\n" if n > 1 else
          "One irregularity seed: the band mean of the aero-on / aero-off ratios (no interval "
          "can be formed) and its range over the band's speeds.\n")]
    L += md_table(["band (km/h)", "a_v,max ratio (mean [CI], min-max)",
                   "girder a_max ratio (mean [CI], min-max)"],
                  [[a["band"], _ratio_cell(a), _ratio_cell(b)] for a, b in bands])
    L.append("")
    return L


def _sensitivity(sens: list[dict]) -> list[str]:
    if not sens:
        return []
    L = ["### Sensitivity of claim 3 to the aerodynamic table\n",
         f"Each variant on {sens[0].get('seeds', 1)} seed(s) (mean of the per-seed paired "
         "ratios; the 600-700 km/h column with its interval when there are two seeds or "
         "more). The variants of the table in use: its coefficients doubled; mirrored in "
         "alpha (the same values at 0, opposite slopes); the lift at zero incidence reversed "
         "with the slopes kept (a downward mean load: the magnets carry weight plus "
         "downforce, the case of Wu et al.'s static instability); the pitching moment at zero "
         "incidence reversed (nose down). The effect column reads the interval against 1.\n"]
    L += md_table(["table", "speeds (km/h)", "aero-on / aero-off a_v,max", "600-700 km/h",
                   "effect at 600-700 km/h"],
                  [[s["variant"], ", ".join(f"{v:g}" for v in s["speeds_kmh"]),
                    ", ".join("failed" if r is None or r != r else f"{r:.3f}"
                              for r in s["ratios"]),
                    _num(s["ratio_600_700"], ".4f") + (
                        f" [{_num(s['ci_600_700'][0], '.4f')}, {_num(s['ci_600_700'][1], '.4f')}]"
                        if s.get("seeds", 1) > 1 and s.get("ci_600_700") else ""),
                    table_effect(s)]
                   for s in sens])
    L.append("")
    effects = {table_effect(s) for s in sens}
    L.append("The direction of claim 3 (amplification at the top speeds) "
             + ("is the same under every variant." if effects == {"amplifies"} else
                "depends on the unknown table: " + "; ".join(
                    f"{s['variant']}: {table_effect(s)}" for s in sens) + ".") + "\n")
    n = sum(len(s.get("failed") or []) for s in sens)
    if n:
        L.append(f"{n} runs of these variants failed (listed under Failed runs); their ratios "
                 "are left out of the means.\n")
    return L


def step_warning(flag: dict | None) -> list[str]:
    """The flagged paragraph when the study's step is coarser than its figures need."""
    if not flag or not flag.get("too_coarse"):
        return []
    return [f"> **Warning: the time step is too coarse.** {flag['message']}. Verdicts whose "
            "margin is smaller than the step error of their figures are undetermined (see "
            "Step-size check).\n"]


_QTY = {"a_v_max": "a_v,max (m/s^2)", "a_mid_max_departure": "girder a_max (m/s^2)",
        "gap_min": "smallest gap (mm)", "gap_max": "largest gap (mm)"}


def _step_rows(steps: list[dict], ratios: list[dict]) -> list[list]:
    rows = []
    items = [(r, "on" if r["aero"] else "off", q) for r in steps for q in _QTY]
    items += [(r, "on / off", q) for r in ratios for q in ("a_v_max", "a_mid_max_departure")]
    for r, aero, q in items:
        c = r[q]
        scale = 1e3 if q.startswith("gap") and aero != "on / off" else 1.0
        name = _QTY[q] if aero != "on / off" else _QTY[q].split(" (")[0] + " ratio (-)"
        e = c["error"]
        rows.append([f"{r['speed_kmh']:g}", aero, name] + [fmt(c[f"dt/{d}"], ".4g", scale)
                                                           for d in (1, 2, 4)]
                    + [fmt(c["extrapolated"], ".4g", scale)] + [fmt(e[f"dt/{d}"], ".2%")
                                                                 for d in (1, 2, 4)]
                    + [fmt(c["observed_order"], ".2f") if c["extrapolated"] is not None
                       else c.get("undetermined", "-")])
    return rows


def _label(i: dict) -> str:
    """A step-check item's figure: "girder a_max (aero on)", "a_v,max aero-on / aero-off
    ratio"."""
    name = _QTY[i["quantity"]].split(" (")[0]
    return name + (" aero-on / aero-off ratio" if i["aero"] == "ratio" else f" (aero {i['aero']})")


def _step_findings(flag: dict, dt: float) -> list[str]:
    """The sentences the step-size check's numbers say (nothing fixed)."""
    tol, L = flag["tolerance"], []
    if flag["exceed"]:
        L.append(f"At dt = {dt * 1e3:g} ms these figures are off their converged values by "
                 f"more than {tol:.0%}: " + "; ".join(
                     f"{_label(i)} at {i['speed_kmh']:g} km/h {i['error']:.2%} ({i['value']:.4g} "
                     f"against {i['converged']:.4g}; about {i['needed_s'] * 1e3:.3g} ms needed)"
                     if i["asymptotic"] else
                     f"{_label(i)} at {i['speed_kmh']:g} km/h, not converging as dt^2 "
                     f"({i['value']:.4g} at dt, {i['finest']:.4g} at dt/4, observed order "
                     f"{i['order']:.2f}: the converged value is not known, a step below "
                     f"{dt / 4 * 1e3:g} ms is needed)" for i in flag["exceed"]) + ".")
    if flag["within"]:
        L.append(f"Within {tol:.0%} at dt: " + "; ".join(
            f"{_label(i)} at {i['speed_kmh']:g} km/h {i['error']:.2%} (converged "
            f"{fmt(i['converged'], '.4g')})" for i in flag["within"]) + ".")
    small = [i for i in flag.get("unconverged", []) if i["error"] <= tol]
    if small:
        L.append("Not converging as dt^2 at the steps checked, though within " f"{tol:.0%} "
                 "of each other (their step error is not known): " + "; ".join(
                     f"{_label(i)} at {i['speed_kmh']:g} km/h ({i['value']:.4g} at dt, "
                     f"{i['finest']:.4g} at dt/4)" for i in small) + ".")
    for a in flag["artifacts"]:
        L.append(f"The run at {a['speed_kmh']:g} km/h aero {a['aero']} fails at dt "
                 f"({a['status']}) but completes at {a['completes_at_s'] * 1e3:g} ms: the "
                 "failure is an artifact of the step.")
    for a in flag["always_failing"]:
        L.append(f"The run at {a['speed_kmh']:g} km/h aero {a['aero']} fails at every step "
                 f"checked ({a['status']}): its step error is not known.")
    for a in flag.get("advice") or []:
        L.append(f"Resolution rule (`solvers/resolution.py`) at {a['speed_kmh']:g} km/h: dt <= "
                 f"{a['dt_max_s'] * 1e3:.3g} ms ({a['reason']}).")
    again = any(not i["asymptotic"] for i in flag["exceed"])
    if flag["too_coarse"] and flag["dt_needed_s"] < dt / 4:
        L.append(f"The converged values are extrapolated from steps that are themselves coarser "
                 f"than needed (dt/4 = {dt / 4 * 1e3:g} ms): run the study again at the "
                 "suggested step to confirm them.")
    L.append(f"So dt = {dt * 1e3:g} ms is " + (
        f"**too coarse**: the figures need {'at most' if again else 'about'} "
        f"{flag['dt_needed_s'] * 1e3:.3g} ms (`--dt {flag['suggest_s']:g}`)"
        + ("; check again at that step, since not every figure converges at the steps "
           "checked." if again else ".") if flag["too_coarse"] else
        f"fine enough for the figures at the speeds checked (errors within {tol:.0%})."))
    return [" ".join(L) + "\n"]


def _step_size(steps: list[dict], dt: float, ratios=(), flag=None,
               choice: str | None = None) -> list[str]:
    L = ["## Step-size check\n"]
    if choice:
        L.append(f"Time step dt = {dt * 1e3:g} ms: {choice}.\n")
    L.append("Maxima and gap extremes at dt, dt/2, dt/4, aero on and off (and the aero-on / "
             "aero-off ratios); errors against the Richardson extrapolation of dt/2 and dt/4 "
             "(second order). A run that failed has no value.\n")
    L += step_warning(flag)
    L += md_table(["speed (km/h)", "aero", "quantity", "dt", "dt/2", "dt/4", "converged",
                   "error at dt", "at dt/2", "at dt/4", "observed order"],
                  _step_rows(steps, list(ratios)))
    L.append("")
    if flag:
        L += _step_findings(flag, dt)
    return L


def _failed(failed: list[dict]) -> list[str]:
    L = ["## Failed runs\n"]
    if not failed:
        return L + ["None.\n"]
    L.append("Every run that did not complete, in every part of the study; none of them is "
             "used by a figure, a ratio or a verdict (a verdict that needs one is "
             "undetermined). A contact of the sweep is re-run at dt/2 (last column).\n")
    rows = [[f["part"], f"{f['speed_kmh']:g}", f["aero"], fmt(f["dt_s"], ".4g", 1e3),
             f["status"], fmt(f.get("time_s"), ".4g"), f["reason"],
             f.get("at_half_step") or "-", "-" if f.get("seed") is None else f["seed"]]
            for f in failed]
    return L + md_table(["part", "speed (km/h)", "aero", "dt (ms)", "status", "at t (s)",
                         "reason", "at dt/2", "seed"], rows) + [""]


def _time(timings: dict) -> list[str]:
    note = (" \"Sweeps\" is every run of a design's main sweep, re-checks and sensitivity, "
            "made in one batch; \"rechecks\" and \"sensitivity\" are their evaluation."
            if "sweeps_s" in timings else "")
    note += (" The robust design ran in a second process beside the Z-N design's runs (its "
             "own time above); the study waited for it only as long as \"robust design wait\"."
             if "robust_design_wait_s" in timings else "")
    return ["## Time\n",
            ", ".join(f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in timings.items())
            + "." + note + "\n"]


def _mechanism(peaks: list[dict]) -> list[str]:
    """Fig. 7's peaks with the girder mode that dominates each and the excitation."""
    L = ["### Fig. 7's peaks and their mechanism\n",
         "Local maxima of the departure girder's a_max over speed (aero off), the girder mode "
         "that dominates the response there (the run's modal decomposition) and the moving-load "
         "excitation of that mode nearest the peak: magnet passing k v / d = f_n (d the magnet "
         "spacing) or span passing k v / L = f_n.\n"]
    if not peaks:
        return L + ["No peak on this grid.\n"]
    rows = [[f"{p['speed_kmh']:g}", f"{p['a_max']:.3g}", p["dominant_mode"] or "-",
             "-" if not p["excitation"] else
             f"{p['excitation']['kind']}: {p['excitation']['formula']} at "
             f"{p['excitation']['speed_kmh']:.0f} km/h (f_{p['excitation']['mode']} = "
             f"{p['excitation']['frequency_hz']:.1f} Hz)"] for p in peaks]
    return L + md_table(["peak speed (km/h)", "a_max (m/s^2)", "dominant mode",
                         "nearest excitation of that mode"], rows) + [""]


def _comfort(rows: list[dict], voltage_limit_V: float) -> list[str]:
    """Ride comfort and actuator demand at a few speeds."""
    if not rows:
        return []
    limit = ("no limit (`magnet.voltage_limit_V = inf`)" if voltage_limit_V == float("inf")
             else f"{voltage_limit_V:g} V")
    L = ["## Ride comfort and actuator demand\n",
         "Car-body vertical acceleration at its centre over the whole run: ISO 2631-1 W_k "
         "weighted rms (with band limiting) and the Sperling ride index Wz (1: very good, 2: "
         "good, 3: satisfactory; both depend on the record length, i.e. on the speed); the "
         f"peak coil voltage against V0 = R0 i0 and the amplifier's limit ({limit}).\n"]
    L += md_table(["speed (km/h)", "aero", "ISO 2631 a_w (m/s^2)", "Sperling Wz",
                   "peak voltage (V)", "time saturated"],
                  [[f"{r['speed_kmh']:g}", r["aero"], _num(r.get("iso2631_awz_rms_m_s2"), ".3g"),
                    _num(r.get("sperling_wz"), ".3g"), _num(r.get("voltage_peak_V"), ".4g"),
                    _num(r.get("saturated_fraction"), ".1%")] for r in rows])
    return L + [""]


def _num(x, spec: str) -> str:
    return "-" if x is None or x != x else format(x, spec)


def _recheck(r: dict) -> list[str]:
    """One re-check of the claims (more modes, a real amplifier) as a table."""
    seed = f", seed {r['seed']} only, compared with the study's seed {r['seed']}" \
        if r.get("seed") is not None else ""
    L = [f"The claims re-checked with {r['label']} (the sweep again at "
         f"{', '.join(f'{v:g}' for v in r['speeds_kmh'])} km/h, aero on and off{seed}; "
         f"`{r['folder']}/`). A verdict that changes does not survive it.\n"]
    st = {True: "yes", False: "no", None: "undetermined"}
    rows = [[x["claim"], x.get("state_base") or st[x["holds_base"]],
             x.get("state_variant") or st[x["holds_variant"]],
             "**yes**" if x["changed"] else "no", x["evidence_variant"]
             + (f" (undetermined: {x['reason_variant']})" if x.get("state_variant") ==
                "undetermined" else "")] for x in r["claims"]]
    n = len(r.get("failed") or [])
    tail = [f"{n} runs of this re-check failed (listed under Failed runs).\n"] if n else []
    return (L + md_table(["claim", f"verdict ({r['base']})", f"verdict ({r['variant']})",
                          "changed", f"evidence with {r['variant']}"], rows) + [""]
            + _figure_changes(r) + tail)


def _figure_changes(r: dict) -> list[str]:
    """How far the re-check moved the figures themselves (not only the verdicts)."""
    ch = r.get("figure_changes") or []
    if not ch:
        return []
    name = {"a_v_max": "car body a_v,max", "a_mid_max_departure": "girder a_max"}
    rows = [[name[c["quantity"]], c["aero"],
             "-" if c["largest"] is None else f"{c['largest']:+.2%} at {c['at_kmh']:g} km/h",
             "-" if c["mean"] is None else f"{c['mean']:+.2%}"] for c in ch]
    L = [f"The figures with {r['variant']} against {r['base']} (the same speeds and seed):\n"]
    L += md_table(["figure", "aero", "largest change", "mean change"], rows) + [""]
    if r.get("note"):
        L.append(f"Note: {r['note']}.\n")
    return L


def _rechecks(rechecks: list[dict]) -> list[str]:
    if not rechecks:
        return []
    L = ["## Do the verdicts survive? Modal convergence and the actuator\n"]
    for r in rechecks:
        L += _recheck(r)
    return L


def report_markdown(*, params, tuned, tuning, speeds, verdicts, bands, steps, sens, failed,
                    figures, timings, quick, dt, peaks=(), rechecks=(), comfort=(),
                    step_ratios=(), step_flag=None, step_errors=None, ensemble=None,
                    designs=(), step_choice: str | None = None) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    params : the study's parameters (grid description); ``tuned``: with the tuned gains
    tuning : the Z-N :class:`~maglev_ctrl.design.tuning.Tuning`
    speeds : the sweep's speeds, km/h
    verdicts : one dict per claim (``claim_verdicts``)
    bands : ``(a_v_max band, girder a_max band)`` pairs of ``band_ratios``
    steps : the step-size check's rows (m/s^2, m and relative errors)
    sens : the aerodynamic-table variants (speeds km/h, ratios)
    failed : every run of the study that did not complete (part, speed km/h, aero, dt s,
        status, reason, time s, ``at_half_step``)
    figures : the figure files, relative to the report
    timings : wall time of each stage, s (names ending in ``_s``)
    quick : the coarse grid was run
    dt : time step, s
    peaks : Fig. 7's peaks (:func:`~maglev_ctrl.studies.paper.fig7_peaks`)
    rechecks : the claims re-checked (:func:`~maglev_ctrl.studies.paper_rechecks.modal_check`,
        :func:`~maglev_ctrl.studies.paper_rechecks.actuator_check`)
    comfort : ride comfort and actuator rows (:func:`~maglev_ctrl.studies.paper.comfort_and_actuator`)
    step_ratios : the step-size check's aero-on / aero-off ratio rows
    step_flag : :func:`~maglev_ctrl.studies.paper_checks.step_flag` (the flagged paragraph at
        the top and the step-size paragraph)
    step_errors : unused here (the verdicts carry theirs); kept for the JSON's symmetry
    ensemble : the seeds, the interval method and what ran on fewer seeds
        (:func:`~maglev_ctrl.studies.paper._ensemble_summary`; None: one seed)
    designs : the lines of the section "Both designs side by side"
        (:func:`~maglev_ctrl.studies.paper_designs.side_by_side_markdown`; empty: one design)
    step_choice : how dt was chosen (one clause), stated in the step-size section
    """
    L = _header(params, speeds, quick, dt, ensemble)
    L += step_warning(step_flag)
    if failed:
        L.append(f"> **{len(failed)} runs failed** (listed under Failed runs); they are left "
                 "out of the figures, ratios and verdicts.\n")
    L += _controller(tuning, tuned)
    L += _claims(verdicts)
    L += _bands(bands, ensemble)
    L += _mechanism(list(peaks))
    L += _comfort(list(comfort), tuned.magnet.voltage_limit_V)
    L += _sensitivity(sens)
    L += _step_size(steps, dt, step_ratios, step_flag, step_choice)
    L += _rechecks(list(rechecks))
    L += list(designs)
    L += _failed(failed)
    closing = closing_sections([*NOT_IN_PAPER, "errata applied to the paper's equations: see "
                                "`docs/model.md` section 7"], figures)
    at = closing.index("## Figures\n") if figures else len(closing)   # the time goes before
    L += closing[:at] + _time(timings) + closing[at:]                 # the figures
    return "\n".join(L)
