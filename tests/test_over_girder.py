"""The tuned loop over a girder: frozen positions, the vehicle-coupled modes, the verdict
rules, and the self-excited vibration a fourth girder mode brings (physics-notes s.7)."""

import math

import numpy as np
import pytest

from maglev_ctrl.design.linearise import _mode_shapes_at, linearize
from maglev_ctrl.design.loop import Loop, closed_loop_eigenvalues
from maglev_ctrl.design.modes import closed_loop_modes
from maglev_ctrl.design.over_girder import girder_modes, over_girder
from maglev_ctrl.design.tuning import tune
from maglev_ctrl.design.verdict import margin_shortfalls
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import Verdict, paper
from maglev_ctrl.solvers.simulate import simulate

GAINS = dict(kp=56.25, ki=8165.0, kd=0.0)      # the preset's Z-N gains


def _model(modes=3, **over):
    return Model(paper().replace(**{"guideway.modes_per_span": modes, **over}))


def test_positions_put_the_magnets_on_the_right_spans():
    """At x/L the magnets sit at x/L L + d_k; the mode shapes are sin(n pi xi / L) on the span
    each magnet is on, zero on the other; midspan is x/L = 0.5."""
    m = _model()
    nm, L = m.layout.n_modes, m.params.guideway.span_length_m
    for s in (0.0, 0.1, 0.5, 0.9, 1.0):
        Phi, _ = _mode_shapes_at(m, s)
        x = s * L + m.offsets
        first = math.floor(x.min() / L + 1e-12)
        for k in range(m.layout.n_magnets):
            w = int(math.floor(x[k] / L + 1e-12)) - first
            xi = x[k] - (first + w) * L
            expect = np.sin(np.arange(1, nm + 1) * math.pi * xi / L)
            np.testing.assert_allclose(Phi[k, w * nm:(w + 1) * nm], expect, atol=1e-14)
            other = 1 - w
            np.testing.assert_array_equal(Phi[k, other * nm:(other + 1) * nm], 0.0)
    np.testing.assert_array_equal(_mode_shapes_at(m, 0.5)[0], _mode_shapes_at(m, "midspan")[0])


def test_uncoupled_girder_decay_does_not_mask_the_coupled_modes():
    """Over midspan one window span carries no magnet: its modes decay at exactly -c/(2m)
    and are flagged uncoupled; the coupled maximum is another (more negative) number."""
    m = _model()
    pl = linearize(m, 0.0, 0.5)
    modes = closed_loop_modes(pl, GAINS, 1e-3)
    g = m.params.guideway
    decay = -g.damping_Ns_m2 / (2 * g.mass_per_length_kg_m)
    unc = modes.eigenvalues[modes.uncoupled]
    assert len(unc) == 2 * m.layout.n_modes
    np.testing.assert_allclose(unc.real, decay, rtol=1e-9)
    all_max = closed_loop_eigenvalues(pl, Loop(), GAINS["kp"], GAINS["ki"]).real.max()
    assert all_max == pytest.approx(decay, rel=1e-9)          # what the old check reported
    assert modes.coupled_max_real < decay - 0.5


def test_fourth_mode_destabilises_every_position():
    """Three modes: stable at every position; four: a mode at ~104 Hz (girder mode 4, damping
    ratio 0.31 %) grows at every position (the audit: +1.7 ... +5.3 1/s, max at midspan)."""
    three = over_girder(_model(3), GAINS, speeds_kmh=(0.0,), positions=9)
    four = over_girder(_model(4), GAINS, speeds_kmh=(0.0,), positions=9)
    assert all(p.stable for p in three)
    assert not any(p.stable for p in four)
    worst = max(four, key=lambda p: p.max_real_eig)
    assert worst.position == pytest.approx(0.5)
    assert 5.0 < worst.max_real_eig < 5.7
    assert worst.girder_mode == 4 and worst.mode.frequency_hz == pytest.approx(103.8, abs=0.5)
    n, f4, z4 = girder_modes(_model(4))[3]
    assert (n, round(f4, 1)) == (4, 103.7) and z4 == pytest.approx(0.0031, abs=1e-4)
    ends = [p.max_real_eig for p in four if p.position in (0.0, 1.0)]
    assert min(ends) > 1.5


@pytest.mark.slow
def test_sheet_fails_with_four_modes_and_names_mode_4():
    """The tuning sheet with 4 modes per span: FAILED, naming the ~104 Hz girder mode 4 and a
    fix; the modal-convergence table records that the fifth mode changes nothing."""
    t = tune(paper().replace(**{"guideway.modes_per_span": 4}), check_speed_kmh=None,
             with_paper=False, positions=5, girder_speeds_kmh=(0.0,))
    assert t.verdict == "failed"
    text = " ".join(t.verdict_reasons)
    assert "girder mode 4" in text and "103." in text and "damping" in text
    assert any(r.startswith("with 4 girder modes per span the loop is unstable over the girder")
               for r in t.verdict_reasons)
    assert "unstable at 0 km/h, midspan" in text     # the other operating points agree
    rows = t.modal_convergence()
    assert [r["modes_per_span"] for r in rows] == [4, 5]
    assert rows[0]["unstable"] == rows[0]["points"] == 5 and not rows[1]["stability_changed"]
    d = t.to_json()
    assert d["verdict"] == "failed" and len(d["over_girder"]) == 10
    keys = {"position", "speed_kmh", "modes_per_span", "max_real_eig", "gm_lower", "gm_upper",
            "pm_deg", "delay_margin_s", "ms"}
    assert keys <= set(d["over_girder"][0])


def test_margin_shortfalls_name_the_worst_point():
    """A threshold missed at two points is reported once, at the worse one, with the count."""
    rows = [("a", dict(ms=2.5, pm_deg=40, gm_upper=3, gm_lower=0.2, delay_margin_s=2e-3)),
            ("b", dict(ms=4.0, pm_deg=40, gm_upper=3, gm_lower=0.2, delay_margin_s=2e-3)),
            ("c", dict(ms=1.5, pm_deg=40, gm_upper=3, gm_lower=0.2, delay_margin_s=2e-3))]
    out = margin_shortfalls(rows, Verdict(), 2e-3)
    assert out == ["Ms 4 > 2 at b (2 of 3 points miss it)"]
    assert margin_shortfalls(rows[2:], Verdict(), 2e-3) == []


@pytest.mark.slow
def test_crawling_over_girders_with_four_modes_makes_contact():
    """The nonlinear model agrees with the frozen-position analysis: with 4 modes per span a
    20 km/h crawl over the girders ends in magnet-rail contact (the audit: at 10.6 s)."""
    P = paper().replace(**{"guideway.modes_per_span": 4, "guideway.n_spans": 3,
                           "irregularity.enabled": False})
    run = simulate(Model(P), 20.0, aero=False)
    assert run.summary.status == "ContactError"
    assert 5.0 < run.summary.steps * 1e-3 < 20.0
    ok = simulate(Model(P.replace(**{"guideway.modes_per_span": 3})), 20.0, aero=False)
    assert ok.summary.status == "ok"


@pytest.mark.slow
def test_two_percent_modal_damping_removes_the_flutter():
    """The same loop and 4 modes per span with 2 % modal damping on every mode: stable at
    every position (and with the fifth mode), the sheet no longer fails on the girder, and
    the 20 km/h crawl completes (physics-notes s.7: max Re -0.81 1/s, the mode-1 decay)."""
    P = paper().replace(**{"guideway.modes_per_span": 4, "guideway.damping_model": "modal",
                           "guideway.modal_damping_ratio": (0.02,)})
    model = Model(P)
    pts = over_girder(model, GAINS, speeds_kmh=(0.0,), positions=9)
    assert all(p.stable for p in pts) and max(p.max_real_eig for p in pts) < -0.5
    # over midspan the least damped of all modes is the free span's mode 1: -zeta w1
    ev = closed_loop_eigenvalues(linearize(model, 0.0, 0.5), Loop(), GAINS["kp"], GAINS["ki"])
    assert ev.real.max() == pytest.approx(-0.02 * model.omega_modes[0], rel=1e-6)
    t = tune(P, check_speed_kmh=None, with_paper=False, positions=5, girder_speeds_kmh=(0.0,))
    assert t.verdict != "failed", t.verdict_reasons
    assert not any("unstable" in r for r in t.verdict_reasons)
    run = simulate(Model(P.replace(**{"guideway.n_spans": 3, "irregularity.enabled": False})),
                   20.0, aero=False)
    assert run.summary.status == "ok"
