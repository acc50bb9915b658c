"""The paper study with failed runs and a coarse step (issue 10, items 1 and 10).

* verdict logic on synthetic numbers: a failed run a verdict needs, and a step error that
  straddles a verdict's threshold, make it "undetermined" (holds None, a state, a reason);
* the step-size check never divides by a value that was not reached (None, NaN, 0);
* the step flag is computed from the numbers;
* end to end (slow, two-span guideway, --quick): aero.scale = 5 makes the 700 km/h aero-on
  run touch the rail (the old code crashed with ZeroDivisionError in the step-size check);
  --dt 0.05 makes the study flag its step and leave the verdicts it cannot decide open (the
  old code said nothing and decided every claim).
"""

import json
import math

import numpy as np
import pytest
import xarray as xr
from conftest import SHORT, run_cli, write

from maglev_ctrl.studies import paper_checks as chk
from maglev_ctrl.studies.paper_verdicts import Condition, claim_verdicts, judge

SPEEDS = np.arange(100.0, 701.0, 50.0)
CODES = dict(flag_values=[0, 1, 2], flag_meanings="ok ContactError ConvergenceError")


def _sweep(av_off, av_on, am_off, am_on, status=None) -> xr.Dataset:
    """A synthetic sweep (dims speed_kmh, aero); failed runs NaN as in ``sweep.nc``."""
    st = np.zeros((len(SPEEDS), 2), int) if status is None else status
    data = {}
    for name, off, on in (("a_v_max", av_off, av_on), ("a_mid_max_departure", am_off, am_on)):
        data[name] = (("speed_kmh", "aero"), np.stack([on(SPEEDS), off(SPEEDS)], axis=1))
    data["gap_min"] = (("speed_kmh", "aero"), np.full((len(SPEEDS), 2), 0.027))
    data["gap_max"] = (("speed_kmh", "aero"), np.full((len(SPEEDS), 2), 0.033))
    for k in data:
        data[k][1][st != 0] = np.nan
    data["status"] = (("speed_kmh", "aero"), st, CODES)
    return xr.Dataset(data, coords=dict(speed_kmh=SPEEDS, aero=["on", "off"]))


def grow(v):
    return 0.1 + 1e-3 * v


def amp(v):
    return grow(v) * (1 + 0.01 + 0.2 * (v > 600))


def same(v):
    return 2.0 + 0 * v


def near_threshold(v):
    """Girder aero-on / aero-off ratio 0.96 below 600 km/h (4 % from 1, the threshold is
    5 %: margin 1.04 %) and 0.8 above."""
    return 2.0 * np.where(v < 600, 0.96, 0.8)


def _errors(**errors) -> dict:
    """Step errors of every figure: ``name_aero=value`` for the ones given, else 1e-4."""
    out = {}
    for q in chk.STEP_QUANTITIES:
        for a in ("on", "off", "any", "ratio"):
            e = errors.get(f"{q}_{a}", 1e-4)
            out[(q, a)] = dict(error=e, speed_kmh=700.0, reason="" if e is not None else "x")
    return out


def _by_claim(verdicts) -> dict:
    return {v["claim"]: v for v in verdicts}


def test_verdict_becomes_undetermined_when_the_step_error_straddles_the_threshold():
    """Claim 4 holds with a 1.04 % margin: a 0.5 % step error of the girder ratio leaves it
    holding, a 2 % one (a step could carry the ratio over the 5 % line) makes it
    undetermined, and an unknown step error too."""
    ds = _sweep(grow, amp, same, near_threshold)
    small = _by_claim(claim_verdicts(ds, 0.03, step_errors=_errors(a_mid_max_departure_ratio=0.005)))
    assert small[4]["state"] == "holds" and small[4]["holds"] is True
    assert small[4]["margin"] == pytest.approx(0.01 / 0.96, rel=1e-9)
    assert small[4]["step_error"] == 0.005
    big = _by_claim(claim_verdicts(ds, 0.03, step_errors=_errors(a_mid_max_departure_ratio=0.02)))
    assert big[4]["state"] == "undetermined" and big[4]["holds"] is None
    assert "exceeds the margin" in big[4]["reason"] and "2.00%" in big[4]["reason"]
    assert "1.04%" in big[4]["reason"]
    assert [big[n]["state"] for n in (1, 2, 3)] == ["holds"] * 3      # their figures are fine
    unknown = _by_claim(claim_verdicts(ds, 0.03,
                                       step_errors=_errors(a_mid_max_departure_ratio=None)))
    assert unknown[4]["state"] == "undetermined" and "not known" in unknown[4]["reason"]
    assert _by_claim(claim_verdicts(ds, 0.03))[4]["state"] == "holds"   # no step test asked


def test_does_not_hold_becomes_undetermined_only_if_every_failing_condition_is_open():
    """Claim 3 fails in one band by 1 % (ratio 0.99): a 2 % step error of the a_v,max ratio
    opens it; with a second band failing by 10 % the claim still does not hold."""
    def one_band_low(v):
        return grow(v) * np.where((v >= 300) & (v < 400), 0.99, 1.01 + 0.2 * (v > 600))

    def two_bands_low(v):
        return one_band_low(v) * np.where((v >= 100) & (v < 200), 0.9, 1.0)

    for av_on, expect in ((one_band_low, "undetermined"), (two_bands_low, "does not hold")):
        ds = _sweep(grow, av_on, same, near_threshold)
        assert _by_claim(claim_verdicts(ds, 0.03))[3]["state"] == "does not hold"
        v = _by_claim(claim_verdicts(ds, 0.03, step_errors=_errors(a_v_max_ratio=0.02)))[3]
        assert v["state"] == expect, v["reason"]
        assert v["holds"] is (None if expect == "undetermined" else False)


def test_a_failed_run_leaves_the_verdicts_that_need_it_open():
    """A non-convergence at 700 km/h aero on: claim 1 (a numerical failure says nothing about
    levitation) and claim 2 (needs that speed) are undetermined, with which run, why and
    when; a contact there decides claim 1 (does not hold), and one that disappears at dt/2
    leaves it open. Claim 4 fails on another band already, so it stays "does not hold"."""
    st = np.zeros((len(SPEEDS), 2), int)
    st[-1, 0] = 2
    ds = _sweep(grow, amp, same, lambda v: 2.0 * (1 - 1e-4 * v), st)
    fail = [dict(speed_kmh=700.0, aero="on", status="ConvergenceError", time_s=0.0123,
                 reason="Newton did not converge at step 3 (t = 0.0123 s)")]
    v = _by_claim(claim_verdicts(ds, 0.03, failures=fail, step_errors=_errors()))
    assert v[1]["state"] == v[2]["state"] == "undetermined"
    assert "700 km/h aero on (ConvergenceError at t = 0.0123 s)" in v[2]["reason"]
    assert "numerical failure" in v[1]["reason"]
    assert v[4]["state"] == "does not hold"
    contact = [dict(fail[0], status="ContactError", at_half_step="contact")]
    v = _by_claim(claim_verdicts(ds, 0.03, failures=contact, step_errors=_errors()))
    assert v[1]["state"] == "does not hold" and "also at dt/2" in v[1]["reason"]
    artifact = [dict(contact[0], at_half_step="completes")]
    v = _by_claim(claim_verdicts(ds, 0.03, failures=artifact, step_errors=_errors()))
    assert v[1]["state"] == "undetermined" and "artifact of the step" in v[1]["reason"]
    default = _by_claim(claim_verdicts(ds, 0.03))            # failures read from ds.status
    assert default[1]["state"] == "undetermined" and default[2]["state"] == "undetermined"


def test_three_valued_conjunction():
    known_fail = Condition("a", False, 0.5, ("a_v_max", "on"))
    open_ = Condition("b", True, 0.001, ("a_v_max", "on"))
    passing = Condition("c", True, 0.5, ("a_v_max", "on"))
    errs = {("a_v_max", "on"): dict(error=0.01, speed_kmh=700.0, reason="")}
    assert judge([known_fail, open_], None, errs)["state"] == "does not hold"
    assert judge([passing, open_], None, errs)["state"] == "undetermined"
    assert judge([passing], None, errs)["state"] == "holds"
    needs = Condition("d", True, 0.5, None, needs=((700.0, "on"),))
    r = judge([passing, needs], {(700.0, "on"): "the run at 700 km/h aero on (ContactError)"})
    assert r["state"] == "undetermined" and "needs the run at 700 km/h" in r["reason"]


def test_values_not_reached_are_not_divided_by():
    """0, NaN and None (a run that failed, a departure never reached) give no error, with
    the reason, instead of ZeroDivisionError; a zero extrapolation likewise."""
    for bad in (0.0, float("nan"), None):
        assert chk._reached(bad) is None
    q = chk._converged({1: None, 2: 2.0, 4: 2.1}, {1: "ContactError at t = 0.136 s"})
    assert q["error"]["dt/1"] is None and "ContactError at t = 0.136 s" in q["undetermined"]
    q = chk._converged({1: 1.0, 2: -1.0, 4: 0.5}, {})      # extrapolation 0.5 + 1.5/3 = 1.0
    assert q["error"]["dt/1"] == pytest.approx(0.0)
    q = chk._converged({1: 1.0, 2: 1.0, 4: 0.25}, {})      # extrapolation exactly 0
    assert q["extrapolated"] is None and q["error"]["dt/1"] is None


def _rows(err_at_dt: dict, dt: float) -> list[dict]:
    """Step-check rows at 700 km/h whose quantities converge as dt^2 with the given relative
    error at dt (aero on and off alike)."""
    rows = []
    for aero in (True, False):
        row = dict(speed_kmh=700.0, aero=aero, failed=[])
        for q in chk.STEP_QUANTITIES:
            e = err_at_dt.get(q, 1e-5)
            row[q] = chk._converged({d: 2.0 * (1 + e / d ** 2) for d in (1, 2, 4)}, {})
        rows.append(row)
    return rows


def test_step_flag_is_computed_from_the_numbers():
    """A girder maximum 8 % off at dt (second order: 0.5 % at dt/4) flags the step and asks
    for dt/4; 32 % off asks for dt/4 sqrt(1 % / 2 %); a car-body maximum 0.5 % off does not
    flag it."""
    dt = 1e-3
    rows = _rows({"a_mid_max_departure": 0.08, "a_v_max": 0.005}, dt)
    flag = chk.step_flag(rows, chk.ratio_rows(rows), dt)
    assert flag["too_coarse"]
    assert {(i["quantity"], i["speed_kmh"]) for i in flag["exceed"]} == {("a_mid_max_departure", 700.0)}
    assert flag["exceed"][0]["error"] == pytest.approx(0.08, rel=1e-6)
    assert flag["dt_needed_s"] == pytest.approx(dt / 4, rel=1e-9)
    assert "girder a_max (Fig. 7)" in flag["message"] and "8.0% off at 700 km/h" in flag["message"]
    worse = chk.step_flag(_rows({"a_mid_max_departure": 0.32}, dt), [], dt)
    assert worse["dt_needed_s"] == pytest.approx(dt / 4 * math.sqrt(0.01 / 0.02), rel=1e-6)
    fine = chk.step_flag(_rows({"a_v_max": 0.005}, dt), [], dt)
    assert not fine["too_coarse"] and fine["message"] == ""
    err = chk.step_errors(rows, chk.ratio_rows(rows))
    assert err[("a_mid_max_departure", "on")]["error"] == pytest.approx(0.08, rel=1e-6)
    assert err[("a_mid_max_departure", "ratio")]["error"] == pytest.approx(0.0, abs=1e-9)


def _study(tmp_path, toml: str, *extra):
    params = write(tmp_path / "p.toml", SHORT + toml)
    out = tmp_path / "st"
    proc = run_cli("study", "paper", "--quick", "--params", params, "--out", out,
                   "--no-progress", "--seeds", "1", *extra)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 0, proc.stderr
    d = json.loads((out / "verdicts.json").read_text())
    for v in d["verdicts"]:                     # backward-compatible holds, plus state/reason
        assert v["holds"] is {"holds": True, "does not hold": False, "undetermined": None}[v["state"]]
        assert isinstance(v["reason"], str)
        if v["state"] == "holds":               # nothing it rests on is within its step error
            assert all(c["state"] == "pass" for c in v["conditions"])
            assert all(c["step_error"] is not None and c["step_error"] <= c["margin"]
                       for c in v["conditions"] if c["figure"])
    return proc, d, (out / "report.md").read_text()


@pytest.mark.slow
def test_a_contact_in_the_step_size_check_is_reported_not_a_crash(tmp_path):
    """Item 1: aero.scale = 5, two spans: the 700 km/h aero-on run touches the rail in the
    sweep and in every run of the step-size check. The study finishes (exit 0), lists the
    failed runs with their time, checks the step at 600 km/h instead, and the verdicts that
    need the failed run are undetermined."""
    proc, d, report = _study(tmp_path, "[aero]\nscale = 5\n")
    sweep = [f for f in d["failed_runs"] if f["part"] == "sweep"]
    assert [(f["speed_kmh"], f["aero"], f["status"]) for f in sweep] == [(700.0, "on", "ContactError")]
    assert sweep[0]["time_s"] > 0 and sweep[0]["at_half_step"] == "contact"
    dt = d["step_choice"]["dt_s"]                         # the study's own step (0.5 ms)
    assert dt == 5e-4 and "the study's choice" in d["step_choice"]["why"]
    assert {f["dt_s"] for f in d["failed_runs"] if f["part"] == "step-size check"} == {
        dt, dt / 2, dt / 4}
    assert "## Failed runs" in report and "| sweep | 700 | on | 0.5 | ContactError |" in report
    v = {x["claim"]: x for x in d["verdicts"]}
    assert v[1]["state"] == "does not hold"              # a contact, confirmed at dt/2
    assert v[2]["state"] == "undetermined" and "700 km/h aero on (ContactError" in v[2]["reason"]
    assert "claim 2: undetermined" in proc.stdout
    assert "Claim 2 is **undetermined**" in report
    assert {r["speed_kmh"] for r in d["step_size"]} == {600.0, 700.0}     # 600 replaces 700
    err = {(e["quantity"], e["aero"]): e for e in d["step_errors"]}
    assert err[("a_v_max", "on")]["error"] is not None and err[("a_v_max", "on")]["speed_kmh"] == 600


@pytest.mark.slow
def test_a_coarse_step_is_said_and_leaves_verdicts_open(tmp_path):
    """Item 10: --dt 0.05 (50 ms): one warning line on stderr, a flagged paragraph in
    report.md, a step-size paragraph naming the figures, speeds and errors, and every verdict
    whose figures' step error exceeds its margin undetermined."""
    proc, d, report = _study(tmp_path, "", "--dt", "0.05")
    warn = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert len(warn) == 1 and warn[0].startswith("maglev-ctrl: warning: dt = 50 ms is coarser")
    assert d["step_flag"]["too_coarse"] and d["step_flag"]["dt_needed_s"] < 0.05 / 4
    assert "> **Warning: the time step is too coarse.**" in report
    assert "At dt = 50 ms these figures are off their converged values" in report
    assert "a_v,max (aero on) at 700 km/h 4" in report           # 46-47 % at 50 ms
    assert "So dt = 50 ms is **too coarse**" in report
    v = {x["claim"]: x for x in d["verdicts"]}
    assert v[2]["state"] == "undetermined" and "exceeds the margin" in v[2]["reason"]
    assert v[4]["state"] == "undetermined"
    for x in d["verdicts"]:
        for c in x["conditions"]:
            if c["figure"] and (c["step_error"] is None or c["step_error"] > c["margin"]):
                assert c["state"] == "unknown", (x["claim"], c)
    assert "claim 4: undetermined" in proc.stdout


def test_a_response_not_reached_is_not_a_value():
    """A completed run whose girder maximum is NaN (not reached) leaves claim 4 open and
    names the run; claim 2 (car body) is unaffected."""
    ds = _sweep(grow, amp, same, near_threshold)
    ds["a_mid_max_departure"].loc[dict(speed_kmh=650.0, aero="off")] = np.nan
    v = _by_claim(claim_verdicts(ds, 0.03, step_errors=_errors()))
    assert v[4]["state"] == "undetermined" and "650 km/h aero off" in v[4]["reason"]
    assert "not reached" in v[4]["reason"] and v[2]["state"] == "holds"
