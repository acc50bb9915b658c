"""Tests of the ``maglev-ctrl`` command line (``maglev_ctrl/cli.py``).

The contract under test (module docstrings of ``cli.py`` and ``errors.py``):

* ``params show`` prints the complete resolved TOML (it parses back to the same parameters);
  ``params check FILE`` prints ``FILE: valid`` and exits 0 for a valid file;
* every user error prints exactly one line ``maglev-ctrl: error: ...`` on stderr naming the
  field, never a traceback, and exits 2;
* ``simulate`` writes ``summary.json`` and ``timeseries.nc`` (NetCDF3 via scipy, units in the
  attributes); magnet-rail contact exits 3 and Newton non-convergence 4, after writing what
  was computed (no NaN padding);
* ``verify moving-force`` writes ``moving_force.nc`` whose Newmark midspan deflection matches
  the closed-form modal solution.

Exit codes and stderr are checked on real processes (``python -m maglev_ctrl``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import SHORT, full_run_steps, one_line_error, open_nc, run_cli, write
from maglev_ctrl import cli
from maglev_ctrl.physics.parameters import load, loads, paper

SUMMARY_KEYS = ("speed_kmh", "aero", "integrator", "dt", "steps", "a_v_max",
                "a_mid_max_departure", "gap_min", "gap_max", "newton_iterations_max",
                "unbalanced_max", "wall_time_s")


def assert_no_nan(ds: xr.Dataset) -> None:
    for name, var in ds.variables.items():
        if np.issubdtype(var.dtype, np.floating):
            assert np.all(np.isfinite(var.values)), f"{name} has NaN/inf"


# ---- params show / check ------------------------------------------------------------------------

def test_params_show_parses_back_to_the_paper_preset(capsys):
    """``params show`` (and ``--preset paper``) prints TOML that loads back to paper()."""
    assert cli.main(["params", "show"]) == 0
    out = capsys.readouterr().out
    assert loads(out) == paper()
    assert cli.main(["params", "show", "--preset", "paper"]) == 0
    assert capsys.readouterr().out == out


def test_params_show_as_a_process_prints_the_preset(tmp_path):
    """The ``params show`` process exits 0 with the TOML on stdout and nothing on stderr."""
    proc = run_cli("params", "show", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == ""
    assert loads(proc.stdout) == paper()


def test_params_show_reflects_the_file(tmp_path, capsys):
    """``params show --params FILE`` prints the file's values (relative table resolved), others default."""
    write(tmp_path / "tables" / "mine.csv", "alpha_deg,C_y,C_M\n-5,0,0\n5,0.3,0.1\n")
    f = write(tmp_path / "p.toml", "[guideway]\nn_spans = 5\n[aero]\nscale = 2.5\n"
                                   "table = 'tables/mine.csv'\n[irregularity]\nseed = 99\n"
                                   "[simulation]\nspeed_kmh = 412.5\n")
    assert cli.main(["params", "show", "--params", str(f)]) == 0
    shown = loads(capsys.readouterr().out)
    assert shown == load(f)
    assert shown.guideway.n_spans == 5
    assert shown.aero.scale == 2.5
    assert shown.irregularity.seed == 99
    assert shown.simulation.speed_kmh == 412.5
    assert Path(shown.aero.table) == (tmp_path / "tables" / "mine.csv").resolve()
    assert shown.vehicle == paper().vehicle and shown.magnet == paper().magnet


def test_params_check_valid_file_exits_0(tmp_path):
    """``params check`` on a valid file (relative table, other cwd) exits 0 and says 'valid'."""
    write(tmp_path / "cfg" / "good.csv", "# mine\nalpha_deg,C_y,C_M\n-5,0,0\n0,0.1,0.02\n5,0.3,0.1\n")
    f = write(tmp_path / "cfg" / "p.toml", SHORT + "[aero]\ntable = 'good.csv'\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = run_cli("params", "check", f, cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert proc.stdout.strip() == f"{f}: valid"


def test_params_check_via_main_returns_0(tmp_path, capsys):
    """``cli.main(['params', 'check', FILE])`` returns 0 for a valid file."""
    f = write(tmp_path / "p.toml", SHORT)
    assert cli.main(["params", "check", str(f)]) == 0
    assert "valid" in capsys.readouterr().out


BAD_FILES = {
    # id: (files to create {relative path: content}, the file to check, words the message names)
    "h0_negative": ({"p.toml": "[magnet]\nnominal_gap_m = -1\n"}, "p.toml",
                    ["magnet.nominal_gap_m", "-1"]),
    "unknown_key": ({"p.toml": "[magnet]\nnominal_gap = 0.03\n"}, "p.toml",
                    ["magnet.nominal_gap"]),
    "unknown_section": ({"p.toml": "[magnets]\nnominal_gap_m = 0.03\n"}, "p.toml", ["magnets"]),
    "non_monotonic_table": ({"cfg/bad.csv": "alpha_deg,C_y,C_M\n0,0,0\n2,0.1,0.01\n1,0.2,0.02\n",
                             "cfg/p.toml": "[aero]\ntable = 'bad.csv'\n"}, "cfg/p.toml",
                            ["aero.table", "bad.csv", "strictly increasing"]),
    "missing_table": ({"cfg/p.toml": "[aero]\ntable = 'nope.csv'\n"}, "cfg/p.toml",
                      ["aero.table", "nope.csv"]),
    "missing_file": ({}, "absent.toml", ["absent.toml"]),
    "directory": ({"adir/x.txt": ""}, "adir", ["adir"]),
    "invalid_utf8": ({"p.toml": b"[guideway]\nn_spans = 2 # \xff\xfe\n"}, "p.toml", ["p.toml"]),
    "bad_toml": ({"p.toml": "[guideway\nn_spans = 2\n"}, "p.toml", ["p.toml", "TOML"]),
}


@pytest.mark.parametrize("case", list(BAD_FILES), ids=list(BAD_FILES))
def test_params_check_invalid_file_exits_2_with_one_line(tmp_path, case):
    """``params check`` on an invalid/unreadable file: exit 2, one 'maglev-ctrl: error:' line naming it."""
    files, target, words = BAD_FILES[case]
    for rel, content in files.items():
        write(tmp_path / rel, content)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = run_cli("params", "check", tmp_path / target, cwd=elsewhere)
    line = one_line_error(proc, 2)
    for w in words:
        assert w in line, (w, line)
    assert "valid" not in proc.stdout


def test_params_show_invalid_file_exits_2(tmp_path):
    """``params show --params`` with an out-of-range value fails like ``check`` (exit 2, one line)."""
    f = write(tmp_path / "p.toml", "[guideway]\nn_spans = 0\n")
    line = one_line_error(run_cli("params", "show", "--params", f, cwd=tmp_path), 2)
    assert "guideway.n_spans" in line


# ---- simulate: a complete run ------------------------------------------------------------------

@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """One complete 400 km/h aero-off run on two spans, through the process."""
    d = tmp_path_factory.mktemp("full")
    write(d / "p.toml", SHORT)
    proc = run_cli("simulate", "--speed", 400, "--no-aero", "--params", "p.toml",
                   "--out", "out", cwd=d)
    return d, proc


def test_simulate_exits_0_and_writes_summary(full_run):
    """simulate exits 0, nothing on stderr (with the girder modes pre-warped the paper's 1 ms
    resolves the figures within 5 %: no step warning), and summary.json has every key,
    numerics finite."""
    d, proc = full_run
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((d / "out" / "summary.json").read_text())
    assert proc.stderr == "" and summary["warnings"] == []
    for key in SUMMARY_KEYS:
        assert key in summary, key
        val = summary[key]
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            assert math.isfinite(val), (key, val)
    assert summary["speed_kmh"] == pytest.approx(400.0)
    assert summary["aero"] is False
    assert summary["integrator"] == "newmark"
    assert summary["dt"] == pytest.approx(1e-3)
    assert summary["steps"] == full_run_steps(2, 400.0, 1e-3)
    assert summary["status"] == "ok"
    assert isinstance(summary["newton_iterations_max"], int) and summary["newton_iterations_max"] >= 1
    assert 0 <= summary["unbalanced_max"] <= paper().simulation.unbalanced_tol
    assert summary["wall_time_s"] > 0
    assert 0 < summary["gap_min"] <= paper().magnet.nominal_gap_m <= summary["gap_max"]


def test_simulate_writes_timeseries_with_units(full_run):
    """timeseries.nc holds gap/flux/voltage (time, magnet) and the span/body series, with units."""
    d, _ = full_run
    ds = open_nc(d / "out" / "timeseries.nc")
    K, N = paper().vehicle.n_magnets, 2
    for name in ("gap", "flux", "voltage", "body_accel_at_magnet"):
        assert ds[name].dims == ("time", "magnet"), name
    for name in ("midspan_displacement", "midspan_acceleration"):
        assert ds[name].dims == ("time", "span"), name
    expected_units = dict(gap="m", flux="A/m", voltage="V", body_accel_at_magnet="m/s^2",
                          midspan_displacement="m", midspan_acceleration="m/s^2")
    for name, unit in expected_units.items():
        assert ds[name].attrs.get("units") == unit, name
    assert ds.sizes["magnet"] == K and ds.sizes["span"] == N
    assert ds["time"].attrs.get("units") == "s"
    t = ds["time"].values
    steps = full_run_steps(N, 400.0, 1e-3)
    assert len(t) == steps + 1
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 1e-3, rtol=1e-9)
    assert_no_nan(ds)


def test_summary_agrees_with_the_timeseries(full_run):
    """summary.json's extremes are those of the written time series (eq 15, last span, gaps)."""
    d, _ = full_run
    summary = json.loads((d / "out" / "summary.json").read_text())
    ds = open_nc(d / "out" / "timeseries.nc")
    assert summary["gap_min"] == pytest.approx(float(ds.gap.min()), rel=1e-12)
    assert summary["gap_max"] == pytest.approx(float(ds.gap.max()), rel=1e-12)
    assert summary["a_v_max"] == pytest.approx(float(abs(ds.body_accel_at_magnet).max()), rel=1e-12)
    assert summary["a_mid_max_departure"] == pytest.approx(
        float(abs(ds.midspan_acceleration.isel(span=-1)).max()), rel=1e-12)
    assert summary["steps"] == ds.sizes["time"] - 1


@pytest.mark.parametrize("args, field", [
    (("--speed", -5), "simulation.speed_kmh"),
    (("--dt", 0), "simulation.dt_s"),
    (("--speed", "nan"), "simulation.speed_kmh"),
])
def test_simulate_bad_option_exits_2(tmp_path, args, field):
    """A non-positive speed or time step exits 2 with one line naming the parameter."""
    line = one_line_error(run_cli("simulate", *args, "--out", "out", cwd=tmp_path), 2)
    assert field in line


def test_simulate_bad_option_via_main(tmp_path, capsys):
    """``cli.main`` returns 2 (no exception) for ``--speed -5`` and prints the one line."""
    assert cli.main(["simulate", "--speed", "-5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("maglev-ctrl: error:")
    assert "simulation.speed_kmh" in err


# ---- verify moving-force --------------------------------------------------------------------------

def test_verify_moving_force_matches_closed_form(tmp_path):
    """moving_force.nc: midspan deflection (m) on time (s, from 0); peak within 1% of closed form."""
    proc = run_cli("verify", "moving-force", "--speed", 200, "--force", 1e5, "--out", "mf",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    ds = open_nc(tmp_path / "mf" / "moving_force.nc")
    w = ds["midspan_deflection"]
    assert w.dims == ("time",)
    assert w.attrs.get("units") == "m"
    assert ds["midspan_deflection_closed_form"].attrs.get("units") == "m"
    assert ds["time"].attrs.get("units") == "s"
    t = ds["time"].values
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert w.values[0] == 0.0
    peak = float(np.max(np.abs(w.values)))
    peak_cf = float(np.max(np.abs(ds["midspan_deflection_closed_form"].values)))
    assert peak == pytest.approx(peak_cf, rel=0.01)
    # physics: dynamic peak of a slow (speed parameter ~0.17) force is a little above the static
    g = paper().guideway
    static = 1e5 * g.span_length_m ** 3 / (48 * g.flexural_rigidity_Nm2)
    assert static < peak < 1.3 * static


def test_verify_moving_force_zero_force(tmp_path):
    """A zero force is a finite input: exit 0 with zero deflection (or a one-line error), no traceback."""
    proc = run_cli("verify", "moving-force", "--speed", 200, "--force", 0, "--out", "mf",
                   cwd=tmp_path)
    assert "Traceback" not in proc.stderr, proc.stderr
    if proc.returncode == 0:
        ds = open_nc(tmp_path / "mf" / "moving_force.nc")
        assert np.all(ds["midspan_deflection"].values == 0.0)
    else:
        one_line_error(proc, 2)


# ---- simulate: contact and non-convergence ---------------------------------------------------------

@pytest.fixture(scope="module")
def contact_run(tmp_path_factory):
    """A 300 km/h run on a 1e4 x rougher rail: magnets hit the rail."""
    d = tmp_path_factory.mktemp("contact")
    write(d / "p.toml", SHORT + "[irregularity]\npsd_amplitude = 1.5e-3\n")
    proc = run_cli("simulate", "--speed", 300, "--params", "p.toml", "--out", "out", cwd=d)
    return d, proc


def test_contact_exits_3_with_one_line(contact_run):
    """Contact exits 3; the one stderr line names 'contact', the time, the magnet and its gap."""
    d, proc = contact_run
    line = one_line_error(proc, 3)
    assert "contact" in line
    t = re.search(r"t = (-?\d+\.\d+) s", line)
    k = re.search(r"magnet (\d+)", line)
    gap = re.search(r"gap (-?\d+\.\d+) mm", line)
    assert t and k and gap, line
    assert 1 <= int(k.group(1)) <= paper().vehicle.n_magnets
    assert float(gap.group(1)) <= paper().magnet.contact_gap_m * 1e3
    ds = open_nc(d / "out" / "timeseries.nc")
    # the run stopped at the contact step: the dataset ends one step before it
    assert float(t.group(1)) == pytest.approx(float(ds.time[-1]) + 1e-3, abs=1e-4)


def test_contact_still_writes_a_partial_nan_free_result(contact_run):
    """After contact, summary.json (status ContactError) and a shorter, NaN-free dataset exist."""
    d, proc = contact_run
    summary = json.loads((d / "out" / "summary.json").read_text())
    assert summary["status"] == "ContactError"
    assert "contact" in summary["message"]
    assert summary["message"] in proc.stderr
    ds = open_nc(d / "out" / "timeseries.nc")
    full = full_run_steps(2, 300.0, 1e-3)
    assert 1 <= summary["steps"] < full
    assert ds.sizes["time"] == summary["steps"] + 1 < full + 1
    assert ds.attrs.get("status") == "ContactError"
    assert_no_nan(ds)
    # the kept part is before contact: every written gap is above the contact gap
    assert float(ds.gap.min()) > paper().magnet.contact_gap_m
    for key in SUMMARY_KEYS:
        val = summary[key]
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            assert math.isfinite(val), (key, val)


@pytest.fixture(scope="module", params=["1e-15", "1e-7"], ids=["tol1e-15", "tol1e-7"])
def newton_run(request, tmp_path_factory):
    """A run with one Newton iteration per step and a tolerance it cannot (always) meet."""
    d = tmp_path_factory.mktemp("newton")
    write(d / "p.toml", SHORT + f"[simulation]\nmax_newton_iter = 1\nunbalanced_tol = {request.param}\n")
    proc = run_cli("simulate", "--speed", 300, "--params", "p.toml", "--out", "out", cwd=d)
    return d, proc


def test_non_convergence_exits_4_with_one_line(newton_run):
    """Newton failure exits 4 with one line containing 'Newton' and the failing step."""
    d, proc = newton_run
    line = one_line_error(proc, 4)
    assert "Newton" in line
    m = re.search(r"step (\d+) \(t = (\d+\.\d+) s\)", line)
    assert m, line
    step = int(m.group(1))
    assert step >= 1
    assert float(m.group(2)) == pytest.approx(step * 1e-3, abs=1e-4)
    ds = open_nc(d / "out" / "timeseries.nc")
    # results up to the previous step are kept: t = 0 .. (step - 1) dt
    assert ds.sizes["time"] == step


def test_non_convergence_writes_nan_free_result(newton_run):
    """After non-convergence the dataset and summary (status ConvergenceError) have no NaN."""
    d, _ = newton_run
    ds = open_nc(d / "out" / "timeseries.nc")
    assert_no_nan(ds)
    summary = json.loads((d / "out" / "summary.json").read_text())
    assert summary["status"] == "ConvergenceError"
    assert "Newton" in summary["message"]
    assert summary["steps"] == ds.sizes["time"] - 1
    for key in SUMMARY_KEYS:
        val = summary[key]
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            assert math.isfinite(val), (key, val)


# ---- output location --------------------------------------------------------------------------------

def test_out_path_that_is_a_file_is_a_one_line_error(tmp_path):
    """``--out`` naming an existing file is a user error: exit 2 with one line, no traceback."""
    write(tmp_path / "p.toml", SHORT)
    write(tmp_path / "taken", "not a folder\n")
    proc = run_cli("simulate", "--speed", 400, "--no-aero", "--params", "p.toml",
                   "--out", "taken", cwd=tmp_path)
    line = one_line_error(proc, 2)
    assert "taken" in line


# ---- the program's exit (cli.console: os._exit after the exit handlers) ------------------------

CONSOLE = """
import atexit, sys, tempfile, threading, time
from pathlib import Path
from maglev_ctrl.cli import console
out = Path(sys.argv[1])
atexit.register(lambda: (out / "atexit_ran").write_text("yes"))
tmp = tempfile.TemporaryDirectory(dir=out)               # cleaned by a weakref finalizer
(out / "tmpdir").write_text(tmp.name)
if sys.argv[2] == "thread":                                # a library's non-daemon thread
    threading.Thread(target=lambda: (time.sleep(1.0), (out / "thread_done").write_text("")),
                     daemon=False).start()
sys.argv = ["maglev-ctrl", *sys.argv[3:]]
console()
"""


@pytest.mark.parametrize("thread", ["none", "thread"])
def test_the_program_exits_with_its_code_output_and_exit_handlers(tmp_path, thread):
    """``maglev-ctrl`` ends without the interpreter's teardown (0.6-0.9 s after a study):
    the exit code and all of stdout as ``main`` gives them, the exit handlers run (an atexit
    function, a temporary folder's finalizer), a non-daemon thread still alive is waited
    for; an error keeps its exit code and its one line."""
    import subprocess
    import sys

    from maglev_ctrl.physics.parameters import dumps, paper

    def program(*args):
        return subprocess.run([sys.executable, "-c", CONSOLE, str(tmp_path), thread, *args],
                              capture_output=True, text=True, timeout=300)

    done = program("params", "show")
    assert done.returncode == 0, done.stderr
    assert done.stdout == dumps(paper())
    assert (tmp_path / "atexit_ran").read_text() == "yes"
    assert not Path((tmp_path / "tmpdir").read_text()).exists()
    assert (tmp_path / "thread_done").exists() == (thread == "thread")
    bad = program("params", "check", str(tmp_path / "missing.toml"))
    assert bad.returncode == 2 and bad.stderr.startswith("maglev-ctrl: error: ")
    assert len(bad.stderr.splitlines()) == 1
