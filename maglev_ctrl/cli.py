"""The ``maglev-ctrl`` command line.

    maglev-ctrl simulate --speed KMH [--aero | --no-aero] [--params FILE] [--dt S]
                         [--integrator newmark|idas] [--out DIR]
    maglev-ctrl verify moving-force --speed KMH --force N [--params FILE] [--out DIR]
    maglev-ctrl linearize [--params FILE] [--speed KMH] [--at approach|midspan] [--out DIR]
    maglev-ctrl tune [--params FILE] [--rule zn-pi|...] [--speed KMH] [--out DIR]
                     [--write-params FILE]
    maglev-ctrl study paper [--params FILE] [--out DIR] [--quick]
    maglev-ctrl sweep --speeds START:STOP:STEP --aero on|off|both --out DIR [...]
    maglev-ctrl margins --speeds START:STOP:STEP [--params FILE] [--gains FILE] [--out DIR]
    maglev-ctrl params show [--preset paper | --params FILE]
    maglev-ctrl params check FILE

User errors print one line ``maglev-ctrl: error: ...`` and exit 2; magnet-rail contact exits
3 and Newton non-convergence 4, after writing what was computed; ``tune`` exits 5 when
Ziegler-Nichols does not apply (the report says why); ``sweep`` exits 6 when a run failed
for a reason that is not the model's (the other runs are kept; rerun to retry).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import __version__
from . import parameters as prm
from .errors import MaglevError, ParameterError

__all__ = ["main", "build_parser"]


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename (no half files)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        raise MaglevError(f"cannot write '{path}': {exc.strerror or exc}") from None
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)       # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except OSError as exc:
        raise MaglevError(f"cannot write '{path}': {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _output_folder(value: str) -> Path:
    """Check an --out folder before any work is done (an existing file is refused)."""
    out = Path(value)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out = '{value}' exists and is not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ParameterError(f"--out = '{value}': '{parent}' is not a folder")
            break
    return out


def write_json(path: Path, data: dict) -> None:
    """JSON (non-finite numbers as null), atomically."""
    from .zn_report import json_clean

    text = json.dumps(json_clean(data), indent=2) + "\n"
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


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

    out = _output_folder(args.out)
    model = Model(params)
    run = simulate(model, integrator=args.integrator)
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

    out = _output_folder(args.out)
    ds = moving_force(Model(params), params.simulation.speed_kmh, args.force)
    write_netcdf(out / "moving_force.nc", ds)
    print(f"span 1 under {args.force:g} N at {args.speed:g} km/h: peak midspan deflection "
          f"{float(abs(ds.midspan_deflection).max()) * 1e3:.4f} mm; max difference to the closed "
          f"form {ds.attrs['max_error_rel_peak'] * 100:.3f} % of the peak")
    print(f"  wrote {out / 'moving_force.nc'}")
    return 0


def cmd_linearize(args) -> int:
    params = _load_params(args)
    from .linearise import linearize
    from .model import Model

    speed = 0.0 if args.speed is None else args.speed
    out = _output_folder(args.out)
    plant = linearize(Model(params), speed, args.at, aero=args.aero)
    write_json(out / "linear.json", plant.to_json())
    ev = np.linalg.eigvals(plant.A)
    print(f"linearised at {speed:g} km/h ({args.at}): {plant.A.shape[0]} states, "
          f"{plant.K} inputs u_k (V), outputs e_k (A/m) and h_k (m); "
          f"{int(np.sum(ev.real > 1e-9))} open-loop eigenvalues with Re > 0 "
          f"(max {ev.real.max():.4g} 1/s)")
    print(f"  wrote {out / 'linear.json'}")
    return 0


def cmd_tune(args) -> int:
    params = _load_params(args)
    from tqdm import tqdm

    from . import zn_report
    from .tune import RULES, Loop

    if args.rule not in RULES:
        raise ParameterError(f"--rule = {args.rule!r} does not exist: choose one of "
                             + ", ".join(RULES))
    c = params.controller
    if args.sweep not in ("kp", "ki", "kd"):
        raise ParameterError(f"--sweep = {args.sweep!r}: choose kp, ki or kd")
    held = (0.0, 0.0, 0.0) if args.sweep == "kp" else (c.kp, c.ki, c.kd)
    if args.channel is not None:
        if not 1 <= args.channel <= params.vehicle.n_magnets:
            raise ParameterError(f"--channel = {args.channel} is out of range: allowed 1 to "
                                 f"{params.vehicle.n_magnets}")
        loop = Loop((args.channel - 1,), (c.kp, c.ki, c.kd),
                    f"flux-error PI of eq 7 on magnet {args.channel} alone, the others closed "
                    f"with Kp = {c.kp:g}, Ki = {c.ki:g}", args.sweep, held)
    else:
        loop = Loop(swept=args.sweep, base=held)
    if args.sweep != "kp":
        loop = dataclasses.replace(loop, name=loop.name + f"; sweeping {args.sweep} with the "
                                   f"others at Kp = {c.kp:g}, Ki = {c.ki:g}, Kd = {c.kd:g}")
    speed = 0.0 if args.speed is None else args.speed
    check = None if args.no_check else args.check_speed
    out = _output_folder(args.out)
    bar = tqdm(total=6, desc="tune", unit="stage", leave=False, disable=None)

    def progress(msg):
        bar.set_postfix_str(msg)
        bar.update(1)

    t = zn_report.tune(params, args.rule, speed, args.at, loop, check, not args.check_no_aero,
                       progress=progress)
    bar.close()
    try:
        zn_report.write(t, out)
    except OSError as exc:
        raise MaglevError(f"cannot write '{out}': {exc.strerror or exc}") from None
    up = t.ultimate
    print(f"loop: {loop.name}")
    print(f"  crossings ({args.sweep}): " + ", ".join(f"{cr.gain:.4g} ({cr.kind}, {cr.omega:.4g} rad/s)"
                                            for cr in up.crossings))
    if up.applicable:
        g = t.gains
        print(f"  K_cr = {up.K_cr:.5g} V m/A, T_cr = {up.T_cr * 1e3:.4g} ms -> {t.rule}: Kp = "
              f"{g['kp']:.5g}, Ki = {g['ki']:.5g}, Kd = {g['kd']:.5g}")
        m = t.margins
        print(f"  closed-loop max Re {m.max_real_eig:.4g} 1/s; gain margins {m.gm_lower:.3g} / "
              f"{m.gm_upper:.3g}, phase margin {m.pm_deg:.3g} deg, delay margin "
              f"{m.delay_margin_s * 1e3:.3g} ms, Ms {m.ms:.3g}")
        if t.nonlinear:
            n = t.nonlinear
            print(f"  nonlinear check at {n['speed_kmh']:g} km/h: gap {n['gap_min'] * 1e3:.2f}-"
                  f"{n['gap_max'] * 1e3:.2f} mm: {'passed' if n['passed'] else 'FAILED'}")
    else:
        print(f"  Ziegler-Nichols does not apply: {up.reason}")
    print(f"  wrote {out / 'zn.json'} and {out / 'zn_report.md'}")
    if args.write_params:
        path = Path(args.write_params)
        text = prm.dumps(t.tuned_params())
        _atomic_write(path, lambda tmp: Path(tmp).write_text(text))
        print(f"  wrote {path} with the tuned gains")
    if not up.applicable:
        return 5
    return 0


def cmd_study_paper(args) -> int:
    params = _load_params(args)
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers = {args.workers} is out of range: allowed >= 1")
    if args.dt is not None:
        params = params.replace(**{"simulation.dt_s": args.dt})
    out = _output_folder(args.out)
    from .study import paper_study

    res = paper_study(params, out, quick=args.quick, workers=args.workers,
                      scheduler=args.scheduler, progress=not args.no_progress)
    print(f"paper study ({'quick' if args.quick else 'full grid'}) in {res.timings['total_s']:.1f} s:")
    for v in res.verdicts:
        print(f"  claim {v['claim']}: {'holds' if v['holds'] else 'does not hold'} -- {v['text']}")
    if res.failed:
        print(f"  {len(res.failed)} runs failed (listed in report.md)")
    print(f"  wrote {out / 'report.md'}, {out / 'sweep.nc'}, figures and {out / 'zn_report.md'}")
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

    li = sub.add_parser("linearize", help="linearise the plant about its trimmed equilibrium")
    li.add_argument("--params", help="parameter TOML file")
    li.add_argument("--speed", type=float, default=None, help="speed, km/h (default 0)")
    li.add_argument("--at", choices=("approach", "midspan"), default="approach")
    g = li.add_mutually_exclusive_group()
    g.add_argument("--aero", dest="aero", action="store_true", default=None)
    g.add_argument("--no-aero", dest="aero", action="store_false")
    li.add_argument("--out", default="out/linearize", help="output folder")
    li.set_defaults(func=cmd_linearize)

    tu = sub.add_parser("tune", help="Ziegler-Nichols tuning with verification and report")
    tu.add_argument("--params", help="parameter TOML file")
    tu.add_argument("--rule", default="zn-pi",
                    help="zn-pi (the paper's), zn-p, zn-pid, zn-some-overshoot, "
                         "zn-no-overshoot, tyreus-luyben, tyreus-luyben-pid")
    tu.add_argument("--speed", type=float, default=None, help="operating speed, km/h (default 0)")
    tu.add_argument("--at", choices=("approach", "midspan"), default="approach")
    tu.add_argument("--channel", type=int, default=None,
                    help="tune one magnet's loop (1..K), the others closed with the params' gains")
    tu.add_argument("--sweep", default="kp",
                    help="the gain swept for the crossings: kp (Z-N, the others zero), or ki / "
                         "kd with the others at the params' values (crossings and windows only)")
    tu.add_argument("--check-speed", type=float, default=300.0,
                    help="speed of the nonlinear verification run, km/h (default 300)")
    tu.add_argument("--check-no-aero", action="store_true", help="verification run without aero")
    tu.add_argument("--no-check", action="store_true", help="skip the nonlinear verification run")
    tu.add_argument("--out", default="out/tune", help="output folder")
    tu.add_argument("--write-params", help="write a parameter file with the tuned gains")
    tu.set_defaults(func=cmd_tune)

    st = sub.add_parser("study", help="studies of the paper")
    ssub = st.add_subparsers(dest="study", required=True, parser_class=_Parser)
    sp = ssub.add_parser("paper", help="the paper's numerical example: tune, sweep 100-700 "
                                       "km/h aero on/off, Figs. 5-7, verdicts on its claims")
    sp.add_argument("--params", help="parameter TOML file (default: the paper preset)")
    sp.add_argument("--out", default="out/paper", help="output folder")
    sp.add_argument("--quick", action="store_true", help="coarse grid (100 km/h steps)")
    sp.add_argument("--dt", type=float, default=None, help="time step, s (default 1e-3)")
    sp.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    sp.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT")
    sp.add_argument("--no-progress", action="store_true", help="no progress bars")
    sp.set_defaults(func=cmd_study_paper)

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

    from . import stability, sweep
    sweep.register(sub)
    stability.register(sub)
    return ap


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``parser`` and run the command: user errors become one line on
    stderr and the error's exit code, never a traceback."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except MaglevError as exc:
        print(f"maglev-ctrl: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("maglev-ctrl: interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    return run(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
