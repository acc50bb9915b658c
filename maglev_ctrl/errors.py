"""The toolkit's own exception types.

Every error a user can cause (bad parameters, unreadable files) or meet in a run
(magnet-rail contact, Newton non-convergence) is a :class:`MaglevError`. The CLI turns
each into one line on stderr and a non-zero exit code, never a traceback.
"""

from __future__ import annotations

__all__ = ["MaglevError", "ParameterError", "ContactError", "ConvergenceError", "EquilibriumError"]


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
