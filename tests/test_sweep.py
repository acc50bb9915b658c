"""Tests of the resumable sweeps (``maglev_ctrl/sweep.py``).

The contract under test (module docstring of ``sweep.py`` and ``docs/sweeps.md``):

* every run is saved at once in ``DIR/runs/``; a sweep killed (SIGKILL, workers included) part
  way and started again with the same ``--out`` computes only the missing runs and ends with
  the same ``sweep.nc`` as a sweep that never stopped;
* a Dask cluster (real ``distributed.LocalCluster`` worker processes on loopback) computes
  the same numbers as the local process pool;
* a run that fails (contact, no trimmed equilibrium) is recorded with its status and reason,
  NaN in the responses, listed in ``summary.json`` and printed, and the sweep exits 0;
* bad input is one line ``maglev-ctrl: error: ...`` on stderr and exit 2, before any file is
  written; a folder holding runs of other parameters is refused the same way.

Two spans keep every run well under a second.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from conftest import SHORT, one_line_error, write
from conftest import cli_main as main_for_tests
from maglev_ctrl.physics.parameters import loads
from maglev_ctrl.studies.sweep import STATUS_CODES, run_sweep

RESPONSES = ("a_v_max", "a_mid_max_departure", "gap_min", "gap_max")
RUNNER = "import sys; from maglev_ctrl.cli import main; sys.exit(main(sys.argv[1:]))"


def sweep_cli(*args) -> list[str]:
    return [sys.executable, "-c", RUNNER, "sweep", *map(str, args)]


def numbers(ds: xr.Dataset) -> xr.Dataset:
    """The dataset without the wall times (which differ from run to run)."""
    return ds.drop_vars("wall_time_s")


# ---- resume after SIGKILL ---------------------------------------------------------------------

@pytest.mark.slow
def test_killed_sweep_resumes_to_the_uninterrupted_dataset(tmp_path, capsys):
    """SIGKILL the whole sweep (parent and pool workers) once some runs are saved; the rerun
    computes exactly the missing ones and ends with the uninterrupted sweep's numbers. An
    ensemble (two irregularity seeds), as the paper study runs it."""
    pfile = write(tmp_path / "short.toml", SHORT)
    speeds = "60:300:20"                      # 13 speeds x 2 aero x 2 seeds = 52 runs
    n_total = 52
    out = tmp_path / "killed"
    proc = subprocess.Popen(sweep_cli("--speeds", speeds, "--aero", "both", "--params", pfile,
                                      "--seeds", 2, "--workers", 2, "--no-progress",
                                      "--out", out),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    runs = out / "runs"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if runs.is_dir() and len(list(runs.glob("v*.json"))) >= 4:
                break
            time.sleep(0.005)
        assert proc.poll() is None, f"the sweep ended before the kill: {proc.stderr.read()}"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    saved = {f.name: f.read_text() for f in runs.glob("v*.json")}
    assert 4 <= len(saved) < n_total, len(saved)
    for text in saved.values():                # atomic writes: every saved file is whole
        assert json.loads(text)["status"] == "ok"
    assert not (out / "sweep.nc").exists()

    rerun = subprocess.run(sweep_cli("--speeds", speeds, "--aero", "both", "--params", pfile,
                                     "--seeds", 2, "--workers", 2, "--no-progress",
                                     "--out", out),
                           capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_runs"] == n_total
    assert summary["n_reused"] == len(saved)
    assert summary["n_computed"] == n_total - len(saved)
    assert f"{n_total - len(saved)} computed, {len(saved)} reused" in rerun.stdout
    assert len(list(runs.glob("v*.json"))) == n_total
    for name, text in saved.items():           # the runs saved before the kill were not redone
        assert (runs / name).read_text() == text

    reference = run_sweep(loads(SHORT), np.arange(60.0, 301.0, 20.0), aero="both", seeds=2,
                          out=tmp_path / "reference", workers=2, progress=False)
    assert capsys.readouterr().err == ""      # progress=False: silent
    resumed = xr.load_dataset(out / "sweep.nc", engine="scipy")
    on_disk = xr.load_dataset(tmp_path / "reference" / "sweep.nc", engine="scipy")
    xr.testing.assert_identical(numbers(resumed), numbers(on_disk))
    xr.testing.assert_identical(numbers(reference), numbers(on_disk))   # what it returns = file
    assert resumed.sizes == {"speed_kmh": 13, "aero": 2, "seed": 2}
    assert list(resumed.aero.values) == ["on", "off"]
    assert list(resumed.seed.values) == [1, 2]   # from the parameters' own seed
    assert np.all(resumed.status.values == 0)
    assert np.all(np.isfinite(resumed.a_v_max.values))
    assert resumed.a_v_max.attrs["units"] == "m/s^2" and resumed.gap_min.attrs["units"] == "m"
    # a third start finds everything saved and computes nothing
    third = run_sweep(loads(SHORT), np.arange(60.0, 301.0, 20.0), aero="both", seeds=2, out=out,
                      workers=2, progress=False)
    s3 = json.loads((out / "summary.json").read_text())
    assert (s3["n_computed"], s3["n_reused"]) == (0, n_total)
    xr.testing.assert_identical(numbers(third), numbers(on_disk))

    # the same folder with other parameters is refused, before any run
    other = write(tmp_path / "other.toml", SHORT + "[aero]\nscale = 2.0\n")
    code = main_for_tests(["sweep", "--speeds", speeds, "--params", str(other), "--out", str(out)])
    line = one_line_error(code, capsys.readouterr().err)
    assert "other parameters" in line and str(out) in line
    assert len(list(runs.glob("v*.json"))) == n_total


# ---- failed runs ------------------------------------------------------------------------------

def test_failed_runs_are_recorded_and_the_sweep_finishes(tmp_path, capsys):
    """Ten times the aerodynamic tables: at high speed the lift pulls the magnets to the rail
    (contact) or beyond any trimmed equilibrium; aero off every run is fine."""
    pfile = write(tmp_path / "lift.toml", SHORT + "[aero]\nscale = 10.0\n")
    out = tmp_path / "lift"
    code = main_for_tests(["sweep", "--speeds", "300:600:100", "--aero", "both",
                           "--params", str(pfile), "--workers", "2", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ds = xr.load_dataset(out / "sweep.nc", engine="scipy")
    summary = json.loads((out / "summary.json").read_text())
    flags = dict(zip(ds.status.attrs["flag_meanings"].split(), ds.status.attrs["flag_values"]))
    assert flags == STATUS_CODES
    status = ds.status.sel(seed=1)
    assert np.all(status.sel(aero="off").values == 0)
    on = status.sel(aero="on")
    failed_on = [float(v) for v in on.speed_kmh[on.values != 0]]
    assert on.sel(speed_kmh=300.0) == 0 and failed_on, on.values
    assert min(failed_on) > 300.0              # the failures are at the high speeds
    assert {int(c) for c in on.values if c} == {STATUS_CODES["ContactError"],
                                                STATUS_CODES["EquilibriumError"]}
    for name in RESPONSES:
        bad = ds[name].values[ds.status.values != 0]
        good = ds[name].values[ds.status.values == 0]
        assert np.all(np.isnan(bad)) and np.all(np.isfinite(good)), name
    assert np.all(np.isfinite(ds.wall_time_s.values))

    assert summary["n_runs"] == 8 and summary["n_failed"] == len(failed_on)
    listed = {(f["speed_kmh"], f["aero"], f["seed"]): f for f in summary["failed"]}
    assert set(listed) == {(v, "on", 1) for v in failed_on}
    code_of = {v: int(on.sel(speed_kmh=v)) for v in failed_on}
    for (v, _, _), f in listed.items():
        kind = f["reason"].split(":", 1)[0]
        assert STATUS_CODES[kind] == code_of[v] and STATUS_CODES[f["status"]] == code_of[v]
        run = json.loads((out / "runs" / f"v{v!r}_on_s1.json").read_text())
        assert run["status"] == f["status"] and run["reason"] == f["reason"]
        assert run["a_v_max"] is None and run["params_hash"] == summary["params_hash"]
        assert f"{v:g} km/h, aero on, seed 1: {f['reason']}" in captured.out
    contact = next(f for f in listed.values() if f["status"] == "ContactError")
    assert "magnet-rail contact" in contact["reason"]
    assert f"{len(failed_on)} failed:" in captured.out
    assert f"failed={len(failed_on)}" in captured.err          # the progress bar's postfix
    assert "8/8" in captured.err


# ---- an unexpected error ---------------------------------------------------------------------

def test_unexpected_error_stops_after_the_other_runs_and_is_retried(tmp_path, monkeypatch):
    """An exception that is not a MaglevError is not saved as a result: the other runs finish
    and are saved, the sweep raises SweepError (exit 6), a rerun computes only that run."""
    import maglev_ctrl.solvers.simulate as integrate
    from maglev_ctrl.studies.sweep import SweepError

    real = integrate.simulate

    def flaky(model, speed_kmh, **kw):
        if speed_kmh == 400.0 and kw.get("aero"):
            raise RuntimeError("disk full")
        return real(model, speed_kmh, **kw)

    monkeypatch.setattr(integrate, "simulate", flaky)
    out = tmp_path / "flaky"
    match = r"1 of 4 runs .*400 km/h, aero on.*RuntimeError: disk full"
    with pytest.raises(SweepError, match=match):
        run_sweep(loads(SHORT), [300.0, 400.0], out=out, workers=1, progress=False)
    assert SweepError.exit_code == 6
    assert sorted(f.name for f in (out / "runs").glob("v*.json")) == [
        "v300.0_off_s1.json", "v300.0_on_s1.json", "v400.0_off_s1.json"]
    assert not (out / "sweep.nc").exists()
    monkeypatch.setattr(integrate, "simulate", real)
    ds = run_sweep(loads(SHORT), [300.0, 400.0], out=out, workers=1, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["n_computed"], summary["n_reused"], summary["n_failed"]) == (1, 3, 0)
    assert summary["executor"]["kind"] == "serial"
    assert np.all(ds.status.values == 0) and np.all(np.isfinite(ds.a_v_max.values))


# ---- several sweeps in one batch --------------------------------------------------------------

def test_sweeps_in_one_batch_equal_the_sweeps_alone(tmp_path):
    """run_sweeps: two sweeps of different parameters (another gap gain) through one pool of
    two workers write the datasets the sweeps write alone, number for number; each summary
    counts its own runs and names the other folder; the second sweep of the same folders
    computes nothing."""
    from maglev_ctrl.studies.sweep import Sweep, run_sweeps

    base = loads(SHORT)
    other = base.replace(**{"controller.gap_gain": 1.2 * base.controller.gap_gain})
    grid = dict(speeds_kmh=[300.0, 400.0, 500.0], aero="both", seeds=[1, 2])
    alone = [run_sweep(p, out=tmp_path / f"alone{i}", workers=2, progress=False, **grid)
             for i, p in enumerate((base, other))]
    sweeps = [Sweep(p, out=tmp_path / f"batch{i}", **grid) for i, p in enumerate((base, other))]
    together = run_sweeps(sweeps, workers=2, progress=False)
    for a, b in zip(alone, together, strict=True):
        xr.testing.assert_identical(numbers(a), numbers(b))
    assert not np.allclose(together[0].a_v_max.values, together[1].a_v_max.values)
    for i in range(2):
        s = json.loads((tmp_path / f"batch{i}" / "summary.json").read_text())
        assert (s["n_computed"], s["n_reused"]) == (12, 0)
        assert s["run_with"] == [str(tmp_path / f"batch{1 - i}")]
        assert s["executor"]["kind"] == "process-pool"
        assert xr.open_dataset(tmp_path / f"batch{i}" / "sweep.nc").sizes["seed"] == 2
    assert "run_with" not in json.loads((tmp_path / "alone0" / "summary.json").read_text())
    again = run_sweeps(sweeps, workers=2, progress=False)
    for a, b in zip(together, again, strict=True):
        xr.testing.assert_identical(numbers(a), numbers(b))
    s = json.loads((tmp_path / "batch0" / "summary.json").read_text())
    assert (s["n_computed"], s["n_reused"]) == (0, 12)


def test_sweeps_of_the_same_parameters_share_their_runs(tmp_path):
    """Two sweeps of the same parameters in one batch, in two folders: each run is computed
    once (one record, saved in both folders)."""
    from maglev_ctrl.studies.sweep import Sweep, run_sweeps

    p = loads(SHORT)
    a, b = run_sweeps([Sweep(p, [300.0, 400.0], out=tmp_path / "a"),
                       Sweep(p, [400.0], out=tmp_path / "b")], workers=1, progress=False)
    xr.testing.assert_identical(a.sel(speed_kmh=[400.0]), b)      # wall times included
    ra = json.loads((tmp_path / "a" / "runs" / "v400.0_on_s1.json").read_text())
    rb = json.loads((tmp_path / "b" / "runs" / "v400.0_on_s1.json").read_text())
    assert ra == rb


def test_unexpected_error_in_one_sweep_of_a_batch(tmp_path, monkeypatch):
    """A run of one sweep of a batch raises an unexpected error: the other sweep is written
    whole, the failing one keeps its finished runs, SweepError names it; a rerun of the batch
    computes only that run."""
    import maglev_ctrl.solvers.simulate as integrate
    from maglev_ctrl.studies.sweep import Sweep, SweepError, run_sweeps

    real = integrate.simulate
    base = loads(SHORT)
    other = base.replace(**{"controller.gap_gain": 1.2 * base.controller.gap_gain})

    def flaky(model, speed_kmh, **kw):
        if speed_kmh == 400.0 and kw.get("aero") and model.params.controller.gap_gain == \
                other.controller.gap_gain:
            raise RuntimeError("disk full")
        return real(model, speed_kmh, **kw)

    monkeypatch.setattr(integrate, "simulate", flaky)
    sweeps = [Sweep(base, [300.0, 400.0], out=tmp_path / "a"),
              Sweep(other, [300.0, 400.0], out=tmp_path / "b")]
    with pytest.raises(SweepError, match=r"1 of 4 runs .*400 km/h, aero on.*'.*b/runs'"):
        run_sweeps(sweeps, workers=1, progress=False)
    assert (tmp_path / "a" / "sweep.nc").exists() and not (tmp_path / "b" / "sweep.nc").exists()
    assert len(list((tmp_path / "b" / "runs").glob("v*.json"))) == 3
    monkeypatch.setattr(integrate, "simulate", real)
    run_sweeps(sweeps, workers=1, progress=False)
    counts = [json.loads((tmp_path / f / "summary.json").read_text())["n_computed"]
              for f in ("a", "b")]
    assert counts == [0, 1]


def test_sweeps_of_a_batch_may_not_share_a_folder(tmp_path, capsys):
    from maglev_ctrl.errors import ParameterError
    from maglev_ctrl.studies.sweep import Sweep, run_sweeps

    p = loads(SHORT)
    with pytest.raises(ParameterError, match="share a folder") as err:
        run_sweeps([Sweep(p, [300.0], out=tmp_path / "x"),
                    Sweep(p.replace(**{"controller.gap_gain": 1.0}), [400.0],
                          out=tmp_path / "y" / ".." / "x")], workers=1, progress=False)
    assert err.value.argument == "out"
    assert not (tmp_path / "x").exists()


def test_workers_yield_to_work_beside_them(tmp_path):
    """run_sweeps(nice=N): each pool worker lowers its priority by N (what the paper study
    asks while its robust design runs beside the Z-N runs); N out of 0..19 is refused."""
    import multiprocessing as mp

    from maglev_ctrl.errors import ParameterError
    from maglev_ctrl.studies import sweep_exec
    from maglev_ctrl.studies.sweep import Sweep, run_sweeps

    def child(q):
        sweep_exec.worker_init(os.getppid(), nice=7)
        q.put(os.nice(0))

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=child, args=(q,))
    p.start()
    assert q.get(timeout=60) == os.nice(0) + 7
    p.join(timeout=60)
    with pytest.raises(ParameterError, match="nice") as err:
        run_sweeps([Sweep(loads(SHORT), [300.0], out=tmp_path / "x")], nice=25,
                   progress=False)
    assert err.value.argument == "nice" and not (tmp_path / "x").exists()


# ---- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("args, word", [
    (["--speeds", "700:100:5"], "--speeds"),
    (["--speeds", "100:700:5", "--aero", "maybe"], "--aero"),
    (["--speeds", "100:700:5", "--workers", "0"], "--workers"),
    (["--speeds", "100:700:5", "--seeds", "0"], "--seeds"),
    (["--speeds", "100:700:5", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, args, word):
    out = tmp_path / "never"
    code = main_for_tests(["sweep", *args, "--out", str(out)])
    line = one_line_error(code, capsys.readouterr().err)
    assert word in line
    assert not out.exists()


def test_bad_input_on_the_command_line_exits_2(tmp_path):
    """The same through a real process: exit status 2, one stderr line, no traceback."""
    proc = subprocess.run(sweep_cli("--speeds", "700:100:5", "--out", tmp_path / "x"),
                          capture_output=True, text=True, timeout=120)
    line = one_line_error(proc.returncode, proc.stderr)
    assert "STOP >= START" in line


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    import dask
    import distributed  # noqa: F401 - its config defaults first, then the short timeout

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = main_for_tests(["sweep", "--speeds", "300", "--scheduler", "tcp://127.0.0.1:9",
                               "--out", str(tmp_path / "x")])
    line = one_line_error(code, capsys.readouterr().err)
    assert "--scheduler" in line


def test_the_next_sweep_of_a_process_still_forks(tmp_path):
    """A study runs several sweeps in one process: after the first (its progress bar shown
    or not) no thread is left behind, so the next pool forks again (inheriting the compiled
    step and the rail tables) instead of spawning fresh workers. In a subprocess: this one
    may hold other tests' threads."""
    code = (
        "import json, threading\n"
        "from maglev_ctrl import run_sweep\n"
        "from maglev_ctrl.physics.parameters import loads\n"
        "p = loads('[guideway]\\nn_spans = 2\\n')\n"
        f"for i, show in enumerate((True, False, True)):\n"
        f"    run_sweep(p, [300.0, 400.0], aero='both', out=r'{tmp_path}/s%d' % i, workers=2,"
        " progress=show)\n"
        f"print(threading.active_count(), [json.load(open(r'{tmp_path}/s%d/summary.json' % i))"
        "['executor']['start_method'] for i in range(3)])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[-2] == "1 ['fork', 'fork', 'fork']", proc.stdout


# ---- Dask (last: a client leaves threads behind in this process) --------------------------------

@pytest.mark.slow
def test_dask_cluster_computes_the_local_numbers(tmp_path):
    """Two real worker processes of a LocalCluster on loopback, two seeds; the dataset equals
    the local process pool's number for number."""
    from distributed import LocalCluster

    params = loads(SHORT)
    speeds = [150.0, 300.0, 550.0]
    local = run_sweep(params, speeds, aero="both", seeds=2, out=tmp_path / "local", workers=2,
                      progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None) as cluster:
        remote = run_sweep(params, speeds, aero="both", seeds=2, out=tmp_path / "dask",
                           scheduler=cluster.scheduler_address, progress=False)
        summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
        workers = {json.loads(f.read_text())["worker"]
                   for f in (tmp_path / "dask" / "runs").glob("v*.json")}
    assert summary["executor"]["kind"] == "dask"
    assert summary["executor"]["scheduler"] == cluster.scheduler_address
    assert summary["n_computed"] == 12 and summary["n_failed"] == 0
    assert os.getpid() not in {int(w.rsplit(":", 1)[1]) for w in workers}   # ran elsewhere
    assert list(remote.seed.values) == [1, 2]
    # two seeds are two different rails
    assert not math.isclose(float(remote.a_v_max.sel(speed_kmh=300.0, aero="on", seed=1)),
                            float(remote.a_v_max.sel(speed_kmh=300.0, aero="on", seed=2)))
    xr.testing.assert_identical(numbers(remote), numbers(local))
    on_disk = xr.load_dataset(tmp_path / "dask" / "sweep.nc", engine="scipy")
    xr.testing.assert_identical(numbers(on_disk), numbers(local))
