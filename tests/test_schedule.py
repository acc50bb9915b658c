"""The controller's gain schedule (controller.schedule_*, physics.model.run_inputs) and the
robust design scheduled on speed (design.robust_schedule, `maglev-ctrl design --schedule`):
validation, the band a run picks, runs identical to the scalar gains, the written parameter
file, and the end-to-end acceptance (docs/design.md, "Gain schedule")."""

import dataclasses
import json
import types

import pytest
from conftest import SHORT, cli_main, one_line_error, run_cli, write

import maglev_ctrl as mc
from maglev_ctrl.design.robust_design import COMPARISON_SPEEDS_KMH
from maglev_ctrl.design.robust_result import RobustDesign
from maglev_ctrl.design.robust_schedule import band_speeds, check_schedule
from maglev_ctrl.errors import MaglevError
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.physics.model import schedule_band, scheduled_gains

KEYS = ("kp", "ki", "gap_gain", "gap_rate_gain")
LOW = {"kp": 20.0, "ki": 900.0, "gap_gain": 4000.0, "gap_rate_gain": 240.0}
HIGH = {"kp": 7.0, "ki": 120.0, "gap_gain": 5300.0, "gap_rate_gain": 130.0}


def scheduled(params, switches, bands):
    """``params`` with the schedule ``switches`` (km/h) and one gain dict per band."""
    return params.replace(**{"controller.schedule_speeds_kmh": tuple(switches)},
                          **{f"controller.schedule_{k}": tuple(b[k] for b in bands)
                             for k in KEYS})


@pytest.mark.parametrize("toml, field", [
    ("schedule_speeds_kmh = [150]\nschedule_kp = [1.0]\nschedule_ki = [1, 2]\n"
     "schedule_gap_gain = [1, 2]\nschedule_gap_rate_gain = [1, 2]", "controller.schedule_kp"),
    ("schedule_kp = [1.0, 2.0]", "controller.schedule_kp"),
    ("schedule_speeds_kmh = [300, 150]\nschedule_kp = [1, 2, 3]\nschedule_ki = [1, 2, 3]\n"
     "schedule_gap_gain = [1, 2, 3]\nschedule_gap_rate_gain = [1, 2, 3]",
     "controller.schedule_speeds_kmh"),
    ("schedule_speeds_kmh = [0]", "controller.schedule_speeds_kmh"),
    ("schedule_speeds_kmh = [2500]", "controller.schedule_speeds_kmh"),
    ("schedule_speeds_kmh = 'fast'", "controller.schedule_speeds_kmh"),
    ("schedule_speeds_kmh = [150]\nschedule_kp = [1, 2]\nschedule_ki = [-1, 2]\n"
     "schedule_gap_gain = [1, 2]\nschedule_gap_rate_gain = [1, 2]", "controller.schedule_ki"),
])
def test_schedule_validation_is_one_line_naming_the_field(tmp_path, capsys, toml, field):
    path = write(tmp_path / "p.toml", "[controller]\n" + toml + "\n")
    code = cli_main(["params", "check", str(path)])
    line = one_line_error(code, capsys.readouterr().err)
    assert field in line, line


def test_params_show_prints_the_schedule_and_it_loads_back(tmp_path):
    p = scheduled(mc.paper(), (150.0,), (LOW, HIGH))
    path = prm.save(p, tmp_path / "s.toml")
    text = path.read_text()
    assert "schedule_speeds_kmh = [150.0]" in text and "schedule_gap_rate_gain = [240.0, 130.0]" in text
    assert "schedule_kp = []" in prm.dumps(mc.paper())
    assert prm.load(path).controller == p.controller


@pytest.mark.parametrize("v, band", [(0.0, 0), (100.0, 0), (149.999, 0), (150.0, 1),
                                     (150.001, 1), (700.0, 1)])
def test_run_inputs_picks_the_band_and_a_switch_speed_opens_the_upper_band(v, band):
    p = scheduled(mc.paper(), (150.0,), (LOW, HIGH))
    model = mc.Model(p)
    assert schedule_band(p.controller, v) == band
    ri = model.run_inputs(v)
    want = (LOW, HIGH)[band]
    assert {k: getattr(ri, k) for k in KEYS} == want
    assert ri.kd == p.controller.kd
    # explicit gains still override the band's
    assert model.run_inputs(v, gains={"gap_rate_gain": 1.0}).gap_rate_gain == 1.0
    assert model.run_inputs(v, gains={"gap_rate_gain": 1.0}).kp == want["kp"]


def test_three_bands_and_no_schedule():
    p = scheduled(mc.paper(), (100.0, 400.0), (LOW, HIGH, dict(HIGH, kp=3.0)))
    assert [scheduled_gains(p.controller, v)["kp"] for v in (50, 100, 399, 400, 900)] == [
        20.0, 7.0, 7.0, 3.0, 3.0]
    c = mc.paper().controller
    assert schedule_band(c, 300.0) is None
    assert scheduled_gains(c, 300.0) == {k: getattr(c, k) for k in KEYS}


def test_the_schedule_is_a_run_time_input_of_the_compiled_step():
    p = scheduled(mc.paper(), (150.0,), (LOW, HIGH))
    assert prm.structural_text(p) == prm.structural_text(mc.paper())


def _numbers(summary) -> dict:
    d = dataclasses.asdict(summary)
    d.pop("wall_time_s")
    return d


def test_a_band_equal_to_the_scalar_gains_runs_identically_to_no_schedule():
    """Two-span runs at 200 km/h: the schedule's band there holds the scalar gains (the other
    band and, in the second case, the scalars themselves something else); the summaries are
    the same numbers. And at 100 km/h the lower band runs as the same gains passed
    explicitly."""
    base = prm.loads(SHORT)
    ref = {k: getattr(base.controller, k) for k in KEYS}
    plain = mc.simulate(mc.Model(base), 200.0).summary
    sched = scheduled(base, (150.0,), (HIGH, ref))
    assert _numbers(mc.simulate(mc.Model(sched), 200.0).summary) == _numbers(plain)
    other = sched.replace(**{f"controller.{k}": 2 * v for k, v in HIGH.items()})
    assert _numbers(mc.simulate(mc.Model(other), 200.0).summary) == _numbers(plain)
    low = mc.simulate(mc.Model(sched), 100.0).summary
    explicit = mc.simulate(mc.Model(base), 100.0, gains=HIGH).summary
    assert _numbers(low) == _numbers(explicit)
    assert _numbers(low) != _numbers(mc.simulate(mc.Model(base), 100.0).summary)


def test_nonlinear_comparison_runs_a_controller_with_its_band_gains():
    """A design given as a Controller section runs at each speed with its band's gains: the
    same rows as those gains given explicitly."""
    from maglev_ctrl.design.robust_design import nonlinear_comparison

    base = prm.loads(SHORT)
    c = scheduled(base, (150.0,), (LOW, HIGH)).controller
    rows = nonlinear_comparison(base, {"sched": c, "low": LOW, "high": HIGH},
                                speeds_kmh=(100.0, 200.0), extra_modes=0)
    by = {(r["speed_kmh"], r["design"]): r for r in rows}

    def same(a, b):
        return {k: v for k, v in a.items() if k not in ("design", "wall_time_s")} == {
            k: v for k, v in b.items() if k not in ("design", "wall_time_s")}

    assert same(by[100.0, "sched"], by[100.0, "low"])
    assert same(by[200.0, "sched"], by[200.0, "high"])
    assert not same(by[100.0, "sched"], by[100.0, "high"])


def test_band_speeds_and_schedule_checks():
    env = (0.0, 300.0, 500.0, 700.0)
    assert band_speeds((150.0,), env, COMPARISON_SPEEDS_KMH) == [
        ([0.0, 20.0, 100.0, 150.0], [20.0, 100.0]),
        ([150.0, 300.0, 500.0, 700.0], [300.0, 500.0, 700.0])]
    assert band_speeds((300.0,), env, COMPARISON_SPEEDS_KMH)[1] == (
        [300.0, 500.0, 700.0], [300.0, 500.0, 700.0])
    assert [e for e, _ in band_speeds((150.0, 400.0), env, COMPARISON_SPEEDS_KMH)] == [
        [0.0, 20.0, 100.0, 150.0], [150.0, 300.0, 400.0], [400.0, 500.0, 700.0]]
    for bad in ((), (0.0,), (300.0, 150.0), (1.0, 2.0, 3.0, 4.0, 5.0), ("x",)):
        with pytest.raises(MaglevError, match="schedule_kmh"):
            check_schedule(bad)
    with pytest.raises(MaglevError, match="band 0 has no objective"):
        band_speeds((10.0,), env, COMPARISON_SPEEDS_KMH)


def test_cli_rejects_a_bad_schedule(capsys, tmp_path):
    out = str(tmp_path / "never")
    for text in ("abc", "0", "300,150", "10", "1,2,3,4,5"):
        code = cli_main(["design", "--schedule", text, "--out", out])
        assert "--schedule" in one_line_error(code, capsys.readouterr().err)
    assert not (tmp_path / "never").exists()


def test_designed_params_write_the_schedule(tmp_path):
    """``--write-params``: the switch speeds and each band's gains, the scalars the highest
    band's; loads back and runs pick the bands."""
    d = types.SimpleNamespace(params=mc.paper(), gains=HIGH, schedule_kmh=(150.0,),
                              bands=[types.SimpleNamespace(gains=LOW),
                                     types.SimpleNamespace(gains=HIGH)])
    p = prm.load(prm.save(RobustDesign.designed_params(d), tmp_path / "d.toml"))
    c = p.controller
    assert c.schedule_speeds_kmh == (150.0,) and c.schedule_gap_rate_gain == (240.0, 130.0)
    assert {k: getattr(c, k) for k in KEYS} == HIGH
    assert scheduled_gains(c, 20.0) == LOW and scheduled_gains(c, 700.0) == HIGH
    d.bands = []
    assert RobustDesign.designed_params(d).controller.schedule_speeds_kmh == ()


@pytest.mark.slow
def test_scheduled_design_meets_the_acceptance_at_every_speed(tmp_path):
    """`maglev-ctrl design --schedule 300` on the preset: every band meets its hard
    constraints, and at every comparison speed the scheduled gains' run completes without
    contact, saturated at most 1 % of the time, with an ISO rms at most Z-N's (issue 11's
    acceptance, from the design's own comparison rows); the written file runs the bands."""
    out, designed = tmp_path / "design", tmp_path / "designed.toml"
    proc = run_cli("design", "--schedule", "300", "--no-front", "--out", out,
                   "--write-params", designed, "--no-progress", timeout=1200)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "design.json").read_text())
    bands = data["schedule"]["bands"]
    assert data["schedule"]["switch_speeds_kmh"] == [300.0] and len(bands) == 2
    assert all(b["feasible"] for b in bands), [b["constraints"] for b in bands]
    assert bands[0]["envelope_speeds_kmh"] == [0.0, 20.0, 100.0, 300.0]
    assert bands[1]["envelope_speeds_kmh"] == [300.0, 500.0, 700.0]
    assert data["gains"] == bands[1]["gains"]
    cmp_ = data["comparison"]
    assert set(cmp_) == {"20", "100", "300", "500", "700"}
    for v, rows in cmp_.items():
        rb, zn = rows["robust"], rows["zn"]
        assert rb["completed"] and not rb["contact"], v
        assert rb["saturated_fraction"] <= 0.01, v
        if zn["completed"]:
            assert rb["iso2631_awz_rms_m_s2"] <= zn["iso2631_awz_rms_m_s2"], v
    assert "## Gain schedule" in (out / "design_report.md").read_text()
    c = mc.load_params(designed).controller
    assert scheduled_gains(c, 20.0) == pytest.approx(bands[0]["gains"])
    assert scheduled_gains(c, 700.0) == pytest.approx(bands[1]["gains"])


@pytest.mark.parametrize("argv", [
    ["tune", "--no-check", "--positions", "0"],
    ["margins", "--speeds", "0", "--no-verify"],
    ["study", "paper", "--quick", "--seeds", "1"],
])
def test_one_gain_set_analyses_refuse_a_schedule(tmp_path, capsys, argv):
    """The Z-N tuning (also the paper study's), the stability study analyse one gain set: a
    parameter file with a schedule is refused in one line naming the field (exit 2), not
    analysed with gains mixed between bands."""
    pfile = prm.save(scheduled(prm.loads(SHORT), (150.0,), (LOW, HIGH)), tmp_path / "s.toml")
    code = cli_main([*argv, "--params", pfile, "--no-progress", "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "controller.schedule_speeds_kmh" in line and "one gain set" in line
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
