"""``maglev-ctrl simulate`` and ``maglev-ctrl verify moving-force``."""

from __future__ import annotations

import math

from ..errors import ParameterError
from .common import Parser, load_params, output_folder, with_overrides

__all__ = ["register"]


def cmd_simulate(args) -> int:
    from .. import Model, simulate
    from ..files import write_json, write_netcdf
    from ..physics import parameters as prm

    params = with_overrides(load_params(args), **{"simulation.speed_kmh": args.speed,
                                                  "simulation.dt_s": args.dt,
                                                  "aero.enabled": args.aero})
    out = output_folder(args.out)
    run = simulate(Model(params), integrator=args.integrator)
    summary = run.summary.to_json()
    summary["assumptions"] = list(prm.NOT_IN_PAPER)
    summary["errata_applied"] = list(prm.PAPER_ERRATA)
    write_netcdf(out / "timeseries.nc", run.dataset)
    write_json(out / "summary.json", summary)
    s = run.summary
    print(f"{s.integrator} run at {s.speed_kmh:g} km/h, aero {'on' if s.aero else 'off'}, "
          f"dt {s.dt * 1e3:g} ms, {s.steps} steps in {s.wall_time_s:.2f} s")
    print(f"  car body a_v,max {s.a_v_max:.4g} m/s^2 (eq 15); departure midspan a_max "
          f"{s.a_mid_max_departure:.4g} m/s^2; gap {s.gap_min * 1e3:.2f}-"
          f"{s.gap_max * 1e3:.2f} mm")
    print(f"  wrote {out / 'summary.json'} and {out / 'timeseries.nc'}")
    if run.error is not None:
        raise run.error
    return 0


def cmd_verify_moving_force(args) -> int:
    from .. import Model, moving_force
    from ..files import write_netcdf

    params = with_overrides(load_params(args), **{"simulation.speed_kmh": args.speed,
                                                  "simulation.dt_s": args.dt})
    if not math.isfinite(args.force):
        raise ParameterError(f"--force = {args.force!r} must be a finite number (N)")
    out = output_folder(args.out)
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
    sim.set_defaults(func=cmd_simulate)

    ver = sub.add_parser("verify", help="closed-form checks")
    vsub = ver.add_subparsers(dest="check", required=True, parser_class=Parser)
    mf = vsub.add_parser("moving-force", help="girder alone under a constant moving force")
    mf.add_argument("--speed", type=float, required=True, help="speed, km/h")
    mf.add_argument("--force", type=float, required=True, help="force, N (downward)")
    mf.add_argument("--params", help="parameter TOML file")
    mf.add_argument("--dt", type=float, default=None, help="time step, s")
    mf.add_argument("--out", default="out/verify", help="output folder")
    mf.set_defaults(func=cmd_verify_moving_force)
