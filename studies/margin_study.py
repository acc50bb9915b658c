"""Numerical examples: stability margins and critical speeds of the EMS levitation loop
under steady aerodynamic load.

    python studies/margin_study.py [--out out/margin_study] [--quick]

Everything goes through the package API (``maglev_ctrl.stability``); the method is in
``docs/stability.md``, which quotes the numbers this script writes (``summary.md``,
``summary.json`` and one study folder per example).

Example 1. The preset vehicle (``paper`` parameters, Z-N gains Kp = 56.25 V m/A,
    Ki = 8165 V m/(A s)) on the rigid approach, 0-1000 km/h: gain, phase and delay margins,
    peak sensitivity and the closed-loop eigenvalues at each speed, with the shipped
    (illustrative) aerodynamic table; the same without aerodynamics for reference.
Example 2. Critical speeds of the preset: every eigenvalue crossing and the lock-up speed
    in 0-1000 km/h, then the search extended to 2000 km/h to say where they are.
Example 3. Sensitivity to the unknown aerodynamic table: the first critical speed over the
    aero scale and a factor on the controller gains, for the shipped table and for the same
    table with the lift reversed (downward).
Example 4. Each failure mode of Wu et al. (2021) made to appear on purpose, located and
    verified by nonlinear runs: a static divergence (a pure nose-up pitching-moment
    slope), a dynamic instability (downward lift, gains near their upper margin) and a
    lock-up where a magnet force falls to zero (strong gap feedback).
Example 5. The operating point on a girder's midspan (mode shapes frozen there).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from maglev_ctrl import stability
from maglev_ctrl.aero import load_table
from maglev_ctrl.cli import write_json
from maglev_ctrl.parameters import paper

PRESET_SPEEDS = np.arange(0.0, 1001.0, 10.0)
SELECTED = (0.0, 300.0, 500.0, 700.0)
MAP_SCALES = (0.5, 1.0, 2.0, 2.5, 4.0, 8.0, 16.0)
MAP_FACTORS = (0.16, 0.5, 1.0, 1.5, 1.8)


def margins_row(ds, v):
    r = ds.sel(speed_kmh=v)
    return dict(speed_kmh=float(v), status=str(r.status.values),
                **{k: float(r[k]) for k in ("gm_lower", "gm_upper", "pm_deg", "delay_margin_s",
                                             "ms", "max_real_eig", "max_real_eig_vehicle",
                                             "lift_to_weight", "gap_min_m", "force_min_N")})


def brief(cs):
    v = cs.verification or {}
    return dict(speed_kmh=cs.speed_kmh, kind=cs.kind, failure_mode=cs.failure_mode, mode=cs.mode,
                load=cs.steady.get("load"), lift_to_weight=cs.steady.get("lift_to_weight"),
                confirmed=v.get("confirmed"),
                below=None if "below" not in v else {k: v["below"].get(k) for k in (
                    "speed_kmh", "status", "linear_growth_rate_1_s", "growth_rate_1_s",
                    "amplitude_ratio")},
                above=None if "above" not in v else {k: v["above"].get(k) for k in (
                    "speed_kmh", "status", "linear_growth_rate_1_s", "growth_rate_1_s",
                    "amplitude_ratio")})


def write_table(path: Path, rows):
    header = "alpha_deg,C_y,C_M\n"
    path.write_text(header + "".join(f"{a:g},{cy:g},{cm:g}\n" for a, cy, cm in rows))
    return str(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/margin_study")
    ap.add_argument("--quick", action="store_true", help="coarser speed grid (50 km/h)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    speeds = np.arange(0.0, 1001.0, 50.0) if args.quick else PRESET_SPEEDS
    t0 = time.perf_counter()
    P = paper()
    summary = {}

    # Example 1 and 2: the preset, 0-1000 km/h, with the critical-speed map of example 3
    print("Example 1-3: the preset vehicle, 0-1000 km/h")
    st = stability.run_study(P, speeds, map_scales=MAP_SCALES, map_factors=MAP_FACTORS,
                             map_speeds_kmh=[0.0, 1000.0])
    stability.write_study(st, out / "preset")
    summary["preset_margins"] = [margins_row(st.margins, v) for v in SELECTED]
    summary["preset_critical_below_1000"] = [brief(c) for c in st.critical]
    ref = stability.margins_vs_speed(P, SELECTED, aero=False)
    summary["preset_margins_no_aero"] = [margins_row(ref, v) for v in SELECTED]
    ext = stability.critical_speeds(P, [0.0, 2000.0], verify=True)
    summary["preset_critical_to_2000"] = [brief(c) for c in ext]
    write_json(out / "preset" / "critical_speeds_to_2000kmh.json", [c.to_json() for c in ext])
    mp = st.map
    summary["map_shipped_table"] = dict(
        aero_scale=mp.aero_scale.values.tolist(), gain_factor=mp.gain_factor.values.tolist(),
        first_critical_speed_kmh=mp.first_critical_speed_kmh.values.tolist(),
        first_kind=mp.first_kind.values.tolist())

    # Example 3 (continued): the same table with the lift reversed (downward)
    tables = out / "tables"
    tables.mkdir(exist_ok=True)
    tab = load_table("")
    flipped = write_table(tables / "shipped_lift_reversed.csv",
                          zip(tab.alpha_deg, -tab.c_y, tab.c_m))
    mp2 = stability.critical_speed_map(P.replace(**{"aero.table": flipped}), MAP_SCALES,
                                       MAP_FACTORS, [0.0, 1000.0])
    summary["map_lift_reversed"] = dict(
        aero_scale=mp2.aero_scale.values.tolist(), gain_factor=mp2.gain_factor.values.tolist(),
        first_critical_speed_kmh=mp2.first_critical_speed_kmh.values.tolist(),
        first_kind=mp2.first_kind.values.tolist())
    from maglev_ctrl.cli import write_netcdf
    write_netcdf(out / "preset" / "critical_speed_map_lift_reversed.nc", mp2)

    # Example 4: each failure mode on purpose
    print("Example 4: each failure mode, synthetic")
    coarse = np.arange(0.0, 1001.0, 100.0)
    cases = {
        "divergence": (P.replace(**{"aero.table": write_table(
            tables / "pitch_moment_only.csv", [(-10, 0, -0.1), (10, 0, 0.1)]), "aero.scale": 10.0}),
            None),
        "flutter": (P.replace(**{"aero.table": write_table(
            tables / "downward_lift.csv", [(-10, -0.15, 0), (10, -0.15, 0)]), "aero.scale": 50.0}),
            dict(kp=1.7 * P.controller.kp, ki=1.7 * P.controller.ki)),
        "lock-up": (P.replace(**{"aero.scale": 10.0, "controller.gap_gain": 4.5e4}), None),
    }
    summary["synthetic"] = {}
    for name, (Pc, gains) in cases.items():
        sc = stability.run_study(Pc, coarse, gains=gains)
        stability.write_study(sc, out / f"synthetic_{name}")
        summary["synthetic"][name] = [brief(c) for c in sc.critical]

    # Example 5: the midspan operating point
    print("Example 5: midspan")
    mid = stability.margins_vs_speed(P, SELECTED, at="midspan")
    summary["preset_margins_midspan"] = [margins_row(mid, v) for v in SELECTED]
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    (out / "summary.md").write_text(summary_markdown(summary))
    print((out / "summary.md").read_text())
    return 0


def summary_markdown(s: dict) -> str:
    L = ["# Margin study: numbers\n", "## Margins of the preset (approach, aero on)\n",
         "| speed (km/h) | lift/weight | smallest gap (mm) | gm lower | gm upper | PM (deg) | DM (ms) | Ms | max Re vehicle (1/s) |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in s["preset_margins"]:
        L.append(f"| {r['speed_kmh']:g} | {r['lift_to_weight']:.3f} | {r['gap_min_m'] * 1e3:.2f} | "
                 f"{r['gm_lower']:.4f} | {r['gm_upper']:.4f} | {r['pm_deg']:.2f} | "
                 f"{r['delay_margin_s'] * 1e3:.3f} | {r['ms']:.3f} | {r['max_real_eig_vehicle']:.3f} |")
    for key, title in (("preset_margins_no_aero", "without aerodynamics"),
                       ("preset_margins_midspan", "at a girder's midspan, aero on")):
        L += ["", f"## Margins {title}\n", "| speed (km/h) | gm lower | gm upper | PM (deg) | DM (ms) | Ms |",
              "|---|---|---|---|---|---|"]
        for r in s[key]:
            L.append(f"| {r['speed_kmh']:g} | {r['gm_lower']:.4f} | {r['gm_upper']:.4f} | "
                     f"{r['pm_deg']:.2f} | {r['delay_margin_s'] * 1e3:.3f} | {r['ms']:.3f} |")
    L += ["", "## Critical speeds of the preset\n"]
    for key, rng in (("preset_critical_below_1000", "0-1000"), ("preset_critical_to_2000", "0-2000")):
        cs = s[key]
        L.append(f"* {rng} km/h: " + ("none" if not cs else "; ".join(
            f"{c['speed_kmh']:.1f} km/h {c['kind']} ({c['failure_mode']}, {c['mode']}, "
            f"{c['load']}, lift/weight {c['lift_to_weight']:.3f}, runs confirm: {c['confirmed']})"
            for c in cs)))
    for key, title in (("map_shipped_table", "shipped table"), ("map_lift_reversed", "lift reversed")):
        m = s[key]
        L += ["", f"## First critical speed (km/h) in 0-1000 km/h, {title}\n",
              "| aero.scale \\ gain factor | " + " | ".join(f"{f:g}" for f in m["gain_factor"]) + " |",
              "|---" * (len(m["gain_factor"]) + 1) + "|"]
        for sc, row, kinds in zip(m["aero_scale"], m["first_critical_speed_kmh"], m["first_kind"]):
            L.append(f"| {sc:g} | " + " | ".join(
                "-" if (z is None or z != z) else f"{z:.0f} {k}" for z, k in zip(row, kinds)) + " |")
    L += ["", "## Synthetic cases\n"]
    for name, cs in s["synthetic"].items():
        for c in cs:
            b, a = c["below"] or {}, c["above"] or {}
            L.append(f"* {name}: {c['speed_kmh']:.2f} km/h {c['kind']} ({c['failure_mode']}, "
                     f"{c['mode']}); runs below/above: {b.get('status')} / {a.get('status')}, "
                     f"growth rate measured {b.get('growth_rate_1_s')} / {a.get('growth_rate_1_s')} "
                     f"vs linear {b.get('linear_growth_rate_1_s')} / {a.get('linear_growth_rate_1_s')} "
                     f"1/s; confirmed: {c['confirmed']}")
    L.append(f"\nWall time {s['wall_time_s']:.0f} s.\n")
    return "\n".join(L)


if __name__ == "__main__":
    raise SystemExit(main())
