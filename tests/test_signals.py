"""SIGINT / SIGTERM / SIGKILL and the lifetime of a sweep's worker processes.

The contract under test (``maglev_ctrl/cli/__init__.py``, ``docs/sweeps.md``):

* every command handles SIGTERM like SIGINT: one stderr line ``maglev-ctrl: interrupted
  (SIGTERM)``, exit 143 (130 for SIGINT), the caller's signal handlers restored;
* a local pool's workers (fork, spawn, forkserver) die with the process that started them,
  even when it is SIGKILLed (``PR_SET_PDEATHSIG`` and, failing that, a thread that watches
  the parent), and are stopped when it is interrupted;
* a real ``maglev-ctrl sweep`` process (2 workers) killed by SIGTERM or SIGKILL leaves no
  process behind within 10 s, keeps its finished runs, and its rerun ends with the dataset
  of a sweep that never stopped.

Processes are found through ``/proc/*/stat`` (their parent PIDs); a zombie is dead.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from conftest import SHORT, write

from maglev_ctrl.physics.parameters import loads

# ---- processes --------------------------------------------------------------------------------

def _stat(pid: int) -> tuple[str, int] | None:
    """``(state, parent pid)`` of a process, None if it does not exist."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()
    return fields[0], int(fields[1])


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children, grandchildren ...)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] not in "ZX":
                parents[int(entry.name)] = st[1]
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - found
        found |= frontier
    return found


def alive(pids) -> set[int]:
    """The processes of ``pids`` that exist and are not zombies."""
    return {p for p in pids if (st := _stat(p)) is not None and st[0] not in "ZX"}


def wait_dead(pids, seconds: float = 10.0) -> set[int]:
    """Wait up to ``seconds`` for ``pids`` to end; those still alive then."""
    deadline = time.monotonic() + seconds
    while alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return alive(pids)


def reap_all(pids) -> None:
    """Clean up after a failed test: SIGKILL what is left."""
    for p in alive(pids):
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass


# ---- the signal handler -----------------------------------------------------------------------

@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_is_one_line_and_128_plus_its_number(capsys, sig, code):
    """A command that receives SIGTERM / SIGINT unwinds like a Ctrl-C (its ``finally``
    blocks run), prints one line and returns 128 + the signal's number; afterwards the
    caller's handlers are back."""
    from maglev_ctrl.cli import Interrupted, run
    from maglev_ctrl.cli.common import Parser

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    unwound = []

    def command(args):
        try:
            os.kill(os.getpid(), sig)
            time.sleep(5)                  # interrupted long before this ends
            return 0
        except Interrupted as exc:
            unwound.append(exc.signum)
            raise

    parser = Parser(prog="maglev-ctrl")
    parser.set_defaults(func=command)
    t0 = time.monotonic()
    assert run(parser, []) == code
    assert time.monotonic() - t0 < 3
    assert unwound == [sig]
    err = capsys.readouterr().err
    assert err == f"maglev-ctrl: interrupted ({signal.Signals(sig).name})\n"
    assert {s: signal.getsignal(s) for s in before} == before


# ---- the pool workers' lifetime ---------------------------------------------------------------

POOL = textwrap.dedent("""
    import multiprocessing as mp
    import os
    import sys
    import time
    from concurrent.futures import ProcessPoolExecutor

    from maglev_ctrl.studies import sweep_exec


    def slow_pid(_):
        time.sleep(0.3)
        return os.getpid()


    if __name__ == "__main__":
        method, guard = sys.argv[1], sys.argv[2]
        if guard == "thread-only":          # prctl(0, ...) fails: the watching thread alone
            sweep_exec._PR_SET_PDEATHSIG = 0
        pool = ProcessPoolExecutor(2, mp_context=mp.get_context(method),
                                   initializer=sweep_exec.worker_init,
                                   initargs=(os.getpid(), method == "forkserver"))
        pids = set(pool.map(slow_pid, range(6)))
        pool.submit(time.sleep, 600)       # busy when its parent dies
        pool.submit(time.sleep, 600)
        print(" ".join(map(str, sorted(pids))), flush=True)
        time.sleep(600)
""")


@pytest.mark.parametrize("method, guard", [("fork", "prctl"), ("spawn", "prctl"),
                                           ("forkserver", "prctl"), ("fork", "thread-only")])
def test_pool_workers_die_with_their_sigkilled_parent(tmp_path, method, guard):
    """SIGKILL of the process that owns the pool, its workers busy: every process it started
    (workers, fork server, resource tracker) is gone within 10 s."""
    script = write(tmp_path / "pool.py", POOL)
    proc = subprocess.Popen([sys.executable, str(script), method, guard],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    family = set()
    try:
        workers = {int(p) for p in proc.stdout.readline().split()}
        assert workers, proc.stderr.read()
        time.sleep(0.3)
        family = descendants(proc.pid)
        assert workers <= family and alive(workers) == workers, (workers, family)
        proc.kill()
        proc.wait(10)
        assert wait_dead(family | workers) == set()
    finally:
        proc.kill()
        reap_all(family)


# ---- a real sweep, killed -----------------------------------------------------------------------

SPEEDS = "200:400:10"                          # 21 speeds x 2 aero = 42 runs
N_RUNS = 42


def sweep_cmd(pfile, out) -> list[str]:
    return [sys.executable, "-m", "maglev_ctrl", "sweep", "--speeds", SPEEDS, "--aero", "both",
            "--params", str(pfile), "--workers", "2", "--no-progress", "--out", str(out)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted sweep of the same grid."""
    from maglev_ctrl.studies.sweep import run_sweep

    out = tmp_path_factory.mktemp("reference")
    return run_sweep(loads(SHORT), np.arange(200.0, 400.01, 10.0), aero="both", out=out,
                     workers=2, progress=False)


def without_timing(ds: xr.Dataset) -> xr.Dataset:
    return ds.drop_vars("wall_time_s")


def kill_while_running(pfile, out: Path, sig: int) -> dict:
    """Start the sweep, send ``sig`` to its own PID (not its process group) once it has
    saved 4 more runs with its two workers running, and check that it ends and leaves no
    process behind within 10 s. Returns the run files saved then (name -> text)."""
    runs = out / "runs"
    before = len(list(runs.glob("v*.json"))) if runs.is_dir() else 0
    proc = subprocess.Popen(sweep_cmd(pfile, out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    family: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            family |= descendants(proc.pid)
            if runs.is_dir() and len(list(runs.glob("v*.json"))) >= before + 4:
                break
            time.sleep(0.02)
        family |= descendants(proc.pid)
        assert proc.poll() is None, f"the sweep ended before the signal: {proc.stderr.read()}"
        assert len(alive(family)) >= 2, family          # the pool's two workers
        os.kill(proc.pid, sig)
        err = proc.communicate(timeout=30)[1]
        if sig == signal.SIGTERM:
            assert proc.returncode == 143, err
            assert err == "maglev-ctrl: interrupted (SIGTERM)\n"
        else:
            assert proc.returncode == -sig, err
        assert wait_dead(family) == set()
    finally:
        proc.kill()
        reap_all(family)
    saved = {f.name: f.read_text() for f in runs.glob("v*.json")}
    assert before + 4 <= len(saved) < N_RUNS
    assert not (out / "sweep.nc").exists()
    return saved


@pytest.mark.slow
def test_killed_sweep_leaves_no_process_and_resumes(tmp_path, reference):
    """A real ``maglev-ctrl sweep`` with two workers, killed by SIGTERM, started again and
    killed by SIGKILL, then started a third time: each kill leaves no process of it alive
    10 s later (SIGTERM: exit 143 and the one line), every finished run is kept, and the
    last start computes only the rest and writes the uninterrupted sweep's ``sweep.nc``
    (wall times aside)."""
    pfile = write(tmp_path / "short.toml", SHORT)
    out = tmp_path / "sweep"
    after_term = kill_while_running(pfile, out, signal.SIGTERM)
    after_kill = kill_while_running(pfile, out, signal.SIGKILL)
    for name, text in after_term.items():       # kept, not redone by the second start
        assert after_kill[name] == text

    rerun = subprocess.run(sweep_cmd(pfile, out), capture_output=True, text=True, timeout=300,
                           check=False)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["n_reused"], summary["n_computed"]) == (len(after_kill),
                                                            N_RUNS - len(after_kill))
    for name, text in after_kill.items():
        assert (out / "runs" / name).read_text() == text
    resumed = xr.load_dataset(out / "sweep.nc", engine="scipy")
    xr.testing.assert_identical(without_timing(resumed), without_timing(reference))
