"""What every ``maglev-ctrl`` command shares: the argument parser class, loading the
parameters, command-line overrides (checked through the fields' ranges), the output folder
and file checks, the resource limits (``--max-memory``, ``--max-output``) and the error ->
flag mapping.

Library functions name their arguments (``out``, ``rule``, ``speed_kmh`` ...) in their
errors; the CLI says the flag the user typed (:data:`FLAGS`, :func:`flag_message`).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import re
import sys

from ..errors import MaglevError, ParameterError

__all__ = ["Parser", "load_params", "with_overrides", "output_folder", "output_file", "FLAGS",
           "flag_message", "plural", "check_flag", "add_limit_flags", "resource_limits", "limited",
           "warn_if_large", "warn"]

#: library argument name -> the command-line flag that sets it
FLAGS = {"out": "--out", "rule": "--rule", "at": "--at", "speed_kmh": "--speed",
         "speeds_kmh": "--speeds", "workers": "--workers", "seeds": "--seeds",
         "scheduler": "--scheduler", "channel": "--channel", "swept": "--sweep",
         "force_N": "--force", "integrator": "--integrator", "check_speed_kmh": "--check-speed",
         "dt": "--dt", "max_memory": "--max-memory", "max_output": "--max-output"}

#: parameter fields the commands' flags override -> the flag (named in their errors)
OVERRIDE_FLAGS = {"simulation.speed_kmh": "--speed", "simulation.dt_s": "--dt",
                  "aero.scale": "--aero-scale"}


def flag_message(exc: MaglevError) -> str:
    """The error's one line, with the library argument it names replaced by its flag."""
    text = str(exc)
    arg = getattr(exc, "argument", None)
    if arg in FLAGS:
        text = re.sub(rf"(?<![\w.-]){re.escape(arg)}(?=\s*=|:|\s)", FLAGS[arg], text, count=1)
    return text


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def load_params(args):
    """``--params FILE``, else ``--preset NAME``, else the paper preset."""
    from ..physics import parameters as prm

    path = getattr(args, "params", None)
    if path is not None and not str(path).strip():
        raise ParameterError(f"--params = {path!r}: give a parameter file")
    if path:
        return prm.load(path)
    return prm.PRESETS[getattr(args, "preset", None) or "paper"]()


def with_overrides(params, **dotted):
    """Apply command-line overrides (``section.field=value``; None: not given) through the
    same validation as the files; an out-of-range value names its flag and the field."""
    from ..physics.parameters import check_value

    given = {k: v for k, v in dotted.items() if v is not None}
    for key, value in given.items():
        try:
            check_value(key, value)
        except ParameterError as exc:
            flag = OVERRIDE_FLAGS.get(key)
            raise ParameterError(f"{flag}: {exc}" if flag else str(exc)) from None
    try:
        return params.replace(**given) if given else params
    except ParameterError as exc:          # a cross-field constraint with the new value
        flags = ", ".join(OVERRIDE_FLAGS.get(k, k) for k in given)
        raise ParameterError(f"{flags}: {exc}") from None


def check_flag(flag: str, value, lo: float | None = None, hi: float | None = None,
               unit: str = "-", *, also=(), field: str | None = None) -> float:
    """A flag's number checked (finite, ``lo <= value <= hi`` or one of ``also``; or the
    range of the parameter ``field``, ``section.name``) before any work; ParameterError
    naming the flag, the value and the range."""
    from ..physics.parameters import field_metadata
    from ..physics.validation import check_number

    md = field_metadata(field) if field else dict(lo=lo, hi=hi, unit=unit, also=also)
    check_number(flag, md, value)
    return value


def output_folder(value: str):
    """``--out``, checked before any work is done (it can be created and written)."""
    from ..files import check_output_folder

    return check_output_folder(value, "--out")


def output_file(value: str, flag: str):
    """An output file flag (``--write-params FILE``), checked before any work is done."""
    from ..files import check_output_file

    return check_output_file(value, flag)


def add_limit_flags(parser) -> None:
    """``--max-memory SIZE`` and ``--max-output SIZE`` (maglev_ctrl.solvers.budget)."""
    parser.add_argument("--max-memory", default=None, metavar="SIZE",
                        help="refuse work estimated to need more memory (default 8GB, or "
                             "$MAGLEV_CTRL_MAX_MEMORY), e.g. 16GB")
    parser.add_argument("--max-output", default=None, metavar="SIZE",
                        help="refuse work estimated to write more (default 2GB, or "
                             "$MAGLEV_CTRL_MAX_OUTPUT), e.g. 500MB")


def resource_limits(args):
    """``with resource_limits(args):`` the command's ``--max-memory`` / ``--max-output`` hold
    for every check inside it (and in its worker processes)."""
    from ..solvers.budget import use_limits

    mem, out = getattr(args, "max_memory", None), getattr(args, "max_output", None)
    if mem is None and out is None:
        return contextlib.nullcontext()
    return use_limits(max_memory=mem, max_output=out)


def limited(cmd):
    """The command ``cmd(args)`` run under its ``--max-memory`` / ``--max-output``
    (:func:`resource_limits`)."""
    @functools.wraps(cmd)
    def command(args):
        with resource_limits(args):
            return cmd(args)
    return command


def warn(message: str) -> None:
    """One line ``maglev-ctrl: warning: ...`` on stderr."""
    print(f"maglev-ctrl: warning: {message}", file=sys.stderr)


def warn_if_large(est) -> None:
    """Warn, with the estimate, when work takes a large share of a limit."""
    from ..solvers.budget import WARN_FRACTION, format_size, limits

    if est.large():
        mem, out = limits()
        warn(f"{est.what}: {est.describe()} (more than {WARN_FRACTION:.0%} of the limits "
             f"{format_size(mem)} / {format_size(out)}, --max-memory / --max-output)")


def plural(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"
