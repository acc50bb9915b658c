"""``maglev-ctrl study paper``, ``maglev-ctrl sweep`` and ``maglev-ctrl margins``."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ParameterError
from .common import (Parser, add_limit_flags, limited, load_params, output_folder, plural,
                     warn_if_large, with_overrides)

__all__ = ["register_study", "register_sweep", "register_margins"]


def _second_design(args):
    """``--gains FILE`` / ``--design robust`` (one of them), checked before any work: the
    second design's parameters (file), "robust", or None."""
    if args.gains is not None and args.design == "robust":
        raise ParameterError(f"--gains {args.gains} and --design robust both give the second "
                             "design: use one of them")
    if args.gains is None:
        return args.design
    from ..physics import parameters as prm

    if not str(args.gains).strip():
        raise ParameterError("--gains: give a parameter TOML file")
    return prm.load(args.gains)


def _design_line(name: str, d: dict) -> str:
    """One printed line per design: its gains and its claims' states."""
    g = d["gains"]
    states = ", ".join(
        f"{v['claim']} {v.get('state') or ('holds' if v['holds'] else 'does not hold')}"
        for v in d["verdicts"])
    return (f"  {name}: Kp = {g['kp']:.5g} V m/A, Ki = {g['ki']:.5g} V m/(A s), g_h = "
            f"{g['gap_gain']:.5g} A/m per m, g_d = {g['gap_rate_gain']:.5g} A s/m per m; claims "
            f"{states}")


def cmd_study_paper(args) -> int:
    from .. import paper_study

    second = _second_design(args)
    params = load_params(args)
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ParameterError(f"--workers = {args.workers} is out of range: allowed 1 to 1024")
    if not 1 <= args.seeds <= 1000:
        raise ParameterError(f"--seeds = {args.seeds} is out of range: allowed 1-1000")
    from ..studies.paper_checks import converged_step

    params = with_overrides(params, **{"simulation.dt_s": args.dt})    # range-checked
    dt = args.dt if args.dt is not None else converged_step(params)[0]
    out = output_folder(args.out)
    from ..solvers.budget import check_study

    warn_if_large(check_study(params, quick=args.quick, workers=args.workers, dt=dt,
                              seeds=args.seeds, designs=1 if second == "zn" else 2))
    res = paper_study(params, out, quick=args.quick, dt=args.dt, workers=args.workers,
                      scheduler=args.scheduler, progress=not args.no_progress, seeds=args.seeds,
                      gains=None if isinstance(second, str) else args.gains,
                      design="robust" if second == "robust" else "zn")
    print(f"paper study ({'quick' if args.quick else 'full grid'}, {plural(args.seeds, 'seed')}) "
          f"in {res.timings['total_s']:.1f} s:")
    for v in res.verdicts:
        state = v.get("state") or ("holds" if v["holds"] else "does not hold")
        print(f"  claim {v['claim']}: {state} -- {v['text']}")
    failed = getattr(res, "failures", None) or res.failed
    if failed:
        print(f"  {len(failed)} runs failed (listed in report.md and verdicts.json)")
    designs = getattr(res, "designs", None) or {}
    for key, name in (("zn", "Z-N design"), ("robust", "second design")):
        if key in designs:
            print(_design_line(name, designs[key]))
    print(f"  wrote {out / 'report.md'}, {out / 'sweep.nc'}, figures and {out / 'zn_report.md'}"
          + (f"; the second design in {out / 'robust'}" if "robust" in designs else ""))
    return 0


def register_study(sub) -> None:
    st = sub.add_parser("study", help="studies of the paper")
    ssub = st.add_subparsers(dest="study", required=True, parser_class=Parser)
    sp = ssub.add_parser("paper", help="the paper's numerical example: tune, sweep 100-700 "
                                       "km/h aero on/off, Figs. 5-7, verdicts on its claims")
    sp.add_argument("--params", help="parameter TOML file (default: the paper preset)")
    sp.add_argument("--out", default="out/paper", help="output folder")
    sp.add_argument("--quick", action="store_true", help="coarse grid (100 km/h steps)")
    sp.add_argument("--dt", type=float, default=None,
                    help="time step, s (default: the step that keeps the figures within 1 %%, "
                         "0.5 ms for the preset)")
    sp.add_argument("--seeds", type=int, default=8,
                    help="irregularity seeds of the main sweep, 1-1000 (default 8)")
    sp.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    sp.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT")
    sp.add_argument("--gains", default=None, metavar="FILE",
                    help="a second design: the whole [controller] section of this parameter "
                         "TOML (e.g. from 'maglev-ctrl design --write-params'); its runs in "
                         "OUT/robust, side by side in report.md")
    sp.add_argument("--design", choices=("zn", "robust"), default="zn",
                    help="robust: run the robust design (OUT/robust_design) as the second "
                         "design (not with --gains); default zn: the Z-N design only")
    sp.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_limit_flags(sp)
    sp.set_defaults(func=limited(cmd_study_paper))


def register_sweep(subparsers) -> None:
    """Add ``sweep`` to the ``maglev-ctrl`` subcommands."""
    sp = subparsers.add_parser(
        "sweep", help="resumable sweep over speed x aero x irregularity seed",
        description="Every (speed, aero, seed) run, saved one by one in DIR/runs; rerun with the "
                    "same --out to finish a sweep that stopped. Writes DIR/sweep.nc and "
                    "DIR/summary.json.")
    sp.add_argument("--speeds", required=True, help="START:STOP:STEP or one speed, km/h")
    sp.add_argument("--aero", choices=("on", "off", "both"), default="both",
                    help="aerodynamic loads (default both)")
    sp.add_argument("--seeds", type=int, default=None,
                    help="irregularity seeds 1..N (default: the parameters' own seed)")
    sp.add_argument("--params", help="parameter TOML file (default: the paper preset)")
    sp.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default: the number of CPUs)")
    sp.add_argument("--scheduler", default=None,
                    help="run on a Dask cluster: the scheduler's address, tcp://HOST:PORT")
    sp.add_argument("--no-progress", action="store_true", help="no progress bar")
    sp.add_argument("--out", required=True, help="output folder (resumed if it holds runs)")
    add_limit_flags(sp)
    sp.set_defaults(func=limited(cmd_sweep))


def cmd_sweep(args) -> int:
    import json

    from .. import run_sweep
    from .grid import parse_speeds

    speeds = parse_speeds(args.speeds, "--speeds")
    if args.seeds is not None and not 1 <= args.seeds <= 1_000_000:
        raise ParameterError(f"--seeds = {args.seeds} is out of range: allowed 1 to 1000000")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ParameterError(f"--workers = {args.workers} is out of range: allowed 1 to 1024")
    if args.scheduler is not None and not str(args.scheduler).strip():
        raise ParameterError("--scheduler: give the scheduler's address, tcp://HOST:PORT")
    params = load_params(args)
    aero = ("on", "off") if args.aero == "both" else (args.aero,)
    output_folder(args.out)
    from ..solvers.budget import check_sweep

    warn_if_large(check_sweep(params, speeds, runs_per_speed=len(aero) * (args.seeds or 1),
                              workers=None if args.scheduler else args.workers or os.cpu_count()))
    ds = run_sweep(params, speeds, aero=aero, seeds=args.seeds, out=args.out,
                   workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress)
    s = json.loads((Path(args.out) / "summary.json").read_text())
    ex = s["executor"]
    where = (f"Dask cluster {ex['scheduler']}" if ex["kind"] == "dask" else
             plural(ex["workers"], "worker")
             + (f" ({ex['start_method']})" if ex["start_method"] else ""))
    n = plural
    print(f"sweep: {n(s['n_runs'], 'run')} ({n(ds.sizes['speed_kmh'], 'speed')} x "
          f"{ds.sizes['aero']} aero x {n(ds.sizes['seed'], 'seed')}), {s['n_computed']} computed, "
          f"{s['n_reused']} reused, in {s['wall_time_s']:.1f} s on {where}: "
          f"{s['runs_per_second']:.3g} runs/s")
    if s["failed"]:
        print(f"  {s['n_failed']} failed:")
        for f in s["failed"]:
            print(f"    {f['speed_kmh']:g} km/h, aero {f['aero']}, seed {f['seed']}: {f['reason']}")
    out = Path(args.out)
    print(f"  wrote {out / 'sweep.nc'} and {out / 'summary.json'} (runs in {out / 'runs'})")
    return 0


def cmd_margins(args) -> int:
    import numpy as np

    from .. import stability_study, write_stability_study
    from ..physics import parameters as prm
    from .grid import parse_speeds

    params = load_params(args)
    speeds = parse_speeds(args.speeds, "--speeds", allow_zero=True)
    params = with_overrides(params, **{"aero.scale": args.aero_scale})
    gains = None
    if args.gains is not None:    # its whole [controller] section (the gap gains too)
        if not str(args.gains).strip():
            raise ParameterError("--gains: give a parameter TOML file")
        gains = prm.load(args.gains)
    out = output_folder(args.out)
    st = stability_study(params, speeds, gains, aero=not args.no_aero, at=args.at,
                   verify=not args.no_verify, progress=False if args.no_progress else None)
    files = write_stability_study(st, out)
    g, c = st.gains, st.params.controller
    print(f"margins over {speeds[0]:g}-{speeds[-1]:g} km/h ({len(speeds)} speeds, {st.at}, aero "
          f"{'on' if st.aero else 'off'}, aero.scale {params.aero.scale:g}); Kp = {g['kp']:.5g}, "
          f"Ki = {g['ki']:.5g}, Kd = {g['kd']:.5g}")
    src = f"the whole [controller] section of {args.gains}" if gains else "the parameters"
    print(f"  gains from {src}: these and g_h = {g['gap_gain']:.5g} A/m per m, g_d = "
          f"{g['gap_rate_gain']:.5g} A s/m per m, loop delay {c.loop_delay_s * 1e3:g} ms")
    ds = st.margins
    okm = ds.status.values == "ok"
    stable = okm & (ds.n_unstable.values == 0)
    if stable.any():
        d = ds.isel(speed_kmh=np.nonzero(stable)[0])
        print(f"  where stable: gain margins {float(d.gm_lower.min()):.3g}-{float(d.gm_lower.max()):.3g} "
              f"(lower), {float(d.gm_upper.min()):.3g}-{float(d.gm_upper.max()):.3g} (upper); phase "
              f"margin {float(d.pm_deg.min()):.3g}-{float(d.pm_deg.max()):.3g} deg; delay margin "
              f"{float(d.delay_margin_s.min()) * 1e3:.3g}-{float(d.delay_margin_s.max()) * 1e3:.3g} ms")
    if (okm & ~stable).any():
        print(f"  closed loop unstable at {int((okm & ~stable).sum())} speed(s)")
    if (~okm).any():
        print(f"  no trimmed equilibrium at {int((~okm).sum())} speed(s) (status/reason in margins.nc)")
    if not st.critical:
        print("  no critical speed in the range")
    for c in st.critical:
        ver = "" if not c.verification else {
            True: " (confirmed by the nonlinear runs)", False: " (NOT confirmed by the runs)",
            None: " (runs inconclusive, see the report)"}[c.verification["confirmed"]]
        print(f"  {c.speed_kmh:.2f} km/h: {c.kind}, {c.failure_mode}, {c.mode}{ver}")
    for sentence in st.self_excited:
        print(f"  self-excited vehicle-guideway vibration: {sentence}")
    if st.over_girder and not st.self_excited:
        print("  over the girder: stable at every position and speed checked")
    print(f"  wrote {', '.join(str(out / f) for f in files)}")
    return 0


def register_margins(subparsers) -> None:
    """Add ``margins`` to the ``maglev-ctrl`` subcommands (``subparsers`` from
    ``add_subparsers``)."""
    mp = subparsers.add_parser("margins", help="stability margins and critical speeds vs speed")
    mp.add_argument("--speeds", required=True,
                    help="speed grid START:STOP:STEP (or one speed), km/h, 0-2000")
    mp.add_argument("--params", help="parameter TOML file (default: the paper preset)")
    mp.add_argument("--gains", help="parameter TOML whose whole [controller] section is used "
                                    "(Kp, Ki, Kd, g_h, g_d, loop delay; e.g. from 'maglev-ctrl "
                                    "tune --write-params' or 'design --write-params')")
    mp.add_argument("--aero-scale", type=float, default=None,
                    help="factor on both aerodynamic coefficient tables (aero.scale)")
    mp.add_argument("--at", choices=("approach", "midspan"), default="approach",
                    help="operating point of the linearisation (default approach)")
    mp.add_argument("--no-aero", action="store_true", help="aerodynamic loads off")
    mp.add_argument("--no-verify", action="store_true",
                    help="skip the nonlinear runs at the critical speeds")
    mp.add_argument("--no-progress", action="store_true", help="no progress bars")
    mp.add_argument("--out", default="out/margins", help="output folder")
    mp.set_defaults(func=cmd_margins)
