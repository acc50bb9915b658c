"""The paper study's rendering: the text of ``report.md`` and its figures.

This module owns how the paper study looks: :func:`report_markdown` (the report's
Markdown) and :func:`write_figures` (Fig. 5 the rail irregularity, Figs. 6-7 a_v,max and
the departure girder's a_max against speed, and the aero-on / aero-off ratio). It computes
nothing: every number comes from :mod:`~maglev_ctrl.studies.paper` and is only formatted
or drawn here. Writing the files (atomically) is the caller's; figures are saved into the
folder it passes.
"""

from __future__ import annotations

from pathlib import Path

from ..physics.parameters import NOT_IN_PAPER
from ..render import closing_sections, md_table, pyplot, save_figure

__all__ = ["report_markdown", "write_figures"]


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


def _fig_vs_speed(curves: dict, excitations: list, name: str, title: str, ylabel: str,
                  folder: Path) -> str:
    """A response against speed, aero off and on, with the computed speeds at which the
    magnet-passing frequency k v / d meets a girder mode."""
    fig, ax = pyplot().subplots(figsize=(8, 4.5))
    for aero, style in (("off", "o-"), ("on", "s-")):
        speeds, values = curves[aero]
        ax.plot(speeds, values, style, ms=3, lw=1, label=f"aero {aero}")
    for j, e in enumerate(excitations):
        ax.axvline(e["speed_kmh"], color="0.6", ls=":", lw=0.8,
                   label="k v / d = f_n (magnet passing meets girder mode n)" if j == 0 else None)
        ax.annotate(f"{e['formula']}", (e["speed_kmh"], 1.0), xycoords=("data", "axes fraction"),
                    xytext=(2, -10), textcoords="offset points", fontsize=7, rotation=90,
                    va="top", color="0.4")
    ax.set_xlabel("speed v (km/h)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, folder, name)


def _fig_aero_ratio(ratios: dict, variants: list, folder: Path) -> str:
    """aero-on / aero-off of the car body and the girder, and of the table variants."""
    fig, ax = pyplot().subplots(figsize=(8, 4.5))
    for var, label in (("a_v_max", "car body a_v,max"), ("a_mid_max_departure", "girder a_max")):
        speeds, ratio = ratios[var]
        ax.plot(speeds, ratio, "o-", ms=3, lw=1, label=label)
    for variant, speeds, ratio in variants:
        ax.plot(speeds, ratio, "x--", lw=0.8, label=f"a_v,max, {variant}")
    ax.axhline(1, color="k", lw=0.5)
    ax.set_xlabel("speed v (km/h)")
    ax.set_ylabel("aero-on / aero-off (-)")
    ax.set_title("Amplification by the aerodynamic loads")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, folder, "fig_aero_ratio.png")


def write_figures(data: dict, folder: Path) -> list[str]:
    """Figs. 5-7 and the aero ratio into ``folder``; returns their file names.

    ``data`` (from :mod:`~maglev_ctrl.studies.paper`): ``irregularity`` (Fig. 5: ``x``,
    ``r`` m, ``supports`` m, ``seed``, ``rms`` m, ``omega`` rad/m, ``psd_sampled`` and
    ``psd_eq14`` m^2/(rad/m)), ``curves`` (var -> aero -> (speeds km/h, values m/s^2)),
    ``excitations``, ``ratios`` (var -> (speeds km/h, aero-on / aero-off)) and
    ``variants`` ((name, speeds km/h, a_v,max ratios) of each aerodynamic table).
    """
    names = [_fig5_irregularity(data["irregularity"], folder)]
    for var, name, title, ylabel in (
            ("a_v_max", "fig6_av_max.png", "Fig. 6: car-body a_v,max (eq 15) vs speed",
             "a_v,max (m/s^2)"),
            ("a_mid_max_departure", "fig7_a_mid_max.png",
             "Fig. 7: departure-girder midspan a_max vs speed", "a_max (m/s^2)")):
        names.append(_fig_vs_speed(data["curves"][var], data["excitations"], name, title,
                                   ylabel, folder))
    names.append(_fig_aero_ratio(data["ratios"], data["variants"], folder))
    return names


# ---- report.md ----------------------------------------------------------------------------------

def _header(params, speeds, quick: bool, dt: float) -> list[str]:
    g = params.guideway
    return ["# The paper study: aerodynamic response of the EMS maglev vehicle on flexible girders\n",
            f"{'Quick look (coarse grid)' if quick else 'Full grid'}: speeds "
            f"{float(speeds.min()):g}-{float(speeds.max()):g} km/h "
            f"({speeds.size} speeds) x aero on/off, {g.n_spans} spans "
            f"({g.n_spans * g.span_length_m:g} m), dt = {dt * 1e3:g} ms, "
            f"irregularity seed {params.irregularity.seed}.\n"]


def _controller(tuning, tuned) -> list[str]:
    c = tuned.controller
    return ["## Controller\n",
            f"Ziegler-Nichols PI on the linearised plant at standstill (see `zn_report.md`): "
            f"K_cr = {tuning.ultimate.K_cr:.4g} V m/A, T_cr = {tuning.ultimate.T_cr * 1e3:.3g} ms "
            f"-> Kp = {c.kp:.4g} V m/A, Ki = {c.ki:.4g} V m/(A s); gap feedback g_h = "
            f"{c.gap_gain:g} A/m per m, g_d = {c.gap_rate_gain:g} A s/m per m; loop delay "
            f"{c.loop_delay_s * 1e3:g} ms (Pade {c.pade_order}). The paper's own Table 3 gains "
            "do not levitate the vehicle in a consistent model (`zn_report.md`, last table).\n"]


def _claims(verdicts: list[dict]) -> list[str]:
    L = ["## The paper's claims, checked\n"]
    L += md_table(["#", "claim", "holds here?", "criterion", "evidence"],
                  [[v["claim"], v["text"], f"**{'yes' if v['holds'] else 'no'}**",
                    v["criterion"], v["evidence"]] for v in verdicts])
    L.append("")
    L += [f"Claim {v['claim']}: {v['note']}\n" for v in verdicts if v.get("note")]
    return L


def _ratio_cell(b: dict) -> str:
    return f"{b['mean_ratio']:.3f} ({b['min_ratio']:.3f}-{b['max_ratio']:.3f})"


def _bands(bands: list[tuple]) -> list[str]:
    L = ["## Aero-on / aero-off per 100 km/h band\n"]
    L += md_table(["band (km/h)", "a_v,max ratio (mean, min-max)",
                   "girder a_max ratio (mean, min-max)"],
                  [[a["band"], _ratio_cell(a), _ratio_cell(b)] for a, b in bands])
    L.append("")
    return L


def _sensitivity(sens: list[dict]) -> list[str]:
    if not sens:
        return []
    L = ["### Sensitivity of claim 3 to the aerodynamic table\n"]
    L += md_table(["table", "speeds (km/h)", "aero-on / aero-off a_v,max"],
                  [[s["variant"], ", ".join(f"{v:g}" for v in s["speeds_kmh"]),
                    ", ".join(f"{r:.3f}" for r in s["ratios"])] for s in sens])
    L.append("")
    return L


def _step_size(steps: list[dict], dt: float) -> list[str]:
    L = ["## Step-size check\n",
         "Maxima at dt, dt/2, dt/4 (aero on); error against the Richardson extrapolation "
         "of dt/2 and dt/4 (second order).\n"]
    rows = []
    for r in steps:
        for name in ("a_v_max", "a_mid_max_departure"):
            q = r[name]
            rows.append([f"{r['speed_kmh']:g}", f"{name} (m/s^2)", f"{q['dt/1']:.4g}",
                         f"{q['dt/2']:.4g}", f"{q['dt/4']:.4g}", f"{q['error']['dt/1']:.2%}",
                         f"{q['error']['dt/2']:.2%}", f"{q['error']['dt/4']:.2%}",
                         f"{q['observed_order']:.2f}"])
    L += md_table(["speed (km/h)", "quantity", "dt", "dt/2", "dt/4", "error at dt", "at dt/2",
                   "at dt/4", "observed order"], rows)
    L.append("")
    L.append(f"So at dt = {dt * 1e3:g} ms the car-body figures (Fig. 6) carry the errors in the "
             "first rows, the girder figures (Fig. 7) the larger ones in the second: girder "
             "acceleration peaks need a finer step than the paper's 1 ms (`--dt`).\n")
    return L


def _failed(failed: list[dict]) -> list[str]:
    return ["## Failed runs\n", "None.\n" if not failed else "\n".join(
        f"* {f['speed_kmh']:g} km/h, aero {f['aero']}: {f['status']}" for f in failed) + "\n"]


def _time(timings: dict) -> list[str]:
    return ["## Time\n",
            ", ".join(f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in timings.items()) + ".\n"]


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
    L = [f"The claims re-checked with {r['label']} (the sweep again at "
         f"{', '.join(f'{v:g}' for v in r['speeds_kmh'])} km/h, aero on and off; "
         f"`{r['folder']}/`). A verdict that changes does not survive it.\n"]
    rows = [[x["claim"], "yes" if x["holds_base"] else "no", "yes" if x["holds_variant"] else "no",
             "**yes**" if x["changed"] else "no", x["evidence_variant"]] for x in r["claims"]]
    return L + md_table(["claim", f"holds ({r['base']})", f"holds ({r['variant']})", "changed",
                         f"evidence with {r['variant']}"], rows) + [""]


def _rechecks(rechecks: list[dict]) -> list[str]:
    if not rechecks:
        return []
    L = ["## Do the verdicts survive? Modal convergence and the actuator\n"]
    for r in rechecks:
        L += _recheck(r)
    return L


def report_markdown(*, params, tuned, tuning, speeds, verdicts, bands, steps, sens, failed,
                    figures, timings, quick, dt, peaks=(), rechecks=(), comfort=()) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    params : the study's parameters (grid description); ``tuned``: with the tuned gains
    tuning : the Z-N :class:`~maglev_ctrl.design.tuning.Tuning`
    speeds : the sweep's speeds, km/h
    verdicts : one dict per claim (``claim_verdicts``)
    bands : ``(a_v_max band, girder a_max band)`` pairs of ``band_ratios``
    steps : the step-size check's rows (m/s^2 and relative errors)
    sens : the aerodynamic-table variants (speeds km/h, ratios)
    failed : the runs that did not complete (speed km/h, aero, status)
    figures : the figure files, relative to the report
    timings : wall time of each stage, s (names ending in ``_s``)
    quick : the coarse grid was run
    dt : time step, s
    peaks : Fig. 7's peaks (:func:`~maglev_ctrl.studies.paper.fig7_peaks`)
    rechecks : the claims re-checked (:func:`~maglev_ctrl.studies.paper.modal_check`,
        :func:`~maglev_ctrl.studies.paper.actuator_check`)
    comfort : ride comfort and actuator rows (:func:`~maglev_ctrl.studies.paper.comfort_and_actuator`)
    """
    L = _header(params, speeds, quick, dt)
    L += _controller(tuning, tuned)
    L += _claims(verdicts)
    L += _bands(bands)
    L += _mechanism(list(peaks))
    L += _comfort(list(comfort), tuned.magnet.voltage_limit_V)
    L += _sensitivity(sens)
    L += _step_size(steps, dt)
    L += _rechecks(list(rechecks))
    L += _failed(failed)
    closing = closing_sections([*NOT_IN_PAPER, "errata applied to the paper's equations: see "
                                "`docs/model.md` section 7"], figures)
    at = closing.index("## Figures\n") if figures else len(closing)   # the time goes before
    L += closing[:at] + _time(timings) + closing[at:]                 # the figures
    return "\n".join(L)
