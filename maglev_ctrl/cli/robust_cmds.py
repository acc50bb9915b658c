"""``maglev-ctrl design``: the robust levitation design over the operating envelope."""

from __future__ import annotations

from ..errors import MaglevError, ParameterError
from .common import load_params, output_file, output_folder

__all__ = ["register"]


def _speeds(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ParameterError(f"--speeds = {text!r}: give a comma-separated list of km/h, "
                             "e.g. 0,300,500,700") from None
    if not vals or any(not 0 <= v <= 2000 for v in vals) or not any(v > 0 for v in vals):
        raise ParameterError(f"--speeds = {text!r} is out of range: speeds in [0, 2000] km/h, "
                             "at least one above 0")
    return vals


def _schedule(text, speeds) -> tuple:
    if text is None:
        return ()
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        vals = None
    if not vals or any(not 0 < v <= 2000 for v in vals) or any(
            b <= a for a, b in zip(vals, vals[1:])):
        raise ParameterError(f"--schedule = {text!r}: give switch speeds in (0, 2000] km/h, "
                             "comma-separated and ascending, e.g. 150")
    from ..design.robust_design import COMPARISON_SPEEDS_KMH
    from ..design.robust_schedule import MAX_SWITCHES, band_speeds

    if len(vals) > MAX_SWITCHES:
        raise ParameterError(f"--schedule = {text!r}: at most {MAX_SWITCHES} switch speeds")
    try:
        band_speeds(vals, speeds, COMPARISON_SPEEDS_KMH)
    except MaglevError as exc:
        raise ParameterError(str(exc).replace("schedule_kmh = ", "--schedule = ", 1)) from None
    return vals


def _band_text(switches, i: int) -> str:
    lo = 0.0 if i == 0 else switches[i - 1]
    return (f"{lo:g} to below {switches[i]:g} km/h" if i < len(switches)
            else f"{lo:g} km/h and above")


def _print_gains(d, label: str) -> None:
    g = d.gains
    print(f"robust gains {label}: Kp = {g['kp']:.5g} V m/A, Ki = {g['ki']:.5g} V m/(A s), g_h = "
          f"{g['gap_gain']:.5g} A/m per m, g_d = {g['gap_rate_gain']:.5g} A s/m per m"
          + (f" (envelope {', '.join(f'{v:g}' for v in d.speeds_kmh)} km/h)" if label else ""))
    for c in d.constraints:
        val = "-" if c["achieved"] is None else f"{c['achieved']:.4g}"
        print(f"  {c['name']}: {val} ({c['sense']} {c['bound']:.4g}) at "
              f"{c['where']}: {'met' if c['satisfied'] else 'NOT MET'}")


def cmd_design(args) -> int:
    from .. import nonlinear_comparison, robust_design, write_design
    from ..physics import parameters as prm

    params = load_params(args)
    speeds = _speeds(args.speeds)
    if not 2 <= args.positions <= 201:
        raise ParameterError(f"--positions = {args.positions} is out of range: allowed 2 to 201")
    if not 0.1 <= args.max_gap_offset <= 100.0:
        raise ParameterError(f"--max-gap-offset = {args.max_gap_offset:g} is out of range: "
                             "allowed 0.1 to 100 mm")
    out = output_folder(args.out)
    path = None if args.write_params is None else output_file(args.write_params,
                                                               "--write-params")

    def progress(msg):
        if not args.no_progress:
            print(f"  {msg}", flush=True)

    d = robust_design(params, objective=args.objective, speeds_kmh=speeds,
                      positions=args.positions, max_gap_offset_m=args.max_gap_offset * 1e-3,
                      front=args.front, schedule_kmh=_schedule(args.schedule, speeds),
                      progress=progress)
    if not args.no_check:
        robust = d.designed_params().controller if d.bands else d.gains
        d.comparison = nonlinear_comparison(params, {"zn": d.reference, "robust": robust},
                                            progress=progress, known=[
                                                r for b in (d.bands or [d])
                                                for r in b.comfort.get("reference_runs", ())])
    write_design(d, out)
    for i, b in enumerate(d.bands or [d]):
        _print_gains(b, f"band {i} ({_band_text(d.schedule_kmh, i)}) " if d.bands else "")
    print("  " + ("every constraint met" + (" in every band" if d.bands else "")
                  if d.feasible else "binding: " + ", ".join(
                      c["name"] for b in (d.bands or [d]) for c in b.binding())))
    v = d.voltage
    if v.get("per_speed"):
        worst = max(v["per_speed"], key=lambda r: r["voltage_rms_V"])
        print(f"  amplifier: surrogate voltage rms <= {v['cap_V']:.4g} V ({v['limit_V']:g} V / "
              f"{v['sigma']:g}): {'met' if v['met'] else 'NOT MET'} (largest "
              f"{worst['voltage_rms_V']:.4g} V at {worst['speed_kmh']:g} km/h)")
    rows = d.comfort.get("per_speed", [])
    if rows:
        bad = [r for r in rows if not r["attainable"]]
        print("  comfort rows (surrogate <= Z-N's nonlinear ISO rms, calibrated): " + (
            "met at every speed" if not bad else "not attainable at " + ", ".join(
                f"{r['speed_kmh']:g} km/h (floor about {r['floor_nonlinear_estimate']:.4g} vs "
                f"Z-N {r['zn_nonlinear']:.4g} m/s^2)" if r["floor_nonlinear_estimate"]
                else f"{r['speed_kmh']:g} km/h" for r in bad)))
    print(f"  wrote {out / 'design.json'} and {out / 'design_report.md'}")
    if path is not None:
        prm.save(d.designed_params(), path)
        print(f"  wrote {path} with the designed gains")
    return 0


def register(sub) -> None:
    de = sub.add_parser("design", help="robust levitation design over the operating envelope")
    de.add_argument("--params", help="parameter TOML file (its gains are the Z-N reference)")
    de.add_argument("--out", default="out/design", help="output folder")
    de.add_argument("--write-params", default=None, metavar="FILE",
                    help="write a parameter file with the designed gains")
    de.add_argument("--objective", choices=("comfort", "gap"), default="comfort")
    de.add_argument("--speeds", default="0,300,500,700", help="envelope speeds, km/h")
    de.add_argument("--positions", type=int, default=9,
                    help="frozen positions over a girder (default 9)")
    de.add_argument("--max-gap-offset", type=float, default=10.0, metavar="MM",
                    help="largest steady gap offset under the aerodynamic load, mm (default 10)")
    de.add_argument("--no-front", dest="front", action="store_false",
                    help="skip the voltage-comfort fronts at 300 and 700 km/h (still computed "
                         "when the amplifier requirement cannot be met)")
    de.add_argument("--schedule", default=None, metavar="KMH[,KMH]",
                    help="gain schedule: switch speeds (km/h); one gain set designed per speed "
                         "band (a switch speed opens the upper band); default: one gain set")
    de.add_argument("--no-check", action="store_true",
                    help="skip the nonlinear Z-N vs robust runs")
    de.add_argument("--no-progress", action="store_true", help="no progress lines")
    de.set_defaults(func=cmd_design)
