"""The paper study's second design (``--gains FILE`` / ``--design robust``) beside the Z-N
design, and ``margins --gains FILE`` applying the whole [controller] section."""

import json

import numpy as np
import pytest
import xarray as xr
from conftest import SHORT, cli_main, one_line_error, open_nc, write

from maglev_ctrl.errors import MaglevError
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.render import fmt
from maglev_ctrl.studies import paper_designs as pdz
from maglev_ctrl.studies.paper_verdicts import claim_verdicts

#: a second design that differs from the Z-N one in every gain the robust design sets
GAINS = {"controller.kp": 60.0, "controller.ki": 9000.0, "controller.gap_gain": 2.0e4,
         "controller.gap_rate_gain": 1.5e3}


def _short(tmp_path):
    return write(tmp_path / "short.toml", SHORT)


def _gains_file(tmp_path, **extra):
    p = prm.load(_short(tmp_path)).replace(**GAINS, **extra)
    path = tmp_path / "gains.toml"
    prm.save(p, path)
    return path, p


# ---- refused before any work ----------------------------------------------------------------

def test_gains_and_design_robust_together_are_refused_in_one_line(tmp_path, capsys):
    """``study paper --gains FILE --design robust``: exit 2, one line naming both flags, no
    output folder written (the check comes before loading anything)."""
    out = tmp_path / "out"
    code = cli_main(["study", "paper", "--gains", tmp_path / "any.toml", "--design", "robust",
                     "--out", out, "--quick", "--no-progress"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "--gains" in line and "--design robust" in line
    assert not out.exists()


def test_study_api_refuses_bad_second_designs_before_writing(tmp_path):
    path, _ = _gains_file(tmp_path)
    params = prm.load(_short(tmp_path))
    for kw, arg in ((dict(gains=path, design="robust"), "gains"), (dict(design="h-inf"), "design"),
                    (dict(gains=3.0), "gains"), (dict(gains=tmp_path / "missing.toml"), None)):
        out = tmp_path / f"o_{arg}"
        from maglev_ctrl.studies.paper import paper_study

        with pytest.raises(MaglevError) as exc:
            paper_study(params, out, quick=True, seeds=1, progress=False, **kw)
        assert "\n" not in str(exc.value) and exc.value.exit_code == 2
        if arg:
            assert exc.value.argument == arg
        assert not out.exists()
    no_gap = params.replace(**{"controller.gap_gain": 0.0})
    with pytest.raises(MaglevError, match="gap_gain") as exc:
        pdz.second_design(None, "robust", no_gap)
    assert exc.value.argument == "design"


def test_second_design_takes_the_whole_controller_section(tmp_path):
    path, p = _gains_file(tmp_path, **{"controller.loop_delay_s": 0.003})
    tuned = prm.paper()
    second = pdz.second_design(path, "zn", tuned)
    got, info = pdz.design_params(second, tuned, tmp_path)
    assert got.controller == p.controller                 # every field, not Kp, Ki, Kd only
    assert got.guideway == tuned.guideway                 # the rest stays the study's
    assert info["gains"] == pdz.gains_of(p) and info["path"] == str(path)
    assert pdz.second_design(None, "zn") is None


def test_resource_estimate_counts_the_second_design():
    from maglev_ctrl.solvers import budget

    p = prm.paper()
    for quick in (True, False):
        one = budget.check_study(p, quick=quick, workers=2, seeds=3)
        two = budget.check_study(p, quick=quick, workers=2, seeds=3, designs=2)
        main, _, recheck = budget.STUDY_RUNS[quick]
        assert two.output - one.output == pytest.approx(
            2 * (3 * main + 2 * recheck) * budget.RECORD_BYTES * 1.5)
        assert two.memory == one.memory and "2 designs" in two.what


# ---- the side-by-side numbers ---------------------------------------------------------------

def _synthetic(scale: float, seed_nan: bool = False) -> xr.Dataset:
    rng = np.random.default_rng(7)
    speeds = np.arange(100.0, 701.0, 100.0)
    shape = (len(speeds), 2, 3)
    data = {}
    for name, base in (("a_v_max", 0.2), ("a_mid_max_departure", 1.0), ("gap_min", 0.025),
                       ("gap_max", 0.034), ("iso2631_awz_rms_m_s2", 0.05),
                       ("voltage_peak_V", 300.0)):
        v = base * scale * (1 + speeds[:, None, None] / 700) * (1 + 0.05 * rng.random(shape))
        if seed_nan and name != "gap_min":
            v[2, 1, 0] = np.nan                   # a failed run: left out of the mean
        data[name] = (("speed_kmh", "aero", "seed"), v)
    st = np.zeros(shape, int)
    if seed_nan:
        st[2, 1, 0] = 1
    data["status"] = (("speed_kmh", "aero", "seed"), st,
                      dict(flag_values=[0, 1], flag_meanings="ok ContactError"))
    return xr.Dataset(data, coords=dict(speed_kmh=speeds, aero=["on", "off"], seed=[1, 2, 3]))


def test_side_by_side_numbers_are_the_datasets():
    """The table's numbers are the ensemble means of each design's dataset at 100, 300, 500,
    700 km/h (a failed run left out), and the report prints them."""
    zn, rb = _synthetic(1.0), _synthetic(1.3, seed_nan=True)
    vz, vr = (claim_verdicts(d, 0.03) for d in (zn, rb))
    g = pdz.gains_of(prm.paper())
    sbs = pdz.side_by_side(dict(ds=zn, verdicts=vz, gains=g), dict(ds=rb, verdicts=vr, gains=g))
    for key, ds in (("zn", zn), ("robust", rb)):
        rows = sbs[key]["responses"]
        assert [(r["speed_kmh"], r["aero"]) for r in rows] == [
            (v, a) for v in (100.0, 300.0, 500.0, 700.0) for a in ("off", "on")]
        for r in rows:
            for var in ("a_v_max", "a_mid_max_departure", "gap_min", "gap_max",
                        "iso2631_awz_rms_m_s2", "voltage_peak_V"):
                vals = ds[var].sel(speed_kmh=r["speed_kmh"], aero=r["aero"]).values
                assert r[var] == pytest.approx(float(np.nanmean(vals)), rel=1e-12)
    failed = next(r for r in sbs["robust"]["responses"]
                  if r["speed_kmh"] == 300 and r["aero"] == "off")
    assert failed["a_v_max"] == pytest.approx(np.mean(rb.a_v_max.values[2, 1, 1:]), rel=1e-12)
    entry = dict(label="a test design", rechecks=[], failures=[], step_flag={})
    text = "\n".join(pdz.side_by_side_markdown(sbs, entry, seeds=[1, 2, 3], step_speeds=[700.0],
                                               figure="fig_designs.png"))
    assert "## Both designs side by side" in text
    for key, name in (("zn", "Z-N"), ("robust", "second")):
        for r in sbs[key]["responses"]:
            row = (f"| {r['speed_kmh']:g} | {r['aero']} | {name} | {fmt(r['a_v_max'], '.4g')} | "
                   f"{fmt(r['a_mid_max_departure'], '.4g')} | {fmt(r['gap_min'], '.4g', 1e3)} | "
                   f"{fmt(r['gap_max'], '.4g', 1e3)} | {fmt(r['iso2631_awz_rms_m_s2'], '.4g')} | "
                   f"{fmt(r['voltage_peak_V'], '.4g')} |")
            assert row in text, row
        for b in sbs[key]["band_ratios"]["a_v_max"]:
            assert f"{b['mean_ratio']:.4f} [{b['ci_lo']:.4f}, {b['ci_hi']:.4f}]" in text


# ---- margins --gains ------------------------------------------------------------------------

def test_stability_study_with_a_parameter_file_uses_its_gap_gains(tmp_path):
    """A Parameters as ``gains`` gives the margins of the parameters that carry its
    controller (g_h, g_d included), not those of its Kp, Ki, Kd alone."""
    from maglev_ctrl.studies.stability import run_study

    path, p = _gains_file(tmp_path)
    short = prm.load(_short(tmp_path))
    kw = dict(verify=False, girder_positions=0, progress=False)
    a = run_study(short, [0.0, 300.0], prm.load(path), **kw)
    b = run_study(p, [0.0, 300.0], **kw)
    old = run_study(short, [0.0, 300.0], dict(kp=p.controller.kp, ki=p.controller.ki,
                                              kd=p.controller.kd), **kw)
    assert a.gains == b.gains and a.gains["gap_gain"] == 2.0e4
    for k in ("gm_lower", "pm_deg", "delay_margin_s"):
        np.testing.assert_array_equal(a.margins[k].values, b.margins[k].values)
        assert not np.allclose(a.margins[k].values, old.margins[k].values)


@pytest.mark.slow
def test_margins_command_applies_the_whole_controller_section(tmp_path, capsys):
    """``margins --gains FILE`` equals ``margins --params FILE`` (whose controller is the
    file's) and prints g_h and g_d."""
    path, _ = _gains_file(tmp_path)
    short = _short(tmp_path)
    base = ["margins", "--speeds", "0:300:300", "--no-verify", "--no-progress"]
    assert cli_main(base + ["--params", short, "--gains", path, "--out", tmp_path / "a"]) == 0
    printed = capsys.readouterr().out
    assert "g_h = 20000 A/m per m, g_d = 1500 A s/m per m" in printed and str(path) in printed
    assert cli_main(base + ["--params", path, "--out", tmp_path / "b"]) == 0
    a, b = (open_nc(tmp_path / x / "margins.nc") for x in "ab")
    assert a.attrs["gap_gain"] == 2.0e4 and a.attrs["gap_rate_gain"] == 1.5e3
    for k in ("gm_lower", "gm_upper", "pm_deg", "delay_margin_s"):
        np.testing.assert_array_equal(a[k].values, b[k].values)


# ---- the study with a second design, end to end ---------------------------------------------

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from maglev_ctrl.studies.paper import paper_study

    tmp = tmp_path_factory.mktemp("designs")
    path, p = _gains_file(tmp)
    res = paper_study(prm.load(tmp / "short.toml"), tmp / "out", quick=True, seeds=2,
                      progress=False, gains=path)
    return res, p


@pytest.mark.slow
def test_second_design_runs_with_the_files_gains(study):
    res, p = study
    out = res.out
    used = prm.load(out / "robust" / "sweep_runs" / "params.toml")
    assert used.controller == p.controller
    zn = prm.load(out / "sweep_runs" / "params.toml")
    assert zn.controller.gap_gain != p.controller.gap_gain         # the Z-N design's own
    for f in ("robust/sweep.nc", "robust/fig6_av_max.png", "robust/fig7_a_mid_max.png",
              "robust/verdicts.json", "fig_designs.png", "sweep.nc", "fig6_av_max.png"):
        assert (out / f).is_file(), f
    d = json.loads((out / "verdicts.json").read_text())
    assert set(d["designs"]) == {"zn", "robust"}
    assert d["designs"]["robust"]["gains"] == pdz.gains_of(p)
    assert d["designs"]["zn"]["verdicts"] == d["verdicts"]      # the Z-N outputs stay
    sub = json.loads((out / "robust" / "verdicts.json").read_text())
    assert [v["state"] for v in sub["verdicts"]] == [v["state"] for v in
                                                    d["designs"]["robust"]["verdicts"]]
    assert sub["step_size"] and {r["speed_kmh"] for r in sub["step_size"]} == {700.0}


@pytest.mark.slow
def test_the_reports_table_is_the_two_sweeps(study):
    res, _ = study
    out = res.out
    d = json.loads((out / "verdicts.json").read_text())["designs"]
    text = (out / "report.md").read_text()
    assert "## Both designs side by side" in text and "fig_designs.png" in text
    for key, folder, name in (("zn", out, "Z-N"), ("robust", out / "robust", "second")):
        ds = open_nc(folder / "sweep.nc")
        for r in d[key]["responses"]:
            for var in ("a_v_max", "a_mid_max_departure", "gap_min", "voltage_peak_V"):
                want = float(ds[var].sel(speed_kmh=r["speed_kmh"], aero=r["aero"]).mean("seed"))
                assert r[var] == pytest.approx(want, rel=1e-12)
            assert (f"| {r['speed_kmh']:g} | {r['aero']} | {name} | {fmt(r['a_v_max'], '.4g')} | "
                    f"{fmt(r['a_mid_max_departure'], '.4g')} |") in text
