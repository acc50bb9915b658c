"""The stability study's report: ``stability_report.md``, its figures, and the study folder.

This module owns the rendering only (nothing here computes a margin, an eigenvalue or a
run): :func:`report_markdown` (the report's text, section by section), :func:`assumptions`
(its assumptions), :func:`draw_figures` (``margins_vs_speed.png``, ``eigenvalue_loci.png`` and,
with a map, ``critical_speed_map.png``) and :func:`write_study`, which writes
``margins.nc``, ``critical_speeds.json``, the map, the figures and the report into a folder
atomically. It reads a :class:`~maglev_ctrl.studies.stability_study.StabilityStudy` and the
:class:`~maglev_ctrl.studies.stability_critical.CriticalSpeed` records in it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr

from ..design.crossings import UNSTABLE_TOL
from ..design.loop import Loop
from ..design.over_girder import modal_convergence
from ..design.tuning_report import modal_convergence_table, over_girder_table
from ..files import atomic_folder, write_json, write_netcdf, write_text
from ..render import closing_sections, fmt, md_table, pyplot, save_figure
from .stability_study import StabilityStudy
from .stability_verify import PERTURBATION_PSD_FACTOR

__all__ = ["report_markdown", "assumptions", "draw_figures", "write_study"]

_DPI = 110              # the figures' resolution (dots per inch)


# ---- figures ------------------------------------------------------------------------------------

def _mark(ax, st: StabilityStudy) -> None:
    """Critical speeds (dashed: red destabilising, green stabilising), speeds without a trim
    (grey) and speeds where the closed loop is unstable (pink) on a plot over speed."""
    ds = st.margins
    v = ds.speed_kmh.values
    for c in st.critical:
        ax.axvline(c.speed_kmh, color="r" if c.destabilising else "g", ls="--", lw=0.8)
    bad = ds.status.values != "ok"
    if bad.any():
        ax.fill_between(v, 0, 1, where=bad, color="0.85", transform=ax.get_xaxis_transform(),
                        step="mid", label="no trim")
    unst = ds.n_unstable.values > 0
    if unst.any():
        ax.fill_between(v, 0, 1, where=unst, color="mistyrose",
                        transform=ax.get_xaxis_transform(), step="mid",
                        label="closed loop unstable")


def _margins_figure(st: StabilityStudy, folder: Path) -> str:
    """``margins_vs_speed.png``: gain, phase and delay margins, Ms, the largest real parts,
    the steady lift / weight and the smallest gap over speed."""
    plt = pyplot()
    ds = st.margins
    v = ds.speed_kmh.values
    fig, axs = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    ax = axs[0, 0]
    ax.plot(v, ds.gm_lower, "o-", ms=2, label="lower")
    ax.plot(v, ds.gm_upper, "s-", ms=2, label="upper")
    ax.axhline(1, color="k", lw=0.5)
    ax.set_ylabel("gain margin (factor on controller, -)")
    ax.legend()
    axs[0, 1].plot(v, ds.pm_deg, "o-", ms=2)
    axs[0, 1].set_ylabel("phase margin (deg)")
    axs[1, 0].plot(v, ds.delay_margin_s * 1e3, "o-", ms=2)
    axs[1, 0].set_ylabel("delay margin (ms)")
    axs[1, 1].plot(v, ds.ms, "o-", ms=2)
    axs[1, 1].set_ylabel("peak sensitivity Ms (-)")
    ax = axs[2, 0]
    ax.plot(v, ds.max_real_eig, "o-", ms=2, label="all modes")
    ax.plot(v, ds.max_real_eig_vehicle, "s-", ms=2, label="vehicle and loop modes")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("max Re of closed-loop eigenvalues (1/s)")
    ax.legend()
    ax = axs[2, 1]
    ax.plot(v, ds.lift_to_weight, "o-", ms=2, color="C2", label="lift / weight")
    ax.set_ylabel("steady lift / weight (-)")
    ax2 = ax.twinx()
    ax2.plot(v, ds.gap_min_m * 1e3, "s-", ms=2, color="C3", label="smallest gap")
    ax2.set_ylabel("smallest trimmed gap (mm)", color="C3")
    for a in axs.ravel():
        _mark(a, st)
        a.grid(True, lw=0.3)
    for a in axs[-1]:
        a.set_xlabel("speed (km/h)")
    fig.suptitle(f"Stability margins vs speed ({st.at}, aero {'on' if st.aero else 'off'}, "
                 f"aero.scale {st.params.aero.scale:g}; dashed: critical speeds; grey: no trim; "
                 "red: closed loop unstable, margins 1 by convention)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, folder, "margins_vs_speed.png", dpi=_DPI)


def _loci_figure(st: StabilityStudy, folder: Path) -> str:
    """``eigenvalue_loci.png``: the eigenvalues' real parts over speed and their loci in the
    complex plane, the crossings marked."""
    plt = pyplot()
    ds = st.margins
    v = ds.speed_kmh.values
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5))
    er, ei = ds.eig_real.values, ds.eig_imag.values
    for j in range(er.shape[1]):
        a1.plot(v, er[:, j], lw=0.7)
    a1.axhline(0, color="k", lw=0.6)
    lo = np.nanmin(ds.max_real_eig_vehicle.values) if np.isfinite(ds.max_real_eig_vehicle).any() else -5
    a1.set_ylim(min(-25.0, lo - 5), max(3.0, float(np.nanmax(er)) + 1) if np.isfinite(er).any() else 3)
    for c in st.critical:
        if c.eigenvalue is not None:
            a1.plot([c.speed_kmh], [0], "rx", ms=10, mew=2)
            a1.annotate(f"{c.kind} {c.speed_kmh:.1f} km/h", (c.speed_kmh, 0), fontsize=7,
                        xytext=(4, 6), textcoords="offset points")
        else:
            a1.axvline(c.speed_kmh, color="m", ls=":", lw=0.8)
            a1.annotate(c.kind, (c.speed_kmh, 0), fontsize=7, rotation=90, xytext=(2, -60),
                        textcoords="offset points")
    a1.set_xlabel("speed (km/h)")
    a1.set_ylabel("Re of closed-loop eigenvalues (1/s)")
    a1.set_title("Eigenvalue real parts vs speed (x: axis crossings)")
    a1.grid(True, lw=0.3)
    vv = np.repeat(v[:, None], er.shape[1], axis=1)
    sc = a2.scatter(er.ravel(), ei.ravel(), c=vv.ravel(), s=3, cmap="viridis")
    for c in st.critical:
        if c.eigenvalue is not None:
            a2.plot([0, 0], [c.omega_rad_s, -c.omega_rad_s], "rx", ms=10, mew=2)
    a2.axvline(0, color="k", lw=0.6)
    a2.set_xlim(-160, 10)
    a2.set_ylim(-900, 900)
    a2.set_xlabel("Re s (1/s)")
    a2.set_ylabel("Im s (rad/s)")
    a2.set_title("Closed-loop eigenvalue loci over speed (x: crossings)")
    fig.colorbar(sc, ax=a2, label="speed (km/h)")
    fig.tight_layout()
    return save_figure(fig, folder, "eigenvalue_loci.png", dpi=_DPI)


def _map_figure(mp: xr.Dataset, folder: Path) -> str:
    """``critical_speed_map.png``: the first critical speed over aero scale x gain factor."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    z = mp.first_critical_speed_kmh.values
    im = ax.imshow(z, origin="lower", aspect="auto", cmap="magma",
                   vmin=mp.attrs["speed_min_kmh"], vmax=mp.attrs["speed_max_kmh"])
    ax.set_xticks(range(len(mp.gain_factor)), [f"{f:g}" for f in mp.gain_factor.values])
    ax.set_yticks(range(len(mp.aero_scale)), [f"{s:g}" for s in mp.aero_scale.values])
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            txt = "-" if not np.isfinite(z[i, j]) else f"{z[i, j]:.0f}\n{mp.first_kind.values[i, j][:10]}"
            ax.text(j, i, txt, ha="center", va="center", fontsize=6, color="c")
    ax.set_xlabel("factor on the controller gains Kp, Ki (-)")
    ax.set_ylabel("aero.scale (-)")
    ax.set_title(f"First critical speed (km/h) in {mp.attrs['speed_min_kmh']:g}-"
                 f"{mp.attrs['speed_max_kmh']:g} km/h ('-': none)")
    fig.colorbar(im, label="first critical speed (km/h)")
    fig.tight_layout()
    return save_figure(fig, folder, "critical_speed_map.png", dpi=_DPI)


def draw_figures(st: StabilityStudy, folder: Path) -> list[str]:
    """The study's figures saved into ``folder``; returns their file names."""
    folder = Path(folder)
    names = [_margins_figure(st, folder), _loci_figure(st, folder)]
    if st.map is not None:
        names.append(_map_figure(st.map, folder))
    return names


# ---- the report's text ----------------------------------------------------------------------------

def _selected_speeds(v: np.ndarray) -> list[float]:
    """Round speeds across the grid (0, 300, 500, 700 among them when in range), mapped to
    the nearest grid speed."""
    lo, hi = float(v.min()), float(v.max())
    step = 100.0 if hi - lo <= 1000 else 250.0
    want = set(np.arange(math.ceil(lo / step) * step, hi + 1e-9, step).tolist()) | {lo, hi}
    want |= {w for w in (0.0, 300.0, 500.0, 700.0) if lo <= w <= hi}
    return sorted({float(v[np.argmin(np.abs(v - w))]) for w in want})


def _headline(st: StabilityStudy) -> list[str]:
    lo, hi = st.search_kmh
    destab = [x for x in st.critical if x.destabilising]
    girder = ([f"**Over the girder: self-excited vehicle-guideway vibration** (a fourth "
               f"failure mode beside Wu et al.'s three): {st.self_excited[0]}.\n"]
              if st.self_excited else [])
    if destab:
        first = destab[0]
        return [f"**First critical speed: {first.speed_kmh:.1f} km/h ({first.failure_mode}, "
                f"{first.kind}, {first.mode}).** Searched {lo:g}-{hi:g} km/h.\n"] + girder
    return [f"**No critical speed in {lo:g}-{hi:g} km/h** on the {st.at}: the loop stays "
            "stable and no magnet locks up on the operating branch.\n"] + girder


def _operating_points(st: StabilityStudy) -> list[str]:
    ds, P = st.margins, st.params
    lo, hi = st.search_kmh
    L = ["## Operating points\n"]
    wt = float(ds.attrs["weight_N"])
    L.append(f"* Vehicle: {P.vehicle.n_magnets} magnets, car length {P.vehicle.length_m:g} m, "
             f"weight {wt / 1e3:.1f} kN; nominal gap {P.magnet.nominal_gap_m * 1e3:g} mm, "
             f"contact gap {P.magnet.contact_gap_m * 1e3:g} mm.")
    L.append(f"* Linearised at each speed about the trimmed equilibrium "
             f"{'on the rigid approach (girders uncoupled)' if st.at == 'approach' else 'with the vehicle centred on a girder (mode shapes frozen there)'}"
             f", aerodynamics {'on' if st.aero else 'off'}; speeds {lo:g}-{hi:g} km/h "
             f"({ds.sizes['speed_kmh']} points).")
    L.append(f"* Aerodynamic table: `{ds.attrs['aero_table']}`, aero.scale = {P.aero.scale:g} "
             f"(rho {P.aero.air_density_kg_m3:g} kg/m^3, S {P.aero.frontal_area_m2:g} m^2, "
             f"h_v {P.aero.reference_height_m:g} m, loads on the {P.aero.applied_to.replace('_', ' ')})."
             + (" **The shipped table is illustrative** (the source paper's Fig. 3 data is not "
                "available): the speeds below are those of that table." if not P.aero.table else ""))
    bad = [(float(s), r) for s, st_, r in zip(ds.speed_kmh.values, ds.status.values, ds.reason.values)
           if st_ != "ok"]
    if bad:
        L.append(f"* No margins at {len(bad)} speed(s) ({bad[0][0]:g}-{bad[-1][0]:g} km/h): "
                 f"{bad[0][1]}")
    return L + [""]


def _loop_section(st: StabilityStudy) -> list[str]:
    g, c = st.gains, st.params.controller
    return ["## Loop\n",
            f"{Loop().name}. Kp = {g['kp']:.5g} V m/A, Ki = {g['ki']:.5g} V m/(A s), "
            f"Kd = {g['kd']:.5g} V m s/A; gap feedback g_h = {g['gap_gain']:.4g} A/m per m, "
            f"g_d = {g['gap_rate_gain']:.4g} A s/m per m (inside the plant); loop delay "
            f"{c.loop_delay_s * 1e3:g} ms (Pade order {c.pade_order}).\n"]


_MARGINS_HEADER = ["speed (km/h)", "lift/weight", "smallest gap (mm)", "smallest force (kN)",
                   "gm lower", "gm upper", "PM (deg)", "delay margin (ms)", "Ms",
                   "max Re vehicle/loop (1/s)", "max Re all (1/s)"]


def _margins_section(st: StabilityStudy) -> list[str]:
    ds = st.margins
    rows = []
    for s in _selected_speeds(ds.speed_kmh.values):
        r = ds.sel(speed_kmh=s)
        if str(r.status.values) != "ok":
            # one cell: the status, then the empty cells single-spaced ("| | |")
            rows.append([f"{s:g} | {str(r.status.values)}" + " |" * (len(_MARGINS_HEADER) - 2)])
            continue
        rows.append([f"{s:g}", fmt(r.lift_to_weight.values, ".3f"), fmt(r.gap_min_m.values, ".2f", 1e3),
                     fmt(r.force_min_N.values, ".1f", 1e-3), fmt(r.gm_lower.values), fmt(r.gm_upper.values),
                     fmt(r.pm_deg.values, ".3g"), fmt(r.delay_margin_s.values, ".3g", 1e3),
                     fmt(r.ms.values, ".3g"), fmt(r.max_real_eig_vehicle.values, ".3g"),
                     fmt(r.max_real_eig.values, ".3g")])
    return (["## Margins at selected speeds\n"] + md_table(_MARGINS_HEADER, rows)
            + ["", "Gain margins are factors on the whole controller between which the loop is "
               "stable; phase and delay margins are common to all channels. On the approach the "
               "girder modes are uncoupled from the vehicle, so the largest real part over all "
               "modes is their decay -c/2m; the vehicle/loop column excludes them.\n"])


_CRITICAL_HEADER = ["speed (km/h)", "located in (km/h)", "kind", "failure mode (Wu et al.)", "mode",
                    "eigenvalue at the crossing", "steady load", "smallest gap (mm)",
                    "smallest force (kN)"]


def _critical_section(st: StabilityStudy) -> list[str]:
    lo, hi = st.search_kmh
    L = ["## Critical speeds\n"]
    if not st.critical:
        return L + [f"None in {lo:g}-{hi:g} km/h: no closed-loop eigenvalue crosses the imaginary "
                    "axis, no trimmed magnet force reaches zero, no trimmed gap reaches the contact "
                    "gap and the trim exists at every speed.\n"]
    rows = []
    for x in st.critical:
        ev = "-" if x.eigenvalue is None else f"{x.eigenvalue.real:.2g} {x.eigenvalue.imag:+.4g}j"
        sd = x.steady
        rows.append([f"{x.speed_kmh:.2f}", f"{x.bracket_kmh[0]:.3f}-{x.bracket_kmh[1]:.3f}", x.kind,
                     f"{x.failure_mode} ({x.to_json()['wu_et_al_mode']})", x.mode, ev,
                     f"{sd.get('load', '-')}, lift/weight {fmt(sd.get('lift_to_weight'), '.3f')}",
                     fmt(sd.get("gap_min_m"), ".2f", 1e3), fmt(sd.get("force_min_N"), ".2f", 1e-3)])
    L += md_table(_CRITICAL_HEADER, rows) + [""]
    L += [f"* {x.speed_kmh:.2f} km/h ({x.kind}): {x.note}." for x in st.critical if x.note]
    return L + [""]


_VERIFICATION_HEADER = ["critical speed (km/h)", "kind", "run speed (km/h)",
                        "linear prediction: Re (1/s)", "run status", "signal",
                        "measured growth rate (1/s)",
                        "growth over the fitted windows: measured / linear",
                        "last / second window", "gap range (mm)", "confirmed"]


def _verification_row(x, side: str, r: dict) -> list[str]:
    """One run of the verification of the critical speed ``x``: ``r``, the run ``side``."""
    vr = x.verification
    gap = (f"{r['gap_min_m'] * 1e3:.2f}-{r['gap_max_m'] * 1e3:.2f}"
           if r.get("gap_min_m") is not None else "-")
    if x.eigenvalue is None:
        lin_re = vr["linear_prediction"][side]
    else:
        lin_re = fmt(r.get("linear_growth_rate_1_s"), ".3g")
        lead = r.get("linear_max_real_eig")
        if lead is not None and r.get("linear_unstable", 0) and abs(lead - r["linear_growth_rate_1_s"]) > 1e-9:
            lin_re += f" (leading mode {lead:.3g})"
    conf = {True: "yes", False: "NO", None: "n/a"}[vr["confirmed"]]
    return [f"{x.speed_kmh:.2f}", x.kind, f"{r['speed_kmh']:.2f} ({side})", lin_re, r["status"],
            r.get("signal", "-"), fmt(r.get("growth_rate_1_s"), ".3g"),
            f"{fmt(r.get('fit_amplitude_ratio'), '.3g')} / {fmt(r.get('linear_fit_amplitude_ratio'), '.3g')}",
            fmt(r.get("amplitude_ratio"), ".3g"), gap, conf]


def _verification_section(st: StabilityStudy) -> list[str]:
    L = ["## Verification by direct integration\n"]
    ver = [x for x in st.critical if x.verification]
    if not ver:
        return L + ["Nothing to verify." if not st.critical else "Not run (verification off).", ""]
    rows = [_verification_row(x, side, x.verification[side]) for x in ver
            for side in ("below", "above") if x.verification.get(side) is not None]
    L += md_table(_VERIFICATION_HEADER, rows) + [""]
    for x in ver:
        vr = x.verification
        note = vr.get("note") or ""
        L.append(f"* {x.speed_kmh:.2f} km/h: {vr['method']}."
                 + (f" {note[0].upper()}{note[1:]}." if note else ""))
        for side in ("below", "above"):
            r = vr.get(side) or {}
            if r.get("message"):
                L.append(f"  * {side}: {r['message']}")
    return L + [""]


def _map_section(mp: xr.Dataset) -> list[str]:
    header = ["aero.scale \\ gain factor", *(f"{f:g}" for f in mp.gain_factor.values), "lock-up"]
    rows = []
    for i, s in enumerate(mp.aero_scale.values):
        cells = []
        for j in range(len(mp.gain_factor)):
            z = mp.first_critical_speed_kmh.values[i, j]
            cells.append("-" if not np.isfinite(z) else f"{z:.0f} ({mp.first_kind.values[i, j]})")
        lk = mp.lock_up_speed_kmh.values[i]
        rows.append([f"{s:g}", *cells, f"{fmt(lk, '.0f')} ({mp.lock_up_kind.values[i]})"])
    return (["## Sensitivity: first critical speed over aero scale and controller gain\n"]
            + md_table(header, rows)
            + ["", f"Range searched: {mp.attrs['speed_min_kmh']:g}-{mp.attrs['speed_max_kmh']:g} km/h; "
               "'-': no critical speed in it. The gain factor multiplies the whole controller "
               "(the unit of the gain margins).\n"])


def report_markdown(st: StabilityStudy, figures: list[str]) -> str:
    """The text of ``stability_report.md``; ``figures``: the figure files to show."""
    L = ["# Stability-margin study: EMS maglev levitation loop vs speed and aerodynamic load\n"]
    L += _headline(st) + _operating_points(st) + _loop_section(st) + _margins_section(st)
    L += _critical_section(st) + _verification_section(st)
    if st.map is not None:
        L += _map_section(st.map)
    L += _girder_section(st)
    L += closing_sections(assumptions(st), figures)
    return "\n".join(L)


def _girder_section(st: StabilityStudy) -> list[str]:
    """The vehicle frozen over a girder at standstill and crawling speeds, with the model's
    modes per span and one more (``over_girder.json``)."""
    if not st.over_girder:
        return []
    L = ["## Over the girder: the self-excited case\n",
         "Wu et al.'s failure modes are found on the rigid approach above. Over a flexible "
         "girder the levitation loop couples with the girder's modes; at standstill and low "
         "speed a lightly damped girder mode can be driven unstable by the loop (a "
         "vehicle-guideway self-excited vibration). "
         + ("Found: " + "; ".join(st.self_excited) + "." if st.self_excited else
            "None found at the speeds and positions checked.") + "\n"]
    L += over_girder_table(st.over_girder)
    return L + ["### Modal convergence\n"] + modal_convergence_table(
        modal_convergence(st.over_girder))


def assumptions(st: StabilityStudy) -> list[str]:
    """The report's assumptions, one sentence each."""
    P = st.params
    return [
        "quasi-steady aerodynamics (eq 13): the steady lift and moment of each speed enter the "
        "trim, their slopes dC/dalpha the linearisation; no unsteady aerodynamics",
        "each speed is a frozen operating point: " + ("the vehicle on the rigid approach (the "
        "girders do not interact with it)" if st.at == "approach" else "the vehicle centred on a "
        "girder with the mode shapes frozen there (quasi-static in the position)"),
        "the operating branch is the trim connected to the lowest speed; a trim found above a "
        "speed without one is another equilibrium branch and is not used",
        f"loop delay {P.controller.loop_delay_s * 1e3:g} ms as a Pade approximant of order "
        f"{P.controller.pade_order}, in the linear loop and the nonlinear runs alike",
        "decentralised controller, the same PI(D) on every magnet; margins common to all channels",
        "critical speeds: changes of the number of closed-loop eigenvalues with Re > "
        f"{UNSTABLE_TOL:g} 1/s between speed steps of at most 5 km/h, bisected on speed to "
        "1e-3 km/h; two crossings within one step that cancel would be missed",
        "lock-up from the trim: the magnet force G = kappa0 gamma^2 falls to zero when the "
        "current does; with the ideal amplifier (magnet.voltage_limit_V = inf, the default) the "
        "model lets a reversed current attract; a finite limit makes the amplifier a "
        "two-quadrant chopper whose current cannot reverse (docs/model.md s.10)",
        "verification runs on " + ("a rigid rail with a rigid run-out (the rail the approach "
        "linearisation sees)" if st.at == "approach" else "flexible girders all the way (the "
        "moving vehicle is not frozen at midspan: indicative)") + ", "
        f"dt <= {P.simulation.dt_s * 1e3:g} ms; eigenvalue crossings use the rail irregularity "
        f"at {math.sqrt(PERTURBATION_PSD_FACTOR):g} of its amplitude as a small perturbation "
        "(the linear prediction is about small perturbations), lock-up runs start from the "
        "trim without it",
    ]


# ---- the study folder -----------------------------------------------------------------------------

def write_study(st: StabilityStudy, out: Path) -> list[str]:
    """``margins.nc``, ``critical_speeds.json``, (``critical_speed_map.nc``), figures and
    ``stability_report.md`` into ``out``, written to a temporary folder first and then moved
    (nothing half-written); returns the file names."""
    with atomic_folder(out) as tmp:
        write_netcdf(tmp / "margins.nc", st.margins)
        write_json(tmp / "critical_speeds.json", st.critical_json())
        files = ["margins.nc", "critical_speeds.json"]
        if st.over_girder:
            write_json(tmp / "over_girder.json", dict(
                points=[p.to_json() for p in st.over_girder],
                modal_convergence=modal_convergence(st.over_girder),
                self_excited=st.self_excited))
            files.append("over_girder.json")
        if st.map is not None:
            write_netcdf(tmp / "critical_speed_map.nc", st.map)
            files.append("critical_speed_map.nc")
        figs = draw_figures(st, tmp)
        write_text(tmp / "stability_report.md", report_markdown(st, figs))
        files += figs + ["stability_report.md"]
    return files
