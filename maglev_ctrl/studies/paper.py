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
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..physics import irregularity as irr
from ..physics import parameters as prm
from ..errors import MaglevError

__all__ = ["paper_study", "CLAIMS", "claim_verdicts", "band_ratios", "flipped_table"]

CLAIMS = {
    1: "The Z-N-tuned PI controller keeps the vehicle levitated at every speed (100-700 km/h).",
    2: "The car-body a_v,max grows with speed.",
    3: "Aerodynamic forces amplify a_v,max, especially above 600 km/h.",
    4: "The departure girder's a_max with and without aero are almost identical below "
       "600 km/h and differ above.",
}

BANDS = [(100, 200), (200, 300), (300, 400), (400, 500), (500, 600), (600, 700.01)]


def _sel(ds: xr.Dataset, var: str, aero: str) -> xr.DataArray:
    da = ds[var].sel(aero=aero)
    if "seed" in da.dims:
        da = da.mean("seed")
    return da


def band_ratios(ds: xr.Dataset, var: str) -> list[dict]:
    """Mean aero-on / aero-off ratio of ``var`` per 100 km/h band."""
    on, off = _sel(ds, var, "on"), _sel(ds, var, "off")
    ratio = (on / off)
    out = []
    for lo, hi in BANDS:
        r = ratio.where((ratio.speed_kmh >= lo) & (ratio.speed_kmh < hi), drop=True)
        r = r[np.isfinite(r.values)]
        if r.size:
            out.append(dict(band=f"{lo}-{int(hi)}", mean_ratio=float(r.mean()),
                            min_ratio=float(r.min()), max_ratio=float(r.max()), n=int(r.size)))
    return out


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


def claim_verdicts(ds: xr.Dataset, h0: float, sensitivity: list[dict] | None = None) -> list[dict]:
    """A verdict for each claim from the sweep dataset (see module docstring)."""
    out = []
    status = status_names(ds)
    n_fail = int(np.sum(status != "ok"))
    gmin, gmax = float(np.nanmin(ds.gap_min.values)), float(np.nanmax(ds.gap_max.values))
    ok1 = n_fail == 0 and gmin > 0.5 * h0 and gmax < 1.5 * h0
    out.append(dict(claim=1, text=CLAIMS[1], holds=bool(ok1),
                    criterion="every run completes and every gap stays in [0.5 h0, 1.5 h0]",
                    evidence=(
        f"{ds.status.size - n_fail} of {ds.status.size} runs completed; gaps "
        f"{gmin * 1e3:.2f}-{gmax * 1e3:.2f} mm against h0 = {h0 * 1e3:g} mm"
        + (f"; {n_fail} runs failed" if n_fail else ""))))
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
    out.append(dict(claim=2, text=CLAIMS[2], holds=bool(holds2),
                    criterion="Spearman rank correlation of a_v,max with speed > 0.9 and "
                              "a_v,max(700) > a_v,max(100), aero on and off",
                    evidence="; ".join(ev2)))
    br = band_ratios(ds, "a_v_max")
    above = [b for b in br if b["band"].startswith("600")]
    below = [b for b in br if not b["band"].startswith("600")]
    amp_above = bool(above) and above[0]["mean_ratio"] > 1.0
    more_above = bool(above and below) and above[0]["mean_ratio"] > max(b["mean_ratio"] for b in below)
    holds3 = amp_above and more_above and all(b["mean_ratio"] >= 1.0 for b in br)
    ev3 = "aero-on / aero-off a_v,max per band: " + ", ".join(
        f"{b['band']} km/h {b['mean_ratio']:.3f}" for b in br)
    if sensitivity:
        ev3 += ". Sensitivity to the aerodynamic table (ratio at the top speed band): " + "; ".join(
            f"{s['variant']}: {s['ratio_600_700']:.3f}" for s in sensitivity)
    out.append(dict(claim=3, text=CLAIMS[3], holds=bool(holds3), evidence=ev3,
                    criterion="aero-on / aero-off a_v,max >= 1 in every 100 km/h band, > 1 "
                              "and largest in 600-700 km/h",
                    note="The paper's coefficient table (its Fig. 3) is not available; the "
                         "verdict is for the shipped illustrative table and the variants shown."))
    bm = band_ratios(ds, "a_mid_max_departure")
    dev_below = max((abs(b["mean_ratio"] - 1) for b in bm if not b["band"].startswith("600")), default=0)
    dev_above = max((abs(b["mean_ratio"] - 1) for b in bm if b["band"].startswith("600")), default=0)
    holds4 = dev_below < 0.05 and dev_above > 2 * dev_below
    out.append(dict(claim=4, text=CLAIMS[4], holds=bool(holds4),
                    criterion="band-mean aero-on / aero-off girder a_max within 5 % of 1 below "
                              "600 km/h, and deviating at least twice as much above",
                    evidence=(
        "aero-on / aero-off departure a_max per band: " + ", ".join(
            f"{b['band']} km/h {b['mean_ratio']:.3f}" for b in bm)
        + f"; largest deviation below 600 km/h {dev_below:.1%}, above {dev_above:.1%}")))
    return out


def flipped_table(table_path: str, out_csv: Path) -> Path:
    """The same coefficients mirrored in alpha (C(alpha) -> C(-alpha)): equal values at 0,
    opposite slopes dC/dalpha. Written as a CSV the model can read."""
    from ..physics.aero import load_table

    t = load_table(table_path)
    a = -t.alpha_deg[::-1]
    lines = ["# maglev_ctrl study variant: the table mirrored in alpha (opposite slopes)",
             f"# source: {t.source}", "alpha_deg,C_y,C_M"]
    lines += [f"{float(x)!r},{float(y)!r},{float(z)!r}" for x, y, z in zip(a, t.c_y[::-1], t.c_m[::-1])]
    out_csv.write_text("\n".join(lines) + "\n")
    return out_csv


@dataclass
class StudyResult:
    out: Path
    verdicts: list
    timings: dict
    failed: list = field(default_factory=list)


def step_size_check(params: prm.Parameters, speeds, dt: float) -> list[dict]:
    """a_v,max and departure a_max at dt, dt/2, dt/4; errors against dt/4 extrapolated
    (Richardson, second order) at each speed."""
    from ..solvers.simulate import simulate
    from ..physics.model import Model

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


def _figures(ds: xr.Dataset, params: prm.Parameters, out: Path, sens: list[dict]) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.signal import welch

    from ..physics.model import Model

    names = []
    # Fig. 5: the profile under the vehicle's path and its PSD against eq 14
    m = Model(params)
    ir = params.irregularity
    g = params.guideway
    x = np.linspace(m.x_front_start, g.n_spans * g.span_length_m, 8001)
    r, _ = irr.evaluate(m.rail_irregularity, x)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7))
    a1.plot(x, r * 1e3, lw=0.6)
    for j in range(g.n_spans + 1):
        a1.axvline(j * g.span_length_m, color="0.8", lw=0.5)
    a1.set_xlabel("x along the guideway (m; span supports grey)")
    a1.set_ylabel("rail irregularity r (mm, up)")
    a1.set_title(f"Fig. 5: rail irregularity (eq 14, seed {ir.seed}, rms "
                 f"{np.std(r[x > m.x_front_start + ir.taper_m]) * 1e3:.2f} mm)")
    dx = 0.25
    xs = np.arange(0, 2500, dx)
    dens = []
    for seed in range(1, 21):
        f = irr.profile_function(prm.Irregularity(**{**ir.__dict__, "seed": seed, "taper_m": 0.0}), -1e9)
        rr, _ = irr.evaluate(f, xs)
        om, pxx = welch(rr, fs=2 * np.pi / dx, nperseg=4096, detrend=False)
        dens.append(pxx)
    band = (om >= 2 * np.pi / ir.wavelength_max_m) & (om <= 2 * np.pi / ir.wavelength_min_m)
    a2.loglog(om[band], np.mean(dens, axis=0)[band], label="sampled (Welch, mean of 20 seeds)")
    a2.loglog(om[band], irr.psd(om[band], ir), "k--", label="eq 14")
    a2.set_xlabel("spatial frequency Omega (rad/m)")
    a2.set_ylabel("PSD (m^2 / (rad/m))")
    a2.legend()
    fig.tight_layout()
    fig.savefig(out / "fig5_irregularity.png", dpi=120)
    plt.close(fig)
    names.append("fig5_irregularity.png")
    for var, fname, title, ylabel in (
            ("a_v_max", "fig6_av_max.png", "Fig. 6: car-body a_v,max (eq 15) vs speed",
             "a_v,max (m/s^2)"),
            ("a_mid_max_departure", "fig7_a_mid_max.png",
             "Fig. 7: departure-girder midspan a_max vs speed", "a_max (m/s^2)")):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for aero, style in (("off", "o-"), ("on", "s-")):
            da = _sel(ds, var, aero)
            ax.plot(da.speed_kmh, da, style, ms=3, lw=1, label=f"aero {aero}")
        ax.axvline(g.span_length_m * 3.6 * Model(params).omega_modes[0] / (2 * np.pi), color="0.6",
                   ls=":", label="first resonance speed f1 L")
        ax.set_xlabel("speed v (km/h)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, lw=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
        names.append(fname)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for var, label in (("a_v_max", "car body a_v,max"), ("a_mid_max_departure", "girder a_max")):
        ratio = _sel(ds, var, "on") / _sel(ds, var, "off")
        ax.plot(ratio.speed_kmh, ratio, "o-", ms=3, lw=1, label=label)
    for s in sens:
        ax.plot(s["speeds_kmh"], s["ratios"], "x--", lw=0.8, label=f"a_v,max, {s['variant']}")
    ax.axhline(1, color="k", lw=0.5)
    ax.set_xlabel("speed v (km/h)")
    ax.set_ylabel("aero-on / aero-off (-)")
    ax.set_title("Amplification by the aerodynamic loads")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig_aero_ratio.png", dpi=120)
    plt.close(fig)
    names.append("fig_aero_ratio.png")
    return names


def _sensitivity(params: prm.Parameters, speeds, out: Path, workers, progress) -> list[dict]:
    """Claim 3 under other aerodynamic tables: twice the coefficients, and the table
    mirrored in alpha (opposite slopes)."""
    from .sweep import run_sweep

    flipped = flipped_table(params.aero.table, out / "aero_table_mirrored.csv")
    variants = [("coefficients x2", params.replace(**{"aero.scale": 2.0 * params.aero.scale})),
                ("mirrored table (opposite dC/dalpha)", params.replace(**{"aero.table": str(flipped)}))]
    rows = []
    for name, p in variants:
        folder = out / "sensitivity" / name.split()[0].replace("(", "")
        ds = run_sweep(p, speeds, aero=("on", "off"), out=folder, workers=workers, progress=progress)
        ratio = (_sel(ds, "a_v_max", "on") / _sel(ds, "a_v_max", "off"))
        top = ratio.where(ratio.speed_kmh >= 600, drop=True)
        rows.append(dict(variant=name, speeds_kmh=ratio.speed_kmh.values.tolist(),
                         ratios=ratio.values.tolist(),
                         ratio_600_700=float(top.mean()) if top.size else float("nan")))
    return rows


def paper_study(params: prm.Parameters, out: str | Path, quick: bool = False,
                dt: float | None = None, workers: int | None = None,
                scheduler: str | None = None, progress: bool = True) -> StudyResult:
    """Run the whole paper study and write its files into ``out`` (see module docstring)."""
    from ..design import tuning as zn_tuning, tuning_report
    from .sweep import run_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    if dt is not None:
        params = params.replace(**{"simulation.dt_s": dt})
    dt = params.simulation.dt_s
    tuning = zn_tuning.tune(params, rule="zn-pi", speed_kmh=0.0, at="approach",
                            check_speed_kmh=None if quick else 300.0)
    if not tuning.ultimate.applicable:
        raise MaglevError("Ziegler-Nichols does not apply to these parameters: "
                          + tuning.ultimate.reason)
    tuning_report.write(tuning, out / "tuning")
    (out / "zn_report.md").write_text((out / "tuning" / "zn_report.md").read_text().replace(
        "](", "](tuning/"))
    tuned = tuning.tuned_params()
    (out / "tuned_params.toml").write_text(prm.dumps(tuned))
    timings["tuning_s"] = time.perf_counter() - t0
    speeds = np.arange(100.0, 700.01, 100.0 if quick else 5.0)
    t1 = time.perf_counter()
    ds = run_sweep(tuned, speeds, aero=("on", "off"), out=out / "sweep_runs", workers=workers,
                   scheduler=scheduler, progress=progress)
    timings["sweep_s"] = time.perf_counter() - t1
    from ..files import write_netcdf
    write_netcdf(out / "sweep.nc", ds)
    t2 = time.perf_counter()
    sens_speeds = np.array([300.0, 500.0, 700.0]) if quick else np.arange(400.0, 700.01, 50.0)
    sens = _sensitivity(tuned, sens_speeds, out, workers, progress)
    timings["sensitivity_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    check_speeds = [700.0] if quick else [300.0, 500.0, 700.0]
    steps = step_size_check(tuned, check_speeds, dt)
    timings["step_size_check_s"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    figs = _figures(ds, tuned, out, sens)
    verdicts = claim_verdicts(ds, params.magnet.nominal_gap_m, sens)
    names = xr.DataArray(status_names(ds), dims=ds["status"].dims, coords=ds["status"].coords)
    failed = []
    for v in ds.speed_kmh.values:
        for a in ds.aero.values:
            for s in np.atleast_1d(names.sel(speed_kmh=v, aero=a).values):
                if s != "ok":
                    failed.append(dict(speed_kmh=float(v), aero=str(a), status=str(s)))
    timings["figures_report_s"] = time.perf_counter() - t4
    timings["total_s"] = time.perf_counter() - t0
    (out / "report.md").write_text(_report(params, tuned, tuning, ds, verdicts, steps, sens,
                                           failed, figs, timings, quick, dt))
    (out / "verdicts.json").write_text(json.dumps(dict(verdicts=verdicts, step_size=steps,
                                                       timings=timings), indent=2, default=float))
    return StudyResult(out, verdicts, timings, failed)


def _report(params, tuned, tuning, ds, verdicts, steps, sens, failed, figs, timings, quick, dt) -> str:
    c = tuned.controller
    L = ["# The paper study: aerodynamic response of the EMS maglev vehicle on flexible girders\n"]
    L.append(f"{'Quick look (coarse grid)' if quick else 'Full grid'}: speeds "
             f"{float(ds.speed_kmh.min()):g}-{float(ds.speed_kmh.max()):g} km/h "
             f"({ds.speed_kmh.size} speeds) x aero on/off, {params.guideway.n_spans} spans "
             f"({params.guideway.n_spans * params.guideway.span_length_m:g} m), dt = {dt * 1e3:g} ms, "
             f"irregularity seed {params.irregularity.seed}.\n")
    L.append("## Controller\n")
    L.append(f"Ziegler-Nichols PI on the linearised plant at standstill (see `zn_report.md`): "
             f"K_cr = {tuning.ultimate.K_cr:.4g} V m/A, T_cr = {tuning.ultimate.T_cr * 1e3:.3g} ms "
             f"-> Kp = {c.kp:.4g} V m/A, Ki = {c.ki:.4g} V m/(A s); gap feedback g_h = "
             f"{c.gap_gain:g} A/m per m, g_d = {c.gap_rate_gain:g} A s/m per m; loop delay "
             f"{c.loop_delay_s * 1e3:g} ms (Pade {c.pade_order}). The paper's own Table 3 gains "
             "do not levitate the vehicle in a consistent model (`zn_report.md`, last table).\n")
    L.append("## The paper's claims, checked\n")
    L.append("| # | claim | holds here? | criterion | evidence |\n|---|---|---|---|---|")
    for v in verdicts:
        L.append(f"| {v['claim']} | {v['text']} | **{'yes' if v['holds'] else 'no'}** | "
                 f"{v['criterion']} | {v['evidence']} |")
    L.append("")
    for v in verdicts:
        if v.get("note"):
            L.append(f"Claim {v['claim']}: {v['note']}\n")
    L.append("## Aero-on / aero-off per 100 km/h band\n")
    L.append("| band (km/h) | a_v,max ratio (mean, min-max) | girder a_max ratio (mean, min-max) |")
    L.append("|---|---|---|")
    for a, b in zip(band_ratios(ds, "a_v_max"), band_ratios(ds, "a_mid_max_departure")):
        L.append(f"| {a['band']} | {a['mean_ratio']:.3f} ({a['min_ratio']:.3f}-{a['max_ratio']:.3f}) | "
                 f"{b['mean_ratio']:.3f} ({b['min_ratio']:.3f}-{b['max_ratio']:.3f}) |")
    L.append("")
    if sens:
        L.append("### Sensitivity of claim 3 to the aerodynamic table\n")
        L.append("| table | speeds (km/h) | aero-on / aero-off a_v,max |\n|---|---|---|")
        for s in sens:
            L.append(f"| {s['variant']} | " + ", ".join(f"{v:g}" for v in s["speeds_kmh"]) + " | "
                     + ", ".join(f"{r:.3f}" for r in s["ratios"]) + " |")
        L.append("")
    L.append("## Step-size check\n")
    L.append("Maxima at dt, dt/2, dt/4 (aero on); error against the Richardson extrapolation "
             "of dt/2 and dt/4 (second order).\n")
    L.append("| speed (km/h) | quantity | dt | dt/2 | dt/4 | error at dt | at dt/2 | at dt/4 | observed order |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in steps:
        for name in ("a_v_max", "a_mid_max_departure"):
            q = r[name]
            L.append(f"| {r['speed_kmh']:g} | {name} (m/s^2) | {q['dt/1']:.4g} | {q['dt/2']:.4g} | "
                     f"{q['dt/4']:.4g} | {q['error']['dt/1']:.2%} | {q['error']['dt/2']:.2%} | "
                     f"{q['error']['dt/4']:.2%} | {q['observed_order']:.2f} |")
    L.append("")
    L.append(f"So at dt = {dt * 1e3:g} ms the car-body figures (Fig. 6) carry the errors in the "
             "first rows, the girder figures (Fig. 7) the larger ones in the second: girder "
             "acceleration peaks need a finer step than the paper's 1 ms (`--dt`).\n")
    L.append("## Failed runs\n")
    L.append("None.\n" if not failed else "\n".join(
        f"* {f['speed_kmh']:g} km/h, aero {f['aero']}: {f['status']}" for f in failed) + "\n")
    L.append("## Assumptions\n")
    for a in prm.NOT_IN_PAPER:
        L.append(f"* {a}")
    L.append("* errata applied to the paper's equations: see `docs/model.md` section 7")
    L.append("")
    L.append("## Time\n")
    L.append(", ".join(f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in timings.items()) + ".\n")
    L.append("## Figures\n")
    for f in figs:
        L.append(f"![{f}]({f})\n")
    return "\n".join(L)
