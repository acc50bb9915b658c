"""The numerical examples of ``docs/stability.md`` (run by ``studies/margin_study.py``).

This module owns :func:`margin_study`, which runs the examples through the stability study's
entry points (:mod:`.stability_study` and the functions it builds on) and writes each study
with :func:`~.stability_report.write_study`, and the summary it returns and writes
(``summary.json``; ``summary.md``, the numbers as Markdown tables: :func:`_study_markdown`).

Units: speeds km/h, gaps m (mm in the tables), delay margins s (ms in the tables), growth
rates 1/s.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import xarray as xr

from ..files import write_json, write_netcdf, write_text
from ..physics import parameters as prm
from ..render import fmt, md_table
from .stability_critical import CriticalSpeed, critical_speed_map
from .stability_report import write_study
from .stability_scan import MARGIN_VARS, margins_vs_speed
from .stability_study import critical_speeds, run_study

__all__ = ["margin_study", "STUDY_SELECTED_KMH", "STUDY_MAP_SCALES", "STUDY_MAP_FACTORS"]

#: the speeds (km/h) whose margins the summary lists
STUDY_SELECTED_KMH = (0.0, 300.0, 500.0, 700.0)
#: the sensitivity map's aero scales and factors on the gains
STUDY_MAP_SCALES = (0.5, 1.0, 2.0, 2.5, 4.0, 8.0, 16.0)
STUDY_MAP_FACTORS = (0.16, 0.5, 1.0, 1.5, 1.8)


# ---- the summary's records ------------------------------------------------------------------------

def _study_row(ds: xr.Dataset, v: float) -> dict:
    """The margins and steady state at ``v`` km/h of a :func:`margins_vs_speed` Dataset."""
    r = ds.sel(speed_kmh=v)
    return dict(speed_kmh=float(v), status=str(r.status.values),
                **{k: float(r[k]) for k in MARGIN_VARS + ("max_real_eig_vehicle", "lift_to_weight",
                                                         "gap_min_m", "force_min_N")})


def _study_brief(cs: CriticalSpeed) -> dict:
    """A critical speed in brief, with the runs' status and growth rates below and above."""
    v = cs.verification or {}
    keys = ("speed_kmh", "status", "linear_growth_rate_1_s", "growth_rate_1_s", "amplitude_ratio")
    return dict(speed_kmh=cs.speed_kmh, kind=cs.kind, failure_mode=cs.failure_mode, mode=cs.mode,
                load=cs.steady.get("load"), lift_to_weight=cs.steady.get("lift_to_weight"),
                confirmed=v.get("confirmed"),
                below={k: v["below"].get(k) for k in keys} if "below" in v else None,
                above={k: v["above"].get(k) for k in keys} if "above" in v else None)


def _study_map(mp: xr.Dataset) -> dict:
    """A :func:`critical_speed_map` Dataset as lists."""
    return dict(aero_scale=mp.aero_scale.values.tolist(), gain_factor=mp.gain_factor.values.tolist(),
                first_critical_speed_kmh=mp.first_critical_speed_kmh.values.tolist(),
                first_kind=mp.first_kind.values.tolist())


def _write_table(path: Path, rows) -> str:
    """An aerodynamic table (rows of alpha_deg, C_y, C_M) written as CSV; returns its path."""
    write_text(path, "alpha_deg,C_y,C_M\n" + "".join(f"{a:g},{cy:g},{cm:g}\n" for a, cy, cm in rows))
    return str(path)


# ---- the examples ---------------------------------------------------------------------------------

def _preset_examples(params: prm.Parameters, out: Path, *, quick: bool,
                     progress: bool | None) -> dict:
    """Examples 1-3 on the preset: margins with and without aero, the critical speeds to
    1000 and 2000 km/h, the map for the shipped table and with the lift reversed."""
    from ..physics.aero import load_table

    speeds = np.arange(0.0, 1001.0, 50.0 if quick else 10.0)
    sel = STUDY_SELECTED_KMH
    summary: dict = {}
    st = run_study(params, speeds, map_scales=STUDY_MAP_SCALES, map_factors=STUDY_MAP_FACTORS,
                   map_speeds_kmh=[0.0, 1000.0], progress=progress)
    write_study(st, out / "preset")
    summary["preset_margins"] = [_study_row(st.margins, v) for v in sel]
    summary["preset_critical_below_1000"] = [_study_brief(c) for c in st.critical]
    ref = margins_vs_speed(params, sel, aero=False, progress=progress)
    summary["preset_margins_no_aero"] = [_study_row(ref, v) for v in sel]
    ext = critical_speeds(params, [0.0, 2000.0], verify=True, progress=progress)
    summary["preset_critical_to_2000"] = [_study_brief(c) for c in ext]
    write_json(out / "preset" / "critical_speeds_to_2000kmh.json", [c.to_json() for c in ext])
    summary["map_shipped_table"] = _study_map(st.map)
    # example 3, continued: the lift reversed
    tables = out / "tables"
    tables.mkdir(exist_ok=True)
    tab = load_table(params.aero.table)
    flipped = _write_table(tables / "lift_reversed.csv", zip(tab.alpha_deg, -tab.c_y, tab.c_m))
    mp2 = critical_speed_map(params.replace(**{"aero.table": flipped}), STUDY_MAP_SCALES,
                             STUDY_MAP_FACTORS, [0.0, 1000.0], progress=progress)
    write_netcdf(out / "preset" / "critical_speed_map_lift_reversed.nc", mp2)
    summary["map_lift_reversed"] = _study_map(mp2)
    return summary


def _synthetic_examples(params: prm.Parameters, out: Path, *, progress: bool | None) -> dict:
    """Example 4: each failure mode made to appear on purpose, in ``out/synthetic_*/``."""
    tables = out / "tables"
    tables.mkdir(exist_ok=True)
    c = params.controller
    cases = {
        "divergence": (params.replace(**{"aero.table": _write_table(
            tables / "pitch_moment_only.csv", [(-10, 0, -0.1), (10, 0, 0.1)]), "aero.scale": 10.0}),
            None),
        "flutter": (params.replace(**{"aero.table": _write_table(
            tables / "downward_lift.csv", [(-10, -0.15, 0), (10, -0.15, 0)]), "aero.scale": 50.0}),
            dict(kp=1.7 * c.kp, ki=1.7 * c.ki)),
        "lock-up": (params.replace(**{"aero.scale": 10.0, "controller.gap_gain": 4.5e4}), None),
    }
    synthetic = {}
    for name, (pc, gains) in cases.items():
        sc = run_study(pc, np.arange(0.0, 1001.0, 100.0), gains=gains, progress=progress)
        write_study(sc, out / f"synthetic_{name}")
        synthetic[name] = [_study_brief(x) for x in sc.critical]
    return synthetic


def margin_study(params: prm.Parameters, out: Path, quick: bool = False,
                 progress: bool | None = None) -> dict:
    """The numerical examples of ``docs/stability.md`` on ``params`` (the preset), written
    into ``out``; returns the summary (also ``out/summary.json`` and ``out/summary.md``).

    1. margins vs speed on the approach, 0-1000 km/h every 10 km/h (50 with ``quick``), aero
       on, and at the selected speeds without aero (``preset/``);
    2. every critical speed in 0-1000 km/h (verified), and the search extended to 2000 km/h;
    3. the first critical speed over aero scale x a factor on the gains, for the shipped
       table and for the same table with the lift reversed;
    4. each failure mode made to appear (``synthetic_*/``): a divergence (pure nose-up
       moment slope, scale 10), a flutter (downward lift, scale 50, gains x 1.7) and a
       force-zero lock-up (g_h = 4.5e4 A/m per m, scale 10);
    5. the margins at a girder's midspan at the selected speeds.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary = _preset_examples(params, out, quick=quick, progress=progress)
    summary["synthetic"] = _synthetic_examples(params, out, progress=progress)
    # example 5: the midspan operating point
    mid = margins_vs_speed(params, STUDY_SELECTED_KMH, at="midspan", progress=progress)
    summary["preset_margins_midspan"] = [_study_row(mid, v) for v in STUDY_SELECTED_KMH]
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    write_text(out / "summary.md", _study_markdown(summary))
    return summary


# ---- summary.md ----------------------------------------------------------------------------------

def _margin_tables(s: dict) -> list[str]:
    L = ["## Margins on the approach, aero on\n"]
    L += md_table(["speed (km/h)", "lift/weight", "smallest gap (mm)", "gm lower", "gm upper",
                   "PM (deg)", "DM (ms)", "Ms", "max Re vehicle (1/s)"],
                  [[f"{r['speed_kmh']:g}", f"{r['lift_to_weight']:.3f}", f"{r['gap_min_m'] * 1e3:.2f}",
                    f"{r['gm_lower']:.4f}", f"{r['gm_upper']:.4f}", f"{r['pm_deg']:.2f}",
                    f"{r['delay_margin_s'] * 1e3:.3f}", f"{r['ms']:.3f}",
                    f"{r['max_real_eig_vehicle']:.3f}"] for r in s["preset_margins"]])
    for key, title in (("preset_margins_no_aero", "without aerodynamics"),
                       ("preset_margins_midspan", "at a girder's midspan, aero on")):
        L += ["", f"## Margins {title}\n"]
        L += md_table(["speed (km/h)", "gm lower", "gm upper", "PM (deg)", "DM (ms)", "Ms"],
                      [[f"{r['speed_kmh']:g}", f"{r['gm_lower']:.4f}", f"{r['gm_upper']:.4f}",
                        f"{r['pm_deg']:.2f}", f"{r['delay_margin_s'] * 1e3:.3f}", f"{r['ms']:.3f}"]
                       for r in s[key]])
    return L


def _critical_lines(s: dict) -> list[str]:
    L = ["", "## Critical speeds\n"]
    for key, rng in (("preset_critical_below_1000", "0-1000"), ("preset_critical_to_2000", "0-2000")):
        cs = s[key]
        L.append(f"* {rng} km/h: " + ("none" if not cs else "; ".join(
            f"{x['speed_kmh']:.1f} km/h {x['kind']} ({x['failure_mode']}, {x['mode']}, {x['load']}, "
            f"lift/weight {x['lift_to_weight']:.3f}, confirmed by the runs: {x['confirmed']})"
            for x in cs)))
    return L


def _map_tables(s: dict) -> list[str]:
    L = []
    for key, title in (("map_shipped_table", "table as given"), ("map_lift_reversed", "lift reversed")):
        m = s[key]
        L += ["", f"## First critical speed (km/h) in 0-1000 km/h, {title}\n"]
        rows = [[f"{sc:g}", *("-" if (z is None or z != z) else f"{z:.0f} {k}" for z, k in zip(row, kinds))]
                for sc, row, kinds in zip(m["aero_scale"], m["first_critical_speed_kmh"], m["first_kind"])]
        L += md_table(["aero.scale \\ gain factor", *(f"{f:g}" for f in m["gain_factor"])], rows)
    return L


def _synthetic_lines(s: dict) -> list[str]:
    L = ["", "## Synthetic cases\n"]
    for name, cs in s["synthetic"].items():
        for x in cs:
            b, a = x["below"] or {}, x["above"] or {}
            rates = (f"; growth rate below / above: linear {fmt(b.get('linear_growth_rate_1_s'), '.3g')} / "
                     f"{fmt(a.get('linear_growth_rate_1_s'), '.3g')}, measured "
                     f"{fmt(b.get('growth_rate_1_s'), '.3g')} / {fmt(a.get('growth_rate_1_s'), '.3g')} 1/s"
                     if b.get("linear_growth_rate_1_s") is not None else "")
            L.append(f"* {name}: {x['speed_kmh']:.2f} km/h {x['kind']} ({x['failure_mode']}, {x['mode']}); "
                     f"runs below / above: {b.get('status')} / {a.get('status')}{rates}; "
                     f"confirmed: {x['confirmed']}")
    return L


def _study_markdown(s: dict) -> str:
    """``summary.md``: the summary of :func:`margin_study` as Markdown."""
    L = ["# Margin study: the numbers\n"]
    L += _margin_tables(s) + _critical_lines(s) + _map_tables(s) + _synthetic_lines(s)
    L.append(f"\nWall time {s['wall_time_s']:.0f} s.\n")
    return "\n".join(L)
