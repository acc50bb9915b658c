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

import sys

from .._version import __version__
from ..errors import MaglevError
from .common import Parser, flag_message

__all__ = ["main", "build_parser", "run"]


def build_parser() -> Parser:
    """The ``maglev-ctrl`` parser with every subcommand (each module registers its own)."""
    from . import design_cmds, params_cmds, run_cmds, study_cmds

    ap = Parser(prog="maglev-ctrl", description="EMS maglev control-design toolkit")
    ap.add_argument("--version", action="version", version=f"maglev_ctrl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)
    run_cmds.register(sub)
    design_cmds.register(sub)
    study_cmds.register_study(sub)
    params_cmds.register(sub)
    study_cmds.register_sweep(sub)
    study_cmds.register_margins(sub)
    return ap


def run(parser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``parser`` and run the command: user errors become one line on
    stderr and the error's exit code, never a traceback."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except MaglevError as exc:
        print(f"maglev-ctrl: error: {flag_message(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("maglev-ctrl: interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    return run(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
