"""The paper study: verdict logic on synthetic sweeps, and the quick study end to end."""

import json

import numpy as np
import pytest
import xarray as xr

from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.studies.paper import claim_verdicts, paper_study


def _sweep(av_off, av_on, am_off, am_on, status=None):
    speeds = np.arange(100.0, 701.0, 50.0)
    data = {}
    for name, off, on in (("a_v_max", av_off, av_on), ("a_mid_max_departure", am_off, am_on)):
        data[name] = (("speed_kmh", "aero"), np.stack([on(speeds), off(speeds)], axis=1))
    data["gap_min"] = (("speed_kmh", "aero"), np.full((len(speeds), 2), 0.027))
    data["gap_max"] = (("speed_kmh", "aero"), np.full((len(speeds), 2), 0.033))
    st = np.zeros((len(speeds), 2), int) if status is None else status
    data["status"] = (("speed_kmh", "aero"), st, dict(flag_values=[0, 1],
                                                      flag_meanings="ok ContactError"))
    return xr.Dataset(data, coords=dict(speed_kmh=speeds, aero=["on", "off"]))


def test_verdicts_follow_the_numbers():
    """Synthetic sweeps where each claim holds, and where each fails."""
    grow = lambda v: 0.1 + 1e-3 * v                                    # noqa: E731
    amp = lambda v: grow(v) * (1 + 0.01 + 0.2 * (v > 600))             # noqa: E731
    same = lambda v: 2.0 + 0 * v                                       # noqa: E731
    differ_above = lambda v: 2.0 * (1 + 0.01 * (v < 600) + 0.3 * (v >= 600))   # noqa: E731
    v = {d["claim"]: d["holds"] for d in claim_verdicts(_sweep(grow, amp, same, differ_above), 0.03)}
    assert v == {1: True, 2: True, 3: True, 4: True}
    shrink = lambda v: 2.0 - 1e-3 * v                                  # noqa: E731
    damp = lambda v: shrink(v) * 0.9                                   # noqa: E731
    drift = lambda v: 2.0 * (1 - 1e-4 * v)                             # noqa: E731
    st = np.zeros((13, 2), int)
    st[3, 0] = 1
    v = {d["claim"]: d["holds"] for d in claim_verdicts(_sweep(shrink, damp, same, drift, st), 0.03)}
    assert v == {1: False, 2: False, 3: False, 4: False}


@pytest.mark.slow
def test_quick_study_end_to_end(tmp_path):
    """study paper --quick: every claim gets a verdict, no failed run, all files written."""
    res = paper_study(paper(), tmp_path, quick=True, progress=False, seeds=1)
    assert [v["claim"] for v in res.verdicts] == [1, 2, 3, 4]
    assert not res.failed
    for f in ("report.md", "sweep.nc", "zn_report.md", "fig5_irregularity.png", "fig6_av_max.png",
              "fig7_a_mid_max.png", "fig_aero_ratio.png", "tuned_params.toml"):
        assert (tmp_path / f).exists(), f
    text = (tmp_path / "report.md").read_text()
    for n in (1, 2, 3, 4):
        assert f"| {n} | " in text
    assert "Step-size check" in text and "Sensitivity" in text
    d = json.loads((tmp_path / "verdicts.json").read_text())
    assert d["step_size"][0]["a_mid_max_departure"]["error"]["dt/4"] < 0.02
    ds = xr.open_dataset(tmp_path / "sweep.nc", engine="scipy")
    assert ds.a_v_max.attrs["units"] == "m/s^2" and int(ds.status.max()) == 0


def test_excitation_speeds_and_fig7_peaks():
    """k v / d = f_n for mode 3 of the preset (f3 = 9 f1 = 58.3 Hz, d = 3.125 m): 656, 328,
    219 km/h; a synthetic Fig. 7 with peaks at 220 and 650 km/h dominated by mode 3 is read
    back with those excitations, and a peak without a matching excitation has none."""
    import math

    from maglev_ctrl.studies.paper import excitation_speeds, fig7_peaks

    P = paper()
    g = P.guideway
    f1 = math.pi / (2 * g.span_length_m ** 2) * math.sqrt(g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)
    mode3 = {e["k"]: e["speed_kmh"] for e in excitation_speeds(P, 100, 700)
             if e["mode"] == 3 and e["kind"] == "magnet passing"}
    for k, v in mode3.items():
        assert v == pytest.approx(3.6 * 9 * f1 * P.vehicle.magnet_spacing_m / k, rel=1e-12)
    assert sorted(round(v) for v in mode3.values()) == [164, 219, 328, 656]
    assert not any(e["mode"] % 2 == 0 for e in excitation_speeds(P, 0, 5000))  # midspan nodes
    speeds = np.arange(100.0, 700.01, 10.0)
    a = 1 + 5 * np.exp(-((speeds - 220) / 15) ** 2) + 10 * np.exp(-((speeds - 650) / 20) ** 2) \
        + 3 * np.exp(-((speeds - 470) / 10) ** 2)
    ds = xr.Dataset({"a_mid_max_departure": (("speed_kmh", "aero", "seed"), np.stack([a, a], 1)[..., None]),
                     "a_mid_dominant_mode": (("speed_kmh", "aero", "seed"), np.full((len(speeds), 2, 1), 3.0))},
                    coords=dict(speed_kmh=speeds, aero=["off", "on"], seed=[1]))
    peaks = {p["speed_kmh"]: p for p in fig7_peaks(ds, P)}
    assert set(peaks) == {220.0, 470.0, 650.0}
    assert peaks[220.0]["excitation"]["formula"] == "3 v/d = f_3"
    assert peaks[650.0]["excitation"]["formula"] == "1 v/d = f_3"
    assert peaks[470.0]["excitation"] is None


def test_figure_changes_of_a_recheck():
    """figure_changes: the largest relative change of each figure (its speed) and the mean,
    over the common speeds, seeds averaged; a failed run (NaN) is left out."""
    from maglev_ctrl.studies.paper_rechecks import figure_changes

    speeds, aero, seeds = [100.0, 200.0, 300.0], ["on", "off"], [1, 2]
    base = np.ones((3, 2, 2))
    var = base.copy()
    var[1, :, :] = 1.1                          # +10 % at 200 km/h
    var[2, 0, 0] = np.nan                       # a failed run at 300 km/h, aero on, seed 1
    coords = dict(speed_kmh=speeds, aero=aero, seed=seeds)
    dims = ("speed_kmh", "aero", "seed")

    def mk(a):
        return xr.Dataset({"a_v_max": (dims, a), "a_mid_max_departure": (dims, 2 * a)},
                          coords=coords)

    rows = figure_changes(mk(base), mk(var))
    assert [(r["quantity"], r["aero"]) for r in rows] == [
        ("a_v_max", "off"), ("a_v_max", "on"), ("a_mid_max_departure", "off"),
        ("a_mid_max_departure", "on")]
    for r in rows:
        assert r["largest"] == pytest.approx(0.1) and r["at_kmh"] == 200.0
    off = rows[0]
    assert off["mean"] == pytest.approx(0.1 / 3)
    on = rows[1]                                # 300 km/h: the mean of seed 2 alone (0)
    assert on["mean"] == pytest.approx(0.1 / 3)
