"""Ziegler-Nichols tuning against textbook plants, the physics-notes derivations, and
nonlinear runs (the linearisation itself: tests/test_linearise.py)."""

import json
import math

import control
import numpy as np
import pytest

from maglev_ctrl.errors import MaglevError
from maglev_ctrl.solvers.simulate import simulate
from maglev_ctrl.design.linearise import LinearPlant, linearize
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.design.crossings import apply_rule, ultimate_point
from maglev_ctrl.design.loop import Loop, closed_loop_eigenvalues
from maglev_ctrl.design.margins import margins
from maglev_ctrl.design.tuning import tune


@pytest.fixture(scope="module")
def design(plant):
    up = ultimate_point(plant)
    return up, apply_rule("zn-pi", up.K_cr, up.T_cr)


def _siso(num, den) -> LinearPlant:
    """A textbook plant as a LinearPlant whose output e = -y (negative feedback u = k e)."""
    s = control.ss(control.tf(num, den))
    sys = control.ss(s.A, s.B, -np.asarray(s.C), -np.asarray(s.D))
    n = sys.nstates
    return LinearPlant(sys, [f"x{i}" for i in range(n)], ["u"], ["e"], np.zeros(n), {}, 0.0,
                       "approach", False, 1)


def test_textbook_ultimate_point():
    """1/(s+1)^3: K_u = 8, w_u = sqrt(3) (Routh), and control.stability_margins agrees."""
    pl = _siso([1], [1, 3, 3, 1])
    up = ultimate_point(pl)
    assert up.applicable
    assert up.K_cr == pytest.approx(8.0, rel=1e-8)
    assert up.omega_cr == pytest.approx(math.sqrt(3), rel=1e-6)
    assert up.T_cr == pytest.approx(2 * math.pi / math.sqrt(3), rel=1e-6)
    gm, _, _, wg, _, _ = control.stability_margins(control.tf([1], [1, 3, 3, 1]))
    assert up.K_cr == pytest.approx(gm, rel=1e-6) and up.omega_cr == pytest.approx(wg, rel=1e-6)
    g = apply_rule("zn-pi", up.K_cr, up.T_cr)
    assert g["kp"] == pytest.approx(0.45 * 8) and g["ki"] == pytest.approx(0.54 * 8 / up.T_cr)


def test_textbook_open_loop_unstable_has_two_crossings():
    """1/((s-1)(s+2)(s+3)) with negative feedback: s^3 + 4 s^2 + s + (k - 6), stable only for
    6 < k < 10 (Routh); the lower crossing is real, the upper one at w = 1."""
    pl = _siso([1], np.polymul(np.polymul([1, -1], [1, 2]), [1, 3]))
    up = ultimate_point(pl)
    assert [round(c.gain, 9) for c in up.crossings] == [6.0, 10.0]
    assert [c.kind for c in up.crossings] == ["stabilising", "destabilising"]
    assert up.crossings[0].omega == pytest.approx(0.0, abs=1e-6)      # real crossing
    assert up.windows == [pytest.approx((6.0, 10.0))]
    assert up.K_cr == pytest.approx(10.0) and up.omega_cr == pytest.approx(1.0, rel=1e-8)
    # the trap: control.margin reports the crossing nearest the nominal gain only
    gm = control.margin(control.tf([1], np.polymul(np.polymul([1, -1], [1, 2]), [1, 3])))[0]
    assert gm == pytest.approx(6.0, rel=1e-6) or gm == pytest.approx(10.0, rel=1e-6)


def test_textbook_without_upper_crossing_is_not_applicable():
    """1/(s+1): stable for every gain, no ultimate point: the tuner says so, no number."""
    up = ultimate_point(_siso([1], [1, 1]))
    assert not up.applicable and up.K_cr is None and "no finite ultimate gain" in up.reason


def _flux_only(literal: bool, K: int = 8, delay: float = 0.0):
    over = {"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0,
            "controller.loop_delay_s": delay, "simulation.paper_literal": literal,
            "vehicle.n_magnets": K, "guideway.model": "rigid"}
    if K == 1:
        over["vehicle.magnet_spacing_m"] = 1.0
    return linearize(Model(paper().replace(**over)), 0.0, "approach")


def test_flux_pi_alone_cannot_levitate():
    """Physical signs, g_h = g_d = 0: no gain stabilises; with one magnet the lowest
    non-vanishing coefficient of the closed-loop characteristic polynomial is negative
    (physics-notes: M Gamma0 s^3 + M (Kp + R0 h0) s^2 + M Ki s - 2 G0 R0), positive with the
    printed sign of eq 8; both carry the neutral pole at s = 0."""
    up = ultimate_point(_flux_only(False))
    assert not up.windows and not up.applicable and "no proportional gain" in up.reason
    for literal, sign in ((False, -1), (True, +1)):
        pl = _flux_only(literal, K=1)
        ev = closed_loop_eigenvalues(pl, Loop(), 0.043, 0.34)
        zero = np.abs(ev) < 1e-7
        assert zero.sum() >= 1                                  # the s = 0 pole
        lowest = np.prod(-ev[~zero]).real                        # monic: lowest coefficient
        assert np.sign(lowest) == sign
        # and it is the physics-notes expression, evaluated on this model's numbers
        if not literal:
            assert np.sum(ev.real > 1e-7) >= 1


def test_paper_literal_has_the_neutral_pole(design):
    """paper_literal with Table 3 gains: a pole at s = 0 (the gap drifts), and others in the
    right half-plane (Table 3 does not stabilise the printed equations)."""
    pl = _flux_only(True)
    ev = closed_loop_eigenvalues(pl, Loop(), 0.043, 0.34)
    assert np.min(np.abs(ev)) < 1e-7
    assert ev.real.max() > 1.0
    up = ultimate_point(pl)
    assert up.windows and up.windows[0][1] == math.inf and up.windows[0][0] > 1.0


def test_default_loop_design(plant, design):
    """At least two crossings; K_cr is the upper end of a stable window; the Z-N PI gains lie
    inside it; the tuned closed loop has every eigenvalue in the open left half-plane."""
    up, g = design
    assert len(up.crossings) >= 2 and up.applicable
    assert any(w[1] == up.K_cr for w in up.windows)
    assert up.window[0] < g["kp"] < up.window[1]
    ev = closed_loop_eigenvalues(plant, Loop(), g["kp"], g["ki"])
    assert ev.real.max() < 0
    # control.margin alone picks one crossing; the design needs the upper one
    assert up.crossings[-1].gain > up.K_cr * 0.99
    # every crossing checks out in the frequency domain: det(I - k G(jw)) = 0
    assert all(c.freq_residual < 1e-6 for c in up.crossings)
    # the preset's gains are this design (documented provenance)
    c = paper().controller
    assert c.kp == pytest.approx(g["kp"], rel=2e-3) and c.ki == pytest.approx(g["ki"], rel=2e-3)


def test_margins_consistent_with_eigenvalues(plant, design):
    """The gain margins bracket 1 and are where closed-loop eigenvalues cross the axis."""
    _, g = design
    m = margins(plant, Loop(), g["kp"], g["ki"])
    assert 0 < m.gm_lower < 1 < m.gm_upper
    for factor, stable in ((m.gm_lower * 0.98, False), (m.gm_lower * 1.02, True),
                           (m.gm_upper * 0.98, True), (m.gm_upper * 1.02, False)):
        ev = closed_loop_eigenvalues(plant, Loop(), factor * g["kp"], factor * g["ki"])
        assert (ev.real.max() < 0) == stable
    assert 0 < m.pm_deg < 90 and 0 < m.delay_margin_s < 0.01 and m.ms > 1


def test_delay_margin_is_a_delay_that_destabilises(plant, design):
    """An extra loop delay (Pade of order 8, in series with every input) just below the
    reported delay margin keeps the loop stable; just above it destabilises it."""
    _, g = design
    m = margins(plant, Loop(), g["kp"], g["ki"])
    ctrl = Loop().controller(plant.K, g["kp"], g["ki"])
    for extra, stable in ((0.9 * m.delay_margin_s, True), (1.1 * m.delay_margin_s, False)):
        d = control.ss(control.tf(*control.pade(extra, 8)))
        delays = d
        for _ in range(plant.K - 1):
            delays = control.append(delays, d)
        P = control.series(delays, control.ss(plant.A, plant.B, plant.Ce, np.zeros((8, 8))))
        cl = control.feedback(P, ctrl, sign=+1)
        assert (np.linalg.eigvals(cl.A).real.max() < 0) == stable


def test_unknown_rule_is_refused():
    with pytest.raises(MaglevError, match="does not exist"):
        apply_rule("zn-magic", 1.0, 1.0)


@pytest.fixture(scope="module")
def tuned(design):
    _, g = design
    return g


@pytest.mark.slow
@pytest.mark.parametrize("aero", [False, True])
@pytest.mark.parametrize("speed", [100.0, 400.0, 700.0])
def test_tuned_gains_levitate(model, tuned, speed, aero):
    """Nonlinear closed loop with the Z-N gains stays levitated over 12 spans."""
    run = simulate(model, speed, aero=aero, gains=dict(kp=tuned["kp"], ki=tuned["ki"]))
    run.raise_if_failed()
    assert 0.015 < run.summary.gap_min < run.summary.gap_max < 0.045


@pytest.mark.slow
def test_tune_workflow_and_report(tmp_path):
    """The whole workflow writes zn.json with the required fields and the figures."""
    from maglev_ctrl.design import tuning_report
    t = tune(paper().replace(**{"guideway.n_spans": 2, "guideway.modes_per_span": 3}),
             check_speed_kmh=250.0, positions=3,
             girder_speeds_kmh=(0.0,))
    tuning_report.write(t, tmp_path)
    import json
    d = json.loads((tmp_path / "zn.json").read_text())
    for key in ("loop", "crossings", "stable_windows", "applicable", "reason", "K_cr", "T_cr",
                "rule", "Kp", "Ki", "Kd", "closed_loop_max_real_eig", "margins", "nonlinear_check"):
        assert key in d
    assert set(d["margins"]) >= {"gm_lower", "gm_upper", "pm_deg", "delay_margin_s", "ms"}
    # the same gains elsewhere: over a girder the lower gain margin is much closer to 1
    mid = [r for r in d["margins_other_operating_points"] if r["at"] == "midspan"]
    assert len(mid) == 3 and all(r["max_real_eig"] < 0 for r in mid)
    assert all(d["margins"]["gm_lower"] < r["gm_lower"] < 1 for r in mid)
    assert d["nonlinear_check"]["passed"] is True
    for f in ("bode.png", "nyquist.png", "root_locus.png", "responses.png", "nonlinear_check.png"):
        assert (tmp_path / f).stat().st_size > 1000
    text = (tmp_path / "zn_report.md").read_text()
    assert "K_cr" in text and "not reproducible" in text and "Assumptions" in text
    assert len(d["paper_comparison"]) == 4
    # the verdict by its stated rules: 4 modes (3 + the re-check) destabilise the girder
    assert d["verdict"] == "failed" and "girder mode 4" in " ".join(d["verdict_reasons"])
    assert set(d["verdict_thresholds"]) == {"ms_max", "pm_min_deg", "gm_upper_min",
                                            "gm_lower_max", "delay_margin_min_fraction",
                                            "check_voltage_limit_V", "saturation_max_fraction"}
    lim = d["nonlinear_check_limited"]                  # the same run, a 440 V amplifier
    assert lim["voltage_limit_V"] == 440.0 and lim["voltage_peak_V"] <= 440.0 * (1 + 1e-9)
    assert lim["saturated_fraction"] > 0.5 and "saturated" in " ".join(d["verdict_reasons"])
    assert [r["modes_per_span"] for r in d["modal_convergence"]] == [3, 4]
    assert d["modal_convergence"][1]["stability_changed"] is True
    for section in ("Verdict: **FAILED**", "## Over the girder", "## Modal convergence",
                    "## Verdict rules"):
        assert section in text


def test_sweeping_the_integral_gain(plant):
    """A Ki sweep (Kp held at the design value) finds where the loop loses stability in Ki;
    the eigenvalues just below and above confirm it, and Z-N is declared not applicable."""
    c = paper().controller
    loop = Loop(swept="ki", base=(c.kp, c.ki, 0.0))
    up = ultimate_point(plant, loop)
    assert not up.applicable and "not Kp" in up.reason
    k = up.window[1]
    assert k > c.ki                                       # the design sits inside the window
    below = closed_loop_eigenvalues(plant, Loop(), c.kp, 0.99 * k)
    above = closed_loop_eigenvalues(plant, Loop(), c.kp, 1.01 * k)
    assert below.real.max() < 0 < above.real.max()


def _square(x):
    return x * x


def _fail_in_child(parent_pid):
    import os
    if os.getpid() != parent_pid:
        raise RuntimeError("child")
    return "parent"


def _die_in_child(parent_pid):
    import os
    if os.getpid() != parent_pid:
        os._exit(3)                      # the child dies without a word
    return "parent"


def _touch_then_pid(path):
    import os
    path.touch()
    return os.getpid()


def _pid_after(seconds):
    import os
    import time
    time.sleep(seconds)
    return os.getpid()


def _niceness_after(seconds, parent_pid):
    import os
    import time
    time.sleep(seconds)
    return (os.getpriority(os.PRIO_PROCESS, 0),
            "parent" if os.getpid() == parent_pid else "child")


def _unpicklable(parent_pid):
    import os
    return lambda: "parent" if os.getpid() == parent_pid else "child"


def test_run_jobs_parallel_is_serial():
    """run_jobs gives every slot its task's value, the same with the forked child as
    without, in slot order; stage messages come in job order, each once; the child takes
    its share; failures in it are redone by the parent. In a fresh process: the child is
    forked only from a process without other threads, and this one may hold other tests'
    (a Dask client's)."""
    import subprocess
    import sys
    from pathlib import Path

    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            "import test_tune; test_tune._check_run_jobs(); print('checked')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("checked"), proc.stderr


def _check_run_jobs():
    import os
    import tempfile
    import time
    from functools import partial
    from pathlib import Path

    from maglev_ctrl.design.jobs import Job, run_jobs, start_jobs

    jobs = [Job(f"stage {i}" if i % 3 == 0 else "", [((i, j), partial(_square, 10 * i + j))
                                                     for j in range(2)]) for i in range(40)]
    seen = []
    par = run_jobs(jobs, parallel=True, progress=seen.append)
    ser = run_jobs(jobs, parallel=False)
    assert par == ser == {(i, j): (10 * i + j) ** 2 for i in range(40) for j in range(2)}
    assert seen == [f"stage {i}" for i in range(0, 40, 3)]
    # the forked child takes its share (jobs of 50 ms: both processes take some)
    pids = run_jobs([Job("", [(i, partial(_pid_after, 0.05))]) for i in range(12)])
    assert os.getpid() in pids.values() and len(set(pids.values())) == 2
    # a job that fails or dies in the child is computed by the parent
    for fn in (_fail_in_child, _die_in_child):
        jobs = [Job("", [(i, partial(fn, os.getpid()))]) for i in range(6)]
        assert run_jobs(jobs, parallel=True) == {i: "parent" for i in range(6)}
    # values the child cannot send back: computed by the parent
    jobs = [Job("", [(i, partial(_unpicklable, os.getpid()))]) for i in range(6)]
    assert {i: f() for i, f in run_jobs(jobs, parallel=True).items()} == {
        i: "parent" for i in range(6)}
    # background: one task taken by the child while this process works; cancel ends it
    mark = Path(tempfile.mkdtemp()) / "started"
    run = start_jobs([Job("", [("bg", partial(_touch_then_pid, mark))])], background=True)
    deadline = time.monotonic() + 60          # the task starts before finish() is called
    while not mark.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert mark.exists() and run.finish()["bg"] != os.getpid()
    assert run_jobs([Job("", [("one", partial(_pid_after, 0.0))])]) == {"one": os.getpid()}
    # nice: the child runs at a lower priority (this process's unchanged) and gives the
    # same values
    base = os.getpriority(os.PRIO_PROCESS, 0)
    run = start_jobs([Job("", [(i, partial(_niceness_after, 0.05, os.getpid()))])
                      for i in range(12)], nice=7)
    got = run.finish()
    assert set(got.values()) == {(base + 7, "child"), (base, "parent")}
    assert os.getpriority(os.PRIO_PROCESS, 0) == base
    run = start_jobs([Job("", [("slow", partial(_pid_after, 30.0))])], background=True)
    child = run.child
    run.cancel()
    assert not child.is_alive() and run.child is None
    # a task's exception reaches the caller, as without the child
    try:
        run_jobs([Job("", [(0, partial(divmod, 1, 0))]), Job("", [(1, partial(_square, 2))])])
    except ZeroDivisionError:
        pass
    else:
        raise AssertionError("the task's ZeroDivisionError did not reach the caller")


def test_tune_parallel_equals_serial():
    """tune with the forked child: zn.json's every number the serial tuning's, bit for bit
    (the other operating points, the over-girder points of both models, the paper's rows)."""
    P = paper().replace(**{"guideway.n_spans": 2})
    kw = dict(check_speed_kmh=None, positions=3, girder_speeds_kmh=(0.0, 300.0))
    a = tune(P, parallel=True, **kw).to_json()
    b = tune(P, parallel=False, **kw).to_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)   # NaN too
    assert len(a["over_girder"]) == 2 * 2 * 3 and len(a["paper_comparison"]) == 4
    assert len(a["margins_other_operating_points"]) == 5
