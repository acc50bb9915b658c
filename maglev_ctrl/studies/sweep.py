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
  need the package but not the output folder. The address is checked before any file is
  written: its form, then the TCP connection and the Dask handshake within 10 s overall
  (:func:`check_scheduler`; a silent server, a refused port or a server that is not Dask is
  one ParameterError line).

Stopping: a KeyboardInterrupt (Ctrl-C; SIGTERM too under the ``maglev-ctrl`` command) stops
the sweep where it is: the finished runs stay saved, the local pool's workers are
terminated, a Dask client cancels its runs. The pool's workers also die with the calling
process when that one is killed outright (SIGKILL): see
:func:`~maglev_ctrl.studies.sweep_exec.worker_init`.

Runs are submitted longest first (lowest speed first: a crossing takes time ~ 1/speed), which
balances the load at the end of a sweep.

In every worker process a Model is built once per parameter set (seed included) and kept in
a small module-level cache keyed by :func:`maglev_ctrl.physics.parameters.dumps`; the compiled
Newmark step is shared across seeds, speeds and gains by
:func:`maglev_ctrl.solvers.newmark.newmark_for`.

Modules: this one checks the inputs, plans the grid and runs the sweep (:func:`run_sweep`);
:mod:`~maglev_ctrl.studies.sweep_exec` holds the run in a worker and the executors,
:mod:`~maglev_ctrl.studies.sweep_store` the run files and the Dataset.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import MaglevError, ParameterError
from ..files import check_output_folder, warm_netcdf_writer, write_json, write_netcdf
from ..solvers.budget import check_sweep
from . import sweep_exec, sweep_store
from .sweep_exec import SweepError
from .sweep_store import RESPONSES, STATUS_CODES

__all__ = ["run_sweep", "run_sweeps", "Sweep", "params_hash", "check_scheduler", "STATUS_CODES", "RESPONSES",
           "SweepError"]

_GAIN_KEYS = ("kp", "ki", "gap_gain", "gap_rate_gain", "kd")


# ---- inputs -----------------------------------------------------------------------------------

def params_hash(params, gains: dict | None = None) -> str:
    """Hash of what decides a sweep's results: the parameters without the fields each run
    sets itself (``irregularity.seed``, ``simulation.speed_kmh``, ``aero.enabled``), the
    gains override, and the bytes of a custom ``aero.table`` file (not its path: a folder
    resumes however it is spelt; values only, not the comments).

    Returns 16 hexadecimal digits (of a SHA-256)."""
    from ..physics.parameters import dumps

    neutral = params.replace(**{"irregularity.seed": 0, "simulation.speed_kmh": 300.0,
                                "aero.enabled": True, "aero.table": ""})
    h = hashlib.sha256(dumps(neutral, comments=False).encode())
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
        raise ParameterError(f"speeds = {speeds!r}: expected numbers, km/h",
                             argument="speeds_kmh") from None
    if arr.size == 0:
        raise ParameterError("speeds: at least one speed is needed", argument="speeds_kmh")
    bad = [v for v in arr if not (math.isfinite(v) and 0.0 < v <= 2000.0)]
    if bad:
        raise ParameterError(f"speed {bad[0]!r} km/h is out of range: allowed > 0 and <= 2000",
                             argument="speeds_kmh")
    out = [float(round(v, 9)) for v in arr]
    if len(set(out)) != len(out):
        raise ParameterError("speeds: each speed may appear only once", argument="speeds_kmh")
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
            raise ParameterError(f"aero = {a!r}: choose 'on', 'off' or 'both'", argument="aero")
    out = list(dict.fromkeys(out))
    if not out:
        raise ParameterError("aero: choose 'on', 'off' or 'both'", argument="aero")
    return out


def _check_seeds(seeds, params) -> list[int]:
    """None: the parameters' own seed; an int N: 1..N; a sequence: those seeds."""
    if seeds is None:
        out = [int(params.irregularity.seed)]
    elif isinstance(seeds, bool):
        raise ParameterError(f"seeds = {seeds!r}: expected a count N or a list of seeds",
                             argument="seeds")
    elif isinstance(seeds, int):
        if not 1 <= seeds <= 1_000_000:
            raise ParameterError(f"seeds = {seeds}: must be a count from 1 to 1000000",
                                 argument="seeds")
        out = list(range(1, seeds + 1))
    else:
        try:
            out = [int(s) for s in seeds]
        except (TypeError, ValueError):
            raise ParameterError(f"seeds = {seeds!r}: expected a count N or a list of integer "
                                 "seeds", argument="seeds") from None
        if not out or len(set(out)) != len(out):
            raise ParameterError("seeds: give at least one seed, each at most once",
                                 argument="seeds")
    for s in out:   # NetCDF3 has 32-bit signed integers only
        if not 0 <= s <= 2**31 - 1:
            raise ParameterError(f"irregularity seed {s} is out of range for a sweep: allowed "
                                 f"0 to {2**31 - 1} (the seed coordinate is a 32-bit integer)",
                                 argument="seeds")
    return out


def _check_gains(gains) -> dict | None:
    if not gains:
        return None
    out = {}
    for k, v in dict(gains).items():
        if k not in _GAIN_KEYS:
            raise ParameterError(f"gains: unknown gain {k!r}: allowed " + ", ".join(_GAIN_KEYS),
                                 argument="gains")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ParameterError(f"gains: {k} = {v!r} must be a finite number >= 0",
                                 argument="gains")
        out[k] = float(v)
    return out


def _check_workers(workers, scheduler) -> int | None:
    """The local pool's size (None with a scheduler: the cluster's workers run the sweep)."""
    if scheduler is not None:
        if workers is not None:
            raise ParameterError("workers applies to the local pool: with --scheduler the "
                                 "cluster's workers run the sweep", argument="workers")
        return None
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"workers = {workers!r}: must be an integer >= 1",
                             argument="workers")
    if workers > 1024:
        raise ParameterError(f"workers = {workers}: at most 1024", argument="workers")
    return workers


def check_scheduler(scheduler, workers=None, *, timeout: float | None = None) -> None:
    """What a study checks before any work when it will sweep on ``scheduler``: that
    ``workers`` is None with a scheduler, the address's form, and the Dask handshake within
    ``timeout`` s overall (default ``sweep_exec.SCHEDULER_TIMEOUT_S``, 10 s): see
    :func:`~maglev_ctrl.studies.sweep_exec.check_scheduler`. ``scheduler`` None: only
    ``workers`` is checked. ParameterError (``argument`` "workers" or "scheduler")."""
    _check_workers(workers, scheduler)
    if scheduler is not None:
        sweep_exec.check_scheduler(scheduler, timeout)


def _check_out(out) -> Path:
    path = check_output_folder(str(out), "out")
    runs = path / "runs"
    if runs.exists() and not runs.is_dir():
        raise ParameterError(f"out = '{out}': '{runs}' exists and is not a folder",
                             argument="out")
    return path


def _check_params(params, seeds, gains) -> None:
    """Every seed's parameters, the aerodynamic table, and the derivative gain's states."""
    from ..physics.aero import load_table

    for s in seeds:
        params.replace(**{"irregularity.seed": s})   # validates each seed
    load_table(params.aero.table)                    # a bad table: one line, before any work
    if gains and gains.get("kd") and params.controller.kd <= 0:
        raise ParameterError("gains: a derivative gain needs controller.kd > 0 in the parameters "
                             "(it adds the derivative-filter states)", argument="gains")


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
    tasks: list           # what is computed (the batch orders them and runs them)

    @property
    def runs_dir(self) -> Path:
        return self.out / "runs"


def run_sweep(params, speeds_kmh, *, aero=("on", "off"), seeds=None, out="out/sweep",
              workers=None, scheduler=None, progress=True, gains=None, start_method=None):
    """Every (speed, aero, seed) run, saved to ``out/runs/``, collected in ``out/sweep.nc``.

    Parameters
    ----------
    params : :class:`~maglev_ctrl.physics.parameters.Parameters` of every run (its
        ``simulation.speed_kmh`` and ``aero.enabled`` are overridden by the grid)
    speeds_kmh : speeds, km/h (each > 0 and <= 2000, no repeats)
    aero : ``"on"``, ``"off"``, ``"both"`` or a sequence of them (or of bools)
    seeds : ``None``: the parameters' own ``irregularity.seed`` only; an int ``N``: seeds
        ``1..N``; a sequence: those seeds
    out : output folder; runs already saved there (same parameters) are not computed again
    workers : local processes (default ``os.cpu_count()``; 1: in this process)
    scheduler : ``"tcp://HOST:PORT"`` of a Dask scheduler (or a ``distributed.Client``):
        run on that cluster instead of locally (``workers`` must then be None). Before any
        file is written the scheduler must answer the Dask handshake within 10 s
        (``sweep_exec.SCHEDULER_TIMEOUT_S``), else ParameterError about ``scheduler``
    progress : show a tqdm bar (runs done, failures, ETA) on stderr
    gains : override of ``kp, ki, gap_gain, gap_rate_gain, kd`` for every run (SI units of
        the ``[controller]`` section)
    start_method : ``"fork"`` / ``"spawn"`` / ``"forkserver"`` for the local pool (default:
        fork when safe, see the module docstring)

    Every argument after ``speeds_kmh`` is keyword-only.

    Returns the Dataset written to ``out/sweep.nc`` (dims speed_kmh, aero, seed). Failed runs
    are NaN in the responses, with their ``status``; ``out/summary.json`` lists them.
    Raises ParameterError for bad input (before any file is written; its ``argument`` names
    the argument), SweepError if runs raised unexpected errors (the others are saved).
    """
    return run_sweeps([Sweep(params, speeds_kmh, aero, seeds, out, gains)], workers=workers,
                      scheduler=scheduler, progress=progress, start_method=start_method)[0]


@dataclass(frozen=True)
class Sweep:
    """One sweep of :func:`run_sweeps`: :func:`run_sweep`'s arguments of the same names."""

    params: object
    speeds_kmh: object
    aero: object = ("on", "off")
    seeds: object = None
    out: object = "out/sweep"
    gains: dict | None = None


def run_sweeps(sweeps, *, workers=None, scheduler=None, progress=True, start_method=None,
               nice: int = 0) -> list:
    """Several sweeps (:class:`Sweep`: parameters, grid, folder) through one executor; each
    writes exactly the files :func:`run_sweep` writes for it, and the list of their Datasets
    is returned in order. All their runs go to one pool (or cluster) as one list, longest
    first, so no worker waits at the end of one sweep for the next to start, and a pool is
    started once. Every input of every sweep is checked before any run; two sweeps may not
    share a folder. ``workers``, ``scheduler``, ``progress``, ``start_method``: as for
    :func:`run_sweep` (one progress bar for all the runs). ``nice`` (0-19): the local
    pool's workers lower their priority by that much, so that work running beside the
    sweep on the same cores (the paper study's robust design) goes first."""
    if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
        raise ParameterError(f"nice = {nice!r}: must be an integer from 0 to 19",
                             argument="nice")
    t_start = time.perf_counter()
    n_workers = _check_executor(workers, scheduler, start_method)
    plans = [_plan(w.params, w.speeds_kmh, w.aero, w.seeds, w.out, w.gains) for w in sweeps]
    folders = [p.out.resolve() for p in plans]
    if len(set(folders)) != len(folders):
        raise ParameterError("out: two sweeps of one batch share a folder", argument="out")
    batch = _batch(plans, n_workers, scheduler, start_method)
    for plan in plans:
        check_sweep(plan.params, [t.speed_kmh for t in plan.tasks], workers=batch.workers)
    client, own_client, address = None, False, None
    if batch.kind == "dask" and batch.tasks:        # connect before anything is written
        client, own_client = sweep_exec.dask_client(scheduler)
        address = getattr(getattr(client, "scheduler", None), "address", None) or str(scheduler)
        batch.workers = len(client.scheduler_info().get("workers", {})) or None
    try:
        return _execute(plans, batch, client, address, progress, t_start, nice)
    finally:
        if own_client:
            client.close()


@dataclass
class _Batch:
    """The runs of one or more plans, as one executor sees them."""

    tasks: list           # every plan's tasks, each (hash, key) once, longest first
    kind: str             # "serial" | "process-pool" | "dask"
    workers: int | None
    method: str | None


def _run_id(params_hash: str, speed_kmh: float, aero: str, seed: int) -> tuple:
    """A run's identity across the sweeps of a batch: its parameters' hash and grid key."""
    return params_hash, sweep_store.key(speed_kmh, aero, seed)


def _check_executor(workers, scheduler, start_method) -> int | None:
    """The executor's arguments (ParameterError, one line): the local pool's size (None
    with a scheduler), the scheduler address's form, the start method."""
    n_workers = _check_workers(workers, scheduler)
    if scheduler is not None:
        sweep_exec.scheduler_address(scheduler)     # its form; connected before any work
    if start_method is not None and start_method not in ("fork", "spawn", "forkserver"):
        raise ParameterError(f"start_method = {start_method!r}: choose fork, spawn or forkserver",
                             argument="start_method")
    return n_workers


def _batch(plans: list, n_workers: int | None, scheduler, start_method) -> _Batch:
    """The plans' tasks as one list, longest first (a run computed for two plans of the same
    parameters is one task), and the executor for them: a Dask cluster with a scheduler, this
    process for one worker or one task, else a local pool of at most one worker a task
    (fork where safe, :func:`~maglev_ctrl.studies.sweep_exec.start_method`)."""
    unique = {_run_id(t.params_hash, t.speed_kmh, t.aero, t.seed): t     # one per run
              for plan in plans for t in plan.tasks}
    # longest first: a crossing's duration ~ 1/speed; aero on takes a little longer
    tasks = sorted(unique.values(), key=lambda t: (t.speed_kmh, t.aero != "on", t.seed))
    method = None
    if scheduler is not None:
        kind = "dask"
    elif n_workers == 1 or len(tasks) <= 1:
        kind, n_workers = "serial", 1
    else:
        kind, n_workers = "process-pool", min(n_workers, len(tasks))
        method = start_method or sweep_exec.start_method()
    return _Batch(tasks, kind, n_workers, method)


def _plan(params, speeds_kmh, aero, seeds, out, gains) -> _Plan:
    """Check a sweep's inputs (ParameterError, one line) and find what is already saved."""
    from ..physics.parameters import Parameters

    if not isinstance(params, Parameters):
        raise ParameterError(f"params must be a Parameters object, not {type(params).__name__}",
                             argument="params")
    speeds = _check_speeds(speeds_kmh)
    aeros = _check_aero(aero)
    seed_list = _check_seeds(seeds, params)
    gains = _check_gains(gains)
    out = _check_out(out)
    _check_params(params, seed_list, gains)
    h = params_hash(params, gains)
    done = sweep_store.existing_runs(out / "runs", h, out)
    grid = [sweep_store.key(v, a, s) for v in speeds for a in aeros for s in seed_list]
    reused = [k for k in grid if k in done]
    tasks = [sweep_exec.Task(params, *k, gains, h) for k in grid if k not in done]
    # the executor and the order of the runs are the batch's (:func:`_batch`)
    return _Plan(params, speeds, aeros, seed_list, gains, out, h, done, grid, reused, tasks)


class _Progress:
    """Writes each finished run into every plan that asked for it, counts, and drives the
    tqdm bar (one for the batch)."""

    def __init__(self, plans: list, n_tasks: int, show: bool):
        self.plans, self.n_tasks, self.show = plans, n_tasks, show
        self.computed: list[list[dict]] = [[] for _ in plans]
        self.errors: list[list[tuple]] = [[] for _ in plans]
        self.n_failed = 0
        self.t_write = [0.0] * len(plans)     # s spent writing each plan's files here
        self.bar = None
        # (params hash, key) -> the plans computing that run
        self.wanted: dict = {}
        for i, plan in enumerate(plans):
            for t in plan.tasks:
                self.wanted.setdefault(_run_id(t.params_hash, t.speed_kmh, t.aero, t.seed),
                                       []).append(i)
        self.n_reused = sum(len(p.reused) for p in plans)

    def started(self):
        """Called once the workers exist. tqdm's monitor thread is switched off: it would
        outlive the bar, and a parent with a second thread forks no more (``sweep_exec.
        start_method``): every later sweep of a study would spawn fresh workers."""
        from tqdm import tqdm

        tqdm.monitor_interval = 0
        self.bar = tqdm(total=self.n_tasks, desc="sweep", unit="run",
                        disable=not self.show, dynamic_ncols=True, mininterval=0.5,
                        file=sys.stderr)
        self.bar.set_postfix(failed=0, reused=self.n_reused, refresh=False)
        warm_netcdf_writer()              # while the workers run, not after the last run

    def _plans_of(self, params_hash: str, speed: float, aero: str, seed: int) -> list[int]:
        return self.wanted.get(_run_id(params_hash, speed, aero, seed), [])

    def result(self, rec: dict):
        rec = sweep_store.clean(rec)
        for i in self._plans_of(rec["params_hash"], rec["speed_kmh"], rec["aero"], rec["seed"]):
            plan = self.plans[i]
            t0 = time.perf_counter()
            key = sweep_store.save_record(plan.runs_dir, rec)
            self.t_write[i] += time.perf_counter() - t0
            self.computed[i].append(rec)
            plan.done[key] = rec
        self.n_failed += rec["status"] != "ok"
        self.bar.set_postfix(failed=self.n_failed, reused=self.n_reused, refresh=False)
        self.bar.update(1)

    def error(self, task, exc: BaseException):
        for i in self._plans_of(task.params_hash, task.speed_kmh, task.aero, task.seed):
            self.errors[i].append((task, exc))
        self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _prebuild(batch: _Batch) -> float:
    """With a forked pool, build and compile the first run's model here (every forked worker
    inherits it and the step); the build time, s (0 otherwise)."""
    if batch.kind != "process-pool" or batch.method != "fork":
        return 0.0
    try:
        first = batch.tasks[0]
        return sweep_exec.model_for(first.params.replace(
            **{"irregularity.seed": first.seed}))[1]
    except MaglevError:
        return 0.0                                  # each run records it


def _execute(plans: list, batch: _Batch, client, address, progress: bool, t_start: float,
             nice: int = 0):
    """Run the batch's tasks, save each record, then write each plan's ``sweep.nc`` and
    ``summary.json``; SweepError (after the others are written) for a plan whose runs raised
    unexpected errors."""
    pr = _Progress(plans, len(batch.tasks), progress)
    for i, plan in enumerate(plans):
        t0 = time.perf_counter()
        plan.runs_dir.mkdir(parents=True, exist_ok=True)
        sweep_store.write_params(plan.out, plan.params)
        pr.t_write[i] += time.perf_counter() - t0
    t_build = _prebuild(batch)
    try:
        sweep_exec.execute(batch.kind, batch.tasks, pr.result, pr.error, pr.started,
                           workers=batch.workers, method=batch.method, client=client,
                           nice=nice)
    finally:
        pr.close()
    out, failed = [], None
    together = [str(p.out) for p in plans] if len(plans) > 1 else None
    for i, plan in enumerate(plans):
        if pr.errors[i]:
            failed = failed or (plan, i)
            continue
        ds = sweep_store.dataset(plan.done, plan.speeds, plan.aeros, plan.seeds, plan.hash,
                                 plan.params)
        t0 = time.perf_counter()
        write_netcdf(plan.out / "sweep.nc", ds)
        pr.t_write[i] += time.perf_counter() - t0
        write_json(plan.out / "summary.json",
                   _summary(plan, batch, pr, i, address, t_build if i == 0 else 0.0, t_start,
                            together))
        out.append(ds)
    if failed is not None:
        plan, i = failed
        task, exc = pr.errors[i][0]
        raise SweepError(
            f"{len(pr.errors[i])} of {len(plan.tasks)} runs raised an unexpected error (first: "
            f"{task.speed_kmh:g} km/h, aero {task.aero}, seed {task.seed}: {type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:300]}); {len(pr.computed[i])} finished runs are saved "
            f"in '{plan.runs_dir}': run the same command again to retry the rest")
    return out


def _summary(plan: _Plan, batch: _Batch, pr: _Progress, i: int, address, t_build: float,
             t_start: float, together: list | None = None) -> dict:
    """The content of ``summary.json``: counts, failed runs, times (s), the batch's
    executor, grid;
    ``run_with``: the folders of the sweeps run in one batch with this one (their wall time
    is the batch's), absent for a sweep run alone."""
    records = [plan.done[k] for k in plan.grid]
    failed = [dict(speed_kmh=r["speed_kmh"], aero=r["aero"], seed=r["seed"], status=r["status"],
                   reason=r["reason"]) for r in records if r["status"] != "ok"]
    computed = pr.computed[i]
    t_build += sum(r.get("model_build_s") or 0.0 for r in computed)
    wall = time.perf_counter() - t_start
    n = len(computed)
    return dict(
        n_runs=len(plan.grid), n_failed=len(failed), n_computed=n, n_reused=len(plan.reused),
        failed=failed, wall_time_s=wall, runs_per_second=n / wall if wall > 0 else None,
        time_split=dict(
            model_build_s=t_build,
            runs_s=sum(r.get("wall_time_s") or 0.0 for r in computed),
            writing_s=pr.t_write[i],
            note="model_build_s and runs_s are summed over the workers (which run in "
                 "parallel); writing_s is the collecting process's (run files, params.toml, "
                 "sweep.nc)"),
        executor=dict(kind=batch.kind, workers=batch.workers, start_method=batch.method,
                      scheduler=address),
        speeds_kmh=plan.speeds, aero=plan.aeros, seeds=plan.seeds, gains=plan.gains,
        params_hash=plan.hash, status_codes=STATUS_CODES,
        **({"run_with": [f for f in together if f != str(plan.out)]} if together else {}),
    )
