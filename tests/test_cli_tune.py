"""The linearize and tune commands: files, exit codes, one-line errors."""

import json

import pytest

from conftest import run_cli


def _run(*args, cwd=None):
    return run_cli(*args, cwd=cwd)


def test_linearize_writes_named_matrices(tmp_path):
    """linear.json holds names, A, B, C, D and the open-loop eigenvalues (two unstable)."""
    r = _run("linearize", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "linear.json").read_text())
    n = len(d["states"])
    assert len(d["A"]) == n and len(d["A"][0]) == n and len(d["B"][0]) == len(d["inputs"]) == 8
    assert len(d["C"]) == len(d["outputs"]) == 16
    assert sum(1 for re, im in d["open_loop_eigenvalues"] if re > 1e-9) == 2


@pytest.mark.slow
def test_tune_writes_sheet_and_params(tmp_path):
    """tune writes zn.json, zn_report.md, figures and a loadable params file."""
    params = tmp_path / "p.toml"
    params.write_text("[guideway]\nn_spans = 2\n")
    out = tmp_path / "tune"
    r = _run("tune", "--params", str(params), "--out", str(out), "--check-speed", "200",
             "--positions", "3", "--write-params", str(tmp_path / "tuned.toml"))
    assert r.returncode == 0, r.stderr
    assert "verdict: FAILED" in r.stdout and "girder mode 4" in r.stdout
    d = json.loads((out / "zn.json").read_text())
    assert d["verdict"] == "failed" and len(d["over_girder"]) == 2 * 4 * 3
    assert d["applicable"] and d["rule"] == "zn-pi" and d["nonlinear_check"]["passed"]
    assert d["Kp"] == pytest.approx(0.45 * d["K_cr"]) and d["Ki"] == pytest.approx(0.54 * d["K_cr"] / d["T_cr"])
    from maglev_ctrl.physics.parameters import load
    tuned = load(tmp_path / "tuned.toml")
    assert tuned.controller.kp == pytest.approx(d["Kp"]) and tuned.guideway.n_spans == 2
    r = _run("simulate", "--params", str(tmp_path / "tuned.toml"), "--speed", "600", "--out",
             str(tmp_path / "sim"))
    assert r.returncode == 0, r.stderr


def test_tune_unknown_rule_is_one_line(tmp_path):
    r = _run("tune", "--rule", "zn-magic", "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "zn-magic" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_tune_without_a_window_says_why(tmp_path):
    """Flux-only law: no gain stabilises; exit 5, the sheet says so and gives no gains."""
    params = tmp_path / "p.toml"
    params.write_text("[controller]\ngap_gain = 0.0\ngap_rate_gain = 0.0\n")
    r = _run("tune", "--params", str(params), "--out", str(tmp_path / "t"))
    assert r.returncode == 5
    d = json.loads((tmp_path / "t" / "zn.json").read_text())
    assert d["applicable"] is False and d["K_cr"] is None and d["Kp"] is None
    assert "no proportional gain" in d["reason"]
    assert "does not apply" in (tmp_path / "t" / "zn_report.md").read_text()
    # g_h = g_d = 0: nothing printed or written says the gap-feedback reference is closed
    for text in (r.stdout, (tmp_path / "t" / "zn_report.md").read_text(), json.dumps(d)):
        assert "gap-feedback reference closed" not in text
    assert "no gap feedback" in r.stdout.splitlines()[0], r.stdout


def test_operating_point_without_equilibrium(tmp_path):
    """A steady lift on the flux-only law: no trim exists; a one-line error, nothing written."""
    params = tmp_path / "p.toml"
    params.write_text("[controller]\ngap_gain = 0.0\ngap_rate_gain = 0.0\n")
    r = _run("linearize", "--params", str(params), "--speed", "400", "--aero", "--out",
             str(tmp_path / "l"))
    assert r.returncode == 2 and "equilibrium" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "l" / "linear.json").exists()
