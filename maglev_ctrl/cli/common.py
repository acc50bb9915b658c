"""What every ``maglev-ctrl`` command shares: the argument parser class, loading the
parameters, command-line overrides, the output folder check and the error -> flag mapping.

Library functions name their arguments (``out``, ``rule``, ``speed_kmh`` ...) in their
errors; the CLI says the flag the user typed (:data:`FLAGS`, :func:`flag_message`).
"""

from __future__ import annotations

import argparse
import re

from ..errors import MaglevError

__all__ = ["Parser", "load_params", "with_overrides", "output_folder", "FLAGS", "flag_message",
           "plural"]

#: library argument name -> the command-line flag that sets it
FLAGS = {"out": "--out", "rule": "--rule", "at": "--at", "speed_kmh": "--speed",
         "speeds_kmh": "--speeds", "workers": "--workers", "seeds": "--seeds",
         "scheduler": "--scheduler", "channel": "--channel", "swept": "--sweep",
         "force_N": "--force", "integrator": "--integrator", "check_speed_kmh": "--check-speed"}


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

    if getattr(args, "params", None):
        return prm.load(args.params)
    return prm.PRESETS[getattr(args, "preset", None) or "paper"]()


def with_overrides(params, **dotted):
    """Apply command-line overrides (``section.field=value``; None: not given) through the
    same validation as the files."""
    given = {k: v for k, v in dotted.items() if v is not None}
    return params.replace(**given) if given else params


def output_folder(value: str):
    """``--out``, checked before any work is done."""
    from ..files import check_output_folder

    return check_output_folder(value, "--out")


def plural(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"
