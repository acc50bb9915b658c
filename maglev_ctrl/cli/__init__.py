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
    maglev-ctrl design [--params FILE] [--out DIR] [--speeds LIST] [--positions N]
                       [--write-params FILE]
    maglev-ctrl params show [--preset paper | --params FILE]
    maglev-ctrl params check FILE

Exit codes:

====  =====================================================================================
0     done (``sweep`` and ``study paper`` also when some runs failed: they are listed)
2     bad input: one line ``maglev-ctrl: error: ...`` naming the flag, the value and the
      allowed range, before any work (an unreachable ``--scheduler`` too)
3     magnet-rail contact, 4 Newton non-convergence, 7 a non-finite value in a step
      (overflow, not contact): each after writing what was computed
5     ``tune``: Ziegler-Nichols does not apply (the report says why)
6     ``sweep``: a run failed for a reason that is not the model's (the other runs are kept;
      rerun to retry)
130   interrupted by SIGINT (Ctrl-C), 143 by SIGTERM (``kill``, ``timeout``, ``docker
      stop``, batch schedulers): one line ``maglev-ctrl: interrupted (SIGTERM)``
====  =====================================================================================

SIGINT and SIGTERM are handled alike by every command (:func:`run`): the first one raises
:class:`Interrupted` (a KeyboardInterrupt) in the main thread, so the command unwinds, keeps
what it saved (a sweep's finished runs stay in ``DIR/runs``; the same command resumes) and
stops its worker processes; a second signal while it unwinds exits at once (the workers
die with their parent in any case, see :mod:`maglev_ctrl.studies.sweep_exec`).
"""

from __future__ import annotations

import os
import signal
import sys
import threading

from .._version import __version__
from ..errors import MaglevError
from .common import Parser, flag_message

__all__ = ["main", "build_parser", "run", "Interrupted"]

#: the signals a command stops on, as a Ctrl-C (exit status 128 + the signal's number)
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by SIGINT or SIGTERM while a command runs; ``signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


class _Handler:
    """The signal handler :func:`run` installs: the first signal raises :class:`Interrupted`,
    a second one (while the command unwinds) ends the process at once. Once the command has
    returned or raised (``armed`` False) a signal is ignored: the exit code is decided."""

    def __init__(self):
        self.first: int | None = None
        self.armed = True

    def __call__(self, signum, frame):
        if self.first is None:
            if not self.armed:
                return
            self.first = signum
            raise Interrupted(signum)
        os.write(2, f"maglev-ctrl: interrupted ({_name(signum)}), stopping at once\n".encode())
        os._exit(128 + self.first)


def _name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _install(handler) -> dict:
    """Install ``handler`` for :data:`SIGNALS` (main thread only); the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, handler) for s in SIGNALS}


def build_parser() -> Parser:
    """The ``maglev-ctrl`` parser with every subcommand (each module registers its own)."""
    from . import design_cmds, params_cmds, robust_cmds, run_cmds, study_cmds

    ap = Parser(prog="maglev-ctrl", description="EMS maglev control-design toolkit")
    ap.add_argument("--version", action="version", version=f"maglev_ctrl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)
    run_cmds.register(sub)
    design_cmds.register(sub)
    study_cmds.register_study(sub)
    params_cmds.register(sub)
    study_cmds.register_sweep(sub)
    study_cmds.register_margins(sub)
    robust_cmds.register(sub)
    return ap


def run(parser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` with ``parser`` and run the command: user errors become one line on
    stderr and the error's exit code, never a traceback; SIGINT and SIGTERM become one line
    ``maglev-ctrl: interrupted (SIGTERM)`` and exit 128 + the signal's number (130, 143).
    The signal handlers are those of the caller again when it returns."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    handler = _Handler()
    previous = _install(handler)
    try:
        return _command(args, handler)
    finally:
        for s, h in previous.items():
            if h is not None:
                signal.signal(s, h)


def _command(args, handler: _Handler) -> int:
    """Run the parsed command; its exit code."""
    try:
        try:
            return args.func(args)
        finally:
            handler.armed = False
    except MaglevError as exc:
        print(f"maglev-ctrl: error: {flag_message(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"maglev-ctrl: interrupted ({_name(signum)})", file=sys.stderr)
        return 128 + signum


def main(argv: list[str] | None = None) -> int:
    return run(build_parser(), argv)


def console() -> None:
    """The ``maglev-ctrl`` program (and ``python -m maglev_ctrl``): :func:`main`, then the
    exit without the interpreter's teardown. Freeing every object one by one (the CasADi
    graphs, the arrays, the loaded modules) took 0.6-0.9 s after a study had finished, on
    every command. The exit handlers run as at any exit (``atexit``: multiprocessing's
    children, weakref finalizers such as temporary folders, logging), stdout and stderr
    are flushed, every file this program writes is closed before it returns; then the
    process ends with ``os._exit`` (as Python's own forked children do). Where a non-daemon
    thread is still alive (a library's), the ordinary exit joins it instead."""
    code = main()
    _exit(code)


def _exit(code: int) -> None:
    import atexit
    import os
    import threading

    if any(t.is_alive() and not t.daemon for t in threading.enumerate()
           if t is not threading.main_thread()):
        sys.exit(code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):        # a closed pipe: nothing more can reach it
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console()
