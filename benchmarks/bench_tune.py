"""Time the paper study's Ziegler-Nichols tuning (issue 12, "Speed").

The study's tuning (``studies/paper.py: _tune``) is ``tune`` with 5 (quick) or 9 (full)
over-girder positions at 3 or 4 speeds, the nonlinear check in the full study only, then
the sheet (``tuning_report.write``). Each repeat runs in a fresh Python process (python-
control imported first, timed apart), and the best of ``--repeat`` is printed beside the
figures measured before the speed-up (issue 12: quick 16.0 s, full ~22 s, loaded machine).

    python benchmarks/bench_tune.py                      # this tree, parallel and serial
    python benchmarks/bench_tune.py --old /tmp/zn_old    # also a copy of the old package

    python benchmarks/bench_tune.py --compare A/zn.json B/zn.json   # two sheets' numbers

``--compare``: every number of two ``zn.json`` files side by side (relative difference,
how many are not bit-identical; strings, booleans and list lengths must agree); exit 1 when
one differs by more than ``--rtol`` (1e-9). ``--old PATH``: a folder holding another ``maglev_ctrl`` (put first on ``PYTHONPATH``), timed
the same way for a side-by-side comparison on the same (possibly shared) machine; the runs
of the variants alternate so that a change of load hits them alike.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile

#: the figures of issue 12 before this work (cProfile of ``_tune``, loaded 2-core machine)
RECORDED_BEFORE_S = {"quick": 16.0, "full": 22.0}

_CHILD = r"""
import inspect, json, sys, time
from pathlib import Path
t0 = time.perf_counter()
import control  # noqa: F401
t1 = time.perf_counter()
from maglev_ctrl.design import tuning as T, tuning_report as R
from maglev_ctrl.physics import parameters as prm
mode, parallel, out = sys.argv[1], sys.argv[2] == "parallel", Path(sys.argv[3])
quick = mode == "quick"
kw = dict(rule="zn-pi", speed_kmh=0.0, at="approach", positions=5 if quick else 9,
          girder_speeds_kmh=(0.0, 300.0, 700.0) if quick else (0.0, 300.0, 500.0, 700.0),
          check_speed_kmh=None if quick else 300.0)
new = "parallel" in inspect.signature(T.tune).parameters
t2 = time.perf_counter()
t = T.tune(prm.paper(), **kw, **(dict(parallel=parallel) if new else {}))
t3 = time.perf_counter()
R.write(t, out, **(dict(parallel=parallel) if new else {}))
t4 = time.perf_counter()
print(json.dumps(dict(import_s=t1 - t0, tune_s=t3 - t2, write_s=t4 - t3, total_s=t4 - t2)))
"""


def _once(mode: str, variant: str, old: str | None) -> dict:
    env = dict(os.environ)
    if variant == "old":
        env["PYTHONPATH"] = old + os.pathsep + env.get("PYTHONPATH", "")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:
        run = subprocess.run([sys.executable, "-c", _CHILD, mode,
                              "serial" if variant == "serial" else "parallel", tmp + "/t"],
                             env=env, capture_output=True, text=True, check=True, cwd=tmp)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = json.loads(run.stdout.strip().splitlines()[-1])
    # CPU time of the whole process tree (the forked child included), import too
    out["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return out


def _walk(a, b, path: str, out: dict) -> None:
    """Numbers of two JSON trees into ``out["diffs"]`` (relative difference, path, values);
    anything else that differs into ``out["other"]``."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in a and k in b:
                _walk(a[k], b[k], f"{path}/{k}", out)
            else:
                out["other"].append(f"{path}/{k}: in one file only")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out["other"].append(f"{path}: {len(a)} vs {len(b)} entries")
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{path}[{i}]", out)
    elif (isinstance(a, (int, float)) and isinstance(b, (int, float))
          and not isinstance(a, bool) and not isinstance(b, bool)):
        out["n"] += 1
        if a != b and not (math.isnan(a) and math.isnan(b)):
            out["diffs"].append((abs(a - b) / max(abs(a), abs(b), 1e-300), path, a, b))
    elif a != b:
        out["other"].append(f"{path}: {a!r} vs {b!r}")


def compare(file_a: str, file_b: str, rtol: float = 1e-9) -> int:
    """Print how the numbers of two zn.json files differ; 0 when all agree to ``rtol``."""
    with open(file_a) as fa, open(file_b) as fb:
        out = dict(n=0, diffs=[], other=[])
        _walk(json.load(fa), json.load(fb), "", out)
    diffs = sorted(out["diffs"], reverse=True)
    over = [d for d in diffs if d[0] > rtol]
    print(f"{out['n']} numbers, {len(diffs)} not bit-identical, largest relative difference "
          f"{diffs[0][0] if diffs else 0.0:.3g}, {len(over)} above {rtol:g}; "
          f"{len(out['other'])} other differences")
    for rel, path, a, b in diffs[:10]:
        print(f"  {rel:.3g}  {path}: {a!r} vs {b!r}")
    for line in out["other"][:20]:
        print("  " + line)
    return 1 if over or out["other"] else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--modes", default="quick,full")
    ap.add_argument("--old", help="folder with the old maglev_ctrl package to time beside")
    ap.add_argument("--no-serial", action="store_true", help="skip the serial variant")
    ap.add_argument("--compare", nargs=2, metavar="ZN_JSON", help="compare two zn.json")
    ap.add_argument("--rtol", type=float, default=1e-9)
    a = ap.parse_args(argv)
    if a.compare:
        return compare(*a.compare, rtol=a.rtol)
    variants = (["old"] if a.old else []) + ["parallel"] + ([] if a.no_serial else ["serial"])
    best: dict = {}
    for mode in a.modes.split(","):
        for _ in range(a.repeat):
            for v in variants:                       # alternating: load changes hit all
                r = _once(mode, v, a.old)
                key = (mode, v)
                if key not in best or r["total_s"] < best[key]["total_s"]:
                    best[key] = r
                print(f"  {mode:5s} {v:8s} tune {r['tune_s']:6.2f} s + sheet {r['write_s']:5.2f} s"
                      f" = {r['total_s']:6.2f} s (import control {r['import_s']:.2f} s; CPU of"
                      f" the process tree {r['cpu_s']:.2f} s)",
                      flush=True)
    print(f"\nbest of {a.repeat} (tune + sheet, s; os.cpu_count() = {os.cpu_count()}):")
    head = f"{'mode':6s}{'issue 12':>10s}" + "".join(f"{v:>10s}" for v in variants)
    print(head)
    for mode in a.modes.split(","):
        cells = "".join(f"{best[(mode, v)]['total_s']:10.2f}" for v in variants)
        print(f"{mode:6s}{RECORDED_BEFORE_S[mode]:10.1f}{cells}")
        if a.old:
            o = best[(mode, "old")]["total_s"]
            print("      speed-up over old: " + ", ".join(
                f"{v} {o / best[(mode, v)]['total_s']:.2f}x" for v in variants if v != "old"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
