"""The sweep's executors: one run in a worker, and the ways the runs are spread over workers.

This module owns what runs where for :mod:`maglev_ctrl.studies.sweep`:

* :class:`Task` (one run's inputs) and :func:`run_task`, which makes the run in whatever
  process it lands in and returns its record (a MaglevError becomes a status, see
  :mod:`~maglev_ctrl.studies.sweep_store`);
* the per-process Model cache (:func:`model_for`);
* the executors behind :func:`execute`: ``"serial"`` (in this process), ``"process-pool"``
  (a ``ProcessPoolExecutor``; :func:`start_method` chooses fork or spawn) and ``"dask"``
  (a ``distributed`` cluster; :func:`dask_client` connects);
* :class:`SweepError`, raised when a worker process dies.

Every executor hands each finished record to ``on_result`` and each unexpected exception
(not a MaglevError) to ``on_error``, in the order the runs finish; writing the files is
the caller's.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial

from ..errors import MaglevError, ParameterError
from .sweep_store import RESPONSES, blank_record, mark_failed

__all__ = ["SweepError", "Task", "run_task", "model_for", "start_method", "dask_client",
           "execute"]

_MODEL_CACHE_SIZE = 32


class SweepError(MaglevError):
    """The sweep could not finish: a run raised an unexpected error or a worker died (exit 6).

    The runs that finished are saved; rerunning the same command computes the rest."""

    exit_code = 6


# ---- the run, in a worker -------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """One run of the grid, as sent to a worker."""

    params: object          # Parameters (the sweep's; the seed is set in the worker)
    speed_kmh: float        # km/h
    aero: str               # "on" | "off"
    seed: int
    gains: dict | None
    params_hash: str


_models: "OrderedDict[str, object]" = OrderedDict()
_lock = threading.Lock()      # one run at a time per process (CasADi Functions are not shared
                              # between threads; a multi-threaded Dask worker stays correct)


def model_for(params):
    """``(Model, build time s)``: from this process's cache, or built (with the Newmark step
    compiled and the irregularity tabulated) and cached, least recently used out."""
    from ..physics.model import Model
    from ..physics.parameters import dumps
    from ..solvers.newmark import newmark_for

    cache_key = dumps(params)
    model = _models.get(cache_key)
    if model is not None:
        _models.move_to_end(cache_key)
        return model, 0.0
    t0 = time.perf_counter()
    model = Model(params)
    newmark_for(model).step_fast          # shared by every model of the same structure
    model.rail_irregularity_fast          # this seed's profile, tabulated once
    _models[cache_key] = model
    while len(_models) > _MODEL_CACHE_SIZE:
        _models.popitem(last=False)
    return model, time.perf_counter() - t0


def run_task(task: Task) -> dict:
    """One run -> its record (what is saved in ``runs/``). MaglevErrors become a status."""
    from ..solvers.simulate import simulate

    with _lock:
        record = blank_record(task.speed_kmh, task.aero, task.seed, task.params_hash,
                              worker=f"{socket.gethostname()}:{os.getpid()}")
        t0 = time.perf_counter()
        try:
            params = task.params.replace(**{"irregularity.seed": int(task.seed)})
            model, record["model_build_s"] = model_for(params)
            t0 = time.perf_counter()
            run = simulate(model, task.speed_kmh, aero=task.aero == "on", gains=task.gains)
        except MaglevError as exc:
            mark_failed(record, exc)
            record["wall_time_s"] = time.perf_counter() - t0
            return record
        s = run.summary
        record["wall_time_s"] = float(s.wall_time_s)
        record["steps"] = int(s.steps)
        if run.error is not None:
            mark_failed(record, run.error)
        else:
            for k in RESPONSES:
                record[k] = float(getattr(s, k))
        return record


# ---- executors --------------------------------------------------------------------------------

def start_method() -> str:
    """The local pool's start method: ``fork`` when the platform has it and this process
    runs a single thread (workers inherit the parent's compiled model), else ``spawn``."""
    import multiprocessing as mp

    if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _deliver(finished, on_result, on_error) -> None:
    """``finished`` yields ``(task, get)`` as runs end; ``get()`` returns the record or raises.
    A record goes to ``on_result``, an unexpected exception to ``on_error`` (not saved); a
    SweepError (a dead worker) stops the sweep."""
    for task, get in finished:
        try:
            rec = get()
        except SweepError:
            raise
        except Exception as exc:  # noqa: BLE001 - reported after the sweep, not saved
            on_error(task, exc)
        else:
            on_result(rec)


def _serial(tasks, on_result, on_error) -> None:
    _deliver(((t, partial(run_task, t)) for t in tasks), on_result, on_error)


def _pool_result(fut):
    from concurrent.futures.process import BrokenProcessPool

    try:
        return fut.result()
    except BrokenProcessPool as exc:
        raise SweepError(f"a worker process died ({exc}); the finished runs are saved: "
                         "run the same command again to compute the rest") from None


def _local_pool(tasks, workers, method, on_result, on_error, started) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method))
    try:
        futures = {pool.submit(run_task, t): t for t in tasks}   # processes start here
        started()
        _deliver(((futures[f], partial(_pool_result, f)) for f in as_completed(futures)),
                 on_result, on_error)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def dask_client(scheduler):
    """``(client, owned)``: ``scheduler`` itself if it is a ``distributed.Client``, else a new
    client connected to the address ``"tcp://HOST:PORT"`` (``owned``: the caller closes it).
    ParameterError about ``scheduler`` if Dask is missing or the scheduler unreachable."""
    if hasattr(scheduler, "submit"):
        return scheduler, False
    try:
        import distributed
    except ImportError:
        raise ParameterError("scheduler needs Dask: pip install 'maglev_ctrl[dask]' "
                             "(dask[distributed] >= 2024.1)", argument="scheduler") from None
    try:
        # connect timeout: dask's distributed.comm.timeouts.connect (30 s unless configured)
        return distributed.Client(str(scheduler)), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ParameterError(f"scheduler = {str(scheduler)!r}: cannot connect to a Dask "
                             f"scheduler: {msg}", argument="scheduler") from None


def _dask(tasks, client, on_result, on_error, started) -> None:
    from distributed import as_completed

    n = len(tasks)
    futures = {}
    for i, t in enumerate(tasks):
        name = f"maglev-run-{t.params_hash}-{t.speed_kmh!r}-{t.aero}-{t.seed}-{os.getpid()}"
        futures[client.submit(run_task, t, key=name, pure=False, priority=n - i)] = t
    started()

    def finished():
        for fut in as_completed(list(futures)):
            yield futures[fut], fut.result
            fut.release()

    try:
        _deliver(finished(), on_result, on_error)
    except BaseException:
        client.cancel(list(futures))
        raise


def execute(kind: str, tasks: list, on_result, on_error, started, *, workers=None,
            method=None, client=None) -> None:
    """Make every run of ``tasks`` (longest first) with the executor ``kind``.

    Parameters
    ----------
    kind : ``"serial"``, ``"process-pool"`` or ``"dask"``
    tasks : the :class:`Task` s to run
    on_result : called with each finished run's record, in this process
    on_error : called with ``(task, exception)`` for a run that raised an unexpected error
    started : called once, when the workers exist (before the first result)
    workers : processes of the local pool
    method : its start method (``fork`` / ``spawn`` / ``forkserver``)
    client : the ``distributed.Client`` for ``"dask"``
    """
    if not tasks or kind == "serial":
        started()
        _serial(tasks, on_result, on_error)
    elif kind == "dask":
        _dask(tasks, client, on_result, on_error, started)
    else:
        _local_pool(tasks, workers, method, on_result, on_error, started)
