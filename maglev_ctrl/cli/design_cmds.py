"""``maglev-ctrl linearize`` and ``maglev-ctrl tune`` (the Ziegler-Nichols tuning sheet)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import ParameterError
from .common import check_flag, load_params, output_file, output_folder

#: operating speeds of a linearisation, km/h (0: standstill)
SPEED_RANGE_KMH = (0.0, 2000.0)

__all__ = ["register"]


def cmd_linearize(args) -> int:
    import numpy as np

    from .. import Model, linearize
    from ..files import write_json

    params = load_params(args)
    speed = check_flag("--speed", 0.0 if args.speed is None else args.speed, *SPEED_RANGE_KMH,
                       "km/h")
    out = output_folder(args.out)
    model = Model(params)
    plant = linearize(model, speed, args.at, aero=args.aero)
    data = plant.to_json(model)
    write_json(out / "linear.json", data)
    ev = np.linalg.eigvals(plant.A)
    print(f"linearised at {speed:g} km/h ({args.at}): {plant.A.shape[0]} states, "
          f"{plant.K} inputs u_k (V), outputs e_k (A/m) and h_k (m); "
          f"{int(np.sum(ev.real > 1e-9))} open-loop eigenvalues with Re > 0 "
          f"(max {ev.real.max():.4g} 1/s)")
    print(f"  girder modes ({params.guideway.damping_model} damping): " + ", ".join(
        f"{g['mode']}: {g['frequency_hz']:.4g} Hz {100 * g['damping_ratio']:.3g} %"
        for g in data["girder_modes"]))
    print(f"  wrote {out / 'linear.json'}")
    return 0


def _loop(args, params):
    """The loop the sweep runs over, from --channel and --sweep."""
    from .. import Loop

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
    return loop


def _print_tuning(t, loop, out: Path) -> None:
    up = t.ultimate
    print(f"loop: {t.loop.name}")     # the loop as tuned (its name says what it closes)
    print(f"  crossings ({loop.swept}): " + ", ".join(
        f"{cr.gain:.4g} ({cr.kind}, {cr.omega:.4g} rad/s)" for cr in up.crossings))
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
            print(f"  nonlinear check at {n.speed_kmh:g} km/h: gap {n.gap_min * 1e3:.2f}-"
                  f"{n.gap_max * 1e3:.2f} mm: {'passed' if n.passed else 'FAILED'}")
    else:
        print(f"  Ziegler-Nichols does not apply: {up.reason}")
    print(f"  verdict: {t.verdict.upper().replace('_', ' ')}")
    for r in t.verdict_reasons:
        print(f"    - {r}")
    print(f"  wrote {out / 'zn.json'} and {out / 'zn_report.md'}")


def cmd_tune(args) -> int:
    from tqdm import tqdm

    from .. import RULES, tune, write_tuning_sheet
    from ..physics import parameters as prm

    params = load_params(args)
    if args.rule not in RULES:
        raise ParameterError(f"--rule = {args.rule!r} does not exist: choose one of "
                             + ", ".join(RULES))
    loop = _loop(args, params)
    if args.positions != 0 and not 2 <= args.positions <= 201:
        raise ParameterError(f"--positions = {args.positions} is out of range: allowed 0 (no "
                             "over-girder check) or 2 to 201")
    check_flag("--speed", 0.0 if args.speed is None else args.speed, *SPEED_RANGE_KMH, "km/h")
    if not args.no_check:                  # the nonlinear check run: its speed and memory
        from ..solvers.budget import check_run

        check_run(params, check_flag("--check-speed", args.check_speed,
                                     field="simulation.speed_kmh"))
    out = output_folder(args.out)
    path = (None if args.write_params is None
            else output_file(args.write_params, "--write-params"))
    # linearise, sweep Kp, margins, other points, the paper's equations; over the girder: 2
    # models x 4 speeds; the nonlinear check, again with the verdict's amplifier if tighter
    v_check = params.verdict.check_voltage_limit_V
    stages = 5 + (2 * 4 if args.positions else 0) + (0 if args.no_check else 1 + (
        v_check < params.magnet.voltage_limit_V))
    bar = tqdm(total=stages, desc="tune", unit="stage", leave=False,
               disable=True if args.no_progress else None)      # None: on a terminal

    def progress(msg):
        bar.set_postfix_str(msg)
        bar.update(1)

    t = tune(params, rule=args.rule, speed_kmh=0.0 if args.speed is None else args.speed,
             at=args.at, loop=loop, check_speed_kmh=None if args.no_check else args.check_speed,
             check_aero=not args.check_no_aero, positions=args.positions, progress=progress)
    bar.close()
    write_tuning_sheet(t, out)
    _print_tuning(t, loop, out)
    if path is not None:
        prm.save(t.tuned_params(), path)        # its aero.table resolves from the file
        print(f"  wrote {path} with the tuned gains")
    return 0 if t.ultimate.applicable else 5


def register(sub) -> None:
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
    tu.add_argument("--no-progress", action="store_true", help="no progress bar (shown on a "
                                                               "terminal otherwise)")
    tu.add_argument("--positions", type=int, default=17,
                    help="frozen vehicle positions x/L = 0..1 over a girder at which the tuned "
                         "loop is checked (0, 300, 500, 700 km/h; with the model's modes per "
                         "span and one more); 0: no over-girder check (default 17)")
    tu.add_argument("--out", default="out/tune", help="output folder")
    tu.add_argument("--write-params", help="write a parameter file with the tuned gains")
    tu.set_defaults(func=cmd_tune)
