"""Sweeps over speed x aerodynamics x irregularity seed, resumable, local or on a Dask cluster.

    maglev-ctrl sweep --speeds START:STOP:STEP [--aero on|off|both] [--seeds N]
                      [--params FILE] [--workers N | --scheduler tcp://HOST:PORT]
                      [--no-progress] --out DIR

One *run* is ``simulate(Model(params with irregularity.seed = s), speed, aero=on)``. The grid
is every (speed, aero, seed); each run is saved the moment it finishes, atomically, as
``DIR/runs/v<speed>_<on|off>_s<seed>.json``. A sweep started again with the same ``DIR``
reads those files and computes only the runs that are missing, so a sweep killed part way
ends, after a rerun, with the same dataset as one that never stopped. Every run file carries
the hash of the parameters that produced it (:func:`params_hash`); a ``DIR`` whose runs were
made with other parameters (or other gains) is refused with a one-line ParameterError.

At the end ``DIR/sweep.nc`` (an xarray Dataset, NetCDF3 via scipy) and ``DIR/summary.json``
are written, atomically; see ``docs/sweeps.md`` for their variables.

Failed runs (magnet-rail contact, Newton non-convergence, no trimmed equilibrium, any other
:class:`~maglev_ctrl.errors.MaglevError`) are recorded with their status and reason, saved
like any run, and do not stop the sweep. An exception that is *not* a MaglevError (a bug, a
worker that died) is not saved: the other runs go on, then the sweep stops with
:class:`SweepError` (exit 6) and a rerun retries the runs concerned.

Executors
---------
* ``workers == 1``: the runs are made one after the other in the calling process.
* ``workers > 1`` (default ``os.cpu_count()``): a ``concurrent.futures.ProcessPoolExecutor``.
  Its start method is ``fork`` when the platform has it and the calling process runs a single
  thread (the CLI): the parent builds the Model and compiles the Newmark step once, before
  the pool starts, and every worker inherits them. Otherwise (threads running, e.g. a Jupyter
  kernel or a live Dask client; or no ``fork``) it is ``spawn``, where each worker imports
  the package and builds the step itself. Both compute the same numbers (see
  ``docs/sweeps.md`` for the measured difference in time).
* ``scheduler="tcp://HOST:PORT"`` (or a ``distributed.Client``): the same runs go to a Dask
  distributed cluster; the client collects the results and writes every file, so the workers
  need the package but not the output folder.

Runs are submitted longest first (lowest speed first: a crossing takes time ~ 1/speed), which
balances the load at the end of a sweep.

In every worker process a Model is built once per parameter set (seed included) and kept in
a small module-level cache keyed by :func:`maglev_ctrl.parameters.dumps`; the compiled Newmark
step is shared across seeds, speeds and gains by :func:`maglev_ctrl.integrate.newmark_for`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from ..errors import ContactError, ConvergenceError, EquilibriumError, MaglevError, ParameterError

__all__ = ["run_sweep", "params_hash", "STATUS_CODES", "RESPONSES", "SweepError"]

#: status of a run -> integer code stored in ``sweep.nc`` (``status`` variable)
STATUS_CODES = {"ok": 0, "ContactError": 1, "ConvergenceError": 2, "EquilibriumError": 3,
                "MaglevError": 4}

#: the response variables of a run: name -> (units, long name)
RESPONSES = {
    "a_v_max": ("m/s^2", "car-body acceleration a_v,max over the crossing, eq 15"),
    "a_mid_max_departure": ("m/s^2", "max |midspan acceleration| of the departure (last) girder"),
    "gap_min": ("m", "smallest levitation gap of any magnet"),
    "gap_max": ("m", "largest levitation gap of any magnet"),
}

RUN_FILE_VERSION = 1
_MODEL_CACHE_SIZE = 32
_GAIN_KEYS = ("kp", "ki", "gap_gain", "gap_rate_gain", "kd")


class SweepError(MaglevError):
    """The sweep could not finish: a run raised an unexpected error or a worker died (exit 6).

    The runs that finished are saved; rerunning the same command computes the rest."""

    exit_code = 6


# ---- the run, in a worker -------------------------------------------------------------------

@dataclass(frozen=True)
class _Task:
    params: object          # Parameters (the sweep's; the seed is set in the worker)
    speed_kmh: float
    aero: str               # "on" | "off"
    seed: int
    gains: dict | None
    params_hash: str


_models: "OrderedDict[str, object]" = OrderedDict()
_lock = threading.Lock()      # one run at a time per process (CasADi Functions are not shared
                              # between threads; a multi-threaded Dask worker stays correct)


def _model_for(params):
    """``(Model, build time s)``: from this process's cache, or built (with the Newmark step
    compiled and the irregularity tabulated) and cached, least recently used out."""
    from ..solvers.newmark import newmark_for
    from ..physics.model import Model
    from ..physics.parameters import dumps

    key = dumps(params)
    model = _models.get(key)
    if model is not None:
        _models.move_to_end(key)
        return model, 0.0
    t0 = time.perf_counter()
    model = Model(params)
    newmark_for(model).step_fast          # shared by every model of the same structure
    model.rail_irregularity_fast          # this seed's profile, tabulated once
    _models[key] = model
    while len(_models) > _MODEL_CACHE_SIZE:
        _models.popitem(last=False)
    return model, time.perf_counter() - t0


def _run_task(task: _Task) -> dict:
    """One run -> its record (what is saved in ``runs/``). MaglevErrors become a status."""
    from .._version import __version__
    from ..solvers.simulate import simulate

    with _lock:
        record = dict(speed_kmh=float(task.speed_kmh), aero=task.aero, seed=int(task.seed),
                      status="ok", status_code=0, reason="", **{k: None for k in RESPONSES},
                      steps=None, wall_time_s=None, model_build_s=0.0,
                      params_hash=task.params_hash, version=RUN_FILE_VERSION,
                      maglev_ctrl=__version__, worker=f"{socket.gethostname()}:{os.getpid()}")
        t0 = time.perf_counter()
        try:
            params = task.params.replace(**{"irregularity.seed": int(task.seed)})
            model, record["model_build_s"] = _model_for(params)
            t0 = time.perf_counter()
            run = simulate(model, task.speed_kmh, aero=task.aero == "on", gains=task.gains)
        except MaglevError as exc:
            _failed(record, exc)
            record["wall_time_s"] = time.perf_counter() - t0
            return record
        s = run.summary
        record["wall_time_s"] = float(s.wall_time_s)
        record["steps"] = int(s.steps)
        if run.error is not None:
            _failed(record, run.error)
        else:
            for k in RESPONSES:
                record[k] = float(getattr(s, k))
        return record


def _failed(record: dict, exc: MaglevError) -> None:
    kind = next((k.__name__ for k in (ContactError, ConvergenceError, EquilibriumError)
                 if isinstance(exc, k)), "MaglevError")
    record["status"], record["status_code"] = kind, STATUS_CODES[kind]
    record["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"


# ---- inputs -----------------------------------------------------------------------------------

def params_hash(params, gains: dict | None = None) -> str:
    """Hash of what decides a sweep's results: the parameters without the fields each run
    sets itself (``irregularity.seed``, ``simulation.speed_kmh``, ``aero.enabled``), the
    gains override, and the bytes of a custom ``aero.table`` file."""
    from ..physics.parameters import dumps

    neutral = params.replace(**{"irregularity.seed": 0, "simulation.speed_kmh": 300.0,
                                "aero.enabled": True})
    h = hashlib.sha256(dumps(neutral).encode())
    h.update(json.dumps(sorted((gains or {}).items())).encode())
    if params.aero.table:
        try:
            h.update(Path(params.aero.table).read_bytes())
        except OSError as exc:
            raise ParameterError(f"cannot read aero.table '{params.aero.table}': "
                                 f"{exc.strerror or exc}") from None
    return h.hexdigest()[:16]


def _check_speeds(speeds) -> list[float]:
    import numpy as np

    try:
        arr = np.asarray(speeds, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"speeds = {speeds!r}: expected numbers, km/h") from None
    if arr.size == 0:
        raise ParameterError("speeds: at least one speed is needed")
    bad = [v for v in arr if not (math.isfinite(v) and 0.0 < v <= 2000.0)]
    if bad:
        raise ParameterError(f"speed {bad[0]!r} km/h is out of range: allowed > 0 and <= 2000")
    out = [float(round(v, 9)) for v in arr]
    if len(set(out)) != len(out):
        raise ParameterError("speeds: each speed may appear only once")
    return out


def _check_aero(aero) -> list[str]:
    if isinstance(aero, (str, bool)):
        aero = (aero,)
    out = []
    for a in aero:
        name = {True: "on", False: "off"}.get(a, a) if isinstance(a, bool) else a
        if name == "both":
            out += ["on", "off"]
        elif name in ("on", "off"):
            out.append(name)
        else:
            raise ParameterError(f"aero = {a!r}: choose 'on', 'off' or 'both'")
    out = list(dict.fromkeys(out))
    if not out:
        raise ParameterError("aero: choose 'on', 'off' or 'both'")
    return out


def _check_seeds(seeds, params) -> list[int]:
    """None: the parameters' own seed; an int N: 1..N; a sequence: those seeds."""
    if seeds is None:
        out = [int(params.irregularity.seed)]
    elif isinstance(seeds, bool):
        raise ParameterError(f"seeds = {seeds!r}: expected a count N or a list of seeds")
    elif isinstance(seeds, int):
        if not 1 <= seeds <= 1_000_000:
            raise ParameterError(f"--seeds = {seeds}: must be a count from 1 to 1000000")
        out = list(range(1, seeds + 1))
    else:
        try:
            out = [int(s) for s in seeds]
        except (TypeError, ValueError):
            raise ParameterError(f"seeds = {seeds!r}: expected a count N or a list of integer "
                                 "seeds") from None
        if not out or len(set(out)) != len(out):
            raise ParameterError("seeds: give at least one seed, each at most once")
    for s in out:   # NetCDF3 has 32-bit signed integers only
        if not 0 <= s <= 2**31 - 1:
            raise ParameterError(f"irregularity seed {s} is out of range for a sweep: allowed "
                                 f"0 to {2**31 - 1} (the seed coordinate is a 32-bit integer)")
    return out


def _check_gains(gains) -> dict | None:
    if not gains:
        return None
    out = {}
    for k, v in dict(gains).items():
        if k not in _GAIN_KEYS:
            raise ParameterError(f"gains: unknown gain {k!r}: allowed " + ", ".join(_GAIN_KEYS))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ParameterError(f"gains: {k} = {v!r} must be a finite number >= 0")
        out[k] = float(v)
    return out


def _check_workers(workers) -> int:
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"--workers = {workers!r}: must be an integer >= 1")
    if workers > 1024:
        raise ParameterError(f"--workers = {workers}: at most 1024")
    return workers


def _check_out(out) -> Path:
    from ..files import check_output_folder

    path = check_output_folder(str(out), "--out")
    runs = path / "runs"
    if runs.exists() and not runs.is_dir():
        raise ParameterError(f"--out = '{out}': '{runs}' exists and is not a folder")
    return path


# ---- files ------------------------------------------------------------------------------------

def _key(speed: float, aero: str, seed: int) -> tuple:
    return (float(round(speed, 9)), aero, int(seed))


def _run_file(runs: Path, key: tuple) -> Path:
    speed, aero, seed = key
    return runs / f"v{speed!r}_{aero}_s{seed}.json"


def _clean(record: dict) -> dict:
    """The record as it reads back from its JSON file (non-finite numbers -> None)."""
    from ..files import json_clean

    return json.loads(json.dumps(json_clean(record)))


def _existing_runs(runs: Path, want_hash: str, out: Path) -> dict:
    """Saved records by key. Unreadable files are ignored (recomputed and overwritten); a
    file of another parameter set is refused."""
    found = {}
    if not runs.is_dir():
        return found
    for f in sorted(runs.glob("v*.json")):
        try:
            rec = json.loads(f.read_text())
            key = _key(float(rec["speed_kmh"]), str(rec["aero"]), int(rec["seed"]))
            h = rec["params_hash"]
            rec["status_code"] = STATUS_CODES[rec["status"]]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if h != want_hash:
            raise ParameterError(
                f"--out = '{out}' holds runs of other parameters ({f.name}: parameter hash {h}, "
                f"this sweep {want_hash}): use another --out or delete '{runs}'")
        found[key] = rec
    return found


def _json(path: Path, data: dict) -> None:
    from ..files import write_json

    write_json(path, data)


# ---- executors --------------------------------------------------------------------------------

def _start_method() -> str:
    import multiprocessing as mp

    if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _serial(tasks, on_result, on_error):
    for t in tasks:
        try:
            rec = _run_task(t)
        except Exception as exc:  # noqa: BLE001 - reported after the sweep, not saved
            on_error(t, exc)
        else:
            on_result(rec)


def _local_pool(tasks, workers, start_method, on_result, on_error, started):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context(start_method)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = {pool.submit(_run_task, t): t for t in tasks}   # processes start here
        started()
        for fut in as_completed(futures):
            try:
                rec = fut.result()
            except BrokenProcessPool as exc:
                raise SweepError(f"a worker process died ({exc}); the finished runs are saved: "
                                 "run the same command again to compute the rest") from None
            except Exception as exc:  # noqa: BLE001
                on_error(futures[fut], exc)
            else:
                on_result(rec)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _dask_client(scheduler):
    if hasattr(scheduler, "submit"):
        return scheduler, False
    try:
        import distributed
    except ImportError:
        raise ParameterError("--scheduler needs Dask: pip install 'maglev_ctrl[dask]' "
                             "(dask[distributed] >= 2024.1)") from None
    try:
        # connect timeout: dask's distributed.comm.timeouts.connect (30 s unless configured)
        return distributed.Client(str(scheduler)), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ParameterError(f"--scheduler = {str(scheduler)!r}: cannot connect to a Dask "
                             f"scheduler: {msg}") from None


def _dask(tasks, client, on_result, on_error, started):
    from distributed import as_completed

    n = len(tasks)
    futures = {}
    for i, t in enumerate(tasks):
        key = f"maglev-run-{t.params_hash}-{t.speed_kmh!r}-{t.aero}-{t.seed}-{os.getpid()}"
        futures[client.submit(_run_task, t, key=key, pure=False, priority=n - i)] = t
    started()
    try:
        for fut in as_completed(list(futures)):
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001
                on_error(futures[fut], exc)
            else:
                on_result(rec)
            fut.release()
    except BaseException:
        client.cancel(list(futures))
        raise


# ---- the sweep --------------------------------------------------------------------------------

@dataclass
class _Plan:
    """A validated sweep: what to run, where, and how."""

    params: object
    speeds: list
    aeros: list
    seeds: list
    gains: dict | None
    out: Path
    hash: str
    done: dict            # key -> record, saved runs (grows as runs finish)
    grid: list            # every key, in dataset order
    reused: list          # keys found saved at the start
    tasks: list           # what is computed, longest first
    kind: str             # "serial" | "process-pool" | "dask"
    workers: int | None
    start_method: str | None

    @property
    def runs_dir(self) -> Path:
        return self.out / "runs"


def run_sweep(params, speeds_kmh, aero=("on", "off"), seeds=None, out="out/sweep",
              workers=None, scheduler=None, progress=True, gains=None, *, start_method=None):
    """Every (speed, aero, seed) run, saved to ``out/runs/``, collected in ``out/sweep.nc``.

    Parameters
    ----------
    params : :class:`~maglev_ctrl.parameters.Parameters` of every run (its
        ``simulation.speed_kmh`` and ``aero.enabled`` are overridden by the grid)
    speeds_kmh : speeds, km/h (each > 0 and <= 2000, no repeats)
    aero : ``"on"``, ``"off"``, ``"both"`` or a sequence of them (or of bools)
    seeds : ``None``: the parameters' own ``irregularity.seed`` only; an int ``N``: seeds
        ``1..N``; a sequence: those seeds
    out : output folder; runs already saved there (same parameters) are not computed again
    workers : local processes (default ``os.cpu_count()``; 1: in this process)
    scheduler : ``"tcp://HOST:PORT"`` of a Dask scheduler (or a ``distributed.Client``):
        run on that cluster instead of locally (``workers`` must then be None)
    progress : show a tqdm bar (runs done, failures, ETA) on stderr
    gains : override of ``kp, ki, gap_gain, gap_rate_gain, kd`` for every run
    start_method : ``"fork"`` / ``"spawn"`` / ``"forkserver"`` for the local pool (default:
        fork when safe, see the module docstring)

    Returns the Dataset written to ``out/sweep.nc`` (dims speed_kmh, aero, seed). Failed runs
    are NaN in the responses, with their ``status``; ``out/summary.json`` lists them.
    Raises ParameterError for bad input (before any file is written), SweepError if runs
    raised unexpected errors (the others are saved).
    """
    t_start = time.perf_counter()
    plan = _plan(params, speeds_kmh, aero, seeds, out, workers, scheduler, gains, start_method)
    client, own_client, address = None, False, None
    if plan.kind == "dask" and plan.tasks:          # connect before anything is written
        client, own_client = _dask_client(scheduler)
        address = getattr(getattr(client, "scheduler", None), "address", None) or str(scheduler)
        plan.workers = len(client.scheduler_info().get("workers", {})) or None
    try:
        return _execute(plan, client, address, progress, t_start)
    finally:
        if own_client:
            client.close()


def _plan(params, speeds_kmh, aero, seeds, out, workers, scheduler, gains, start_method) -> _Plan:
    """Check every input (ParameterError, one line) and find what is already saved."""
    from ..physics.aero import load_table
    from ..physics.parameters import Parameters

    if not isinstance(params, Parameters):
        raise ParameterError(f"params must be a Parameters object, not {type(params).__name__}")
    speeds = _check_speeds(speeds_kmh)
    aeros = _check_aero(aero)
    seed_list = _check_seeds(seeds, params)
    gains = _check_gains(gains)
    if scheduler is not None and workers is not None:
        raise ParameterError("--workers applies to the local pool: with --scheduler the "
                             "cluster's workers run the sweep")
    n_workers = _check_workers(workers) if scheduler is None else None
    if start_method is not None and start_method not in ("fork", "spawn", "forkserver"):
        raise ParameterError(f"start_method = {start_method!r}: choose fork, spawn or forkserver")
    out = _check_out(out)
    for s in seed_list:
        params.replace(**{"irregularity.seed": s})   # validates each seed
    load_table(params.aero.table)                    # a bad table: one line, before any work
    if gains and gains.get("kd") and params.controller.kd <= 0:
        raise ParameterError("gains: a derivative gain needs controller.kd > 0 in the parameters "
                             "(it adds the derivative-filter states)")
    h = params_hash(params, gains)
    done = _existing_runs(out / "runs", h, out)
    grid = [_key(v, a, s) for v in speeds for a in aeros for s in seed_list]
    reused = [k for k in grid if k in done]
    # longest first: a crossing's duration ~ 1/speed; aero on takes a little longer
    todo = sorted((k for k in grid if k not in done), key=lambda k: (k[0], k[1] != "on", k[2]))
    tasks = [_Task(params, k[0], k[1], k[2], gains, h) for k in todo]
    method = None
    if scheduler is not None:
        kind = "dask"
    elif n_workers == 1 or len(tasks) <= 1:
        kind, n_workers = "serial", 1
    else:
        kind, n_workers = "process-pool", min(n_workers, len(tasks))
        method = start_method or _start_method()
    return _Plan(params, speeds, aeros, seed_list, gains, out, h, done, grid, reused, tasks, kind,
                 n_workers, method)


class _Progress:
    """Writes each finished run, counts, and drives the tqdm bar."""

    def __init__(self, plan: _Plan, show: bool):
        self.plan, self.show = plan, show
        self.computed: list[dict] = []
        self.errors: list[tuple] = []
        self.n_failed = 0
        self.t_write = 0.0
        self.bar = None

    def started(self):
        """Called once the workers exist (tqdm's monitor thread is then never forked)."""
        from tqdm import tqdm

        self.bar = tqdm(total=len(self.plan.tasks), desc="sweep", unit="run",
                        disable=not self.show, dynamic_ncols=True, mininterval=0.5,
                        file=sys.stderr)
        self.bar.set_postfix(failed=0, reused=len(self.plan.reused), refresh=False)

    def result(self, rec: dict):
        rec = _clean(rec)
        key = _key(rec["speed_kmh"], rec["aero"], rec["seed"])
        t0 = time.perf_counter()
        _json(_run_file(self.plan.runs_dir, key), rec)
        self.t_write += time.perf_counter() - t0
        self.computed.append(rec)
        self.plan.done[key] = rec
        self.n_failed += rec["status"] != "ok"
        self.bar.set_postfix(failed=self.n_failed, reused=len(self.plan.reused), refresh=False)
        self.bar.update(1)

    def error(self, task: _Task, exc: BaseException):
        self.errors.append((task, exc))
        self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _execute(plan: _Plan, client, address, progress: bool, t_start: float):
    from ..files import atomic_write as _atomic_write, write_netcdf
    from ..physics.parameters import dumps

    pr = _Progress(plan, progress)
    t0 = time.perf_counter()
    plan.runs_dir.mkdir(parents=True, exist_ok=True)
    text = dumps(plan.params)
    pfile = plan.out / "params.toml"
    if not pfile.is_file() or pfile.read_text() != text:
        _atomic_write(pfile, lambda tmp: Path(tmp).write_text(text))
    pr.t_write += time.perf_counter() - t0
    t_build = 0.0
    if plan.kind == "process-pool" and plan.start_method == "fork":
        # build and compile once here: every forked worker inherits the model and the step
        try:
            first = plan.params.replace(**{"irregularity.seed": plan.tasks[0].seed})
            t_build = _model_for(first)[1]
        except MaglevError:
            pass                                    # each run records it
    try:
        if not plan.tasks:
            pr.started()
        elif plan.kind == "dask":
            _dask(plan.tasks, client, pr.result, pr.error, pr.started)
        elif plan.kind == "serial":
            pr.started()
            _serial(plan.tasks, pr.result, pr.error)
        else:
            _local_pool(plan.tasks, plan.workers, plan.start_method, pr.result, pr.error,
                        pr.started)
    finally:
        pr.close()
    if pr.errors:
        task, exc = pr.errors[0]
        raise SweepError(
            f"{len(pr.errors)} of {len(plan.tasks)} runs raised an unexpected error (first: "
            f"{task.speed_kmh:g} km/h, aero {task.aero}, seed {task.seed}: {type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:300]}); {len(pr.computed)} finished runs are saved "
            f"in '{plan.runs_dir}': run the same command again to retry the rest")

    ds = _dataset(plan.done, plan.speeds, plan.aeros, plan.seeds, plan.hash, plan.params)
    t0 = time.perf_counter()
    write_netcdf(plan.out / "sweep.nc", ds)
    pr.t_write += time.perf_counter() - t0
    records = [plan.done[k] for k in plan.grid]
    failed = [dict(speed_kmh=r["speed_kmh"], aero=r["aero"], seed=r["seed"], status=r["status"],
                   reason=r["reason"]) for r in records if r["status"] != "ok"]
    t_build += sum(r.get("model_build_s") or 0.0 for r in pr.computed)
    wall = time.perf_counter() - t_start
    n = len(pr.computed)
    summary = dict(
        n_runs=len(plan.grid), n_failed=len(failed), n_computed=n, n_reused=len(plan.reused),
        failed=failed, wall_time_s=wall, runs_per_second=n / wall if wall > 0 else None,
        time_split=dict(
            model_build_s=t_build,
            runs_s=sum(r.get("wall_time_s") or 0.0 for r in pr.computed),
            writing_s=pr.t_write,
            note="model_build_s and runs_s are summed over the workers (which run in "
                 "parallel); writing_s is the collecting process's (run files, params.toml, "
                 "sweep.nc)"),
        executor=dict(kind=plan.kind, workers=plan.workers, start_method=plan.start_method,
                      scheduler=address),
        speeds_kmh=plan.speeds, aero=plan.aeros, seeds=plan.seeds, gains=plan.gains,
        params_hash=plan.hash, status_codes=STATUS_CODES,
    )
    _json(plan.out / "summary.json", summary)
    return ds


def _dataset(done: dict, speeds, aeros, seeds, h: str, params):
    import numpy as np
    import xarray as xr

    from .._version import __version__
    from ..physics.parameters import dumps

    shape = (len(speeds), len(aeros), len(seeds))
    values = {k: np.full(shape, np.nan) for k in (*RESPONSES, "wall_time_s")}
    status = np.zeros(shape, np.int32)
    for i, v in enumerate(speeds):
        for j, a in enumerate(aeros):
            for m, s in enumerate(seeds):
                rec = done[_key(v, a, s)]
                status[i, j, m] = STATUS_CODES[rec["status"]]
                if rec.get("wall_time_s") is not None:
                    values["wall_time_s"][i, j, m] = rec["wall_time_s"]
                if rec["status"] == "ok":
                    for k in RESPONSES:
                        if rec[k] is not None:
                            values[k][i, j, m] = rec[k]
    dims = ("speed_kmh", "aero", "seed")
    data = {k: (dims, values[k], dict(units=u, long_name=ln)) for k, (u, ln) in RESPONSES.items()}
    data["status"] = (dims, status, dict(
        long_name="run status (see flag_values / flag_meanings)",
        flag_values=np.array(list(STATUS_CODES.values()), np.int32),
        flag_meanings=" ".join(STATUS_CODES)))
    data["wall_time_s"] = (dims, values["wall_time_s"], dict(
        units="s", long_name="wall time of the run (simulate), in its worker"))
    coords = dict(
        speed_kmh=("speed_kmh", np.array(speeds, float),
                   dict(units="km/h", long_name="vehicle speed")),
        aero=("aero", np.array(aeros), dict(long_name="aerodynamic loads: 'on' or 'off'")),
        seed=("seed", np.array(seeds, np.int32),
              dict(long_name="irregularity.seed of the rail profile")))
    attrs = dict(title="maglev_ctrl sweep", params_hash=h, maglev_ctrl=__version__,
                 failed_runs="NaN in a_v_max, a_mid_max_departure, gap_min, gap_max; see status",
                 parameters=dumps(params))
    return xr.Dataset(data, coords=coords, attrs=attrs)
