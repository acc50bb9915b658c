"""``maglev-ctrl simulate`` and ``maglev-ctrl verify moving-force``."""

from __future__ import annotations

import sys

from .common import (Parser, add_limit_flags, check_flag, limited, load_params, output_folder,
                     warn_if_large, with_overrides)

#: largest moving force of ``verify moving-force``, N (either sign)
FORCE_MAX_N = 1e9

__all__ = ["register"]


def cmd_simulate(args) -> int:
    from .. import Model, simulate
    from ..errors import RunInterrupted
    from ..solvers.budget import check_run

    params = with_overrides(load_params(args), **{"simulation.speed_kmh": args.speed,
                                                  "simulation.dt_s": args.dt,
                                                  "aero.enabled": args.aero})
    out = output_folder(args.out)
    warn_if_large(check_run(params, integrator=args.integrator, output=True))   # before work
    try:
        run = simulate(Model(params), integrator=args.integrator, progress=args.progress)
    except RunInterrupted as exc:      # Ctrl-C / SIGTERM while stepping: keep what was done
        if exc.result is not None:
            _write_run(exc.result, out)
        raise
    _write_run(run, out)
    if run.error is not None:
        raise run.error
    return 0


def _write_run(run, out) -> None:
    """``summary.json`` and ``timeseries.nc`` of a run (complete or not), its warnings on
    stderr and its figures on stdout."""
    from ..files import write_json, write_netcdf
    from ..physics import parameters as prm

    summary = run.summary.to_json()
    summary["assumptions"] = list(prm.NOT_IN_PAPER)
    summary["errata_applied"] = list(prm.PAPER_ERRATA)
    write_netcdf(out / "timeseries.nc", run.dataset)
    write_json(out / "summary.json", summary)
    s = run.summary
    for warning in s.warnings:
        print(f"maglev-ctrl: warning: {warning}", file=sys.stderr)
    print(f"{s.integrator} run at {s.speed_kmh:g} km/h, aero {'on' if s.aero else 'off'}, "
          f"dt {s.dt * 1e3:g} ms, {s.steps} steps in {s.wall_time_s:.2f} s"
          + ("" if s.completed else f" (stopped: {s.stopped})"))
    why = s.not_reached.get("a_mid_max_departure")
    girder = (f"{s.a_mid_max_departure:.4g} m/s^2" if why is None else f"not reached ({why})")
    print(f"  car body a_v,max {s.a_v_max:.4g} m/s^2 (eq 15); departure midspan a_max "
          f"{girder}; gap {s.gap_min * 1e3:.2f}-{s.gap_max * 1e3:.2f} mm")
    print(f"  wrote {out / 'summary.json'} and {out / 'timeseries.nc'}")


def cmd_verify_moving_force(args) -> int:
    from .. import Model, moving_force
    from ..files import write_netcdf
    from ..solvers.budget import check_moving_force

    params = with_overrides(load_params(args), **{"simulation.speed_kmh": args.speed,
                                                  "simulation.dt_s": args.dt})
    check_flag("--force", args.force, -FORCE_MAX_N, FORCE_MAX_N, "N")
    out = output_folder(args.out)
    warn_if_large(check_moving_force(params, params.simulation.speed_kmh))
    ds = moving_force(Model(params), params.simulation.speed_kmh, args.force)
    write_netcdf(out / "moving_force.nc", ds)
    print(f"span 1 under {args.force:g} N at {args.speed:g} km/h: peak midspan deflection "
          f"{float(abs(ds.midspan_deflection).max()) * 1e3:.4f} mm; max difference to the closed "
          f"form {ds.attrs['max_error_rel_peak'] * 100:.3f} % of the peak")
    print(f"  wrote {out / 'moving_force.nc'}")
    return 0


def register(sub) -> None:
    sim = sub.add_parser("simulate", help="one closed-loop run over the guideway")
    sim.add_argument("--speed", type=float, default=None, help="speed, km/h (default: params)")
    g = sim.add_mutually_exclusive_group()
    g.add_argument("--aero", dest="aero", action="store_true", default=None,
                   help="aerodynamic lift and moment on")
    g.add_argument("--no-aero", dest="aero", action="store_false", help="aerodynamics off")
    sim.add_argument("--params", help="parameter TOML file (default: the paper preset)")
    sim.add_argument("--dt", type=float, default=None, help="time step, s (default 1e-3)")
    sim.add_argument("--integrator", choices=("newmark", "idas"), default="newmark")
    sim.add_argument("--out", default="out/simulate", help="output folder")
    sim.add_argument("--no-progress", dest="progress", action="store_const", const=False,
                     default=None, help="no progress bar (default: on a terminal, for runs "
                     "longer than a few seconds)")
    add_limit_flags(sim)
    sim.set_defaults(func=limited(cmd_simulate))

    ver = sub.add_parser("verify", help="closed-form checks")
    vsub = ver.add_subparsers(dest="check", required=True, parser_class=Parser)
    mf = vsub.add_parser("moving-force", help="girder alone under a constant moving force")
    mf.add_argument("--speed", type=float, required=True, help="speed, km/h")
    mf.add_argument("--force", type=float, required=True,
                    help=f"force, N (downward; |force| <= {FORCE_MAX_N:g})")
    mf.add_argument("--params", help="parameter TOML file")
    mf.add_argument("--dt", type=float, default=None, help="time step, s")
    mf.add_argument("--out", default="out/verify", help="output folder")
    add_limit_flags(mf)
    mf.set_defaults(func=limited(cmd_verify_moving_force))
