"""The toolkit's own exception types.

Every error a user can cause (bad parameters, unreadable files) or meet in a run
(magnet-rail contact, Newton non-convergence, a non-finite value) is a :class:`MaglevError`.
The CLI turns each into one line on stderr and a non-zero exit code, never a traceback. A
run stopped by Ctrl-C raises :class:`RunInterrupted`, a KeyboardInterrupt that carries the
partial run.
"""

from __future__ import annotations

import contextlib
import io

__all__ = ["ContactError", "ConvergenceError", "EquilibriumError", "MaglevError",
           "NumericalError", "ParameterError", "ResourceError", "RunInterrupted",
           "captured_output", "quoted"]


class MaglevError(Exception):
    """Base class; ``exit_code`` is what the CLI returns for it.

    ``argument``: the name of the function argument the error is about (``"out"``,
    ``"rule"``, ``"speed_kmh"`` ...), or None; the message names it the same way, and the
    CLI replaces it by the flag the user typed.
    """

    exit_code = 2

    def __init__(self, message: str = "", *args, argument: str | None = None):
        super().__init__(message, *args)
        self.argument = argument


class ParameterError(MaglevError, ValueError):
    """Invalid parameter value, unknown key, or unreadable parameter/table file (exit 2)."""

    exit_code = 2


class ResourceError(ParameterError):
    """A run or sweep would need more memory or output space than the configured limit
    (``--max-memory``, ``--max-output``; :mod:`maglev_ctrl.solvers.budget`); refused before
    any work (exit 2)."""

    exit_code = 2


class EquilibriumError(MaglevError):
    """No static (trimmed) equilibrium exists or Newton could not find it (exit 2)."""

    exit_code = 2


class ContactError(MaglevError):
    """A magnet touched the rail (gap <= the configured minimum); the run stopped (exit 3)."""

    exit_code = 3

    def __init__(self, message: str, time_s: float, magnet: int, gap_m: float):
        super().__init__(message)
        self.time_s = time_s
        self.magnet = magnet
        self.gap_m = gap_m


class ConvergenceError(MaglevError):
    """Newton did not converge within the iteration limit (exit 4)."""

    exit_code = 4

    def __init__(self, message: str, step: int, time_s: float, residual: float):
        super().__init__(message)
        self.step = step
        self.time_s = time_s
        self.residual = residual


class NumericalError(MaglevError):
    """A value of a run became NaN or infinite (an overflow, a diverging step); the run
    stopped at ``step`` (``time_s``, s) and kept everything up to the step before (exit 7).
    ``name``: the first non-finite state, forcing or output channel, as the message names it.
    """

    exit_code = 7

    def __init__(self, message: str, time_s: float, step: int, name: str):
        super().__init__(message)
        self.time_s = time_s
        self.step = step
        self.name = name


class RunInterrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM stopped a run while it stepped.

    A KeyboardInterrupt, so code that does not look for it stops as for any Ctrl-C.
    ``result``: the run up to the last step computed (a ``RunResult``, ``completed`` False),
    ``signum``: the signal (2: SIGINT), ``time_s`` (s) and ``step``: where it stopped. The
    CLI writes ``result`` and exits 128 + ``signum``.
    """

    def __init__(self, message: str, result=None, signum: int = 2, time_s: float = 0.0,
                 step: int = 0):
        super().__init__(message)
        self.result = result
        self.signum = int(signum)
        self.time_s = time_s
        self.step = step


@contextlib.contextmanager
def captured_output():
    """Collect what is printed while the block runs instead of showing it; yields a
    ``StringIO``. CasADi prints its warnings (``WARNING("... NaN detected ...")``) and
    SUNDIALS' complaints through Python's ``sys.stdout`` / ``sys.stderr``: the caller
    quotes them in its error message (:func:`quoted`) rather than letting them reach the
    terminal."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        yield buf


def quoted(text: str, limit: int = 200) -> str:
    """Printed library output as one short clause for a one-line message ("" if none):
    the lines joined by "; ", CasADi's timestamp and source location dropped."""
    import re

    lines = []
    for line in text.splitlines():
        line = re.sub(r"^CasADi - \S+ \S+ ", "", line.strip())
        line = re.sub(r"\s*\[[^\]]*\.cpp:\d+\]$", "", line)
        if line and line not in lines:
            lines.append(line)
    joined = "; ".join(lines)
    return joined if len(joined) <= limit else joined[:limit - 3] + "..."
