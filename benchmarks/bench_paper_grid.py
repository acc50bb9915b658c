"""Time the paper's full grid: Z-N tuning + 121 speeds x aero on/off (242 runs), 12 spans.

    python benchmarks/bench_paper_grid.py [--workers 2] [--quick]

Prints the time split (model build, tuning, runs, writing), runs per second, and the same
sweep on one process beside it (the ratio is the parallel speed-up). Target of the paper-
study issue: the full grid, tuning included, in at most 60 s on this 2-core machine.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from maglev_ctrl import Model, paper, run_sweep, tune
from maglev_ctrl.solvers.newmark import newmark_for


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="skip the single-process comparison")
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
        ds = run_sweep(tuned, speeds, aero=("on", "off"), out=tmp / "grid", workers=args.workers,
                       progress=False)
        t_sweep = time.perf_counter() - t2
        total = time.perf_counter() - t0
        n = int(ds.status.size)
        print(f"model build {t_build:.2f} s, tuning {t_tune:.2f} s, sweep of {n} runs "
              f"{t_sweep:.2f} s ({n / t_sweep:.1f} runs/s with {args.workers} workers, "
              f"writing included), total {total:.2f} s (target <= 60 s)")
        if not args.quick:
            t3 = time.perf_counter()
            run_sweep(tuned, speeds, aero=("on", "off"), out=tmp / "serial", workers=1, progress=False)
            t_serial = time.perf_counter() - t3
            print(f"same sweep on 1 process: {t_serial:.2f} s ({n / t_serial:.1f} runs/s); "
                  f"speed-up x{t_serial / t_sweep:.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
