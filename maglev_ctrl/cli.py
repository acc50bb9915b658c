"""The ``maglev-ctrl`` command line.

    maglev-ctrl simulate --speed KMH [--aero | --no-aero] [--params FILE] [--dt S]
                         [--integrator newmark|idas] [--out DIR]
    maglev-ctrl verify moving-force --speed KMH --force N [--params FILE] [--out DIR]
    maglev-ctrl params show [--preset paper | --params FILE]
    maglev-ctrl params check FILE

User errors print one line ``maglev-ctrl: error: ...`` and exit 2; magnet-rail contact exits
3 and Newton non-convergence 4, after writing what was computed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from . import __version__
from . import parameters as prm
from .errors import MaglevError, ParameterError

__all__ = ["main", "build_parser"]


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename (no half files)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_json(path: Path, data: dict) -> None:
    _atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(data, indent=2) + "\n"))


def write_netcdf(path: Path, ds) -> None:
    """NetCDF3 through scipy (no extra dependency); units are in the attributes."""
    _atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="scipy"))


def _load_params(args) -> prm.Parameters:
    if getattr(args, "params", None):
        return prm.load(args.params)
    return prm.PRESETS[getattr(args, "preset", None) or "paper"]()


def _with(params: prm.Parameters, **dotted) -> prm.Parameters:
    """Apply command-line overrides through the same validation as the files."""
    given = {k: v for k, v in dotted.items() if v is not None}
    return params.replace(**given) if given else params


# ---- commands ----------------------------------------------------------------------------------

def cmd_simulate(args) -> int:
    params = _with(_load_params(args), **{"simulation.speed_kmh": args.speed,
                                          "simulation.dt_s": args.dt, "aero.enabled": args.aero})
    from .integrate import simulate
    from .model import Model

    model = Model(params)
    run = simulate(model, integrator=args.integrator)
    out = Path(args.out)
    summary = dict(run.summary)
    summary["assumptions"] = list(prm.NOT_IN_PAPER)
    summary["errata_applied"] = list(prm.PAPER_ERRATA)
    write_netcdf(out / "timeseries.nc", run.dataset)
    write_json(out / "summary.json", summary)
    s = run.summary
    print(f"{s['integrator']} run at {s['speed_kmh']:g} km/h, aero {'on' if s['aero'] else 'off'}, "
          f"dt {s['dt'] * 1e3:g} ms, {s['steps']} steps in {s['wall_time_s']:.2f} s")
    print(f"  car body a_v,max {s['a_v_max']:.4g} m/s^2 (eq 15); departure midspan a_max "
          f"{s['a_mid_max_departure']:.4g} m/s^2; gap {s['gap_min'] * 1e3:.2f}-"
          f"{s['gap_max'] * 1e3:.2f} mm")
    print(f"  wrote {out / 'summary.json'} and {out / 'timeseries.nc'}")
    if run.error is not None:
        raise run.error
    return 0


def cmd_verify_moving_force(args) -> int:
    params = _with(_load_params(args), **{"simulation.speed_kmh": args.speed,
                                          "simulation.dt_s": args.dt})
    if not (args.force == args.force) or abs(args.force) == float("inf"):
        raise ParameterError(f"--force = {args.force!r} must be a finite number (N)")
    from .model import Model
    from .verify import moving_force

    ds = moving_force(Model(params), params.simulation.speed_kmh, args.force)
    out = Path(args.out)
    write_netcdf(out / "moving_force.nc", ds)
    print(f"span 1 under {args.force:g} N at {args.speed:g} km/h: peak midspan deflection "
          f"{float(abs(ds.midspan_deflection).max()) * 1e3:.4f} mm; max difference to the closed "
          f"form {ds.attrs['max_error_rel_peak'] * 100:.3f} % of the peak")
    print(f"  wrote {out / 'moving_force.nc'}")
    return 0


def cmd_params_show(args) -> int:
    sys.stdout.write(prm.dumps(_load_params(args)))
    return 0


def cmd_params_check(args) -> int:
    p = prm.load(args.file)
    from .aero import load_table

    load_table(p.aero.table)
    print(f"{args.file}: valid")
    return 0


# ---- parser ------------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="maglev-ctrl", description="EMS maglev control-design toolkit")
    ap.add_argument("--version", action="version", version=f"maglev_ctrl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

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
    vsub = ver.add_subparsers(dest="check", required=True, parser_class=_Parser)
    mf = vsub.add_parser("moving-force", help="girder alone under a constant moving force")
    mf.add_argument("--speed", type=float, required=True, help="speed, km/h")
    mf.add_argument("--force", type=float, required=True, help="force, N (downward)")
    mf.add_argument("--params", help="parameter TOML file")
    mf.add_argument("--dt", type=float, default=None, help="time step, s")
    mf.add_argument("--out", default="out/verify", help="output folder")
    mf.set_defaults(func=cmd_verify_moving_force)

    pa = sub.add_parser("params", help="show or check parameter files")
    psub = pa.add_subparsers(dest="action", required=True, parser_class=_Parser)
    show = psub.add_parser("show", help="print the complete resolved TOML")
    src = show.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=sorted(prm.PRESETS), default=None)
    src.add_argument("--params", help="parameter TOML file")
    show.set_defaults(func=cmd_params_show)
    chk = psub.add_parser("check", help="validate a parameter file")
    chk.add_argument("file")
    chk.set_defaults(func=cmd_params_check)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MaglevError as exc:
        print(f"maglev-ctrl: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("maglev-ctrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
