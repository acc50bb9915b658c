"""Time the paper's full grid: Z-N tuning + 121 speeds x aero on/off (242 runs), 12 spans.

    python benchmarks/bench_paper_grid.py [--workers 2] [--quick]

Prints the time split (model build, tuning, runs, writing), runs per second, and the same
sweep on one process beside it (the ratio is the parallel speed-up). Target of the paper-
study issue: the full grid, tuning included, in at most 60 s on this 2-core machine.

What a run costs beyond ``simulate`` (issue 12, "Speed"): the sweep's own ``time_split``
(summary.json: the runs' simulate wall times summed, model builds, writing) against the wall
time, per run, for the pool and for a serial sweep (there the difference is all overhead:
the task, the Model cache look-up, the record, its JSON file, the progress bar, the
``sweep.nc`` reductions), and the pieces of it timed alone. The figures measured before
that work are printed beside (:data:`BEFORE`; machine shared, so compare ratios).
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from maglev_ctrl import Model, paper, run_sweep, tune
from maglev_ctrl.solvers.newmark import newmark_for
from maglev_ctrl.studies import sweep_exec, sweep_store

#: the same figures before the overhead work (this machine, shared by four engineers: two
#: runs of --quick, ms per run; the pool's simulate times varied from 60 to 110 ms with the
#: load): overhead per run beyond simulate with 2 workers and serially, and the pieces alone
BEFORE = {"pool overhead": 7.1, "serial overhead": 1.8, "model cache": 0.28, "record": 0.33}


def _best_ms(fun, reps=20) -> float:
    fun()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


class _Window:
    """Times when the sweep's executor starts and returns (``sweep_exec.execute`` wrapped):
    before it the sweep plans and builds the model, after it writes ``sweep.nc``."""

    def __enter__(self):
        self.inner, self.t = sweep_exec.execute, {}

        def execute(*args, **kw):
            self.t["start"] = time.perf_counter()
            try:
                return self.inner(*args, **kw)
            finally:
                self.t["end"] = time.perf_counter()

        sweep_exec.execute = execute
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        sweep_exec.execute = self.inner
        self.t1 = time.perf_counter()
        return False

    def report(self, out: Path, workers: int, label: str) -> float:
        """Print the split of one sweep; return the overhead per run inside the executor
        (``workers`` x its wall time not spent in simulate or model builds), ms."""
        ts = json.loads((out / "summary.json").read_text())
        n, split = ts["n_computed"], ts["time_split"]
        inside = self.t["end"] - self.t["start"]
        over = (workers * inside - split["runs_s"] - split["model_build_s"]) / n * 1e3
        print(f"  {label}: before the runs {self.t['start'] - self.t0:.2f} s (plan, model "
              f"build), runs {inside:.2f} s, after {self.t1 - self.t['end']:.2f} s (sweep.nc, "
              f"summary); per run: simulate {split['runs_s'] / n * 1e3:.1f} ms, overhead "
              f"{over:.2f} ms ({over / (split['runs_s'] / n * 1e3):.1%})")
        return over


def _task_model(task):
    """The worker's Model look-up of a task (its parameters with the seed, cached)."""
    if hasattr(sweep_exec, "_task_model"):
        return sweep_exec._task_model(task)
    return sweep_exec.model_for(task.params.replace(**{"irregularity.seed": task.seed}))


def _pieces(tuned) -> None:
    """The per-run pieces of the sweep outside simulate, timed alone (ms)."""
    h = "0" * 16
    task = sweep_exec.Task(tuned, 300.0, "on", 1, None, h)
    rec = sweep_exec.run_task(task)
    tmp = Path(tempfile.mkdtemp(prefix="bench_rec_"))
    try:
        cost = {"task pickle": _best_ms(lambda: pickle.loads(pickle.dumps(task))),
                "model cache": _best_ms(lambda: _task_model(task)),
                "record + file": _best_ms(lambda: sweep_store.save_record(
                    tmp, sweep_store.clean(rec)))}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("  pieces alone, ms per run: " + ", ".join(f"{k} {v:.2f}" for k, v in cost.items()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the serial sweep on every 4th speed only")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_grid_"))
    try:
        t0 = time.perf_counter()
        newmark_for(Model(paper())).step_fast      # build + compile (or load the cached .so)
        t_build = time.perf_counter() - t0
        t1 = time.perf_counter()
        tuning = tune(paper(), check_speed_kmh=None, with_paper=False, positions=0)
        tuned = tuning.tuned_params()
        t_tune = time.perf_counter() - t1
        speeds = np.arange(100.0, 700.01, 5.0)
        t2 = time.perf_counter()
        with _Window() as pool:
            ds = run_sweep(tuned, speeds, aero=("on", "off"), out=tmp / "grid",
                           workers=args.workers, progress=False)
        t_sweep = time.perf_counter() - t2
        total = time.perf_counter() - t0
        n = int(ds.status.size)
        print(f"model build {t_build:.2f} s, tuning {t_tune:.2f} s, sweep of {n} runs "
              f"{t_sweep:.2f} s ({n / t_sweep:.1f} runs/s with {args.workers} workers, "
              f"writing included), total {total:.2f} s (target <= 60 s)")
        pool.report(tmp / "grid", args.workers, f"{args.workers} workers")
        print(f"    (before: overhead {BEFORE['pool overhead']:.2f} ms per run)")
        # serially every second is a run's or overhead: the whole grid, or every 4th speed
        sub = speeds if not args.quick else speeds[::4]
        t3 = time.perf_counter()
        with _Window() as serial:
            run_sweep(tuned, sub, aero=("on", "off"), out=tmp / "serial", workers=1,
                      progress=False)
        t_serial = time.perf_counter() - t3
        serial.report(tmp / "serial", 1, f"serial, {2 * len(sub)} runs")
        print(f"    (before: overhead {BEFORE['serial overhead']:.2f} ms per run, of which model "
              f"cache {BEFORE['model cache']:.2f}, record + file {BEFORE['record']:.2f})"
              + ("" if args.quick else f"; parallel speed-up x{t_serial / t_sweep:.2f}"))
        _pieces(tuned)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
