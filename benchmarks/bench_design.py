"""Time the default robust design and show how it splits.

    python benchmarks/bench_design.py [--positions 9] [--no-front] [--no-check]

Prints the wall time of ``maglev_ctrl.robust_design`` on the preset -- the linearisations of
the envelope, the optimisation (every pass and start), the amplifier finding and the
voltage-comfort fronts, the exact margins of both designs at every point -- and of the
nonlinear Z-N vs robust comparison runs (the Z-N runs the design made for its comfort
targets are reused), and the CPU time of the process (on 2 cores the
two differ when other work shares the machine). Figures are printed, not asserted (timings do
not belong in tests); `maglev-ctrl design` adds writing the report (about 2 s).
"""

from __future__ import annotations

import argparse
import os
import time

import maglev_ctrl as mc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--positions", type=int, default=9)
    ap.add_argument("--no-front", dest="front", action="store_false")
    ap.add_argument("--no-check", action="store_true")
    args = ap.parse_args()
    params = mc.paper()
    t0, c0 = time.perf_counter(), time.process_time()
    d = mc.robust_design(params, positions=args.positions, front=args.front)
    t1 = time.perf_counter()
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}; "
          f"robust_design: {t1 - t0:.1f} s")
    for k, v in d.timings.items():
        print(f"  {k}: {v:.1f} s")
    if not args.no_check:
        rows = mc.nonlinear_comparison(params, {"zn": d.reference, "robust": d.gains},
                                       known=d.comfort.get("reference_runs", ()))
        t2 = time.perf_counter()
        print(f"nonlinear comparison ({len(rows)} runs): {t2 - t1:.1f} s")
        print(f"total: {t2 - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU")
    print("gains:", {k: round(v, 5) for k, v in d.gains.items()}, "feasible:", d.feasible,
          "amplifier requirement met:", d.voltage.get("met"))


if __name__ == "__main__":
    main()
