"""Time `maglev-ctrl study paper` as a user runs it, this checkout beside another one.

    python benchmarks/bench_study.py [--old DIR] [--mode quick|full|robust] [--repeat 3]

Each repetition runs the command in a fresh process with a fresh output folder (a study
resumes from its folder's runs otherwise), this checkout and then the one in ``--old`` (a
folder holding another version's ``maglev_ctrl`` package, e.g. from ``git archive REV |
tar x -C DIR``), one after the other so that both see the same machine. Printed per run:
the wall time (process start to exit, imports included), the study's own clock
(``verdicts.json: timings.total_s``), its stages, and the machine's speed at that moment
(an empty 10^7-iteration Python loop: this project's 2-core machine varies about 2x within
an hour, so compare versions side by side, not against a figure from another day). Then the
median of each, their ratio, and the largest relative difference between the two versions'
``verdicts.json`` numbers (wall times left out) with whether every verdict is the same.

Targets (issue 12, on this 2-core machine): ``--quick`` at most 15 s, the full study at most
120 s, with ``--design robust`` at most 240 s. The compile cache is the caller's
(``MAGLEV_CTRL_CACHE``): warm it with one run first to time a warm cache.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODES = {"quick": ["--quick"], "full": [], "robust": ["--design", "robust"]}


def machine_speed() -> float:
    """Seconds for an empty 10^7-iteration loop (the machine's state right now)."""
    t0 = time.perf_counter()
    for _ in range(10**7):
        pass
    return time.perf_counter() - t0


def run_once(package_root: Path, mode: str, out: Path) -> dict:
    """One study in a fresh process with ``package_root`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(package_root))
    loop = machine_speed()
    t0 = time.perf_counter()
    # run outside the checkout: ``python -m`` puts the working folder first on the path
    proc = subprocess.run([sys.executable, "-m", "maglev_ctrl", "study", "paper",
                           *MODES[mode], "--out", str(out)], env=env, capture_output=True,
                          text=True, cwd=out.parent)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"the study failed ({package_root}): {proc.stderr.strip()[-500:]}")
    timings = json.loads((out / "verdicts.json").read_text())["timings"]
    import_check = subprocess.run([sys.executable, "-c", "import maglev_ctrl; print("
                                   "maglev_ctrl.__file__)"], env=env, capture_output=True,
                                  text=True, cwd=out.parent).stdout.strip()
    if not import_check.startswith(str(package_root)):
        raise SystemExit(f"{package_root}: the study ran {import_check} instead")
    return dict(wall=wall, clock=timings["total_s"], loop=loop, timings=timings)


def _numbers(x, path="", out=None):
    """Every number of a JSON value by its path (wall times and stage times left out)."""
    out = {} if out is None else out
    if isinstance(x, dict):
        for k, v in x.items():
            if k not in ("timings", "wall_time_s"):
                _numbers(v, f"{path}/{k}", out)
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _numbers(v, f"{path}[{i}]", out)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        out[path] = float(x)
    return out


def compare(a: Path, b: Path) -> tuple[float, str, bool]:
    """The largest relative difference between two verdicts.json's numbers, where, and
    whether every claim's verdict state is the same."""
    ja, jb = (json.loads((p / "verdicts.json").read_text()) for p in (a, b))
    na, nb = _numbers(ja), _numbers(jb)
    worst, where = 0.0, ""
    for k in na.keys() & nb.keys():
        x, y = na[k], nb[k]
        if x != y and math.isfinite(x) and math.isfinite(y):
            r = abs(x - y) / max(abs(x), abs(y))
            if r > worst:
                worst, where = r, k
    same = [v["state"] for v in ja["verdicts"]] == [v["state"] for v in jb["verdicts"]]
    return worst, where, same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="folder with another maglev_ctrl package to time beside")
    ap.add_argument("--mode", choices=sorted(MODES), default="quick")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    variants = [("this", ROOT)] + ([("old", Path(args.old).resolve())] if args.old else [])
    tmp = Path(tempfile.mkdtemp(prefix="bench_study_"))
    got = {name: [] for name, _ in variants}
    try:
        for r in range(args.repeat):
            for name, root in variants:
                out = tmp / f"{name}{r}"
                res = run_once(root, args.mode, out)
                got[name].append(res)
                stages = ", ".join(f"{k[:-2]} {v:.1f}" for k, v in res["timings"].items()
                                   if k != "total_s")
                print(f"{name:>4} #{r + 1}: wall {res['wall']:6.1f} s, study clock "
                      f"{res['clock']:6.1f} s (loop {res['loop']:.2f} s; {stages})", flush=True)
        print()
        med = {}
        for name, _ in variants:
            med[name] = (statistics.median(x["wall"] for x in got[name]),
                         statistics.median(x["clock"] for x in got[name]))
            print(f"{name:>4}: median wall {med[name][0]:.1f} s, study clock {med[name][1]:.1f} s"
                  f" (best wall {min(x['wall'] for x in got[name]):.1f} s)")
        if args.old:
            print(f"ratio old / this: wall {med['old'][0] / med['this'][0]:.2f}, study clock "
                  f"{med['old'][1] / med['this'][1]:.2f}")
            worst, where, same = compare(tmp / "this0", tmp / "old0")
            print(f"verdicts.json: every verdict the same: {same}; largest relative difference "
                  f"{worst:.2g}" + (f" ({where})" if where else ""))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
