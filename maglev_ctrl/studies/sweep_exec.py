"""The sweep's executors: one run in a worker, and the ways the runs are spread over workers.

This module owns what runs where for :mod:`maglev_ctrl.studies.sweep`:

* :class:`Task` (one run's inputs) and :func:`run_task`, which makes the run in whatever
  process it lands in and returns its record (a MaglevError becomes a status, see
  :mod:`~maglev_ctrl.studies.sweep_store`);
* the per-process Model cache (:func:`model_for`);
* the executors behind :func:`execute`: ``"serial"`` (in this process), ``"process-pool"``
  (a ``ProcessPoolExecutor``; :func:`start_method` chooses fork or spawn) and ``"dask"``
  (a ``distributed`` cluster; :func:`scheduler_address` checks the address,
  :func:`check_scheduler` makes the Dask handshake within :data:`SCHEDULER_TIMEOUT_S`,
  :func:`dask_client` connects);
* the pool workers' lifetime: each worker ignores SIGINT (the parent handles it), dies on
  SIGTERM, and dies with the process that started the pool even when that one is SIGKILLed
  (:func:`worker_init`: ``PR_SET_PDEATHSIG`` on Linux, and everywhere a thread that
  watches the parent PID and that process); the parent stops its workers when it is
  interrupted or fails (:func:`_stop_pool`);
* :class:`SweepError`, raised when a worker process dies.

Every executor hands each finished record to ``on_result`` and each unexpected exception
(not a MaglevError) to ``on_error``, in the order the runs finish; writing the files is
the caller's.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial

from ..errors import MaglevError, ParameterError
from .sweep_store import RESPONSES, blank_record, mark_failed

__all__ = ["SweepError", "Task", "run_task", "model_for", "start_method", "worker_init",
           "scheduler_address", "check_scheduler", "dask_client", "execute",
           "SCHEDULER_TIMEOUT_S"]

_MODEL_CACHE_SIZE = 32

#: the longest a scheduler check may take, s: the TCP connection plus the Dask handshake
SCHEDULER_TIMEOUT_S = 10.0
_PARENT_POLL_S = 0.5          # how often a pool worker checks that its parent is alive, s
_PR_SET_PDEATHSIG = 1         # <linux/prctl.h>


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


def model_for(params, cache_key: str | None = None):
    """``(Model, build time s)``: from this process's cache, or built (with the Newmark step
    compiled and the irregularity tabulated) and cached, least recently used out.
    ``cache_key``: ``dumps(params)`` if the caller has it."""
    from ..physics.model import Model
    from ..physics.parameters import dumps
    from ..solvers.newmark import newmark_for

    cache_key = dumps(params) if cache_key is None else cache_key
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


#: a task's (params_hash, seed, and the fields params_hash leaves out) -> its model's cache
#: key: a run of parameters this process has seen skips their copy and serialisation
_task_keys: dict = {}


def _task_model(task: Task):
    """:func:`model_for` of the task's parameters with its seed (``(Model, build s)``)."""
    from ..physics.parameters import dumps

    P = task.params
    known = (task.params_hash, int(task.seed), P.simulation.speed_kmh, P.aero.enabled,
             P.aero.table)
    cache_key = _task_keys.get(known)
    if cache_key in _models:
        _models.move_to_end(cache_key)
        return _models[cache_key], 0.0
    params = P.replace(**{"irregularity.seed": int(task.seed)})
    if len(_task_keys) > 8 * _MODEL_CACHE_SIZE:
        _task_keys.clear()
    cache_key = _task_keys[known] = dumps(params)
    return model_for(params, cache_key)


def run_task(task: Task) -> dict:
    """One run -> its record (what is saved in ``runs/``). MaglevErrors become a status."""
    from ..solvers.simulate import simulate

    with _lock:
        record = blank_record(task.speed_kmh, task.aero, task.seed, task.params_hash,
                              worker=f"{socket.gethostname()}:{os.getpid()}")
        t0 = time.perf_counter()
        try:
            model, record["model_build_s"] = _task_model(task)
            t0 = time.perf_counter()
            run = simulate(model, task.speed_kmh, aero=task.aero == "on", gains=task.gains,
                           record=False)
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
    """The local pool's start method: ``fork`` when forking is safe here
    (:func:`~maglev_ctrl.design.jobs.fork_is_safe`; workers inherit the parent's compiled
    model and rail tables), else ``spawn``."""
    from ..design.jobs import fork_is_safe

    return "fork" if fork_is_safe() else "spawn"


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


def worker_init(owner: int, via_server: bool = False, nice: int = 0) -> None:
    """Initializer of every local pool worker (fork, spawn or forkserver).

    The worker ignores SIGINT (a Ctrl-C reaches the whole process group; the parent stops
    the workers itself), takes the default action on SIGTERM (it dies, with no traceback),
    and dies with ``owner``, the process that started the pool, even when that one is
    SIGKILLed: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux, and on every platform a daemon
    thread that ends the worker when its parent PID changes or ``owner`` is gone (checked
    every :data:`_PARENT_POLL_S` s). ``via_server``: the worker is a child of the fork
    server (forkserver), which outlives ``owner`` while workers hold its pipe, so only the
    thread's check of ``owner`` applies. A worker whose owner is already gone exits.
    ``nice``: the worker lowers its scheduling priority by that much (``os.nice``; where
    there is none, nothing), so that work beside the sweep goes first."""
    if nice and hasattr(os, "nice"):
        os.nice(nice)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL),
                                                    0, 0, 0)
        except (OSError, AttributeError):     # no libc prctl: the thread below does it
            pass
    parent = os.getppid()
    if not _alive(owner) or (not via_server and parent != owner):
        os._exit(1)                           # the owner died before this worker started
    threading.Thread(target=_watch_owner, args=(parent, owner), name="maglev-owner-watch",
                     daemon=True).start()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (Linux: its /proc state); always
    True on Windows (where ``os.kill(pid, 0)`` would end it: the parent PID check alone)."""
    if os.name == "nt":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rpartition(b")")[2].split()[0]
    except (OSError, IndexError):
        return True                           # no /proc: os.kill's answer
    return state not in (b"Z", b"X")


def _watch_owner(parent: int, owner: int) -> None:
    """End this worker (at once, without cleanup) when its parent is no longer ``parent``
    or ``owner`` has exited."""
    while os.getppid() == parent and _alive(owner):
        time.sleep(_PARENT_POLL_S)
    os._exit(1)


def _stop_pool(pool) -> None:
    """Stop a pool now (an interrupt, a dead worker, an error in the parent): cancel what has
    not started, terminate the workers (their current runs are lost and recomputed by the
    next start) and wait for them, at most a few seconds."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 5.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)


def _local_pool(tasks, workers, method, on_result, on_error, started, nice: int = 0) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method),
                               initializer=worker_init,
                               initargs=(os.getpid(), method == "forkserver", nice))
    try:
        futures = {pool.submit(run_task, t): t for t in tasks}   # processes start here
        started()
        _deliver(((futures[f], partial(_pool_result, f)) for f in as_completed(futures)),
                 on_result, on_error)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")   # what distributed's comms accept
_FORM = "tcp://HOST:PORT (or tls://, ws://, wss://, ucx://HOST:PORT, or a distributed.Client)"


def _bad_scheduler(scheduler, why: str) -> ParameterError:
    return ParameterError(f"scheduler = {str(scheduler)!r}: {why}", argument="scheduler")


def scheduler_address(scheduler):
    """The Dask scheduler's address checked for its form, without connecting: ``scheduler``
    itself if it is a ``distributed.Client``, else the string ``"SCHEME://HOST:PORT"``
    (``HOST:PORT`` alone means ``tcp://``; a port from 1 to 65535; ``inproc://`` as
    distributed writes it). ParameterError about ``scheduler`` otherwise."""
    if hasattr(scheduler, "submit"):
        return scheduler
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise _bad_scheduler(scheduler, f"expected the scheduler's address, {_FORM}")
    text = scheduler.strip()
    scheme, sep, loc = text.partition("://")
    if not sep:
        scheme, loc = "tcp", text
    scheme = scheme.lower()
    if scheme not in _SCHEMES:
        raise _bad_scheduler(scheduler, f"unknown protocol {scheme!r}: expected {_FORM}")
    if scheme == "inproc":
        return f"inproc://{loc}"
    host, port = _host_port(loc)
    if not host or any(c.isspace() or c in "/?#@" for c in host) or port is None:
        raise _bad_scheduler(scheduler, f"expected {_FORM}, with a port from 1 to 65535")
    return f"{scheme}://{loc}"


def _host_port(loc: str) -> tuple[str, int | None]:
    """``("host", port)`` of ``host:port`` or ``[ipv6]:port`` (port None if missing or bad)."""
    if loc.startswith("["):
        host, _, rest = loc[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        host, _, port = loc.rpartition(":")
    ok = port.isascii() and port.isdigit() and 1 <= int(port) <= 65535
    return host, int(port) if ok else None


def check_scheduler(scheduler, timeout: float | None = None):
    """Check that a Dask scheduler answers at ``scheduler`` (see :func:`scheduler_address`),
    within ``timeout`` s overall (default :data:`SCHEDULER_TIMEOUT_S`): the TCP connection
    (a refused port fails at once), then the Dask handshake and an ``identity`` request,
    which must come from a scheduler. Returns the address (or the Client, unchecked).

    A server that accepts and never answers, one that answers something that is not Dask
    (an HTTP server), a refused port, an unknown host, or Dask missing: ParameterError about
    ``scheduler``, one line. Nothing is kept open."""
    address = scheduler_address(scheduler)
    if not isinstance(address, str):
        return address
    timeout = SCHEDULER_TIMEOUT_S if timeout is None else float(timeout)
    deadline = time.monotonic() + timeout
    _need_dask()
    scheme, _, loc = address.partition("://")
    if scheme not in ("inproc", "ucx"):
        _tcp_reachable(scheduler, *_host_port(loc), deadline)
    box: dict = {}
    guard = threading.Thread(target=_handshake_thread, name="maglev-scheduler-check",
                             args=(address, deadline, box), daemon=True)
    guard.start()                 # its own event loop: works under a running loop too
    guard.join(max(0.0, deadline - time.monotonic()) + 1.0)
    if guard.is_alive() or isinstance(box.get("error"), TimeoutError):
        raise _bad_scheduler(scheduler, f"no Dask handshake within {timeout:g} s (is a Dask "
                                        "scheduler listening there?)")
    if "error" in box:
        exc = box["error"]
        why = " ".join(str(exc).split())[:200] or type(exc).__name__
        if isinstance(exc, OSError):
            raise _bad_scheduler(scheduler, f"the connection failed during the Dask handshake "
                                            f"({why})")
        raise _bad_scheduler(scheduler, f"the server there does not speak the Dask protocol "
                                        f"({type(exc).__name__}: {why})")
    info = box.get("info")
    if not isinstance(info, dict) or info.get("type") != "Scheduler":
        kind = info.get("type") if isinstance(info, dict) else type(info).__name__
        raise _bad_scheduler(scheduler, f"the Dask server there is not a scheduler ({kind})")
    return address


def _need_dask() -> None:
    """ParameterError about ``scheduler`` when ``distributed`` is not installed."""
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        raise ParameterError("scheduler needs Dask: pip install 'maglev_ctrl[dask]' "
                             "(dask[distributed] >= 2024.1)", argument="scheduler")


def _tcp_reachable(scheduler, host: str, port: int, deadline: float) -> None:
    """A plain TCP connection to ``host:port`` before ``deadline`` (time.monotonic), closed
    at once; ParameterError about ``scheduler`` if it fails."""
    try:
        with socket.create_connection((host, port), max(0.05, deadline - time.monotonic())):
            pass
    except socket.gaierror as exc:
        raise _bad_scheduler(scheduler, f"unknown host {host!r} ({exc.strerror})") from None
    except TimeoutError:
        raise _bad_scheduler(scheduler, "no TCP connection within the time limit") from None
    except OSError as exc:
        raise _bad_scheduler(scheduler, "cannot connect to a Dask scheduler: "
                                        f"{exc.strerror or exc}") from None


def _handshake_thread(address: str, deadline: float, box: dict) -> None:
    """In a thread of its own: the Dask handshake and ``identity`` request to ``address``,
    bounded by ``deadline``; the reply goes to ``box["info"]``, any exception to
    ``box["error"]`` (TimeoutError when time ran out)."""
    import asyncio
    import logging

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)          # a garbled handshake is ours to report
    try:
        left = max(0.05, deadline - time.monotonic())
        box["info"] = asyncio.run(asyncio.wait_for(_identity(address, left), left))
    except BaseException as exc:  # noqa: BLE001 - a garbled reply can raise anything
        box["error"] = exc
    finally:
        quiet.setLevel(level)


async def _identity(address: str, timeout: float):
    """The scheduler's ``identity`` reply (a dict whose ``type`` is ``"Scheduler"``)."""
    from distributed.comm import connect
    from distributed.security import Security

    comm = await connect(address, timeout=timeout,
                         **Security().get_connection_args("client"))
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def dask_client(scheduler, timeout: float | None = None):
    """``(client, owned)``: ``scheduler`` itself if it is a ``distributed.Client``, else a new
    client connected to the address ``"tcp://HOST:PORT"`` (``owned``: the caller closes it),
    after :func:`check_scheduler`, within ``timeout`` s (default :data:`SCHEDULER_TIMEOUT_S`)
    for the check and again for the client's own connection.
    ParameterError about ``scheduler`` if Dask is missing or the scheduler unreachable."""
    address = check_scheduler(scheduler, timeout)
    if not isinstance(address, str):
        return address, False
    import distributed

    try:
        client = distributed.Client(address, timeout=SCHEDULER_TIMEOUT_S if timeout is None
                                    else timeout)
    except Exception as exc:  # noqa: BLE001 - whatever the connection raised: one line
        msg = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise _bad_scheduler(scheduler, f"cannot connect to a Dask scheduler: {msg}") from None
    return client, True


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
            method=None, client=None, nice: int = 0) -> None:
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
    nice : the local pool's workers lower their priority by this much (:func:`worker_init`)
    """
    if not tasks or kind == "serial":
        started()
        _serial(tasks, on_result, on_error)
    elif kind == "dask":
        _dask(tasks, client, on_result, on_error, started)
    else:
        _local_pool(tasks, workers, method, on_result, on_error, started, nice)
