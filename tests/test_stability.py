"""Stability-margin studies (maglev_ctrl/stability.py): margins over speed against the Tune
workflow, a speed-independence physics check, critical speeds located by bisection and
confirmed by nonlinear runs, lock-up from the trim, the sensitivity map and the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import xarray as xr

from maglev_ctrl import cli
from maglev_ctrl.studies import stability
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.errors import EquilibriumError, ParameterError
from maglev_ctrl.design.linearise import linearize
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.design.crossings import UNSTABLE_TOL
from maglev_ctrl.design.loop import Loop, closed_loop_eigenvalues
from maglev_ctrl.design.margins import margins
from maglev_ctrl.design.tuning import tune

MARGINS = ("gm_lower", "gm_upper", "pm_deg", "delay_margin_s", "ms", "max_real_eig")

#: a synthetic aerodynamic table: no lift, a nose-up moment growing with the angle of attack
#: (dC_M/dalpha = 0.01 per degree): a pure aerodynamic pitch stiffness with no steady load
MOMENT_TABLE = "alpha_deg,C_y,C_M\n-10,0,-0.1\n10,0,0.1\n"


def _unstable(model: Model, speed: float, gains: dict | None = None) -> int:
    """Unstable closed-loop eigenvalues at an integer speed, computed independently of the
    module under test (linearize + tune.closed_loop_eigenvalues)."""
    c = model.params.controller
    g = {**dict(kp=c.kp, ki=c.ki, kd=c.kd), **(gains or {})}
    ev = closed_loop_eigenvalues(linearize(model, float(speed)), Loop(), g["kp"], g["ki"], g["kd"],
                                 c.derivative_filter_s)
    return int(np.sum(ev.real > UNSTABLE_TOL))


@pytest.fixture(scope="module")
def moment_params(tmp_path_factory):
    path = tmp_path_factory.mktemp("aero") / "moment.csv"
    path.write_text(MOMENT_TABLE)
    return paper().replace(**{"aero.table": str(path), "aero.scale": 10.0})


@pytest.fixture(scope="module")
def divergence(moment_params):
    return stability.critical_speeds(moment_params, [0.0, 1000.0], verify=True, progress=False)


# ---- 1. margins over speed -------------------------------------------------------------------

@pytest.mark.slow
def test_margins_at_standstill_equal_the_tune_workflow():
    """At v = 0 the margins are the tuning sheet's: the Tune workflow's margins (its own
    Z-N gains, linearised at standstill) and tune.margins on linearize(model, 0) with other
    gains, to the last digit."""
    P = paper()
    t = tune(P, check_speed_kmh=None, with_paper=False, positions=0)
    ds = stability.margins_vs_speed(P, [0.0], gains=t.gains, progress=False)
    for k in MARGINS:
        assert float(ds[k].sel(speed_kmh=0.0)) == pytest.approx(getattr(t.margins, k), rel=1e-12)
    g = dict(kp=40.0, ki=5000.0)
    ds = stability.margins_vs_speed(P, [0.0], gains=g, progress=False)
    m = margins(linearize(Model(P), 0), Loop(), 40.0, 5000.0, 0.0, P.controller.derivative_filter_s)
    for k in MARGINS:
        assert float(ds[k].values[0]) == pytest.approx(getattr(m, k), rel=1e-12)
    assert ds.attrs["kp"] == 40.0 and ds.attrs["ki"] == 5000.0
    assert str(ds.status.values[0]) == "ok" and int(ds.n_unstable.values[0]) == 0


def test_rigid_guideway_without_aero_margins_do_not_depend_on_speed():
    """Aero off on a rigid guideway nothing in the frozen plant depends on speed: margins and
    closed-loop eigenvalues are the same at every speed (to rounding). With aero on the same
    plant does change with speed (so the check is not vacuous)."""
    P = paper().replace(**{"guideway.model": "rigid"})
    ds = stability.margins_vs_speed(P, [0.0, 350.0, 700.0], aero=False, progress=False)
    assert list(ds.status.values) == ["ok"] * 3
    for k in MARGINS:
        vals = ds[k].values
        assert np.all(np.isfinite(vals))
        assert np.max(np.abs(vals - vals[0])) <= 1e-9 * abs(vals[0]), k
    for k in ("eig_real", "eig_imag"):
        assert np.max(np.abs(ds[k].values - ds[k].values[0])) <= 1e-9 * np.abs(ds[k].values).max()
    model = Model(P)
    c = P.controller
    on = np.sort_complex(closed_loop_eigenvalues(linearize(model, 700.0, aero=True), Loop(), c.kp, c.ki))
    off = np.sort_complex(closed_loop_eigenvalues(linearize(model, 700.0, aero=False), Loop(), c.kp, c.ki))
    assert np.max(np.abs(on - off)) > 1e-2


# ---- 2./3. critical speeds, verified ----------------------------------------------------------

@pytest.mark.slow
def test_synthetic_crossing_is_located_and_confirmed(moment_params, divergence):
    """A large aerodynamic pitch stiffness (synthetic table, aero.scale 10): one real
    eigenvalue crosses zero (divergence, static instability). The tool locates it within
    1 km/h (independent eigenvalue counts at the integer speeds around it), and the
    nonlinear runs just below / above stay bounded / grow at about the linear rate."""
    assert len(divergence) == 1
    cs = divergence[0]
    assert cs.kind == "divergence" and cs.failure_mode == "static instability"
    assert cs.direction == "destabilising" and (cs.n_before, cs.n_after) == (0, 1)
    assert cs.dof == "theta_v" and abs(cs.eigenvalue.imag) < 1e-6
    assert cs.bracket_kmh[1] - cs.bracket_kmh[0] <= 1.0
    model = Model(moment_params)
    lo, hi = math.floor(cs.speed_kmh), math.ceil(cs.speed_kmh)
    assert _unstable(model, lo) == 0 and _unstable(model, hi) == 1
    assert _unstable(model, lo - 20) == 0 and _unstable(model, hi + 20) == 1
    v = cs.verification
    assert v["confirmed"] is True and v["unstable_side"] == "above"
    below, above = v["below"], v["above"]
    assert below["speed_kmh"] < cs.speed_kmh < above["speed_kmh"]
    assert above["speed_kmh"] - below["speed_kmh"] <= 0.2 * cs.speed_kmh
    assert below["status"] == "ok" and below["amplitude_ratio"] < 3
    assert above["amplitude_ratio"] > 3
    assert below["linear_growth_rate_1_s"] < 0 < above["linear_growth_rate_1_s"]
    assert above["growth_rate_1_s"] == pytest.approx(above["linear_growth_rate_1_s"], rel=0.35)
    d = cs.to_json()
    for key in ("speed_kmh", "mode", "kind", "failure_mode", "verification"):
        assert key in d
    assert d["wu_et_al_mode"] == "ii"


def test_critical_speed_scales_with_the_dynamic_pressure(moment_params, divergence):
    """On the approach the plant depends on speed only through q = rho v^2 / 2 times the aero
    scale, so four times the scale halves the critical speed; the map finds the same speed."""
    cs = divergence[0]
    mp = stability.critical_speed_map(moment_params, [10.0, 40.0], [1.0], [0.0, 1000.0],
                                      progress=False)
    v10, v40 = mp.first_critical_speed_kmh.values[:, 0]
    assert list(mp.first_kind.values[:, 0]) == ["divergence", "divergence"]
    assert v10 == pytest.approx(cs.speed_kmh, abs=0.05)
    assert v40 == pytest.approx(cs.speed_kmh / 2, abs=0.05)
    assert np.all(np.isnan(mp.lock_up_speed_kmh.values))


def test_flutter_is_classified_as_dynamic(tmp_path):
    """Downward lift with the gains near their upper margin: a complex pair crosses (the flux
    loop, ~96 Hz): flutter, dynamic instability, located within 1 km/h."""
    path = tmp_path / "down.csv"
    path.write_text("alpha_deg,C_y,C_M\n-10,-0.15,0\n10,-0.15,0\n")
    P = paper().replace(**{"aero.table": str(path), "aero.scale": 50.0})
    g = dict(kp=1.7 * P.controller.kp, ki=1.7 * P.controller.ki)
    found = stability.critical_speeds(P, [0.0, 1000.0], gains=g, verify=False, progress=False)
    first = found[0]
    assert first.kind == "flutter" and first.failure_mode == "dynamic instability"
    assert first.steady["lift_N"] < 0 and first.omega_rad_s > 100
    model = Model(P)
    assert _unstable(model, math.floor(first.speed_kmh), g) == 0
    assert _unstable(model, math.ceil(first.speed_kmh), g) >= 2


# ---- lock-up -----------------------------------------------------------------------------------

def test_lock_up_where_the_smallest_trimmed_force_falls_to_zero():
    """A large aerodynamic load unloads the front magnet. With a gap feedback strong enough
    that its flux reaches zero at an open gap (g_h h0 > gamma0), the lock-up speed is where the
    smallest trimmed magnet force falls to zero: just below it every force and current is
    > 0; just above the trim needs a reversed current, and a little further it stops existing."""
    P = paper().replace(**{"aero.scale": 10.0, "controller.gap_gain": 4.5e4})
    found = stability.critical_speeds(P, [0.0, 1000.0], verify=False, progress=False)
    kinds = [c.kind for c in found]
    assert kinds == ["force-zero", "no-trim"]
    lock = found[0]
    assert lock.failure_mode == "lock-up" and lock.mode.startswith("magnet 1")
    assert lock.bracket_kmh[1] - lock.bracket_kmh[0] <= 1.0
    model = Model(P)
    below = model.trim(model.run_inputs(lock.speed_kmh - 0.5))
    assert np.all(below.G > 0) and np.all(below.i > 0)
    above = model.trim(model.run_inputs(lock.speed_kmh + 0.5))
    assert above.i.min() < 0
    at = model.trim(model.run_inputs(lock.speed_kmh))
    assert at.G.min() < 1e-3 * model.G0
    assert lock.steady["lift_N"] > 0 and lock.steady["load"].startswith("upward")
    with pytest.raises(EquilibriumError):
        model.trim(model.run_inputs(found[1].bracket_kmh[1] + 0.5))


def test_lock_up_with_the_default_law_is_the_gap_closing():
    """With the preset gap feedback the unloaded magnet's gap closes first: the lock-up is
    the trimmed gap reaching the contact gap (the force is still ~20 % of its nominal), then
    the trim stops existing."""
    P = paper().replace(**{"aero.scale": 10.0})
    found = stability.critical_speeds(P, [0.0, 1000.0], verify=False, progress=False)
    assert [c.kind for c in found] == ["steady-contact", "no-trim"]
    model = Model(P)
    v = found[0].speed_kmh
    hmin = P.magnet.contact_gap_m
    assert model.trim(model.run_inputs(v - 0.5)).h.min() > hmin
    assert model.trim(model.run_inputs(v + 0.5)).h.min() < hmin
    assert found[0].steady["force_min_N"] > 0.15 * model.G0
    # the same boundary scales with the dynamic pressure: the preset's lock-up is sqrt(10) higher
    default = stability.critical_speeds(paper(), [0.0, 2000.0], verify=False, progress=False)
    assert default[0].kind == "steady-contact"
    assert default[0].speed_kmh == pytest.approx(v * math.sqrt(10), abs=0.1)


# ---- 4. the command ------------------------------------------------------------------------------

@pytest.mark.slow
def test_margins_command_writes_the_study(tmp_path, capsys):
    """``margins --speeds 0:1000:500 --aero-scale 10 --gains FILE``: margins.nc (dim
    speed_kmh, the margin variables with units; 1000 km/h on another trim branch recorded as
    NaN with its status), critical_speeds.json (lock-up, verified by runs), the figures and
    the report."""
    gains = tmp_path / "tuned.toml"
    gains.write_text(prm.dumps(paper().replace(**{"controller.kp": 50.0, "controller.ki": 7000.0})))
    out = tmp_path / "study"
    args = cli.build_parser().parse_args(["margins", "--speeds", "0:1000:500", "--aero-scale", "10",
                                 "--gains", str(gains), "--out", str(out)])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "steady-contact" in printed and "wrote" in printed
    with xr.open_dataset(out / "margins.nc", engine="scipy") as ds:
        ds = ds.load()
    assert list(ds.speed_kmh.values) == [0.0, 500.0, 1000.0]
    assert ds.speed_kmh.attrs["units"] == "km/h"
    for k in MARGINS:
        assert ds[k].dims == ("speed_kmh",) and "units" in ds[k].attrs
    assert ds.attrs["kp"] == 50.0 and ds.attrs["ki"] == 7000.0 and ds.attrs["aero_scale"] == 10.0
    assert list(ds.status.values) == ["ok", "ok", "other_branch"]
    assert np.isnan(ds.gm_upper.values[2]) and "branch" in str(ds.reason.values[2])
    assert np.all(np.isfinite(ds.gm_upper.values[:2]))
    assert ds.eig_real.dims == ("speed_kmh", "mode")
    crit = json.loads((out / "critical_speeds.json").read_text())
    assert [c["kind"] for c in crit] == ["steady-contact", "no-trim"]
    for c in crit:
        assert {"speed_kmh", "mode", "kind", "failure_mode", "verification"} <= set(c)
        assert c["failure_mode"] == "lock-up"
    assert crit[0]["verification"]["confirmed"] is True
    assert crit[0]["verification"]["above"]["status"] == "ContactError"
    assert 500 < crit[0]["speed_kmh"] < crit[1]["speed_kmh"] < 1000
    for f in ("margins_vs_speed.png", "eigenvalue_loci.png"):
        assert (out / f).stat().st_size > 10000
    text = (out / "stability_report.md").read_text()
    for section in ("## Operating points", "## Loop", "## Margins at selected speeds",
                    "## Critical speeds", "## Verification by direct integration", "## Assumptions",
                    "illustrative"):
        assert section in text


def test_margins_command_refuses_bad_input(tmp_path):
    """Bad --speeds and an unreadable --gains file are ParameterErrors (exit 2, one line)."""
    ap = cli.build_parser()
    for argv, word in ((["--speeds", "100:0:5"], "--speeds"),
                       (["--speeds", "0:100:50", "--gains", str(tmp_path / "nope.toml")], "nope.toml"),
                       (["--speeds", "0:100:50", "--aero-scale", "-1"], "aero.scale")):
        args = ap.parse_args(["margins", *argv, "--out", str(tmp_path / "o")])
        with pytest.raises(ParameterError, match=word.replace(".", r"\.")) as exc:
            args.func(args)
        assert exc.value.exit_code == 2 and "\n" not in str(exc.value)
    with pytest.raises(ParameterError, match="unknown gain"):
        stability.loop_gains(paper(), {"kq": 1.0})
