"""The paper study: tune, sweep 100-700 km/h with and without aero, and check the claims.

The paper's numerical example: the Z-N-tuned vehicle crosses 12 spans (300 m) at every speed
from 100 to 700 km/h in 5 km/h steps, with the eq 14 irregularity, dt = 1 ms (here: the step
that keeps every figure within 1 %, 0.5 ms with the girder modes pre-warped), with and
without aerodynamic forces. Fig. 5 shows the rail irregularity, Fig. 6 the car-body
a_v,max vs speed (eq 15), Fig. 7 the departure girder's midspan a_max vs speed. Its claims:

1. the Z-N-tuned PI controller controls the vehicle at high speeds;
2. a_v,max grows with speed;
3. aerodynamic forces amplify a_v,max, especially above 600 km/h;
4. the girder curves with and without aero are almost identical below 600 km/h and differ
   above.

:func:`paper_study` computes everything and writes ``report.md`` with a verdict for each
claim from the computed numbers (holds / does not hold / undetermined), plus a step-size
check, the sensitivity of claim 3 to the (unknown) aerodynamic table and the claims
re-checked with one more girder mode and with a real amplifier. A run that fails
(contact, non-convergence, numerical error) is left out of every step after it and
reported (which run, why, when) in ``report.md`` and ``verdicts.json``; a verdict that
needs it, or whose margin is smaller than the step error of its figures, is undetermined.

This module owns the study (:func:`paper_study`, :class:`StudyResult`) and the numbers
the figures show; the aerodynamic-table sensitivity is
:mod:`~maglev_ctrl.studies.paper_sensitivity`'s, the re-checks
:mod:`~maglev_ctrl.studies.paper_rechecks`', and a design's sweeps run in one batch
(:func:`~maglev_ctrl.studies.sweep.run_sweeps`). The verdicts are
:mod:`~maglev_ctrl.studies.paper_verdicts`'s, the step-size check, the failed
runs and the step flag :mod:`~maglev_ctrl.studies.paper_checks`';
:mod:`~maglev_ctrl.studies.paper_report` renders them (``report.md``, Figs. 5-7 and the
aero ratio); every file is written atomically through :mod:`maglev_ctrl.files`.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import MaglevError
from ..files import atomic_folder, write_json, write_netcdf, write_text
from ..physics import irregularity as irr
from ..physics import parameters as prm
from ..physics.model import Model, require_one_gain_set
from . import paper_checks as chk
from . import paper_ensemble as ens
from .paper_checks import step_size_check
from .paper_rechecks import recheck_sweeps, rechecks
from .paper_sensitivity import sensitivity, sensitivity_sweeps
from .paper_verdicts import (BANDS, CLAIMS, _sel, band_ratios, claim_verdicts,
                             status_names)
from .prebuild import compile_ahead, study_variants

__all__ = ["paper_study", "StudyResult", "CLAIMS", "BANDS", "claim_verdicts", "band_ratios",
           "status_names", "step_size_check", "DEFAULT_SEEDS",
           "SENSITIVITY_SEEDS", "study_seeds"]

#: how much the Z-N sweep's workers lower their priority while the robust design runs beside
#: them (os.nice): the design, one process, gets a core of its own and ends when the sweep
#: does, instead of leaving a core idle while the study waits for it
BESIDE_NICE = 10

#: how much the early children (the seeds' rail tables, Fig. 5's numbers) lower their
#: priority (os.nice): needed only when the runs start and at the figures, they take what the
#: tuning leaves of the cores instead of slowing its ultimate-gain sweep
EARLY_NICE = 10

#: irregularity seeds of the main sweep by default
DEFAULT_SEEDS = 8
#: seeds of the aerodynamic-table sensitivity sweeps (the first of the study's)
SENSITIVITY_SEEDS = 3
#: speeds of the sensitivity sweeps, km/h: full grid, quick
SENSITIVITY_SPEEDS = {False: np.arange(400.0, 700.01, 50.0), True: np.array([300.0, 500.0, 700.0])}
#: the most seeds a study runs
MAX_SEEDS = 1000


def study_seeds(params: prm.Parameters, seeds) -> list[int]:
    """The study's irregularity seeds: ``seeds`` (a count N) consecutive seeds from the
    parameters' own ``irregularity.seed`` (1..N for the paper preset)."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= MAX_SEEDS:
        raise MaglevError(f"seeds = {seeds!r} is out of range: allowed an integer from 1 to "
                          f"{MAX_SEEDS}", argument="seeds")
    s0 = int(params.irregularity.seed)
    if s0 + seeds - 1 > 2**31 - 1:
        raise MaglevError(f"seeds = {seeds} from irregularity.seed = {s0} passes the largest "
                          f"seed {2**31 - 1}", argument="seeds")
    return list(range(s0, s0 + seeds))


# ---- the other computations -------------------------------------------------------------------

def start_irregularity_data(model, params: prm.Parameters):
    """Start computing Fig. 5's numbers (:func:`irregularity_data`): the profile under the
    vehicle's path and the PSDs of seeds 1-20, on the grid, in a forked child that begins at
    once (the study starts it before the tuning, beside its imports); returns the
    :class:`~maglev_ctrl.design.jobs.Running` (its ``finish()`` computes what the child did
    not)."""
    from ..design.jobs import Job, start_jobs

    ir, g = params.irregularity, params.guideway
    x0, x1, n = model.x_front_start, g.n_spans * g.span_length_m, 8001
    route = functools.partial(model.rail_irregularity_grid, x0, (x1 - x0) / (n - 1), n)
    return start_jobs([Job(tasks=[("r", lambda: route()[0])])]
                      + [Job(tasks=[(seed, functools.partial(_welch_of, ir, seed))])
                         for seed in range(1, 21)], background=True, nice=EARLY_NICE)


def _welch_of(ir, seed: int):
    """Welch PSD (rad/m, m^2/(rad/m)) of seed ``seed``'s untapered profile, 2500 m at 0.25 m."""
    from scipy.signal import welch

    dx = 0.25
    plain = prm.Irregularity(**{**ir.__dict__, "seed": seed, "taper_m": 0.0})
    r = irr.on_grid(plain, -1e9, 0.0, dx, 10_000, slope=False)[0]    # x = 0 .. 2500 m
    return welch(r, fs=2 * np.pi / dx, nperseg=4096, detrend=False)


def irregularity_data(model, params: prm.Parameters, running=None) -> dict:
    """Fig. 5's numbers: the profile under the vehicle's path (x m, r m, its rms m after the
    taper) and its PSD (m^2/(rad/m), Welch, mean of seeds 1-20) against eq 14 over the
    spectrum's band (Omega rad/m); ``running``: :func:`start_irregularity_data` of the same
    rail, if started (else computed here, shared with a forked child)."""
    ir = params.irregularity
    g = params.guideway
    x0, x1, n = model.x_front_start, g.n_spans * g.span_length_m, 8001
    x = np.linspace(x0, x1, n)
    got = (running or start_irregularity_data(model, params)).finish()
    r, om = got["r"], got[1][0]
    dens = [got[seed][1] for seed in range(1, 21)]
    band = (om >= 2 * np.pi / ir.wavelength_max_m) & (om <= 2 * np.pi / ir.wavelength_min_m)
    return dict(x=x, r=r, seed=ir.seed, rms=np.std(r[x > model.x_front_start + ir.taper_m]),
                supports=[j * g.span_length_m for j in range(g.n_spans + 1)],
                omega=om[band], psd_sampled=np.mean(dens, axis=0)[band],
                psd_eq14=irr.psd(om[band], ir))


def excitation_speeds(params: prm.Parameters, lo_kmh: float, hi_kmh: float,
                      harmonics: int = 4) -> list[dict]:
    """The speeds (km/h) at which a moving-load excitation meets a girder mode, in
    ``[lo_kmh, hi_kmh]``: magnet passing ``k v / d = f_n`` (``d``: magnet spacing) and span
    passing ``k v / L = f_n`` for k = 1 ... ``harmonics``, for the odd modes (the even ones
    have a node at midspan, where Fig. 7 measures)."""
    from ..design.over_girder import girder_modes

    d, L = params.vehicle.magnet_spacing_m, params.guideway.span_length_m
    out = []
    for n, f, _ in girder_modes(Model(params)):
        if n % 2 == 0:
            continue
        for k in range(1, harmonics + 1):
            for kind, length, formula in (("magnet passing", d, "k v/d = f_n"),
                                          ("span passing", L, "k v/L = f_n")):
                v = 3.6 * f * length / k
                if lo_kmh <= v <= hi_kmh:
                    out.append(dict(mode=n, frequency_hz=f, k=k, kind=kind, speed_kmh=v,
                                    formula=formula.replace("k", str(k), 1).replace("_n", f"_{n}")))
    return sorted(out, key=lambda e: e["speed_kmh"])


def fig7_peaks(ds: xr.Dataset, params: prm.Parameters, aero: str = "off") -> list[dict]:
    """Fig. 7's peaks (local maxima of the departure girder's a_max over speed with a
    prominence of at least 8 % of their height, ``aero`` off by default, seed mean, failed
    runs left out) with the
    mode that dominates each (the run's modal decomposition) and the excitation of that mode
    nearest the peak speed (within 10 %)."""
    da = _sel(ds, "a_mid_max_departure", aero)
    v, y = da.speed_kmh.values, da.values
    dom = (_sel(ds, "a_mid_dominant_mode", aero).values if "a_mid_dominant_mode" in ds
           else np.full(len(v), np.nan))
    from scipy.signal import find_peaks

    exc = excitation_speeds(params, 0.0, 1e4)
    out = []
    ok = np.flatnonzero(np.isfinite(y))              # failed runs are left out, not zeros
    yy = y[ok]
    peaks, _ = find_peaks(yy, prominence=0.08 * yy)    # a peak stands out by 8 % of itself
    for i in ok[peaks]:
        n = int(dom[i]) if np.isfinite(dom[i]) else None
        cand = [e for e in exc if e["mode"] == n and abs(e["speed_kmh"] / v[i] - 1) <= 0.1]
        best = min(cand, key=lambda e: abs(e["speed_kmh"] - v[i]), default=None)
        out.append(dict(speed_kmh=float(v[i]), a_max=float(y[i]), dominant_mode=n,
                        excitation=best))
    return out


def comfort_and_actuator(ds: xr.Dataset, speeds_kmh=(100.0, 300.0, 500.0, 700.0)) -> list[dict]:
    """Ride comfort (ISO 2631-1 weighted rms, Sperling Wz, at the car-body centre) and the
    actuator demand (peak coil voltage, fraction of time saturated) at ``speeds_kmh`` (the
    nearest speeds of the sweep), aero off and on, seed mean."""
    keys = ("iso2631_awz_rms_m_s2", "sperling_wz", "voltage_peak_V", "saturated_fraction")
    have = [k for k in keys if k in ds]
    rows = []
    for v in speeds_kmh:
        v = float(ds.speed_kmh.sel(speed_kmh=v, method="nearest"))
        for aero in ("off", "on"):
            rows.append(dict(speed_kmh=v, aero=aero, **{
                k: float(_sel(ds, k, aero).sel(speed_kmh=v)) for k in have}))
    return rows


def _figure_data(ds: xr.Dataset, params: prm.Parameters, sens: list[dict],
                 failed: list[dict] = (), step: tuple | None = None, fig5=None) -> dict:
    """Everything the figures draw (see :func:`~maglev_ctrl.studies.paper_report.write_figures`):
    Fig. 5's profile and PSD, the curves of Figs. 6-7 (the ensemble mean and 5-95 % band
    over the seeds, :func:`~maglev_ctrl.studies.paper_ensemble.spread`: speed km/h, m/s^2,
    seeds used), the first computed excitation speeds of the girder modes
    (:func:`excitation_speeds`), the aero-on / aero-off ratios (the same statistics of the
    per-seed paired ratios), the table variants and the speeds of the failed runs
    (``failed``: aero -> km/h; they are left out of the statistics); ``step``: (the time
    step s, the step-size check's ``errors``) the figures state, if given; ``fig5``: Fig.
    5's numbers started early (:func:`start_irregularity_data`), if so."""

    model = Model(params)
    responses = ("a_v_max", "a_mid_max_departure")
    curves = {var: {aero: ens.spread(ds[var].sel(aero=aero)) for aero in ("off", "on")}
              for var in responses}
    ratios = {var: ens.spread(ens.paired_ratio(ds, var)) for var in responses}
    return dict(irregularity=irregularity_data(model, params, fig5), curves=curves, ratios=ratios,
                excitations=[e for e in excitation_speeds(params, 100.0, 700.0)
                             if e["kind"] == "magnet passing" and e["k"] <= 3],
                variants=[(s["variant"], s["speeds_kmh"], s["ratios"]) for s in sens],
                failed={a: sorted({f["speed_kmh"] for f in failed if f["aero"] == a})
                        for a in ("off", "on")},
                **({"step": dict(dt_s=step[0], errors=step[1])} if step else {}))


# ---- the study --------------------------------------------------------------------------------

@dataclass
class StudyResult:
    """What :func:`paper_study` returns (its files are in ``out``).

    ``verdicts``: one dict per claim (:func:`claim_verdicts`: ``holds`` True / False / None,
    ``state``, ``reason``); ``timings``: wall time of each stage, s; ``failed``: the runs of
    the main sweep that did not complete; ``failures``: every failed run of the study (main
    sweep, sensitivity, step-size check, re-checks: part, speed km/h, aero, dt s, status,
    reason, time s); ``step_flag``: :func:`~maglev_ctrl.studies.paper_checks.step_flag`;
    ``warnings``: the lines the study wrote on stderr; ``seeds``: the main sweep's
    irregularity seeds; ``designs``: ``verdicts.json``'s (``zn`` and, with a second design,
    ``robust``: gains, verdicts, band ratios, responses; see
    :mod:`~maglev_ctrl.studies.paper_designs`)."""

    out: Path
    verdicts: list
    timings: dict
    failed: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    step_flag: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    seeds: list = field(default_factory=list)
    designs: dict = field(default_factory=dict)


def _warn(flag: dict) -> list[str]:
    """The study's warning when its step is too coarse, written on stderr (one line)."""
    lines = [f"maglev-ctrl: warning: {flag['message']}"] if flag["too_coarse"] else []
    for line in lines:
        print(line, file=sys.stderr)
    return lines


def _step_advice(model, speed_kmh: float) -> list[dict] | None:
    """The resolution rule of ``solvers.resolution.step_advice`` at ``speed_kmh`` (the
    study's top speed) as ``[dict(speed_kmh, dt_max_s, reason)]``; None if that module is
    not there."""
    try:
        from ..solvers.resolution import step_advice
    except ImportError:
        return None
    a = step_advice(model, speed_kmh)
    return [dict(speed_kmh=float(speed_kmh), dt_max_s=float(a.dt_max_s), reason=str(a.reason))]


def _step_checks(tuned: prm.Parameters, ds: xr.Dataset, failed: list[dict], speeds,
                 dt: float) -> dict:
    """The step-size check at ``speeds`` (km/h; a speed whose run fails at dt is replaced by
    the highest completed speed below it), the contacts of ``failed`` re-run at dt/2, the
    step errors and the step flag (:mod:`~maglev_ctrl.studies.paper_checks`)."""

    model = Model(tuned)
    steps = step_size_check(tuned, speeds, dt, model=model)
    bad = {f["speed_kmh"] for f in failed}
    extra = chk.fallback_speeds(steps, [float(v) for v in ds.speed_kmh.values if v not in bad])
    if extra:
        steps += step_size_check(tuned, extra, dt, model=model)
    ratios = chk.ratio_rows(steps)
    chk.confirm_contacts(tuned, failed, dt)
    errors = chk.step_errors(steps, ratios, {(f["speed_kmh"], f["aero"]) for f in failed})
    flag = chk.step_flag(steps, ratios, dt, _step_advice(model, float(ds.speed_kmh.max())))
    return dict(steps=steps, ratios=ratios, errors=errors, flag=flag,
                failed=[f for r in steps for f in r["failed"]])


def _tune(params: prm.Parameters, out: Path, quick: bool):
    """Z-N PI tuning at standstill: ``tuning/`` (the sheet), ``zn_report.md`` (the same sheet
    with its figures in ``tuning/``) and ``tuned_params.toml``. Returns the Tuning and the
    tuned parameters."""
    from ..design import tuning as zn_tuning
    from ..design import tuning_report

    tuning = zn_tuning.tune(params, rule="zn-pi", speed_kmh=0.0, at="approach",
                            positions=5 if quick else 9,
                            girder_speeds_kmh=(0.0, 300.0, 700.0) if quick else (0.0, 300.0, 500.0, 700.0),
                            check_speed_kmh=None if quick else 300.0)
    if not tuning.ultimate.applicable:
        raise MaglevError("Ziegler-Nichols does not apply to these parameters: "
                          + tuning.ultimate.reason)
    figures = tuning_report.write(tuning, out / "tuning")
    write_text(out / "zn_report.md", tuning_report.report_markdown(tuning, figures, "tuning/"))
    tuned = tuning.tuned_params()
    prm.save(tuned, out / "tuned_params.toml")      # its aero.table resolves from the file
    return tuning, tuned


def _first_seed_checks(tuned: prm.Parameters, ds: xr.Dataset, failed: list[dict], seed: int,
                       quick: bool, dt: float) -> dict:
    """:func:`_step_checks` on the first seed (its failed runs); the contacts of the other
    seeds are re-run at dt/2 too (with their own seed)."""
    first = [f for f in failed if f.get("seed") in (None, seed)]
    sc = _step_checks(tuned, ds.sel(seed=[seed]) if "seed" in ds.dims else ds, first,
                      [700.0] if quick else [300.0, 500.0, 700.0], dt)
    chk.confirm_contacts(tuned, [f for f in failed if f not in first], dt)
    return sc


def tabulate_seeds(params: prm.Parameters, seeds, running=None) -> None:
    """Tabulate the rail profile of each seed in this process (``physics.irregularity.
    tabulated``) before the sweeps: the worker processes forked by the study's sweeps
    inherit the tables instead of computing each seed's again (0.06-0.1 s a seed for the
    preset, on the grid), shared with a forked child (:func:`start_tables`); ``running``:
    :func:`start_tables` of the same rail and seeds, if started."""
    args, running = running or start_tables(params, seeds)
    tables = running.finish()
    for i, a in enumerate(args):
        irr.tabulated(*a, table=tables[i])


def start_tables(params: prm.Parameters, seeds) -> tuple:
    """Start tabulating the seeds' rail profiles this process does not hold yet in a forked
    child that begins at once (the study starts it before the tuning); returns ``(the
    tables' arguments, the Running)`` for :func:`tabulate_seeds`. The tables depend on the
    rail and the geometry only, not on the gains the tuning sets."""
    from ..design.jobs import Job, start_jobs

    models = [Model(params.replace(**{"irregularity.seed": int(s)})) for s in seeds]
    # a second design's seeds: the first's tables, held already
    models = [m for m in models if not irr.is_tabulated(*m.rail_table_args())]
    args = [m.rail_table_args() for m in models]
    jobs = [Job(tasks=[(i, functools.partial(irr.rail_table, *a, m.rail_irregularity_grid))])
            for i, (a, m) in enumerate(zip(args, models))]
    return args, start_jobs(jobs, background=True, nice=EARLY_NICE)


def _design_runs(p: prm.Parameters, out: Path, seed_list: list[int], *, quick: bool, dt: float,
                 workers, scheduler, progress, part: str = "sweep",
                 sensitivity_seeds: list[int] | None = None, tables=None,
                 beside: bool = False) -> dict:
    """One design's runs, in one batch (:func:`~maglev_ctrl.studies.sweep.run_sweeps`): the
    main sweep (100-700 km/h, every 5 km/h, 100 with ``quick``; aero on and off;
    ``seed_list``) into ``out/sweep_runs`` and ``out/sweep.nc``, the modal / actuator
    re-checks' (:mod:`~maglev_ctrl.studies.paper_rechecks`) and, with ``sensitivity_seeds``,
    the aerodynamic-table sensitivity's (:mod:`~maglev_ctrl.studies.paper_sensitivity`);
    then the main sweep's failed runs, the step-size check on its first seed, the re-checks
    and the sensitivity. Returns ``ds``, ``failed``, ``sc`` (:func:`_step_checks`),
    ``rechecks``, ``sens`` (None without ``sensitivity_seeds``) and ``timings`` (s:
    ``sweeps_s``, every run of the batch; the step-size check; the re-checks' and the
    sensitivity's evaluation). ``tables``: :func:`start_tables` of these seeds, if started;
    ``beside``: the robust design runs beside these runs, on a core of its own (the sweep's
    workers yield to it: it decides when the robust design's sweep can start)."""
    from .sweep import Sweep, run_sweeps

    tm, t1 = {}, time.perf_counter()
    tabulate_seeds(p, seed_list, tables)
    main = Sweep(p, np.arange(100.0, 700.01, 100.0 if quick else 5.0), ("on", "off"), seed_list,
                 out / "sweep_runs")
    checks = recheck_sweeps(p, out, quick)
    speeds = SENSITIVITY_SPEEDS[bool(quick)]
    sens = [] if sensitivity_seeds is None else sensitivity_sweeps(p, speeds, out,
                                                                   sensitivity_seeds)
    got = run_sweeps([main, *checks.values(), *sens], workers=workers, scheduler=scheduler,
                     progress=progress, nice=BESIDE_NICE if beside else 0)
    ds = got[0]
    failed = chk.sweep_failures(ds, out / "sweep_runs", part, dt)
    tm["sweeps_s"] = time.perf_counter() - t1
    write_netcdf(out / "sweep.nc", ds)
    t3 = time.perf_counter()
    sc = _first_seed_checks(p, ds, failed, seed_list[0], quick, dt)
    tm["step_size_check_s"] = time.perf_counter() - t3
    t5 = time.perf_counter()
    found = rechecks(p, ds, dict(zip(checks, got[1:1 + len(checks)])), out, dt=dt,
                     failures=failed, step_errors=sc["errors"])
    tm["rechecks_s"] = time.perf_counter() - t5
    rows = None
    if sensitivity_seeds is not None:
        t6 = time.perf_counter()
        rows = sensitivity(p, speeds, out, workers, progress, dt, sensitivity_seeds,
                           scheduler=scheduler, datasets=got[1 + len(checks):])
        tm["sensitivity_s"] = time.perf_counter() - t6
    return dict(ds=ds, failed=failed, sc=sc, rechecks=found, sens=rows, timings=tm)


def _second_design(second, tuned: prm.Parameters, out: Path, seed_list: list[int],
                   run_kw: dict, timings: dict, early=None) -> tuple[dict, xr.Dataset]:
    """The second design (:mod:`~maglev_ctrl.studies.paper_designs`): its parameters (the
    robust design, from ``early`` (:func:`~maglev_ctrl.studies.paper_designs.start_design`)
    where it ran beside the Z-N runs, else here), the same runs as the Z-N design's into
    ``out/robust``, its verdicts and files; its stage times go into ``timings``
    (``robust_...``; ``robust_design_wait_s``: how long the study waited for it). Returns
    its entry of ``designs`` and its sweep."""
    from . import paper_designs as pdz

    t = time.perf_counter()
    if early is not None:
        p2, info = early.finish()["design"]
    else:
        p2, info = pdz.design_params(second, tuned, out, run_kw["progress"])
    if second.kind == "robust":
        timings["robust_design_s"] = info["design_s"]
        timings["robust_design_wait_s"] = time.perf_counter() - t
    runs = _design_runs(p2, out / pdz.FOLDER, seed_list, **run_kw)
    timings.update({f"robust_{k}": v for k, v in runs["timings"].items()})
    exc = [e for e in excitation_speeds(p2, 100.0, 700.0)
           if e["kind"] == "magnet passing" and e["k"] <= 3]
    entry = pdz.finish_design(p2, info, runs, out / pdz.FOLDER, h0=p2.magnet.nominal_gap_m,
                              excitations=exc, step_json=_step_json(runs["sc"]))
    return entry, runs["ds"]


def _designs(tuned, ds, verdicts, entry, ds2, seed_list) -> tuple[dict, list[str]]:
    """``verdicts.json``'s ``designs`` and the report's side-by-side section (none without
    a second design)."""
    from . import paper_designs as pdz

    zn = dict(source="Ziegler-Nichols PI tuning", folder=".", gains=pdz.gains_of(tuned),
              verdicts=verdicts)
    if entry is None:
        return {"zn": zn}, []
    sbs = pdz.side_by_side(dict(zn, ds=ds), dict(entry, ds=ds2))
    lines = pdz.side_by_side_markdown(sbs, entry, seeds=seed_list,
                                      step_speeds=entry["step_speeds"], figure="fig_designs.png")
    return {"zn": {**zn, **sbs["zn"]}, "robust": {**entry, **sbs["robust"]}}, lines


def _study_step(params: prm.Parameters, dt: float | None) -> tuple:
    """The study's parameters at its step, the step (s) and how it was chosen (one clause,
    with the girder pre-warping, docs/model.md s.4): ``dt`` when given, else the step that
    keeps every figure within 1 % (:func:`~maglev_ctrl.studies.paper_checks.converged_step`)."""
    why = "given (dt)"
    if dt is None:
        dt, reason = chk.converged_step(params)
        why = f"the study's choice for {chk.STUDY_ACCURACY:.0%}: {reason}"
    params = params.replace(**{"simulation.dt_s": dt})
    return params, dt, why + ("; girder modes pre-warped to Newmark's discrete frequency "
                              "(`simulation.girder_period_match`, docs/model.md s.4)"
                              if params.simulation.girder_period_match else
                              "; plain Newmark (`simulation.girder_period_match = false`)")


def _step_json(sc: dict) -> dict:
    """verdicts.json's step-size entries."""
    return dict(step_size=sc["steps"], step_size_ratios=sc["ratios"],
                step_errors=list(sc["errors"].values()), step_flag=sc["flag"])


def _ensemble_summary(ds: xr.Dataset, seeds: list[int], sens_seeds: list[int]) -> dict:
    """verdicts.json's ``ensemble``: the seeds, the interval method, the per-band ratios
    with their intervals (:func:`band_ratios`) and what ran on fewer seeds."""
    from .paper_verdicts import statistical_criterion

    return dict(seeds=seeds, n_seeds=len(seeds), confidence=ens.CONFIDENCE,
                method=ens.METHOD if len(seeds) > 1 else ens.ONE_SEED,
                criterion=statistical_criterion(len(seeds)),
                band_ratios={v: band_ratios(ds, v) for v in ("a_v_max", "a_mid_max_departure")},
                fewer_seeds={"sensitivity": sens_seeds, "step-size check": seeds[:1],
                             "modal check": seeds[:1], "actuator check": seeds[:1],
                             "contacts re-run at dt/2": "the failed run's own seed"})


def _tune_and_run(params: prm.Parameters, out: Path, seed_list: list[int], second,
                  run_kw: dict, timings: dict, t0: float) -> tuple:
    """The tuning, the Z-N design's runs (:func:`_design_runs`, with the sensitivity) and the
    second design's (:func:`_second_design`), with what the study starts beside them in
    forked children: the steps compiled ahead, the seeds' rail tables and Fig. 5's numbers
    (at the start, beside the tuning's imports; neither depends on the gains) and the robust
    design (beside the Z-N runs). Stage times go into ``timings`` (``t0``: the study's
    start). Returns the Tuning, the tuned parameters, the Z-N runs, the second design's
    entry and sweep (None, None without one) and Fig. 5's :class:`~maglev_ctrl.design.jobs.
    Running` (to finish at the figures; cancelled here if anything fails)."""
    from . import paper_designs as pdz

    ahead, early = compile_ahead(study_variants(params, out)), None   # steps beside the tuning
    tables = start_tables(params, seed_list)
    # python-control (and with it scipy.signal) imported beside the tables' child, before
    # Fig. 5's child is forked: that one then need not import scipy.signal itself
    from ..design import tuning as _zn  # noqa: F401
    fig5 = start_irregularity_data(Model(params), params)
    try:
        tuning, tuned = _tune(params, out, run_kw["quick"])
        timings["tuning_s"] = time.perf_counter() - t0
        early = pdz.start_design(second, tuned, out)     # the robust design beside the Z-N runs
        zn = _design_runs(tuned, out, seed_list, sensitivity_seeds=seed_list[:SENSITIVITY_SEEDS],
                          tables=tables, beside=early is not None and early.child is not None,
                          **run_kw)
        timings.update(zn["timings"])
        entry, ds2 = (None, None) if second is None else _second_design(
            second, tuned, out, seed_list, run_kw, timings, early)
    except BaseException:
        fig5.cancel()
        raise
    finally:
        for child in (early, ahead, tables[1]):
            if child is not None:
                child.cancel()
    return tuning, tuned, zn, entry, ds2, fig5


def paper_study(params: prm.Parameters, out: str | Path, *, quick: bool = False,
                dt: float | None = None, workers: int | None = None,
                scheduler: str | None = None, progress: bool = True,
                seeds: int = DEFAULT_SEEDS, gains=None, design: str = "zn") -> StudyResult:
    """Run the whole paper study and write its files into ``out`` (see module docstring).

    Parameters
    ----------
    params : the vehicle, guideway and controller (the controller's Kp, Ki are tuned here)
    out : output folder: ``report.md``, ``verdicts.json``, ``sweep.nc``, the figures,
        ``zn_report.md``, ``tuned_params.toml``, ``tuning/``, ``sweep_runs/`` (resumable),
        ``sensitivity/``; with a second design ``robust/``, ``fig_designs.png``, ``robust_design/``
    quick : coarse grid (100 km/h steps), fewer sensitivity and step-size speeds
    dt : time step, s (default: the step that keeps every figure within 1 %,
        :func:`~maglev_ctrl.studies.paper_checks.converged_step`: 0.5 ms for the preset)
    workers, scheduler, progress : passed to :func:`~maglev_ctrl.studies.sweep.run_sweep`
    seeds : irregularity seeds of the main sweep (1-1000; :func:`study_seeds`: from the
        parameters' own seed). The sensitivity uses the first :data:`SENSITIVITY_SEEDS`,
        the step-size check and the re-checks the first one only
    gains : a second design: Parameters or a parameter file, its whole ``[controller]``
    design : "zn" (a second design only with ``gains``) or "robust" (the robust design is
        the second one; not with ``gains``); :mod:`~maglev_ctrl.studies.paper_designs`

    Failed runs do not stop the study: they are left out and listed (``report.md``,
    ``verdicts.json: failed_runs``). When dt is coarser than the figures need the study
    writes one ``maglev-ctrl: warning: ...`` line on stderr (also in the result's
    ``warnings``). Every argument after ``out`` is keyword-only.
    """
    from . import paper_designs as pdz
    from . import paper_report
    from .sweep import check_scheduler

    seed_list = study_seeds(params, seeds)
    require_one_gain_set(params.controller, "the paper study's Z-N tuning")
    check_scheduler(scheduler, workers)   # before any work: nothing written for a bad one
    second = pdz.second_design(gains, design, params)
    out, timings, t0 = Path(out), {}, time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    params, dt, step_choice = _study_step(params, dt)
    run_kw = dict(quick=quick, dt=dt, workers=workers, scheduler=scheduler, progress=progress)
    tuning, tuned, zn, entry, ds2, fig5 = _tune_and_run(params, out, seed_list, second, run_kw,
                                                        timings, t0)
    ds, failed, sc, rechecks, sens = (zn[k] for k in ("ds", "failed", "sc", "rechecks", "sens"))
    sens_seeds = seed_list[:SENSITIVITY_SEEDS]
    t4 = time.perf_counter()
    with atomic_folder(out) as tmp:
        figs = paper_report.write_figures(_figure_data(ds, tuned, sens, failed, (dt, sc["errors"]),
                                                       fig5), tmp, parallel=True)
        if entry is not None:
            figs += [pdz.fig_designs(ds, ds2, tmp)] + entry["figures"]
    verdicts = claim_verdicts(ds, params.magnet.nominal_gap_m, sens, failures=failed,
                              step_errors=sc["errors"])
    failures = (failed + [f for s in sens for f in s["failed"]] + sc["failed"]
                + [f for r in rechecks for f in r["failed"]] + (entry or {}).get("failures", []))
    ensemble = _ensemble_summary(ds, seed_list, sens_seeds)
    bands = list(zip(*ensemble["band_ratios"].values()))
    designs, section = _designs(tuned, ds, verdicts, entry, ds2, seed_list)
    timings["figures_report_s"] = time.perf_counter() - t4
    timings["total_s"] = time.perf_counter() - t0
    peaks = fig7_peaks(ds, tuned)
    write_text(out / "report.md", paper_report.report_markdown(
        params=params, tuned=tuned, tuning=tuning, speeds=ds.speed_kmh.values,
        verdicts=verdicts, bands=bands, steps=sc["steps"], sens=sens, failed=failures,
        figures=figs, timings=timings, quick=quick, dt=dt, peaks=peaks, rechecks=rechecks,
        comfort=comfort_and_actuator(ds), step_ratios=sc["ratios"], step_flag=sc["flag"],
        step_errors=sc["errors"], ensemble=ensemble, designs=section,
        step_choice=step_choice))
    write_json(out / "verdicts.json", dict(
        verdicts=verdicts, ensemble=ensemble, **_step_json(sc), failed_runs=failures,
        timings=timings, rechecks=rechecks, fig7_peaks=peaks, designs=designs,
        step_choice=dict(dt_s=dt, why=step_choice)))
    return StudyResult(out, verdicts, timings, failed, failures, sc["flag"], _warn(sc["flag"]),
                       seed_list, designs)
