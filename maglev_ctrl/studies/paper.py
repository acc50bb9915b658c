"""The paper study: tune, sweep 100-700 km/h with and without aero, and check the claims.

The paper's numerical example: the Z-N-tuned vehicle crosses 12 spans (300 m) at every speed
from 100 to 700 km/h in 5 km/h steps, with the eq 14 irregularity, dt = 1 ms, with and
without aerodynamic forces. Fig. 5 shows the rail irregularity, Fig. 6 the car-body
a_v,max vs speed (eq 15), Fig. 7 the departure girder's midspan a_max vs speed. Its claims:

1. the Z-N-tuned PI controller controls the vehicle at high speeds;
2. a_v,max grows with speed;
3. aerodynamic forces amplify a_v,max, especially above 600 km/h;
4. the girder curves with and without aero are almost identical below 600 km/h and differ
   above.

:func:`paper_study` computes everything and writes ``report.md`` with a verdict for each
claim from the computed numbers, plus a step-size check and the sensitivity of claim 3 to
the (unknown) aerodynamic table.

This module owns the computation: the study (:func:`paper_study`, :class:`StudyResult`),
the verdicts (:func:`claim_verdicts`, :func:`band_ratios`), the step-size check
(:func:`step_size_check`), the aerodynamic-table sensitivity, and the numbers the figures
show. :mod:`~maglev_ctrl.studies.paper_report` renders them (``report.md``, Figs. 5-7 and
the aero ratio); every file is written atomically through :mod:`maglev_ctrl.files`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import MaglevError
from ..files import atomic_folder, write_json, write_netcdf, write_text
from ..physics import irregularity as irr
from ..physics import parameters as prm

__all__ = ["paper_study", "StudyResult", "CLAIMS", "claim_verdicts", "band_ratios",
           "status_names", "step_size_check", "flipped_table"]

CLAIMS = {
    1: "The Z-N-tuned PI controller keeps the vehicle levitated at every speed (100-700 km/h).",
    2: "The car-body a_v,max grows with speed.",
    3: "Aerodynamic forces amplify a_v,max, especially above 600 km/h.",
    4: "The departure girder's a_max with and without aero are almost identical below "
       "600 km/h and differ above.",
}

#: the 100 km/h speed bands of the aero-on / aero-off ratios, km/h ([lo, hi))
BANDS = [(100, 200), (200, 300), (300, 400), (400, 500), (500, 600), (600, 700.01)]


# ---- the sweep's numbers ------------------------------------------------------------------------

def _sel(ds: xr.Dataset, var: str, aero: str) -> xr.DataArray:
    """``var`` of the aero-on or aero-off runs against speed (mean over the seeds)."""
    da = ds[var].sel(aero=aero)
    if "seed" in da.dims:
        da = da.mean("seed")
    return da


def _aero_ratio(ds: xr.Dataset, var: str) -> xr.DataArray:
    """aero-on / aero-off ratio of ``var`` against speed (-)."""
    return _sel(ds, var, "on") / _sel(ds, var, "off")


def band_ratios(ds: xr.Dataset, var: str) -> list[dict]:
    """Mean aero-on / aero-off ratio of ``var`` per 100 km/h band.

    Returns one dict per band that has finite ratios: ``band`` ("100-200", km/h),
    ``mean_ratio``, ``min_ratio``, ``max_ratio`` (-) and ``n`` (speeds in the band)."""
    ratio = _aero_ratio(ds, var)
    out = []
    for lo, hi in BANDS:
        r = ratio.where((ratio.speed_kmh >= lo) & (ratio.speed_kmh < hi), drop=True)
        r = r[np.isfinite(r.values)]
        if r.size:
            out.append(dict(band=f"{lo}-{int(hi)}", mean_ratio=float(r.mean()),
                            min_ratio=float(r.min()), max_ratio=float(r.max()), n=int(r.size)))
    return out


def _is_top_band(b: dict) -> bool:
    """The 600-700 km/h band (where the paper's claims 3 and 4 look)."""
    return b["band"].startswith("600")


def _spearman(x, y) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = np.asarray(x)[ok], np.asarray(y)[ok]
    if len(x) < 3:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def status_names(ds: xr.Dataset) -> np.ndarray:
    """The sweep's run statuses as names ("ok", "ContactError", ...), same shape."""
    st = ds["status"]
    if st.dtype.kind in "iu":
        names = np.array(str(st.attrs["flag_meanings"]).split())
        codes = list(np.asarray(st.attrs["flag_values"]).ravel())
        return np.vectorize(lambda c: names[codes.index(c)])(st.values)
    return st.values.astype(str)


def _failed_runs(ds: xr.Dataset) -> list[dict]:
    """The runs that did not complete: speed (km/h), aero, status name."""
    names = xr.DataArray(status_names(ds), dims=ds["status"].dims, coords=ds["status"].coords)
    failed = []
    for v in ds.speed_kmh.values:
        for a in ds.aero.values:
            for s in np.atleast_1d(names.sel(speed_kmh=v, aero=a).values):
                if s != "ok":
                    failed.append(dict(speed_kmh=float(v), aero=str(a), status=str(s)))
    return failed


# ---- the verdicts -----------------------------------------------------------------------------

def _claim_1(ds: xr.Dataset, h0: float) -> dict:
    n_fail = int(np.sum(status_names(ds) != "ok"))
    gmin, gmax = float(np.nanmin(ds.gap_min.values)), float(np.nanmax(ds.gap_max.values))
    ok1 = n_fail == 0 and gmin > 0.5 * h0 and gmax < 1.5 * h0
    return dict(claim=1, text=CLAIMS[1], holds=bool(ok1),
                criterion="every run completes and every gap stays in [0.5 h0, 1.5 h0]",
                evidence=(
        f"{ds.status.size - n_fail} of {ds.status.size} runs completed; gaps "
        f"{gmin * 1e3:.2f}-{gmax * 1e3:.2f} mm against h0 = {h0 * 1e3:g} mm"
        + (f"; {n_fail} runs failed" if n_fail else "")))


def _claim_2(ds: xr.Dataset) -> dict:
    ev2, holds2 = [], True
    for aero in ("off", "on"):
        a = _sel(ds, "a_v_max", aero)
        rho = _spearman(a.speed_kmh.values, a.values)
        lo = float(a.sel(speed_kmh=a.speed_kmh.min()))
        hi = float(a.sel(speed_kmh=a.speed_kmh.max()))
        holds2 &= rho > 0.9 and hi > lo
        ev2.append(f"aero {aero}: {lo:.3g} m/s^2 at {float(a.speed_kmh.min()):g} km/h to {hi:.3g} "
                   f"m/s^2 at {float(a.speed_kmh.max()):g} km/h (x{hi / lo:.2f}), Spearman rank "
                   f"correlation with speed {rho:.3f}")
    return dict(claim=2, text=CLAIMS[2], holds=bool(holds2),
                criterion="Spearman rank correlation of a_v,max with speed > 0.9 and "
                          "a_v,max(700) > a_v,max(100), aero on and off",
                evidence="; ".join(ev2))


def _claim_3(ds: xr.Dataset, sensitivity: list[dict] | None) -> dict:
    br = band_ratios(ds, "a_v_max")
    above = [b for b in br if _is_top_band(b)]
    below = [b for b in br if not _is_top_band(b)]
    amp_above = bool(above) and above[0]["mean_ratio"] > 1.0
    more_above = bool(above and below) and above[0]["mean_ratio"] > max(b["mean_ratio"] for b in below)
    holds3 = amp_above and more_above and all(b["mean_ratio"] >= 1.0 for b in br)
    ev3 = "aero-on / aero-off a_v,max per band: " + ", ".join(
        f"{b['band']} km/h {b['mean_ratio']:.3f}" for b in br)
    if sensitivity:
        ev3 += ". Sensitivity to the aerodynamic table (ratio at the top speed band): " + "; ".join(
            f"{s['variant']}: {s['ratio_600_700']:.3f}" for s in sensitivity)
    return dict(claim=3, text=CLAIMS[3], holds=bool(holds3), evidence=ev3,
                criterion="aero-on / aero-off a_v,max >= 1 in every 100 km/h band, > 1 "
                          "and largest in 600-700 km/h",
                note="The paper's coefficient table (its Fig. 3) is not available; the "
                     "verdict is for the shipped illustrative table and the variants shown.")


def _claim_4(ds: xr.Dataset) -> dict:
    bm = band_ratios(ds, "a_mid_max_departure")
    dev_below = max((abs(b["mean_ratio"] - 1) for b in bm if not _is_top_band(b)), default=0)
    dev_above = max((abs(b["mean_ratio"] - 1) for b in bm if _is_top_band(b)), default=0)
    holds4 = dev_below < 0.05 and dev_above > 2 * dev_below
    return dict(claim=4, text=CLAIMS[4], holds=bool(holds4),
                criterion="band-mean aero-on / aero-off girder a_max within 5 % of 1 below "
                          "600 km/h, and deviating at least twice as much above",
                evidence=(
        "aero-on / aero-off departure a_max per band: " + ", ".join(
            f"{b['band']} km/h {b['mean_ratio']:.3f}" for b in bm)
        + f"; largest deviation below 600 km/h {dev_below:.1%}, above {dev_above:.1%}"))


def claim_verdicts(ds: xr.Dataset, h0: float, sensitivity: list[dict] | None = None) -> list[dict]:
    """A verdict for each claim from the sweep dataset (see module docstring).

    Parameters
    ----------
    ds : the sweep's Dataset (dims speed_kmh, aero and optionally seed)
    h0 : nominal gap, m (claim 1's bounds are 0.5 h0 and 1.5 h0)
    sensitivity : the aerodynamic-table variants (quoted in claim 3's evidence)

    Returns one dict per claim: ``claim``, ``text``, ``holds``, ``criterion``, ``evidence``
    (and ``note`` for claim 3).
    """
    return [_claim_1(ds, h0), _claim_2(ds), _claim_3(ds, sensitivity), _claim_4(ds)]


# ---- the other computations -------------------------------------------------------------------

def flipped_table(table_path: str, out_csv: Path) -> Path:
    """The same coefficients mirrored in alpha (C(alpha) -> C(-alpha)): equal values at 0,
    opposite slopes dC/dalpha. Written (atomically) as a CSV the model can read."""
    from ..physics.aero import load_table

    t = load_table(table_path)
    a = -t.alpha_deg[::-1]
    lines = ["# maglev_ctrl study variant: the table mirrored in alpha (opposite slopes)",
             f"# source: {t.source}", "alpha_deg,C_y,C_M"]
    lines += [f"{float(x)!r},{float(y)!r},{float(z)!r}" for x, y, z in zip(a, t.c_y[::-1], t.c_m[::-1])]
    write_text(out_csv, "\n".join(lines) + "\n")
    return out_csv


def step_size_check(params: prm.Parameters, speeds, dt: float) -> list[dict]:
    """a_v,max and departure a_max (m/s^2) at dt, dt/2, dt/4 (dt in s, aero on); errors
    against dt/4 extrapolated (Richardson, second order) at each speed (km/h)."""
    from ..physics.model import Model
    from ..solvers.simulate import simulate

    model = Model(params)
    rows = []
    for v in speeds:
        vals = {}
        for div in (1, 2, 4):
            s = simulate(model, v, aero=True, dt=dt / div).summary
            vals[div] = (s.a_v_max, s.a_mid_max_departure)
        row = dict(speed_kmh=float(v), aero=True)
        for j, name in enumerate(("a_v_max", "a_mid_max_departure")):
            f1, f2, f4 = (vals[d][j] for d in (1, 2, 4))
            ref = f4 + (f4 - f2) / 3.0            # Richardson, p = 2
            row[name] = {f"dt/{d}": vals[d][j] for d in (1, 2, 4)}
            row[name]["extrapolated"] = ref
            row[name]["error"] = {f"dt/{d}": abs(vals[d][j] / ref - 1) for d in (1, 2, 4)}
            e1, e2 = abs(f1 - ref), abs(f2 - ref)
            row[name]["observed_order"] = math.log2(e1 / e2) if e1 > 0 and e2 > 0 else float("nan")
        rows.append(row)
    return rows


def _sensitivity(params: prm.Parameters, speeds, out: Path, workers, progress) -> list[dict]:
    """Claim 3 under other aerodynamic tables: twice the coefficients, and the table
    mirrored in alpha (opposite slopes). One dict per variant: its name, speeds (km/h), the
    aero-on / aero-off a_v,max ratios and their mean at >= 600 km/h."""
    from .sweep import run_sweep

    flipped = flipped_table(params.aero.table, out / "aero_table_mirrored.csv")
    variants = [("coefficients x2", params.replace(**{"aero.scale": 2.0 * params.aero.scale})),
                ("mirrored table (opposite dC/dalpha)", params.replace(**{"aero.table": str(flipped)}))]
    rows = []
    for name, p in variants:
        folder = out / "sensitivity" / name.split()[0].replace("(", "")
        ds = run_sweep(p, speeds, aero=("on", "off"), out=folder, workers=workers, progress=progress)
        ratio = _aero_ratio(ds, "a_v_max")
        top = ratio.where(ratio.speed_kmh >= 600, drop=True)
        rows.append(dict(variant=name, speeds_kmh=ratio.speed_kmh.values.tolist(),
                         ratios=ratio.values.tolist(),
                         ratio_600_700=float(top.mean()) if top.size else float("nan")))
    return rows


def _irregularity_data(model, params: prm.Parameters) -> dict:
    """Fig. 5's numbers: the profile under the vehicle's path (x m, r m, its rms m after the
    taper) and its PSD (m^2/(rad/m), Welch, mean of seeds 1-20) against eq 14 over the
    spectrum's band (Omega rad/m)."""
    from scipy.signal import welch

    ir = params.irregularity
    g = params.guideway
    x = np.linspace(model.x_front_start, g.n_spans * g.span_length_m, 8001)
    r, _ = irr.evaluate(model.rail_irregularity, x)
    dx = 0.25
    xs = np.arange(0, 2500, dx)
    dens = []
    for seed in range(1, 21):
        f = irr.profile_function(prm.Irregularity(**{**ir.__dict__, "seed": seed, "taper_m": 0.0}), -1e9)
        rr, _ = irr.evaluate(f, xs)
        om, pxx = welch(rr, fs=2 * np.pi / dx, nperseg=4096, detrend=False)
        dens.append(pxx)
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
    from ..physics.model import Model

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
    prominence of at least 8 % of their height, ``aero`` off by default, seed mean) with the
    mode that dominates each (the run's modal decomposition) and the excitation of that mode
    nearest the peak speed (within 10 %)."""
    da = _sel(ds, "a_mid_max_departure", aero)
    v, y = da.speed_kmh.values, da.values
    dom = (_sel(ds, "a_mid_dominant_mode", aero).values if "a_mid_dominant_mode" in ds
           else np.full(len(v), np.nan))
    from scipy.signal import find_peaks

    exc = excitation_speeds(params, 0.0, 1e4)
    out = []
    yy = np.where(np.isfinite(y), y, 0.0)
    peaks, _ = find_peaks(yy, prominence=0.08 * yy)    # a peak stands out by 8 % of itself
    for i in peaks:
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


def _recheck(variant: prm.Parameters, ds: xr.Dataset, out: Path, *, quick: bool, workers,
             scheduler, progress) -> tuple[list, list[dict]]:
    """The sweep again with ``variant`` on a coarser grid (every 100 km/h with ``quick``, else
    every 50 km/h), aero on and off, into ``out``; each claim's verdict on the same speeds
    of ``ds`` and of the variant, and whether it changed."""
    from .sweep import run_sweep

    speeds = np.arange(100.0, 700.01, 100.0 if quick else 50.0)
    ds_var = run_sweep(variant, speeds, aero=("on", "off"), out=out, workers=workers,
                       scheduler=scheduler, progress=progress)
    h0 = variant.magnet.nominal_gap_m
    base = {v["claim"]: v for v in claim_verdicts(ds.sel(speed_kmh=speeds), h0)}
    rows = []
    for v in claim_verdicts(ds_var, h0):
        b = base[v["claim"]]
        rows.append(dict(claim=v["claim"], holds_base=b["holds"], holds_variant=v["holds"],
                         changed=b["holds"] != v["holds"], evidence_variant=v["evidence"]))
    return speeds.tolist(), rows


def modal_check(params: prm.Parameters, ds: xr.Dataset, out: Path, **kw) -> dict:
    """The claims re-checked with one more girder mode per span (``out/modal_check``)."""
    n = params.guideway.modes_per_span
    more = params.replace(**{"guideway.modes_per_span": n + 1})
    speeds, rows = _recheck(more, ds, out / "modal_check", **kw)
    return dict(label=f"{n + 1} instead of {n} girder modes per span", folder="modal_check",
                base=f"{n} modes", variant=f"{n + 1} modes", speeds_kmh=speeds, claims=rows)


def actuator_check(params: prm.Parameters, ds: xr.Dataset, out: Path, **kw) -> dict | None:
    """The claims re-checked with the amplifier of ``verdict.check_voltage_limit_V``
    (``out/actuator_check``); None when that is no tighter than the study's own amplifier."""
    limit = params.verdict.check_voltage_limit_V
    if not math.isfinite(limit) or limit >= params.magnet.voltage_limit_V:
        return None
    speeds, rows = _recheck(params.replace(**{"magnet.voltage_limit_V": limit}), ds,
                            out / "actuator_check", **kw)
    return dict(label=f"a {limit:g} V amplifier (coil voltage saturation, current >= 0, "
                      "anti-windup)", folder="actuator_check", base="ideal amplifier",
                variant=f"{limit:g} V", speeds_kmh=speeds, claims=rows)


def _figure_data(ds: xr.Dataset, params: prm.Parameters, sens: list[dict]) -> dict:
    """Everything the figures draw (see :func:`~maglev_ctrl.studies.paper_report.write_figures`):
    Fig. 5's profile and PSD, the curves of Figs. 6-7 (speed km/h, m/s^2), the first
    computed excitation speeds of the girder modes (:func:`excitation_speeds`), the aero-on /
    aero-off ratios and the table variants."""
    from ..physics.model import Model

    def curve(da: xr.DataArray) -> tuple:
        return da.speed_kmh.values, da.values

    model = Model(params)
    responses = ("a_v_max", "a_mid_max_departure")
    curves = {var: {aero: curve(_sel(ds, var, aero)) for aero in ("off", "on")} for var in responses}
    ratios = {var: curve(_aero_ratio(ds, var)) for var in responses}
    return dict(irregularity=_irregularity_data(model, params), curves=curves, ratios=ratios,
                excitations=[e for e in excitation_speeds(params, 100.0, 700.0)
                             if e["kind"] == "magnet passing" and e["k"] <= 3],
                variants=[(s["variant"], s["speeds_kmh"], s["ratios"]) for s in sens])


# ---- the study --------------------------------------------------------------------------------

@dataclass
class StudyResult:
    """What :func:`paper_study` returns (its files are in ``out``).

    ``verdicts``: one dict per claim (:func:`claim_verdicts`); ``timings``: wall time of each
    stage, s; ``failed``: the runs that did not complete (speed km/h, aero, status)."""

    out: Path
    verdicts: list
    timings: dict
    failed: list = field(default_factory=list)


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
    write_text(out / "tuned_params.toml", prm.dumps(tuned))
    return tuning, tuned


def paper_study(params: prm.Parameters, out: str | Path, *, quick: bool = False,
                dt: float | None = None, workers: int | None = None,
                scheduler: str | None = None, progress: bool = True) -> StudyResult:
    """Run the whole paper study and write its files into ``out`` (see module docstring).

    Parameters
    ----------
    params : the vehicle, guideway and controller (the controller's Kp, Ki are tuned here)
    out : output folder: ``report.md``, ``verdicts.json``, ``sweep.nc``, the figures,
        ``zn_report.md``, ``tuned_params.toml``, ``tuning/``, ``sweep_runs/`` (resumable),
        ``sensitivity/``
    quick : coarse grid (100 km/h steps), fewer sensitivity and step-size speeds
    dt : time step, s (default: ``params.simulation.dt_s``)
    workers, scheduler, progress : passed to :func:`~maglev_ctrl.studies.sweep.run_sweep`

    Every argument after ``out`` is keyword-only.
    """
    from . import paper_report
    from .sweep import run_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    if dt is not None:
        params = params.replace(**{"simulation.dt_s": dt})
    dt = params.simulation.dt_s
    tuning, tuned = _tune(params, out, quick)
    timings["tuning_s"] = time.perf_counter() - t0
    speeds = np.arange(100.0, 700.01, 100.0 if quick else 5.0)
    t1 = time.perf_counter()
    ds = run_sweep(tuned, speeds, aero=("on", "off"), out=out / "sweep_runs", workers=workers,
                   scheduler=scheduler, progress=progress)
    timings["sweep_s"] = time.perf_counter() - t1
    write_netcdf(out / "sweep.nc", ds)
    t2 = time.perf_counter()
    sens_speeds = np.array([300.0, 500.0, 700.0]) if quick else np.arange(400.0, 700.01, 50.0)
    sens = _sensitivity(tuned, sens_speeds, out, workers, progress)
    timings["sensitivity_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    check_speeds = [700.0] if quick else [300.0, 500.0, 700.0]
    steps = step_size_check(tuned, check_speeds, dt)
    timings["step_size_check_s"] = time.perf_counter() - t3
    t5 = time.perf_counter()
    kw = dict(quick=quick, workers=workers, scheduler=scheduler, progress=progress)
    rechecks = [r for r in (modal_check(tuned, ds, out, **kw), actuator_check(tuned, ds, out, **kw))
                if r is not None]
    timings["rechecks_s"] = time.perf_counter() - t5
    t4 = time.perf_counter()
    with atomic_folder(out) as tmp:
        figs = paper_report.write_figures(_figure_data(ds, tuned, sens), tmp)
    verdicts = claim_verdicts(ds, params.magnet.nominal_gap_m, sens)
    failed = _failed_runs(ds)
    bands = list(zip(band_ratios(ds, "a_v_max"), band_ratios(ds, "a_mid_max_departure")))
    timings["figures_report_s"] = time.perf_counter() - t4
    timings["total_s"] = time.perf_counter() - t0
    write_text(out / "report.md", paper_report.report_markdown(
        params=params, tuned=tuned, tuning=tuning, speeds=ds.speed_kmh.values,
        verdicts=verdicts, bands=bands, steps=steps, sens=sens, failed=failed, figures=figs,
        timings=timings, quick=quick, dt=dt, peaks=fig7_peaks(ds, tuned), rechecks=rechecks,
        comfort=comfort_and_actuator(ds)))
    write_json(out / "verdicts.json", dict(verdicts=verdicts, step_size=steps, timings=timings,
                                           rechecks=rechecks, fig7_peaks=fig7_peaks(ds, tuned)))
    return StudyResult(out, verdicts, timings, failed)
