"""The robust design (maglev_ctrl.design.robust, robust_constraints, robust_front,
robust_design): the AD gradient of the objective against central differences, the constraint
Jacobian, the refined peaks on a small envelope, the amplifier bound, the CLI end to end, and
robustness off the design grid."""

import itertools
import json
import math

import numpy as np
import pytest
from conftest import SHORT, cli_main, one_line_error, run_cli, write

import maglev_ctrl as mc
from maglev_ctrl.design import disk
from maglev_ctrl.design import envelope as env
from maglev_ctrl.design import robust as rb
from maglev_ctrl.design import robust_constraints as rc
from maglev_ctrl.design import robust_front as rf
from maglev_ctrl.design.robust_design import single_threaded_blas

ZN = {"kp": 56.25, "ki": 8165.0, "gap_gain": 1.51e4, "gap_rate_gain": 1.12e3}
#: the gains `maglev-ctrl design` finds on the preset (docs/design.md, s.2)
ROBUST = {"kp": 7.121, "ki": 126.60, "gap_gain": 5295.9, "gap_rate_gain": 130.21}


@pytest.fixture(scope="module", autouse=True)
def _one_blas_thread():
    """As the design runs (robust_design.single_threaded_blas): 8 x 8 to 64 x 64 matrices."""
    with single_threaded_blas():
        yield


@pytest.fixture(scope="module")
def setup():
    params = mc.paper()
    model = env.envelope_model(mc.Model(params))
    dps = env.envelope(model, ZN, speeds_kmh=(0.0, 300.0, 700.0), positions=3)
    obj = rb.Objective([d for d in dps if d.position is None and d.speed_kmh > 0],
                       params.irregularity, ZN, model=model, n=120)
    return params, model, dps, obj


@pytest.mark.parametrize("kind", ["comfort", "gap"])
def test_objective_gradient_is_the_central_difference(setup, kind):
    """CasADi AD of the surrogate (through the LU of each frequency's solve) vs central
    differences, 1e-5 relative; the voltage rows' Jacobian too."""
    params, model, dps, obj = setup
    if kind == "gap":
        obj = rb.Objective([d for d in dps if d.position is None and d.speed_kmh > 0],
                           params.irregularity, ZN, model=model, kind="gap", n=120, rho_v=1.0)
    for theta in (np.zeros(4), np.log([0.3, 0.1, 0.9, 0.2])):
        g = obj.gradient(theta)
        h = 1e-5
        fd = np.array([(obj.value(theta + h * e) - obj.value(theta - h * e)) / (2 * h)
                       for e in np.eye(4)])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())
        _, J = obj.voltage_rows(theta, 110.0)
        fdv = np.array([(obj.voltage_rows(theta + h * e, 110.0)[0]
                         - obj.voltage_rows(theta - h * e, 110.0)[0]) / (2 * h)
                        for e in np.eye(4)]).T
        np.testing.assert_allclose(J, fdv, rtol=1e-5, atol=1e-5 * np.abs(fdv).max())


def test_constraint_jacobian_is_the_central_difference(setup):
    """The refined peaks' gradients (envelope theorem) and the eigenvalue rows."""
    _, _, dps, _ = setup
    cons = rc.Constraints(dps, ZN, n=120)
    theta = np.log([0.3, 0.1, 0.98, 0.13])
    _c, J = cons.evaluate(theta)
    h = 1e-6
    fd = np.array([(cons.evaluate(theta + h * e)[0] - cons.evaluate(theta - h * e)[0]) / (2 * h)
                   for e in np.eye(4)]).T
    names = cons.names()
    eig = np.array(["max_real_eig" in n for n in names])
    np.testing.assert_allclose(J[~eig], fd[~eig], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(J[eig], fd[eig], rtol=1e-3, atol=1e-4)   # clustered modes


def test_irregularity_quadrature_integrates_the_psd():
    """The irregularity quadrature integrates the eq 14 PSD: the weights times |r|^2 add up
    to the variance of the profile over its band (1-80 m)."""
    params = mc.paper()
    dp = env.design_plant(mc.Model(params), 300.0, None, ZN)
    _omega, wv, weight = rb.irregularity_excitation(dp, params.irregularity, 2000)
    var = float(np.sum(weight * np.abs(wv[:, 0]) ** 2))
    from scipy.integrate import quad

    from maglev_ctrl.physics import irregularity as irr
    ir = params.irregularity
    exact = quad(lambda om: float(irr.psd(om, ir)), 2 * np.pi / ir.wavelength_max_m,
                 2 * np.pi / ir.wavelength_min_m, limit=200)[0]
    assert var == pytest.approx(exact, rel=1e-4)


def test_designed_gains_meet_the_exact_margins_on_a_coarse_design_grid():
    """Issue 11's disk-margin miss: the optimiser holds each peak refined between its grid
    points, so gains designed on a 40-point grid (the gap objective drives them onto the
    multi-loop disk margin and Ms) meet the exact check -- all-magnets disk margin >= 0.67,
    Ms <= 1.6 -- where the grid's own peaks (REFINE_FROM = inf) gave 0.653 and 1.80."""
    P = mc.paper()
    model = env.envelope_model(mc.Model(P))
    dps = env.envelope(model, ZN, speeds_kmh=(0.0, 300.0), positions=3)
    cons = rc.Constraints(dps, ZN, n=40, bounds={"steady_gap_offset_m": 0.004})
    obj = rb.Objective([d for d in dps if d.position is None and d.speed_kmh > 0],
                       P.irregularity, ZN, model=model, n=80, rho_v=0.0, kind="gap")
    r = rb.optimise(obj, cons, np.log([0.3, 0.1, 1.0, 0.5]))
    g = obj.gains(r.theta)
    exact = [env.evaluate(dp, g) for dp in dps]
    assert r.feasible
    worst = min(p.disk_margin_multi for p in exact)
    assert 0.67 <= worst < 0.68                   # met, and binding: the test can fail
    assert max(p.ms for p in exact) <= 1.6
    assert all(p.max_real_eig <= -0.5 and p.delay_margin_s >= 2e-3 for p in exact)


def test_refine_peak_finds_a_resonance_between_grid_points():
    """A resonance of damping 0.1 % between two points of a coarse grid: the grid sees a
    fraction of it, the refined peak is the exact maximum."""
    w0, z = 123.4, 1e-3

    def f(w):
        s = 1j * np.asarray(w, float)
        return np.abs(w0 ** 2 / (s ** 2 + 2 * z * w0 * s + w0 ** 2))

    grid = np.geomspace(1.0, 1e4, 60)
    w, peak = disk.refine_peak(f, grid, f(grid))
    exact = 1 / (2 * z * math.sqrt(1 - z ** 2))
    assert f(grid).max() < 0.05 * exact
    assert peak == pytest.approx(exact, rel=1e-9)
    assert w == pytest.approx(w0 * math.sqrt(1 - 2 * z ** 2), rel=1e-7)


def test_fast_responses_are_the_direct_solves():
    """The eigendecomposition form of the open-loop responses equals the solves (1e-9)."""
    dp = env.design_plant(env.envelope_model(mc.Model(mc.paper())), 500.0, 0.3, ROBUST)
    fast = env.Responses(dp)
    assert not fast.direct
    w = np.geomspace(1e-2, 1e5, 301)
    for a, b in zip(fast(w), env.open_loop_responses(dp, w), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


@pytest.mark.slow
def test_voltage_comfort_front_is_a_front(setup):
    """robust_front.pareto_front on a small envelope: every point meets the constraints, the
    voltage floor is the smallest voltage, and the best output falls as the cap rises."""
    params, model, dps, obj = setup
    cons = rc.Constraints(dps, ZN)
    app = [d for d in dps if d.position is None and d.speed_kmh == 300.0]
    gap = rb.Objective(app, params.irregularity, ZN, model=model, kind="gap", n=80)
    pts = rf.pareto_front(obj, gap, cons, np.log([0.3, 0.1, 1.0, 0.5]), 0, caps_V=[110.0])
    assert pts[0]["point"] == "voltage floor" and pts[-1]["point"] == "no cap"
    assert all(p["feasible"] for p in pts)
    v = [p["voltage_rms_V"] for p in pts]
    y = [p["output_rms"] for p in pts]
    assert v[0] == min(v) and v == sorted(v)
    assert all(b <= a * (1 + 1e-6) for a, b in itertools.pairwise(y))
    for p in pts:
        th = np.log([p["gains"][k] / ZN[k] for k in env.GAIN_KEYS])
        assert cons.evaluate(th)[0].min() >= -1e-6
        if p["cap_V"] is not None:
            assert p["voltage_rms_V"] <= p["cap_V"] * (1 + 1e-6)


def test_no_linear_controller_needs_voltage_for_the_disturbances():
    """The bound of robust_front: with u = 0 the plant's own responses keep the car body
    almost still (the flux, hence the force, holds) and the gap within a few mm, so the
    pointwise minimum voltage is 0; the open loop is unstable (+5 1/s)."""
    P = mc.paper()
    model = env.envelope_model(mc.Model(P))
    b = rf.passive_response(model, env.design_plant(model, 700.0, None, ROBUST), P.irregularity)
    assert b["voltage_rms_V"] == 0.0
    assert b["output_rms"] < 0.01 and b["gap_rms_m"] < 3e-3
    assert 4.0 < b["open_loop_max_real"] < 6.0


def test_cli_rejects_bad_arguments(capsys, tmp_path):
    out = str(tmp_path / "never")
    for argv in (["--speeds", "0,abc"], ["--speeds", "0"], ["--positions", "1"],
                 ["--max-gap-offset", "0"]):
        code = cli_main(["design", *argv, "--out", out])
        line = one_line_error(code, capsys.readouterr().err)
        assert argv[0] in line


@pytest.mark.slow
def test_design_end_to_end_and_simulate_accepts_the_written_parameters(tmp_path):
    """`maglev-ctrl design` on a reduced envelope of the two-span parameters: its files, every
    constraint met, and `simulate --params` takes the file of `--write-params`."""
    params = write(tmp_path / "short.toml", SHORT)
    out, designed = tmp_path / "design", tmp_path / "designed.toml"
    proc = run_cli("design", "--params", params, "--speeds", "0,300", "--positions", "3",
                   "--no-front", "--out", out, "--write-params", designed, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "design.json").read_text())
    assert data["feasible"] and data["voltage"]["met"], data["constraints"]
    assert {p["speed_kmh"] for p in data["envelope"]} == {0.0, 300.0}
    assert set(data["comparison"]) == {"20", "100", "300", "500", "700"}
    assert all(r["robust"]["completed"] for r in data["comparison"].values())
    assert "## Amplifier" in (out / "design_report.md").read_text()
    assert (out / "bode_worst.png").stat().st_size > 0
    g = mc.load_params(designed).controller
    assert g.kp == pytest.approx(data["gains"]["kp"]) and g.gap_gain == pytest.approx(
        data["gains"]["gap_gain"])
    sim = run_cli("simulate", "--params", designed, "--speed", "300", "--out",
                  tmp_path / "run")
    assert sim.returncode == 0, sim.stderr


def test_robust_gains_stay_stable_off_the_design_grid():
    """The gains `maglev-ctrl design` found on the preset (docs/design.md), at positions and
    speeds drawn at random (seeded), with one more mode per span than the envelope (5) and
    the girder damping halved: every vehicle-coupled mode decays."""
    P = mc.paper()
    P = P.replace(**{"guideway.modes_per_span": 5,
                     "guideway.damping_Ns_m2": P.guideway.damping_Ns_m2 / 2})
    model = mc.Model(P)
    rng = np.random.default_rng(11)
    for v, s in zip(rng.uniform(0, 700, 8), rng.uniform(0, 1, 8), strict=True):
        mre, _ = env.coupled_max_real(env.design_plant(model, float(v), float(s), ROBUST),
                                      ROBUST)
        assert mre < 0, (v, s, mre)


def test_comfort_rows_gradient_is_the_central_difference(setup):
    """The per-speed comfort rows (1 - y_v / t_v, no row where t_v is not finite) and their
    AD Jacobian against central differences; stack_rows puts them after the voltage rows."""
    _, _, _, obj = setup
    y0 = obj.rms(np.zeros(4))[0]
    rows = rb.comfort_rows(obj, [0.9 * y0[0], math.nan])
    theta = np.log([0.3, 0.1, 0.9, 0.2])
    c, J = rows(theta)
    assert c.shape == (1,) and J.shape == (1, 4)
    assert rows(np.zeros(4))[0][0] == pytest.approx(1 - 1 / 0.9)     # violated at Z-N
    h = 1e-5
    fd = np.array([(rows(theta + h * e)[0] - rows(theta - h * e)[0]) / (2 * h)
                   for e in np.eye(4)]).T
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())
    both = rb.stack_rows(lambda t: obj.voltage_rows(t, 110.0), None, rows)
    cb, Jb = both(theta)
    np.testing.assert_allclose(cb[-1:], c)
    np.testing.assert_allclose(Jb[-1:], J)
    assert cb.shape == (3,) and Jb.shape == (3, 4)
    assert rb.stack_rows(None, None) is None


def test_comfort_targets_follow_the_calibration_and_the_floors():
    """robust_design._Comfort: target = (1 - margin) kappa x Z-N's nonlinear ISO rms, none
    where Z-N's run did not complete or before a calibration, and an unattainable speed's
    row at its floor + FLOOR_SLACK (a floor below the target changes nothing)."""
    from maglev_ctrl.design import robust_design as rd

    runs = [{"speed_kmh": 20.0, "iso2631_awz_rms_m_s2": 0.003, "completed": True},
            {"speed_kmh": 100.0, "iso2631_awz_rms_m_s2": 0.013, "completed": True},
            {"speed_kmh": 300.0, "iso2631_awz_rms_m_s2": None, "completed": False}]
    c = rd._Comfort(mc.paper(), 1, [20.0, 100.0, 300.0], runs)
    assert np.all(np.isnan(c.targets())) and c.rows(None) is None
    c.kappa = np.array([1.15, 1.07, 1.2])
    t = c.targets()
    m = rb.COMFORT_MARGIN
    np.testing.assert_allclose(t[:2], [(1 - m) * 1.15 * 0.003, (1 - m) * 1.07 * 0.013])
    assert math.isnan(t[2])
    c.floor[:2] = [0.004, 0.001]
    t = c.targets()
    assert t[0] == pytest.approx(0.004 * (1 + rd.FLOOR_SLACK))
    assert t[1] == pytest.approx((1 - m) * 1.07 * 0.013)


def test_nonlinear_comparison_reuses_known_runs():
    """Rows already run (the design's Z-N runs) are returned as they are, in order, and no
    model is built for them."""
    from maglev_ctrl.design.robust_design import nonlinear_comparison

    known = [{"speed_kmh": v, "design": n, "tag": f"{n}{v:g}"} for v in (20.0, 100.0)
             for n in ("zn", "robust")]
    rows = nonlinear_comparison(mc.paper(), {"zn": ZN, "robust": ROBUST},
                                speeds_kmh=(20, 100), known=known)
    assert [r["tag"] for r in rows] == ["zn20", "robust20", "zn100", "robust100"]
