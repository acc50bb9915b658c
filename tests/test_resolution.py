"""The step a run's figures need (:func:`step_advice`), and that a coarser one is said.

The rule (module docstring of ``solvers/resolution.py``; docs/model.md, "Time step"):
Newmark's relative period error ``(w dt)^2 / 12`` of the highest girder mode at most 0.2 % (the
girder a_max error measured up to 26 times it near resonance), of the car body's fastest
forcing at most 20 %. Checked here: the formula from the parameters, its calibration
against measured step errors (the rule accepts only steps within 5 % and flags the ones
beyond), and the warning in the summary and on stderr.
"""

import json
import math

import pytest
from conftest import SHORT, cli_main, write

from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers.resolution import (
    ACCURACY,
    BODY_PERIOD_ERROR,
    GIRDER_PERIOD_ERROR,
    step_advice,
)
from maglev_ctrl.solvers.simulate import simulate


def plain():
    """The paper preset with the paper's plain Newmark (no girder pre-warping)."""
    return paper().replace(**{"simulation.girder_period_match": False})


def matched():
    return paper().replace(**{"simulation.girder_period_match": True})


def _omega(params, n: int) -> float:
    """Mode n of a simply supported span, rad/s: (n pi / L)^2 sqrt(EI / m)."""
    g = params.guideway
    return (n * math.pi / g.span_length_m) ** 2 * math.sqrt(
        g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)


@pytest.mark.parametrize("modes", [3, 5])
def test_the_girder_rule_from_the_highest_mode(modes):
    """dt_max = sqrt(12 x 0.2 %) / w_n of the highest mode: 0.42 ms for the preset's three
    modes (58.3 Hz), which flags the paper's 1 ms and 0.5 ms; (3/5)^2 of it with five."""
    params = plain().replace(**{"guideway.modes_per_span": modes})
    advice = step_advice(Model(params), 300.0)
    w = _omega(params, modes)
    assert advice.dt_max_s == pytest.approx(math.sqrt(12 * GIRDER_PERIOD_ERROR) / w, rel=1e-12)
    assert f"mode {modes}" in advice.reason and f"{w / 2 / math.pi:.3g} Hz" in advice.reason
    if modes == 3:
        assert 0.42e-3 < advice.dt_max_s < 0.43e-3
        assert advice.warning(1e-3) and advice.warning(5e-4) and advice.warning(2.5e-4) is None


def test_the_car_body_rule_on_a_rigid_guideway():
    """No girder modes: the car body's fastest forcing (the shortest rail wavelength at
    50 km/h, 13.9 Hz) sets it; nothing to resolve at standstill or on a smooth rigid rail."""
    params = paper().replace(**{"guideway.model": "rigid"})
    model = Model(params)
    f = 50 / 3.6 / params.irregularity.wavelength_min_m
    advice = step_advice(model, 50.0)
    assert advice.dt_max_s == pytest.approx(math.sqrt(12 * BODY_PERIOD_ERROR) / (2 * math.pi * f))
    assert "car body" in advice.reason and "wavelength" in advice.reason
    assert math.isinf(step_advice(model, 0.0).dt_max_s)
    smooth = Model(params.replace(**{"irregularity.enabled": False}))
    assert math.isinf(step_advice(smooth, 300.0).dt_max_s)
    assert step_advice(model, 0.0).warning(1.0) is None


def test_idas_only_samples_the_peaks():
    """IDAS: the output interval only samples; 1 - cos(w dt / 2) <= 5 % for the highest
    mode ((w dt)^2 / 8 to leading order)."""
    model = Model(paper())
    advice = step_advice(model, 700.0, integrator="idas")
    w = _omega(paper(), 3)
    assert advice.dt_max_s == pytest.approx(2 * math.acos(1 - ACCURACY) / w, rel=1e-12)
    assert advice.dt_max_s == pytest.approx(math.sqrt(8 * ACCURACY) / w, rel=0.01)
    assert advice.warning(1e-3) is None and advice.warning(2e-3)


def _errors(params, speed, dts, fine=6.25e-5):
    model = Model(params)
    ref = simulate(model, speed, dt=fine).raise_if_failed().summary
    out = {}
    for dt in dts:
        s = simulate(model, speed, dt=dt).raise_if_failed().summary
        out[dt] = (abs(s.a_mid_max_departure / ref.a_mid_max_departure - 1),
                   abs(s.a_v_max / ref.a_v_max - 1))
    return model, out


def test_the_rule_is_calibrated_on_two_spans_at_700_kmh():
    """Measured against dt = 0.0625 ms: 1 ms misses the girder a_max by more than 5 % and
    is flagged; at dt_max both figures are within 5 %."""
    params = plain().replace(**{"guideway.n_spans": 2})
    dt_max = step_advice(Model(params), 700.0).dt_max_s
    _, err = _errors(params, 700.0, [1e-3, dt_max])
    assert err[1e-3][0] > ACCURACY
    assert max(err[dt_max]) <= ACCURACY


def test_the_rule_matches_the_measured_step_errors_of_the_paper_preset():
    """The paper preset at 300 km/h (near the resonance 2 v/d = f3), dt 1 / 0.5 / 0.25 /
    0.125 ms against 0.0625 ms: every step with a girder a_max error above 5 % is flagged
    (1 ms: ~30 %, 0.5 ms: ~6 %), every accepted one is within it; a_v,max is within 1 %."""
    dts = [1e-3, 5e-4, 2.5e-4, 1.25e-4]
    model, err = _errors(plain(), 300.0, dts)
    advice = step_advice(model, 300.0)
    assert err[1e-3][0] > 0.2 and err[5e-4][0] > ACCURACY
    for dt in dts:
        assert (advice.warning(dt) is not None) == (err[dt][0] > ACCURACY), (dt, err[dt])
        assert err[dt][1] < 0.01


def test_a_coarse_step_is_said_in_the_summary_and_on_stderr(tmp_path, capsys):
    """--dt 0.05 (the girder's mode 3 is not resolved at all): exit 0, but one warning line
    on stderr naming the step and what it cannot resolve, and ``warnings`` in summary.json;
    a fine step has none."""
    pfile = write(tmp_path / "p.toml", SHORT)
    assert cli_main(["simulate", "--params", pfile, "--dt", 0.05, "--out", tmp_path / "o"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("maglev-ctrl: warning: dt = 0.05 s is above")
    assert "girder midspan a_max" in err[0]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["warnings"] == [err[0].removeprefix("maglev-ctrl: warning: ")]
    fine = simulate(Model(plain().replace(**{"guideway.n_spans": 2})), 300.0, dt=4e-4)
    assert fine.summary.warnings == []


def test_the_matched_rule_is_the_peak_sampling():
    """Girder modes pre-warped: no period error is left, the girder bound is the sampling
    of its peak, 2 acos(1 - accuracy) / w (1.73 ms at 5 %, 0.77 ms at 1 %); at 1 % the car
    body binds at 700 km/h (0.57 ms) and the study's step is 0.5 ms (plain: 0.1 ms)."""
    from maglev_ctrl.studies.paper_checks import converged_step

    model = Model(matched())
    w = _omega(paper(), 3)
    g = step_advice(model, 100.0)
    assert g.dt_max_s == pytest.approx(2 * math.acos(1 - ACCURACY) / w, rel=1e-12)
    assert "sampling the girder" in g.reason and g.warning(1e-3) is None
    assert step_advice(model, 300.0, accuracy=0.01).dt_max_s == pytest.approx(
        2 * math.acos(0.99) / w, rel=1e-12)
    body = step_advice(model, 700.0, accuracy=0.01)
    f = 700 / 3.6 / paper().irregularity.wavelength_min_m
    assert body.dt_max_s == pytest.approx(math.sqrt(12 * 4 * 0.01) / (2 * math.pi * f), rel=1e-12)
    assert "car body" in body.reason
    assert converged_step(matched())[0] == 5e-4
    assert converged_step(plain())[0] == 1e-4


@pytest.mark.slow
def test_the_study_step_is_within_1_percent_of_idas():
    """Issue 12 acceptance: at the paper study's default step (pre-warped girder modes) the
    car-body a_v,max and the departure girder's a_max at 300, 500 and 700 km/h (12 spans,
    aero on, irregularity) are within 1 % of IDAS (rtol 1e-8, output every 0.25 ms: its
    own peak sampling 0.1 %); the plain step at 1 ms is not (30 % at 300 km/h)."""
    from maglev_ctrl.studies.paper_checks import converged_step

    dt = converged_step(matched())[0]
    for v in (300.0, 500.0, 700.0):
        ref = simulate(Model(paper()), v, aero=True, dt=2.5e-4, integrator="idas",
                       reference_tol=1e-8).raise_if_failed().summary
        run = simulate(Model(matched()), v, aero=True, dt=dt).raise_if_failed().summary
        for key in ("a_v_max", "a_mid_max_departure"):
            err = abs(getattr(run, key) / getattr(ref, key) - 1)
            assert err <= 0.01, (v, key, err)
        if v == 300.0:
            coarse = simulate(Model(plain()), v, aero=True, dt=1e-3).summary
            assert coarse.a_mid_max_departure / ref.a_mid_max_departure - 1 > 0.2
