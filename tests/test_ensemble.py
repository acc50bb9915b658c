"""The paper study on an ensemble of irregularity seeds (issue 12, item 1).

* the interval and its criterion on synthetic ensembles: a claim 3 / claim 4 condition
  holds when the whole 95 % t-interval of its per-seed statistic is on its side of the
  threshold, does not hold when it is wholly on the other side, and is undetermined when it
  straddles it;
* a failed run is left out of the statistics (its seed, in that band), not a NaN mean;
* reproducibility: the verdict computation twice on the same ensemble, and one small real
  study (two spans, --quick, 2 seeds) twice into two folders, give identical numbers;
* ``--seeds`` is range-checked in one line before any work.
"""

import json
import math

import numpy as np
import pytest
import xarray as xr
from conftest import SHORT, cli_main, one_line_error

from maglev_ctrl.studies import paper_ensemble as ens
from maglev_ctrl.studies.paper_verdicts import band_ratios, claim_verdicts

SPEEDS = np.arange(100.0, 701.0, 50.0)
SEEDS = list(range(1, 9))
#: per-seed offsets, symmetric about 0 (sample sd 0.6172, t_{0.975,7} = 2.3646)
OFFSETS = np.linspace(-1.0, 1.0, len(SEEDS))
CODES = dict(flag_values=[0, 2], flag_meanings="ok ConvergenceError")


def _ensemble(av_ratio, am_ratio, status=None) -> xr.Dataset:
    """A synthetic sweep, dims (speed_kmh, aero, seed): aero off a_v,max grows with speed,
    the girder a_max is 2 m/s^2; aero on is aero off times ``av_ratio(v, k)`` and
    ``am_ratio(v, k)`` (k: the seed's index). Failed runs (``status`` != 0) are NaN."""
    v = SPEEDS[:, None]
    k = np.arange(len(SEEDS))[None, :]
    av_off = (0.1 + 1e-3 * v) * (1 + 0.02 * OFFSETS[None, :])
    am_off = 2.0 * (1 + 0.05 * OFFSETS[None, :]) + 0 * v
    st = np.zeros((len(SPEEDS), 2, len(SEEDS)), int) if status is None else status
    data = {}
    for name, off, ratio in (("a_v_max", av_off, av_ratio), ("a_mid_max_departure", am_off,
                                                            am_ratio)):
        a = np.stack([off * ratio(v, k), off], axis=1)
        a[st != 0] = np.nan
        data[name] = (("speed_kmh", "aero", "seed"), a)
    gaps = np.where(st != 0, np.nan, 1.0)
    data["gap_min"] = (("speed_kmh", "aero", "seed"), 0.027 * gaps)
    data["gap_max"] = (("speed_kmh", "aero", "seed"), 0.033 * gaps)
    data["status"] = (("speed_kmh", "aero", "seed"), st, CODES)
    return xr.Dataset(data, coords=dict(speed_kmh=SPEEDS, aero=["on", "off"], seed=SEEDS))


def amplify(v, k):
    """a_v,max ratio: 1.01 below 600 km/h, 1.2 above, the same for every seed."""
    return np.where(v > 600, 1.2, 1.01) + 0 * k


def girder(centre: float, width: float):
    """Girder ratio: ``centre + width * offset(seed)`` in 500-600 km/h, 0.99 in the other
    bands below 600 km/h, 0.8 above (so claim 4's deviation condition passes)."""
    def f(v, k):
        band = (v >= 500) & (v < 600)
        return np.where(v >= 600, 0.8, np.where(band, centre + width * OFFSETS[k], 0.99))
    return f


def _claim(ds, n: int) -> dict:
    return {v["claim"]: v for v in claim_verdicts(ds, 0.03)}[n]


def _band_condition(verdict: dict, band: str) -> dict:
    return next(c for c in verdict["conditions"] if c["text"].startswith(band))


def test_the_interval_is_the_student_t_interval_of_the_mean():
    """mean +- t_{0.975, n-1} s / sqrt(n); one sample: [x, x] and no interval said; none:
    NaN."""
    from scipy import stats

    x = np.array([1.0, 2.0, 3.5, 4.0, np.nan])
    iv = ens.interval(x)
    lo, hi = stats.t.interval(0.95, 3, loc=np.mean(x[:4]), scale=stats.sem(x[:4]))
    assert iv["n"] == 4 and iv["lo"] == pytest.approx(lo, rel=1e-12)
    assert iv["hi"] == pytest.approx(hi, rel=1e-12)
    one = ens.interval([0.97])
    assert (one["lo"], one["hi"], one["n"]) == (0.97, 0.97, 1) and "no interval" in one["method"]
    assert math.isnan(ens.interval([np.nan])["mean"])
    assert ens.compare(dict(lo=0.96, hi=0.99), 0.95, ">") == ("pass", 0.96)
    assert ens.compare(dict(lo=0.90, hi=0.94), 0.95, ">") == ("fail", 0.94)
    assert ens.compare(dict(lo=0.94, hi=0.96), 0.95, ">")[0] == "straddle"


def test_claim_4_holds_straddles_or_fails_with_the_interval():
    """500-600 km/h girder ratio across 8 seeds: centred at 0.97 +- 0.005 (interval well
    inside 5 % of 1): holds; centred at 0.955 +- 0.02 (mean inside, interval reaching past
    0.95): undetermined, the reason naming the interval; centred at 0.90 +- 0.005: does not
    hold. The same mean with all seeds equal (one-point spread) holds."""
    holds = _claim(_ensemble(amplify, girder(0.97, 0.005)), 4)
    assert holds["state"] == "holds" and holds["seeds"] == 8
    c = _band_condition(holds, "500-600")
    assert c["state"] == "pass" and c["interval"]["n"] == 8

    wide = _ensemble(amplify, girder(0.955, 0.02))
    iv = ens.interval(ens.band_samples(ens.paired_ratio(wide, "a_mid_max_departure"), 500, 600))
    assert iv["lo"] < 0.95 < iv["mean"] < iv["hi"]            # the synthetic case straddles
    v = _claim(wide, 4)
    assert v["state"] == "undetermined" and v["holds"] is None
    assert "straddles the threshold 0.05" in v["reason"] and "500-600" in v["reason"]
    assert _band_condition(v, "500-600")["state"] == "unknown"
    assert any(i["outcome"] == "straddle" for i in v["intervals"])

    assert _claim(_ensemble(amplify, girder(0.955, 0.0)), 4)["state"] == "holds"
    fails = _claim(_ensemble(amplify, girder(0.90, 0.005)), 4)
    assert fails["state"] == "does not hold" and "500-600" in fails["reason"]


def test_claim_3_band_ratio_interval_against_1():
    """a_v,max ratio in 300-400 km/h of 1.002 +- 0.01 per seed straddles 1: claim 3 is
    undetermined; 1.02 +- 0.01 holds; 0.98 +- 0.01 does not hold."""
    def av(centre):
        def f(v, k):
            band = (v >= 300) & (v < 400)
            return np.where(v > 600, 1.2, np.where(band, centre + 0.01 * OFFSETS[k], 1.01))
        return f

    states = {c: _claim(_ensemble(av(c), girder(0.97, 0.005)), 3)["state"]
              for c in (1.002, 1.02, 0.98)}
    assert states == {1.002: "undetermined", 1.02: "holds", 0.98: "does not hold"}


def test_a_failed_seed_is_left_out_of_the_statistics():
    """Seed 3 fails at 550 km/h aero on: the 500-600 km/h band uses the other 7 seeds (its
    mean is theirs), the verdict is decided on them (not left open for the failed run), and
    Figs. 6-7 count 7 seeds at that speed; claim 1 still counts the failure."""
    st = np.zeros((len(SPEEDS), 2, len(SEEDS)), int)
    i550 = int(np.flatnonzero(SPEEDS == 550.0)[0])
    st[i550, 0, 2] = 2
    ds = _ensemble(amplify, girder(0.97, 0.005), st)
    full = _ensemble(amplify, girder(0.97, 0.005))
    b = {r["band"]: r for r in band_ratios(ds, "a_mid_max_departure")}["500-600"]
    keep = [k for k in range(8) if k != 2]
    per_seed = ens.band_samples(ens.paired_ratio(full, "a_mid_max_departure"), 500, 600)
    assert b["seeds"] == 7 and b["seeds_total"] == 8
    assert b["mean_ratio"] == pytest.approx(per_seed[keep].mean(), rel=1e-14)
    assert b["mean_ratio"] != pytest.approx(per_seed.mean(), rel=1e-9)
    v = {x["claim"]: x for x in claim_verdicts(ds, 0.03)}
    assert v[4]["state"] == "holds" and _band_condition(v[4], "500-600")["interval"]["n"] == 7
    assert v[1]["state"] == "undetermined" and "seed 3" in v[1]["reason"]
    sp = ens.spread(ds["a_v_max"].sel(aero="on"))
    assert sp["n"][i550] == 7 and np.all(np.isfinite(sp["mean"]))
    assert sp["mean"][i550] == pytest.approx(
        np.mean(ds["a_v_max"].sel(aero="on").values[i550, keep]), rel=1e-14)


def test_one_seed_decides_on_the_single_sample_and_says_so():
    """With one seed the criterion is the single sample's (no interval can be formed):
    0.955 holds (it is within 5 % of 1), and the text says so."""
    ds = _ensemble(amplify, girder(0.955, 0.02)).isel(seed=[3])
    v = _claim(ds, 4)
    assert v["seeds"] == 1 and v["state"] == "holds"
    assert "no interval can be formed" in v["statistical_criterion"]
    c = _band_condition(v, "500-600")
    assert c["interval"]["lo"] == c["interval"]["hi"] == c["interval"]["mean"]


def test_the_verdict_computation_is_reproducible():
    """Twice on the same ensemble: the same JSON, digit for digit."""
    ds = _ensemble(amplify, girder(0.955, 0.02))
    a = json.dumps(claim_verdicts(ds, 0.03), sort_keys=True, default=str)
    b = json.dumps(claim_verdicts(ds.copy(deep=True), 0.03), sort_keys=True, default=str)
    assert a == b
    assert json.dumps(band_ratios(ds, "a_v_max")) == json.dumps(band_ratios(ds, "a_v_max"))


def test_seeds_out_of_range_is_one_line(tmp_path, capsys):
    """--seeds 0 and 1001: exit 2, one line naming --seeds and the range, nothing written."""
    for bad in ("0", "1001"):
        out = tmp_path / f"o{bad}"
        code = cli_main(["study", "paper", "--quick", "--seeds", bad, "--out", out])
        line = one_line_error(code, capsys.readouterr().err)
        assert "--seeds" in line and "1-1000" in line and bad in line
        assert not out.exists()


def _step_errors(doc: dict) -> dict:
    """verdicts.json's step errors as ``claim_verdicts`` takes them."""
    return {(e["quantity"], e["aero"]): e for e in doc["step_errors"]}


@pytest.mark.slow
def test_a_small_real_ensemble_study_is_reproducible(tmp_path):
    """Two spans, --quick, 2 seeds: the study into one folder, then its main sweep again from
    scratch into another (the tuned gains of the first, fresh runs, fresh model) and the
    verdicts computed again: the band ratios, their intervals and every verdict's intervals
    and state equal verdicts.json's to the last digit. (A second whole study would double
    the time: tuning, sensitivity and re-checks do not touch the ensemble statistics.)"""
    from maglev_ctrl.files import json_clean
    from maglev_ctrl.physics.parameters import load, loads
    from maglev_ctrl.studies.paper import paper_study
    from maglev_ctrl.studies.sweep import run_sweep

    res = paper_study(loads(SHORT), tmp_path / "a", quick=True, seeds=2, progress=False)
    assert res.seeds == [1, 2] and not res.failed
    doc = json.loads((tmp_path / "a" / "verdicts.json").read_text())
    assert doc["ensemble"]["n_seeds"] == 2 and all(v["seeds"] == 2 for v in doc["verdicts"])
    assert [len(x) for x in doc["ensemble"]["band_ratios"].values()] == [6, 6]
    report = (tmp_path / "a" / "report.md").read_text()
    assert "Statistical criterion" in report and "2 of 2 seeds" in report
    # the resource estimate counts the runs the study made (seeds included)
    from maglev_ctrl.solvers.budget import study_runs
    assert len(list((tmp_path / "a").rglob("runs/v*.json"))) == study_runs(True, 2)

    tuned = load(tmp_path / "a" / "tuned_params.toml")
    ds = run_sweep(tuned, np.arange(100.0, 700.01, 100.0), aero=("on", "off"), seeds=[1, 2],
                   out=tmp_path / "b", progress=False)
    first = xr.load_dataset(tmp_path / "a" / "sweep.nc", engine="scipy")
    for var in ("a_v_max", "a_mid_max_departure"):
        assert np.array_equal(ds[var].values, first[var].values)
        assert band_ratios(ds, var) == doc["ensemble"]["band_ratios"][var]
    again = claim_verdicts(ds, tuned.magnet.nominal_gap_m, failures=[],
                           step_errors=_step_errors(doc))
    for x, y in zip(again, doc["verdicts"], strict=True):
        assert x["state"] == y["state"], (x["claim"], x["reason"], y["reason"])
        assert json.loads(json.dumps(json_clean(x["intervals"]))) == y["intervals"]


# ---- Dask (last: a client leaves threads behind in this process) --------------------------------

@pytest.mark.slow
def test_the_ensemble_study_on_a_dask_cluster(tmp_path):
    """The whole study (two spans, --quick, 2 seeds) on a LocalCluster of two worker
    processes: every sweep of it (main, sensitivity, re-checks) ran on the cluster's
    workers, and the main sweep and the verdicts equal the local process pool's."""
    import os

    from distributed import LocalCluster

    from maglev_ctrl.physics.parameters import load, loads
    from maglev_ctrl.studies.paper import paper_study
    from maglev_ctrl.studies.sweep import run_sweep

    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None) as cluster:
        res = paper_study(loads(SHORT), tmp_path / "dask", quick=True, seeds=2, progress=False,
                          scheduler=cluster.scheduler_address)
    assert res.seeds == [1, 2] and not res.failed
    records = list((tmp_path / "dask").rglob("runs/v*.json"))
    workers = {json.loads(f.read_text())["worker"] for f in records}
    assert len(records) > 28 and os.getpid() not in {int(w.rsplit(":", 1)[1]) for w in workers}
    for summary in (tmp_path / "dask").rglob("summary.json"):
        if (summary.parent / "runs").is_dir():
            assert json.loads(summary.read_text())["executor"]["kind"] == "dask", summary

    tuned = load(tmp_path / "dask" / "tuned_params.toml")
    local = run_sweep(tuned, np.arange(100.0, 700.01, 100.0), aero=("on", "off"), seeds=[1, 2],
                      out=tmp_path / "local", workers=2, progress=False)
    remote = xr.load_dataset(tmp_path / "dask" / "sweep.nc", engine="scipy")
    for var in ("a_v_max", "a_mid_max_departure", "gap_min", "gap_max"):
        assert np.array_equal(local[var].values, remote[var].values), var
    doc = json.loads((tmp_path / "dask" / "verdicts.json").read_text())
    again = claim_verdicts(local, tuned.magnet.nominal_gap_m, failures=[],
                           step_errors=_step_errors(doc))
    assert [x["state"] for x in again] == [y["state"] for y in doc["verdicts"]]
