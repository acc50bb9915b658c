"""``maglev-ctrl params show`` and ``maglev-ctrl params check``: fast, nothing but the
parameters is imported."""

from __future__ import annotations

import sys

from .common import Parser, load_params

__all__ = ["register"]


def cmd_params_show(args) -> int:
    from ..physics import parameters as prm

    sys.stdout.write(prm.dumps(load_params(args)))
    return 0


def cmd_params_check(args) -> int:
    from ..physics import parameters as prm
    from ..physics.aero import load_table

    p = prm.load(args.file)
    load_table(p.aero.table)
    print(f"{args.file}: valid")
    return 0


def register(sub) -> None:
    from ..physics.parameters import PRESETS

    pa = sub.add_parser("params", help="show or check parameter files")
    psub = pa.add_subparsers(dest="action", required=True, parser_class=Parser)
    show = psub.add_parser("show", help="print the complete resolved TOML")
    src = show.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=sorted(PRESETS), default=None)
    src.add_argument("--params", help="parameter TOML file")
    show.set_defaults(func=cmd_params_show)
    chk = psub.add_parser("check", help="validate a parameter file")
    chk.add_argument("file")
    chk.set_defaults(func=cmd_params_check)
