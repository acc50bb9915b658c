"""How a run stops early: magnet-rail contact, Newton non-convergence, a non-finite value,
or an interrupt (SIGINT / SIGTERM).

Both integrators call :func:`first_failure` on each chunk they computed; the run keeps
everything up to the step before the failure and carries the error (ContactError,
ConvergenceError, NumericalError). A non-finite value is found first and named by its
channel (a state, a forcing input, an output, the Newton residual): a NaN gap is not a
contact. :class:`InterruptWatch` turns a Ctrl-C during the stepping into a clean stop with
the partial run kept.
"""

from __future__ import annotations

import signal
import threading
from typing import Self

import numpy as np

from ..errors import ContactError, ConvergenceError, NumericalError, RunInterrupted

__all__ = ["STOPPED", "InterruptWatch", "first_failure", "interrupted_error", "stopped_label"]

#: ``RunSummary.stopped`` for each way a run stops early (error class name -> label)
STOPPED = {"ContactError": "contact", "ConvergenceError": "non-convergence",
           "NumericalError": "non-finite", "RunInterrupted": "interrupted"}


def stopped_label(error) -> str | None:
    """``RunSummary.stopped``: None for a complete run, else the label of :data:`STOPPED`
    ("failed" for another error)."""
    return None if error is None else STOPPED.get(type(error).__name__, "failed")


def first_failure(model, h: np.ndarray, diag: np.ndarray | None, t: np.ndarray, *,
                  channels=(), step0: int = 0, t_before: float = 0.0):
    """Index of the first column with a non-finite value, contact or non-convergence, and
    the error (or ``(None, None)``).

    ``h``: gaps (K, T), m; ``diag``: Newton ``[iterations, scaled residual]`` (2, T) or None;
    ``t``: the columns' times, s; ``channels``: ``(names, values (n, T))`` groups checked for
    non-finite values in this order (the forcing before the states before the outputs: the
    first named is the cause); ``step0``: steps before column 0 (the error's step numbers
    count from the run's start); ``t_before``: the time of the last sample before column 0,
    s. At one step a non-finite value comes before contact.
    """
    hmin = model.params.magnet.contact_gap_m
    tol = model.params.simulation.unbalanced_tol
    groups = [*channels, ([f"h_{k + 1} (gap)" for k in range(h.shape[0])], h)]
    if diag is not None:
        groups.append((["Newton iterations", "Newton residual"], diag))
    if _all_good(groups, h, diag, hmin, tol):
        return None, None
    T = h.shape[1]
    bad_value = np.zeros(T, bool)
    for _, values in groups:
        bad_value |= ~np.all(np.isfinite(values), axis=0)
    with np.errstate(invalid="ignore"):
        bad_gap = np.any(h <= hmin, axis=0) & ~bad_value
        bad_newton = (np.zeros(T, bool) if diag is None else (diag[1] > tol) & ~bad_value)
    bad = bad_value | bad_gap | bad_newton
    if not bad.any():
        return None, None
    n = int(np.argmax(bad))
    kept = f"the run stopped, results up to t = {t[n - 1] if n else t_before:.4f} s kept"
    if bad_value[n]:
        return n, _numerical(model, groups, n, t, step0, kept)
    if bad_gap[n]:
        k = int(np.argmin(h[:, n]))
        return n, ContactError(
            f"magnet-rail contact at t = {t[n]:.4f} s: magnet {k + 1} gap {h[k, n] * 1e3:.3f} mm "
            f"<= magnet.contact_gap_m = {hmin * 1e3:g} mm; {kept}", float(t[n]), k + 1,
            float(h[k, n]))
    return n, ConvergenceError(
        f"Newton did not converge at step {step0 + n + 1} (t = {t[n]:.4f} s): scaled residual "
        f"{diag[1, n]:.3g} > simulation.unbalanced_tol = {tol:g} after "
        f"{int(diag[0, n])} iterations; results up to the previous step kept",
        step0 + n + 1, float(t[n]), float(diag[1, n]))


def _all_good(groups, h: np.ndarray, diag, hmin: float, tol: float) -> bool:
    """Whether no column fails (the common case, decided without the column-by-column
    checks): every value finite, every gap above ``hmin``, every residual at most ``tol``."""
    with np.errstate(invalid="ignore"):
        return (all(np.isfinite(values).all() for _, values in groups) and h.size > 0
                and float(np.min(h)) > hmin and (diag is None or float(np.max(diag[1])) <= tol))


def _numerical(model, groups, n: int, t: np.ndarray, step0: int, kept: str) -> NumericalError:
    """The NumericalError of column ``n``: the first non-finite channel in ``groups`` order."""
    for names, values in groups:
        col = values[:, n]
        if not np.all(np.isfinite(col)):
            i = int(np.argmax(~np.isfinite(col)))
            name, value = names[i], col[i]
            others = int(sum(np.sum(~np.isfinite(v[:, n])) for _, v in groups)) - 1
            break
    more = f" (and {others} more)" if others > 0 else ""
    return NumericalError(
        f"non-finite value at t = {t[n]:.4f} s (step {step0 + n + 1}): {name} = {value}{more}"
        f"{_hint(model, name)}; {kept}", float(t[n]), step0 + n + 1, name)


def _hint(model, name: str) -> str:
    """What a non-finite channel usually means, for the message."""
    if name.startswith(("r_", "rdot_")):
        ir = model.params.irregularity
        return (f": the rail irregularity profile overflows (irregularity.psd_amplitude = "
                f"{ir.psd_amplitude:g} m^2 rad/m)")
    if name.startswith(("Phi", "dPhi")):
        return ": the mode shapes at the magnets are not finite"
    return (": the step diverged (a parameter, table or gain far outside what the model can "
            "carry: look for an overflow)")


def interrupted_error(signum: int, done: int, n_steps: int, dt: float) -> RunInterrupted:
    """The RunInterrupted of a run that a signal stopped after ``done`` of ``n_steps`` steps
    of ``dt`` s (its ``result`` is set by :func:`~maglev_ctrl.solvers.simulate.simulate`)."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    return RunInterrupted(f"interrupted ({name}) at t = {done * dt:.4f} s, step {done} of "
                          f"{n_steps}; results up to there kept", signum=signum,
                          time_s=done * dt, step=done)


class InterruptWatch:
    """SIGINT and SIGTERM while a run steps: noted in ``signum`` and the run stops cleanly.

    Entered in the main thread, it wraps the handlers of SIGINT and SIGTERM that are Python
    callables (the default SIGINT handler, the CLI's): with ``defer`` the first signal only
    sets ``signum`` and the step loop stops at its next chunk (the Newmark loop: nothing is
    raised inside CasADi); without it, the previous handler runs at once and raises (IDAS:
    CasADi checks for interrupts inside the integration and aborts it). A second signal
    always runs the previous handler. Handlers are restored on exit. Other threads, and
    signals that are ignored or default (SIGTERM outside the CLI), are left alone.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, defer: bool):
        self.defer = defer
        self.signum: int | None = None
        self._previous: dict = {}

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                handler = signal.getsignal(s)
                if callable(handler):
                    self._previous[s] = handler
                    signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> bool:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}
        return False

    def _handle(self, signum, frame) -> None:
        first = self.signum is None
        if first:
            self.signum = int(signum)
        if not (first and self.defer):
            self._previous[signum](signum, frame)

    def interrupted(self, exc: BaseException) -> bool:
        """Whether ``exc`` (raised by the step loop) is the interrupt: a KeyboardInterrupt,
        an error CasADi or numpy raised while one was pending (``SystemError`` from
        ``DM.__array__``, IDAS' ``IDA_RES_FAIL``), or anything after a noted signal."""
        chain, e = [], exc
        while e is not None and len(chain) < 10:
            chain.append(e)
            e = e.__cause__ or e.__context__
        kbd = next((e for e in chain if isinstance(e, KeyboardInterrupt)), None)
        if kbd is not None and self.signum is None:
            self.signum = int(getattr(kbd, "signum", signal.SIGINT))
        return self.signum is not None
