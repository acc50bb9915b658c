"""The paper study's second design: the same study for other gains, beside the Z-N design.

``paper_study(..., gains=FILE)`` takes the whole ``[controller]`` section of a parameter file
as the second design; ``paper_study(..., design="robust")`` runs the robust design
(:func:`~maglev_ctrl.design.robust_design.robust_design`, its defaults, no nonlinear
comparison, no voltage-comfort fronts: neither changes the gains) on the study's Z-N-tuned
parameters into ``OUT/robust_design/`` and uses its gains. Either way the second design runs
the Z-N design's main sweep again (same speeds, seeds, aero on/off, dt) into ``OUT/robust/``
(``sweep_runs/``, ``sweep.nc``, Figs. 6 and 7, ``verdicts.json``), with its own step-size
check on the first seed (its step errors decide "undetermined") and its own modal and
actuator re-checks. The aerodynamic-table sensitivity runs for the Z-N design only (it is
claim 3's evidence, not one of its conditions); the second design's claim 3 says so.

This module owns which second design runs (:func:`second_design`, checked before any
work), its verdicts and files (:func:`finish_design`), and the side-by-side section of
``report.md`` (:func:`side_by_side`, :func:`side_by_side_markdown`) with ``fig_designs.png``
(:func:`fig_designs`). Units: gains as in ``[controller]`` (Kp V m/A, Ki V m/(A s), g_h A/m
per m, g_d A s/m per m), accelerations m/s^2, gaps m (mm in the report), voltages V.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import MaglevError
from ..files import atomic_folder, write_json
from ..physics import parameters as prm
from ..render import fmt, md_table, pyplot, save_figure
from . import paper_ensemble as ens
from .paper_verdicts import _sel, band_ratios, claim_verdicts

__all__ = ["DESIGNS", "SecondDesign", "second_design", "design_params", "finish_design",
           "side_by_side", "side_by_side_markdown", "fig_designs", "gains_of", "COMPARE_SPEEDS"]

#: the values of ``paper_study(design=...)``
DESIGNS = ("zn", "robust")
#: the speeds of the side-by-side response table, km/h
COMPARE_SPEEDS = (100.0, 300.0, 500.0, 700.0)
#: the second design's folder in the study's output
FOLDER = "robust"
#: the gains shown for each design: [controller] field -> (label, unit)
GAINS = {"kp": ("Kp", "V m/A"), "ki": ("Ki", "V m/(A s)"), "kd": ("Kd", "V m s/A"),
         "gap_gain": ("g_h", "A/m per m"), "gap_rate_gain": ("g_d", "A s/m per m")}
NO_SENSITIVITY = ("For this design the aerodynamic-table sensitivity was not run (it is "
                  "claim 3's evidence, not a condition): its verdict rests on its own main "
                  "sweep with the table in use; the table variants are the Z-N design's.")


@dataclass
class SecondDesign:
    """What the second design is: ``kind`` "file" (``params``: the file's parameters, whose
    ``[controller]`` is used; ``path``) or "robust" (designed during the study)."""

    kind: str
    params: prm.Parameters | None = None
    path: str | None = None

    @property
    def label(self) -> str:
        return (f"the [controller] section of `{self.path}`" if self.path else
                "the [controller] section of the given parameters") if self.kind == "file" \
            else "the robust design (`maglev-ctrl design`'s defaults, `robust_design/`)"


def second_design(gains=None, design: str = "zn",
                  zn_params: prm.Parameters | None = None) -> SecondDesign | None:
    """The study's second design from ``paper_study``'s ``gains`` (None, a
    :class:`~maglev_ctrl.physics.parameters.Parameters` or a parameter file's path) and
    ``design`` ("zn": none unless ``gains``; "robust"), checked before any work: both
    together, an unknown design, a file that does not load, and (robust) reference gap gains
    that are not > 0 in ``zn_params`` are MaglevErrors (one line, ``argument`` gains / design).
    None: the Z-N design only."""
    if not isinstance(design, str) or design not in DESIGNS:
        raise MaglevError(f"design = {design!r} is not a design: choose one of "
                          f"{', '.join(DESIGNS)}", argument="design")
    if gains is not None and design == "robust":
        raise MaglevError("gains and design = 'robust' both name the second design: give one "
                          "of them", argument="gains")
    if design == "robust":
        c = (zn_params or prm.paper()).controller
        if min(c.gap_gain, c.gap_rate_gain) <= 0:
            raise MaglevError(f"design = 'robust' needs controller.gap_gain and gap_rate_gain "
                              f"> 0 (the robust design works on their logarithms), got "
                              f"{c.gap_gain:g} and {c.gap_rate_gain:g}", argument="design")
        return SecondDesign("robust")
    if gains is None:
        return None
    if isinstance(gains, prm.Parameters):
        return SecondDesign("file", gains)
    if isinstance(gains, (str, Path)) and str(gains).strip():
        return SecondDesign("file", prm.load(gains), str(gains))
    raise MaglevError(f"gains = {gains!r}: give a Parameters or the path of a parameter file",
                      argument="gains")


def gains_of(p: prm.Parameters) -> dict:
    """The controller's gains (keys of :data:`GAINS`, SI units of ``[controller]``)."""
    return {k: float(getattr(p.controller, k)) for k in GAINS}


def start_design(second: SecondDesign | None, tuned: prm.Parameters, out: Path):
    """The robust design (:func:`design_params`) started in a forked child, to run beside the
    Z-N design's sweep (its progress messages off; the same numbers): a
    :class:`~maglev_ctrl.design.jobs.Running` whose ``finish()["design"]`` is
    ``design_params``' value, or None for no robust design (a design file needs no work)."""
    if second is None or second.kind != "robust":
        return None
    from ..design.jobs import Job, start_jobs

    task = functools.partial(design_params, second, tuned, out, False)
    return start_jobs([Job(tasks=[("design", task)])], background=True)


def design_params(second: SecondDesign, tuned: prm.Parameters, out: Path,
                  progress: bool = True) -> tuple[prm.Parameters, dict]:
    """The second design's parameters: ``tuned`` (the Z-N design's) with the file's whole
    ``[controller]`` section, or with the robust design's gains (its files in
    ``out/robust_design/``, ``designed_params.toml`` among them). Returns them and the
    design's description for ``verdicts.json`` (source, gains, and for the robust design
    its feasibility, binding constraints and time, s)."""
    if second.kind == "file":
        p = tuned.replace(controller=second.params.controller)
        c, label, extra = p.controller, second.label, {}
        if c.schedule_speeds_kmh:          # each run takes its speed's band (Model.run_inputs)
            extra = dict(schedule={k: list(getattr(c, f"schedule_{k}")) for k in
                                   ("speeds_kmh", "kp", "ki", "gap_gain", "gap_rate_gain")})
            label += (" with a gain schedule switching at " + ", ".join(
                f"{v:g}" for v in c.schedule_speeds_kmh) + " km/h (every run uses its speed's "
                "band; the gains shown are the file's scalar fields)")
        return p, dict(source="file", path=second.path, label=label, gains=gains_of(p), **extra)
    from ..design.robust_design import robust_design
    from ..design.robust_report import write as write_design

    def step(msg):
        if progress:
            print(f"robust design: {msg}", file=sys.stderr, flush=True)

    d = robust_design(tuned, front=False, progress=step)
    folder = out / "robust_design"
    write_design(d, folder)
    p = d.designed_params()
    prm.save(p, folder / "designed_params.toml")
    return p, dict(source="robust design", folder="robust_design", label=second.label,
                   gains=gains_of(p), feasible=d.feasible,
                   binding=[c["name"] for c in d.binding()],
                   design_s=float(d.timings.get("total_s", float("nan"))))


def _relabel(failures: list[dict]) -> list[dict]:
    """The second design's failed runs, their part prefixed with "robust design: "."""
    for f in failures:
        if not str(f.get("part", "")).startswith("robust design: "):
            f["part"] = f"robust design: {f.get('part', 'sweep')}"
    return failures


def _figures(ds: xr.Dataset, excitations: list, failed: list[dict], folder: Path) -> list[str]:
    """Figs. 6 and 7 of the second design into ``folder`` (the Z-N figures' functions)."""
    from .paper_report import _fig_vs_speed

    bad = {a: sorted({f["speed_kmh"] for f in failed if f.get("aero") == a})
           for a in ("off", "on")}
    names = []
    for var, name, title, ylabel in (
            ("a_v_max", "fig6_av_max.png", "Fig. 6 (second design): car-body a_v,max vs speed",
             "a_v,max (m/s^2)"),
            ("a_mid_max_departure", "fig7_a_mid_max.png",
             "Fig. 7 (second design): departure-girder midspan a_max vs speed",
             "a_max (m/s^2)")):
        curves = {aero: ens.spread(ds[var].sel(aero=aero)) for aero in ("off", "on")}
        names.append(_fig_vs_speed(curves, excitations, name, title, ylabel, folder, bad))
    return names


def finish_design(p: prm.Parameters, info: dict, runs: dict, out: Path, *, h0: float,
                  excitations: list, step_json: dict) -> dict:
    """The second design's verdicts (its own failed runs and step errors; claim 3 noted as
    without the sensitivity), Figs. 6-7 and ``verdicts.json`` in ``out`` (its folder).
    ``runs``: what the study's per-design runs returned (``ds``, ``failed``, ``sc``,
    ``rechecks``, ``timings``); ``step_json``: its step-size entries. Returns the design's
    entry of the study's ``designs`` (``info`` with ``verdicts``, ``folder``, ``failures``,
    ``band_ratios``, ``step_flag``, ``rechecks``, ``timings``)."""
    ds, sc = runs["ds"], runs["sc"]
    failed = _relabel(runs["failed"])
    verdicts = claim_verdicts(ds, h0, None, failures=failed, step_errors=sc["errors"])
    for v in verdicts:
        if v["claim"] == 3:
            v["note"] = NO_SENSITIVITY
    failures = failed + _relabel(list(sc["failed"])) + _relabel(
        [f for r in runs["rechecks"] for f in r["failed"]])
    with atomic_folder(out) as tmp:
        figs = _figures(ds, excitations, failed, tmp)
    bands = {v: band_ratios(ds, v) for v in ("a_v_max", "a_mid_max_departure")}
    entry = dict(info, folder=FOLDER, verdicts=verdicts, failures=failures, band_ratios=bands,
                 step_flag=sc["flag"], rechecks=runs["rechecks"], timings=runs["timings"],
                 figures=[f"{FOLDER}/{f}" for f in figs],
                 step_speeds=sorted({float(r["speed_kmh"]) for r in sc["steps"]}))
    write_json(out / "verdicts.json", dict(
        design=info, verdicts=verdicts, band_ratios=bands, **step_json, failed_runs=failures,
        rechecks=runs["rechecks"], timings=runs["timings"],
        responses=responses(ds)))
    prm.save(p, out / "design_params.toml")
    return entry


# ---- side by side ------------------------------------------------------------------------------

_RESPONSES = (("a_v_max", "a_v,max (m/s^2)", 1.0),
              ("a_mid_max_departure", "girder a_max (m/s^2)", 1.0), ("gap_min", "gap min (mm)", 1e3), ("gap_max", "gap max (mm)", 1e3),
              ("iso2631_awz_rms_m_s2", "ISO 2631 a_w (m/s^2)", 1.0),
              ("voltage_peak_V", "peak voltage (V)", 1.0))


def responses(ds: xr.Dataset, speeds_kmh=COMPARE_SPEEDS) -> list[dict]:
    """The ensemble means (over the seeds, failed runs left out) of a_v,max and girder a_max
    (m/s^2), the gap extremes (m), the ISO 2631-1 weighted rms (m/s^2) and the peak coil
    voltage (V) at ``speeds_kmh`` (the nearest speeds of the sweep), aero off and on; NaN
    for a response the dataset does not carry."""
    rows = []
    for v in speeds_kmh:
        v = float(ds.speed_kmh.sel(speed_kmh=v, method="nearest"))
        for aero in ("off", "on"):
            rows.append(dict(speed_kmh=v, aero=aero, **{
                k: float(_sel(ds, k, aero).sel(speed_kmh=v)) if k in ds else float("nan")
                for k, _, _ in _RESPONSES}))
    return rows


def side_by_side(zn: dict, second: dict) -> dict:
    """The numbers of the side-by-side section: per design (``zn``, ``second``: dicts with
    ``ds``, ``verdicts``, ``gains``) its gains, verdicts, band ratios and
    :func:`responses`."""
    out = {}
    for key, d in (("zn", zn), ("robust", second)):
        out[key] = dict(gains=d["gains"], verdicts=d["verdicts"],
                        band_ratios={v: band_ratios(d["ds"], v)
                                     for v in ("a_v_max", "a_mid_max_departure")},
                        responses=responses(d["ds"]))
    return out


_STATE = {"holds": "**holds**", "does not hold": "**does not hold**",
          "undetermined": "**undetermined**"}


def _verdict_cell(v: dict) -> str:
    state = v.get("state") or ("holds" if v["holds"] else "does not hold")
    m = v.get("margin")
    margin = "" if m is None or m == float("inf") else f" (margin {fmt(m, '.2%')})"
    return f"{_STATE.get(state, state)}{margin}: {v['evidence']}"


def _band_cell(b: dict | None) -> str:
    if b is None:
        return "-"
    ci = f" [{b['ci_lo']:.4f}, {b['ci_hi']:.4f}]" if b.get("seeds", 1) > 1 else ""
    return f"{b['mean_ratio']:.4f}{ci}"


def _bands_table(sbs: dict) -> list[str]:
    rows = []
    names = [b["band"] for b in sbs["zn"]["band_ratios"]["a_v_max"]]
    for band in names:
        cells = [band]
        for var in ("a_v_max", "a_mid_max_departure"):
            for key in ("zn", "robust"):
                cells.append(_band_cell(next((b for b in sbs[key]["band_ratios"][var]
                                              if b["band"] == band), None)))
        rows.append(cells)
    return md_table(["band (km/h)", "a_v,max ratio Z-N", "a_v,max ratio second",
                     "girder a_max ratio Z-N", "girder a_max ratio second"], rows)


def _responses_table(sbs: dict) -> list[str]:
    rows = []
    for i, r in enumerate(sbs["zn"]["responses"]):
        for key, name in (("zn", "Z-N"), ("robust", "second")):
            x = sbs[key]["responses"][i]
            rows.append([f"{x['speed_kmh']:g}", x["aero"], name]
                        + [fmt(x[k], ".4g", s) for k, _, s in _RESPONSES])
    return md_table(["speed (km/h)", "aero", "design"] + [h for _, h, _ in _RESPONSES], rows)


def _gains_table(sbs: dict, labels: dict) -> list[str]:
    return md_table(["design"] + [f"{n} ({u})" for n, u in GAINS.values()] + ["from"],
                    [[name] + [f"{sbs[key]['gains'][k]:.5g}" for k in GAINS] + [labels[key]]
                     for key, name in (("zn", "Z-N"), ("robust", "second"))])


def _runs_text(entry: dict, seeds: list[int], step_speeds: list[float]) -> str:
    checks = ", ".join(f"`{FOLDER}/{r['folder']}/`" for r in entry["rechecks"])
    which = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
    return (f"The second design ran the Z-N design's main sweep again (the same speeds, "
            f"{which}, aero on and off, dt) into `{FOLDER}/` (`sweep_runs/`, "
            f"`sweep.nc`, `fig6_av_max.png`, `fig7_a_mid_max.png`, `verdicts.json`); its own "
            f"step-size check on seed {seeds[0]} at "
            f"{', '.join(f'{v:g}' for v in step_speeds)} km/h (its step errors decide "
            f"\"undetermined\"); its own re-checks ({checks or 'none'}). Not re-run for it: "
            "the aerodynamic-table sensitivity (claim 3's evidence, not a condition: the "
            "second design's claim 3 rests on its own main sweep) and the tuning sheet.")


def _recheck_lines(entry: dict) -> list[str]:
    out = []
    for r in entry["rechecks"]:
        changed = [x["claim"] for x in r["claims"] if x["changed"]]
        out.append(f"Second design re-checked with {r['label']}: " + (
            "no verdict changes." if not changed else
            "the verdict of claim" + ("s " if len(changed) > 1 else " ")
            + ", ".join(map(str, changed)) + " changes (it does not survive it)."))
    return out


def side_by_side_markdown(sbs: dict, entry: dict, *, seeds: list[int],
                          step_speeds: list[float], figure: str | None) -> list[str]:
    """The lines of ``report.md``'s section "Both designs side by side" (``sbs``:
    :func:`side_by_side`; ``entry``: :func:`finish_design`'s; ``figure``: fig_designs.png)."""
    labels = {"zn": "Ziegler-Nichols PI (this study's tuning)", "robust": entry["label"]}
    L = ["## Both designs side by side\n",
         f"The Z-N design (the paper's method, everything above) and a second design, "
         f"{entry['label']}.\n", *_gains_table(sbs, labels), "",
         _runs_text(entry, seeds, step_speeds) + "\n"]
    if entry.get("source") == "robust design":
        L.append("Robust design: " + ("every constraint met" if entry.get("feasible") else
                                      "constraints NOT met: " + ", ".join(entry["binding"]))
                 + " (`robust_design/design_report.md`).\n")
    L.append("### The claims\n")
    rv = {v["claim"]: v for v in sbs["robust"]["verdicts"]}
    L += md_table(["#", "claim", "Z-N design", "second design"],
                  [[v["claim"], v["text"], _verdict_cell(v),
                    _verdict_cell(rv[v["claim"]]) if v["claim"] in rv else "-"]
                   for v in sbs["zn"]["verdicts"]])
    L += ["", f"Claim 3 (second design): {NO_SENSITIVITY}\n",
          "### Aero-on / aero-off per 100 km/h band\n",
          "Mean of the per-seed band means of the paired ratios, with its interval when there "
          "are two seeds or more.\n", *_bands_table(sbs), "",
          "### Responses at " + ", ".join(f"{v:g}" for v in COMPARE_SPEEDS) + " km/h\n",
          "Ensemble means over the seeds (failed runs left out): the car body's a_v,max (eq "
          "15), the departure girder's midspan a_max, the smallest and largest gap of any "
          "magnet, the ISO 2631-1 W_k weighted rms at the car-body centre and the peak coil "
          "voltage.\n", *_responses_table(sbs), ""]
    L += [ln + "\n" for ln in _recheck_lines(entry)]
    flag = entry.get("step_flag") or {}
    if flag.get("too_coarse"):
        L.append(f"> **Second design: the time step is too coarse.** {flag['message']}.\n")
    n = len(entry["failures"])
    if n:
        L.append(f"{n} runs of the second design failed (listed under Failed runs, part "
                 "\"robust design: ...\").\n")
    if figure:
        L.append(f"Figs. 6 and 7 of both designs, aero off and on: `{figure}` (under Figures; "
                 f"each design's own with its 5-95 % bands: `fig6_av_max.png`, "
                 f"`{FOLDER}/fig6_av_max.png`, ...).\n")
    return L


def fig_designs(zn_ds: xr.Dataset, second_ds: xr.Dataset, folder: Path) -> str:
    """``fig_designs.png``: Fig. 6 (a_v,max) and Fig. 7 (girder a_max) ensemble means of both
    designs, aero off and on, against speed."""
    fig, axes = pyplot().subplots(2, 1, figsize=(8, 8), sharex=True)
    for ax, var, title, ylabel in (
            (axes[0], "a_v_max", "Fig. 6: car-body a_v,max (eq 15)", "a_v,max (m/s^2)"),
            (axes[1], "a_mid_max_departure", "Fig. 7: departure-girder midspan a_max",
             "a_max (m/s^2)")):
        for ds, name, color in ((zn_ds, "Z-N", "C0"), (second_ds, "second design", "C3")):
            for aero, style in (("off", "o-"), ("on", "s--")):
                c = ens.spread(ds[var].sel(aero=aero))
                n = int(np.max(c["n"], initial=0))
                ax.plot(c["speeds"], c["mean"], style, color=color, ms=3, lw=1,
                        label=f"{name}, aero {aero}"
                              + (f" (mean of {n} seeds)" if n > 1 else " (one seed)"))
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    axes[1].set_xlabel("speed v (km/h)")
    fig.tight_layout()
    return save_figure(fig, folder, "fig_designs.png")
