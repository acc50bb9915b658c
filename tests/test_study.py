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
    res = paper_study(paper(), tmp_path, quick=True, progress=False)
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
