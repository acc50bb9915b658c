"""Independent pieces of work shared between this process and one forked child.

The tuning's checks (other operating points, over-girder points, nonlinear runs, the paper's
equations) and the sheet's figures are independent of each other once the gains are known;
:func:`run_jobs` computes them on both cores of a two-core machine. Each value is computed
by the same code on the same inputs in whichever process takes it, so no number changes
(compared bit for bit: docs/tuning.md, "Run time").
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass, field

__all__ = ["Job", "run_jobs", "start_jobs", "Running", "fork_is_safe"]


@dataclass
class Job:
    """Work one process does at once: ``tasks`` = ``[(slot, task)]``, each ``task()`` giving
    the value of ``slot``; ``stage``: the progress message when it starts ("" for none)."""

    stage: str = ""
    tasks: list = field(default_factory=list)


def run_jobs(jobs: list[Job], *, parallel: bool = True, progress=None) -> dict:
    """Every job's tasks, as ``{slot: value}``: :func:`start_jobs` then
    :meth:`Running.finish`."""
    return start_jobs(jobs, parallel=parallel).finish(progress)


def start_jobs(jobs: list[Job], *, parallel: bool = True, background: bool = False,
               nice: int = 0) -> Running:
    """Start ``jobs``: with ``parallel`` (and a platform that forks, this process running no
    thread but tqdm's monitor) a forked child begins taking them at once, in order, from a
    shared counter (list the longest first); this process takes its share in
    :meth:`Running.finish`, and may do other work before. Without a child, ``finish``
    computes them all. ``background``: start the child for a single task too (it takes the
    task while this process works on something else; ``finish`` then waits for it).
    ``nice``: the child lowers its scheduling priority by that much (``os.nice``), for work
    that is not needed soon: it then takes the cores this process and its more urgent
    children leave, and what it has not taken by ``finish`` is computed there."""
    run = Running(jobs)
    tasks = sum(len(j.tasks) for j in jobs)
    if parallel and (tasks > 1 or background and tasks) and fork_is_safe():
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        run.counter = ctx.Value("i", 0)
        run.conn, child_end = ctx.Pipe(duplex=False)
        sys.stdout.flush(), sys.stderr.flush()     # nothing buffered is written twice
        run.child = ctx.Process(target=_child_jobs, daemon=True,
                                args=(jobs, run.counter, child_end, os.getpid(), nice))
        try:
            run.child.start()
        except OSError:
            run.child = None
        child_end.close()
    return run


class Running:
    """Jobs started by :func:`start_jobs`. The child sends its values back when the counter
    is exhausted. A job the child did not finish (it failed or died) is computed here; a
    task's exception is raised here, as without the child. The values are those of the same
    code on the same inputs: no number changes. The child ignores SIGINT, dies on SIGTERM
    and with this process (Linux ``PR_SET_PDEATHSIG``), and is ended by :meth:`cancel` (and
    by ``finish`` if this process stops early)."""

    def __init__(self, jobs: list[Job]):
        self.jobs, self.child, self.conn, self.counter = jobs, None, None, None

    def finish(self, progress=None) -> dict:
        """Take jobs here until none is left, collect the child's: ``{slot: value}``;
        ``progress(stage)`` is called here, in job order, as the jobs are taken."""
        step = progress or (lambda msg: None)
        jobs, counter = self.jobs, self.counter
        stages = [(i, j.stage) for i, j in enumerate(jobs) if j.stage]
        done: dict[int, list] = {}
        try:
            for i in _claims(counter, len(jobs)):
                while stages and stages[0][0] <= max(i, counter.value - 1 if counter else i):
                    step(stages.pop(0)[1])
                done[i] = [task() for _, task in jobs[i].tasks]
            if self.child is not None:
                try:
                    theirs = self.conn.recv()
                except Exception:  # noqa: BLE001 - the child died: its jobs are done here
                    theirs = {}
                done.update({i: v for i, v in theirs.items() if i not in done})
                self.child.join()
            for _, stage in stages:
                step(stage)
            for i in range(len(jobs)):
                if i not in done:
                    done[i] = [task() for _, task in jobs[i].tasks]
        finally:
            self.cancel()
        return {slot: v for i in range(len(jobs)) for (slot, _), v in zip(jobs[i].tasks, done[i])}

    def cancel(self) -> None:
        """End the child if it is still running (nothing is collected)."""
        if self.child is not None:
            if self.child.is_alive():
                self.child.terminate()
            self.child.join()
            self.conn.close()
            self.child = None


def fork_is_safe() -> bool:
    """Fork is there and safe: this is the main thread and the only other threads are
    tqdm's monitors (which a child never uses)."""
    import multiprocessing as mp
    import threading

    return ("fork" in mp.get_all_start_methods()
            and threading.current_thread() is threading.main_thread()
            and all(t is threading.current_thread() or type(t).__name__ == "TMonitor"
                    for t in threading.enumerate()))


def _claims(counter, n: int):
    """The job indices this process takes: from the shared ``counter`` (None: all)."""
    if counter is None:
        yield from range(n)
        return
    while True:
        with counter.get_lock():
            i = counter.value
            counter.value = i + 1
        if i >= n:
            return
        yield i


def _child_jobs(jobs: list[Job], counter, conn, parent: int, nice: int = 0) -> None:
    """The forked child of :func:`start_jobs`: jobs from the counter, values sent at the end
    (nothing if they cannot be: the parent then computes them)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if nice and hasattr(os, "nice"):
        os.nice(nice)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(1, int(signal.SIGKILL), 0, 0, 0)   # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:
        os._exit(1)                  # the parent is already gone
    out = {}
    for i in _claims(counter, len(jobs)):
        try:
            out[i] = [task() for _, task in jobs[i].tasks]
        except BaseException:  # noqa: BLE001 - the parent computes this job and raises
            pass
    try:
        conn.send(out)
    except Exception:  # noqa: BLE001 - a value that does not pickle, or the parent is gone
        try:
            conn.send({})
        except Exception:  # noqa: BLE001
            pass
    finally:
        conn.close()
