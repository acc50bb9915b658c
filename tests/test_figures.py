"""The figures an engineer reads without help (design/loop_plots, the tuning sheet's, the
robust design's and the paper study's figures): drawn on real data (the two-span parameter
file), their legends and titles carry the margins, the encirclement count and the step
sizes, and the Nyquist count computed from the characteristic loci is the generalised
Nyquist criterion's (checked against closed-loop eigenvalues)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr
from matplotlib.text import Text

import maglev_ctrl as mc
from maglev_ctrl.design import envelope as env
from maglev_ctrl.design import loop_plots as lp
from maglev_ctrl.design import robust_report, tuning_report
from maglev_ctrl.design.loop import closed_loop_eigenvalues
from maglev_ctrl.design.robust_result import summarise_constraints
from maglev_ctrl.design.tuning import tune
from maglev_ctrl.studies import paper_report
from maglev_ctrl.studies.paper import _figure_data

#: the gains `maglev-ctrl design` finds on the preset (docs/design.md, s.2)
ROBUST = {"kp": 7.9247, "ki": 148.22, "gap_gain": 5295.9, "gap_rate_gain": 80.947}


def _short():
    return mc.paper().replace(**{"guideway.n_spans": 2})


@pytest.fixture(scope="module")
def tuned():
    """The Z-N tuning of the two-span parameters at standstill, nonlinear check at 250 km/h."""
    return tune(_short(), check_speed_kmh=250.0, positions=0, with_paper=False)


@pytest.fixture
def drawn(monkeypatch):
    """The figures the report modules save, by file name (still drawn, then saved)."""
    figs = {}
    for mod in (tuning_report, robust_report, paper_report):
        orig = mod.save_figure

        def keep(fig, folder, name, dpi=120, orig=orig):
            fig.canvas.draw()
            figs[name] = fig
            return orig(fig, folder, name, dpi)

        monkeypatch.setattr(mod, "save_figure", keep)
    return figs


def _texts(fig) -> str:
    """Every text of a figure (titles, labels, legends, annotations), one string."""
    return "\n".join(t.get_text() for t in fig.findobj(Text))


def _unstable(ev) -> int:
    return int(np.sum(np.asarray(ev).real > 1e-7))


def test_encirclements_are_the_generalised_nyquist_criterion(tuned):
    """From the tuned loop's characteristic loci: N = P (two unstable open-loop poles) for
    the stable loop, and N = P - Z with Z the unstable closed-loop eigenvalues when the
    controller is scaled outside its gain margins (above the upper, below the lower)."""
    view = tuning_report._view(tuned)
    assert view.n_unstable == 2 and view.n_integrators == tuned.plant.K
    assert lp.encirclements(view.loci, view.n_integrators) == 2
    g, tf = tuned.gains, tuned.params.controller.derivative_filter_s
    for a in (2.5, 1.2 * view.gm_upper, 0.1, 0.8 * view.gm_lower):
        z = _unstable(closed_loop_eigenvalues(tuned.plant, tuned.loop, a * g["kp"],
                                              a * g["ki"], a * g["kd"], tf))
        assert z > 0
        assert lp.encirclements(a * view.loci, view.n_integrators) == 2 - z, a


def test_loci_cross_the_negative_axis_at_the_gain_margins(tuned):
    """The points where a tracked locus crosses the negative real axis include -1/GM for
    both gain margins (computed from eigenvalues), and the tracked phase is continuous."""
    view = tuning_report._view(tuned)
    tr = lp.track_loci(view.loci)
    pts = lp._gm_points(view, lp.axis_crossings(view.omega, tr))
    assert set(pts) == {"lower", "upper"}
    assert pts["upper"][1] == pytest.approx(1 / view.gm_upper, rel=0.01)
    assert pts["lower"][1] == pytest.approx(1 / view.gm_lower, rel=0.01)
    ph = np.degrees(np.unwrap(np.angle(tr), axis=0))
    assert np.abs(np.diff(ph, axis=0)).max() < 30.0
    wc = [w for w, _ in lp.crossover_phases(view.omega, tr)]
    assert min(wc) == pytest.approx(min(view.crossover_rad_s), rel=1e-2)


def test_tuning_sheet_figures_state_what_they_show(tuned, drawn, tmp_path):
    names = tuning_report._figures(tuned, tmp_path)
    assert names == ["root_locus.png", "bode.png", "nyquist.png", "responses.png",
                     "nonlinear_check.png"]
    m = tuned.margins
    bode = _texts(drawn["bode.png"])
    for v in (m.gm_lower, m.gm_upper):
        assert f"GM lower = {m.gm_lower:.3g}" in bode and f"{v:.3g}" in bode
    assert f"PM = {m.pm_deg:.3g} deg" in bode and f"DM = {m.delay_margin_s * 1e3:.3g} ms" in bode
    assert "gain crossover" in bode and "unwrapped" in bode
    nyq = _texts(drawn["nyquist.png"])
    assert "P = 2 unstable open-loop poles" in nyq and "2 counter-clockwise" in nyq
    assert "N = 2 -> closed loop stable" in nyq and "critical point -1" in nyq
    assert f"-1/GM upper = {-1 / m.gm_upper:.3g}" in nyq
    rl = _texts(drawn["root_locus.png"])
    assert "stabilising crossing: poles enter the left half-plane as Kp grows" in rl
    assert "destabilising crossing" in rl
    for c in tuned.ultimate.crossings:
        assert f"{c.gain:.4g}" in rl
    resp = _texts(drawn["responses.png"])
    for key in ("reference", "disturbance"):
        assert f"steady offset {tuned.responses[key][1][-1] * 1e3:+.3g} mm" in resp
    assert "upward" in resp and "gap opens" in resp and "proportional g_h" in resp
    nl = _texts(drawn["nonlinear_check.png"])
    assert "lower bound 0.5 h0 = 15 mm" in nl and "upper bound 1.5 h0 = 45 mm" in nl
    assert "PASSED" in nl
    assert all((tmp_path / n).stat().st_size > 1000 for n in names)


def test_root_locus_labels_do_not_overlap(tuned, drawn, tmp_path):
    """The crossing numbers on the root locus: no two bounding boxes overlap."""
    tuning_report._root_locus(tuned, tmp_path)
    fig = drawn["root_locus.png"]
    ax = fig.axes[0]
    boxes = [t.get_window_extent() for t in ax.texts if t.get_text().isdigit()]
    assert len(boxes) == len(tuned.ultimate.crossings)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)


def test_robust_loop_figures_mark_the_margins(drawn, tmp_path):
    """bode_worst / nyquist_worst of a design (the preset's robust gains, one envelope point
    over the girder at 300 km/h): margins and encirclements on the figures."""
    params = _short()
    model = env.envelope_model(mc.Model(params))
    point = env.evaluate(env.design_plant(model, 300.0, 0.5, ROBUST), ROBUST)
    d = SimpleNamespace(params=params, modes_per_span=model.params.guideway.modes_per_span,
                        gains=ROBUST, envelope=[point],
                        constraints=summarise_constraints([point], 2e-3, 0.0))
    assert robust_report._loop_figures(d, tmp_path) == ["bode_worst.png", "nyquist_worst.png"]
    bode = _texts(drawn["bode_worst.png"])
    assert f"GM upper = {point.gm_upper:.3g}" in bode and f"PM = {point.pm_deg:.3g} deg" in bode
    assert "Ms bound" in bode
    nyq = _texts(drawn["nyquist_worst.png"])
    assert "P = 2 unstable" in nyq and "N = 2 -> closed loop stable" in nyq
    assert "critical disk" in nyq


def test_paper_figures_state_dt_and_step_error(drawn, tmp_path):
    """Figs. 6-7 and the ratio figure state the time step and the step errors at it."""
    params = _short()
    speeds, seeds = [300.0, 500.0, 700.0], [1, 2]
    rng = np.random.default_rng(0)
    shape = (len(speeds), 2, len(seeds))
    coords = dict(speed_kmh=speeds, aero=["off", "on"], seed=seeds)
    ds = xr.Dataset({v: (("speed_kmh", "aero", "seed"), 0.2 + rng.random(shape))
                     for v in ("a_v_max", "a_mid_max_departure")}, coords=coords)
    err = {("a_mid_max_departure", "any"): dict(error=0.0031, speed_kmh=500.0),
           ("a_v_max", "any"): dict(error=None, speed_kmh=700.0, reason="x"),
           ("a_v_max", "ratio"): dict(error=0.0005, speed_kmh=300.0)}
    data = _figure_data(ds, params, [], [], step=(1e-3, err))
    names = paper_report.write_figures(data, tmp_path)
    assert names[1:] == ["fig6_av_max.png", "fig7_a_mid_max.png", "fig_aero_ratio.png"]
    f7 = drawn["fig7_a_mid_max.png"].axes[0].get_title()
    assert "dt = 1 ms" in f7 and "0.31% (largest, at 500 km/h)" in f7
    assert "undetermined" in drawn["fig6_av_max.png"].axes[0].get_title()
    ratio = drawn["fig_aero_ratio.png"].axes[0].get_title()
    assert "Aero-on / aero-off ratio" in ratio and "paired per seed" in ratio
    assert "a_v,max ratio: 0.05%" in ratio and "girder a_max ratio: not checked" in ratio
    assert math.isfinite(float(np.nanmax(data["ratios"]["a_v_max"]["mean"])))
    # drawn by this process and a forked one, as the study draws them: the same files
    (tmp_path / "parallel").mkdir()
    assert paper_report.write_figures(data, tmp_path / "parallel", parallel=True) == names
    for name in names:
        assert (tmp_path / "parallel" / name).read_bytes() == (tmp_path / name).read_bytes()
