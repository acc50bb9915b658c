"""Tests of what a run reports (``RunSummary``, docs/model.md "What a run reports").

* the departure girder's maximum includes its free vibration after the vehicle has left:
  checked against an independent integration of the span's modal equations (scipy
  ``solve_ivp``, DOP853, constants from the parameters) continued from the modal state at
  the record's end, against IDAS integrating every span over a longer run-out, and against
  a longer Newmark run; its time and the per-mode maxima likewise;
* the stopping rule of the free-vibration tail (energy bound) against brute force, with
  per-mode and with zero damping;
* ride comfort = ``ride_comfort`` of the dataset's series (centre, front, rear); None for a
  run that stopped early;
* actuator peaks = the dataset's maxima; ``saturated_fraction`` 0 with no limit, and the
  fraction of steps at the limit on a synthetic record;
* ``summary.json`` and the sweep's records / ``sweep.nc`` carry the new responses; a run file
  of the previous format is computed again.

Two spans keep every run well under a second.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from conftest import SHORT, cli_main, write
from maglev_ctrl.physics.comfort import ride_comfort
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import loads, paper
from maglev_ctrl.solvers import run_report
from maglev_ctrl.solvers import simulate as sim
from maglev_ctrl.solvers.newmark_run import run_newmark
from maglev_ctrl.solvers.route import Route
from maglev_ctrl.studies.sweep import run_sweep
from maglev_ctrl.studies.sweep_store import RESPONSES, RUN_FILE_VERSION


def paper3():
    """The preset with three girder modes per span (what these tests were written for)."""
    return paper().replace(**{"guideway.modes_per_span": 3})

SPEED = 700.0           # km/h: the departure peak falls after the vehicle has left
NEW_SCALARS = ("iso2631_awz_rms_m_s2", "sperling_wz", "voltage_peak_V", "current_peak_A",
               "power_peak_W", "saturated_fraction", "t_a_mid_max")


def smooth_params(n_spans: int = 2):
    return paper3().replace(**{"irregularity.enabled": False, "guideway.n_spans": n_spans})


@pytest.fixture(scope="module")
def smooth_model():
    return Model(smooth_params())


@pytest.fixture(scope="module")
def rough_run():
    """300 km/h over two spans with the rail irregularity, aero on."""
    return sim.simulate(Model(paper3().replace(**{"guideway.n_spans": 2})), 300.0)


def modal_constants(params):
    """m, c_n, k_n of the span's modal equations, straight from the parameters (eq 11 x L/2,
    the paper's mass-proportional damping c per unit length)."""
    g = params.guideway
    assert g.damping_model == "mass"
    L, n = g.span_length_m, np.arange(1, g.modes_per_span + 1)
    m = g.mass_per_length_kg_m * L / 2
    k = g.flexural_rigidity_Nm2 * (n * math.pi / L) ** 4 * L / 2
    return m, np.full(n.size, g.damping_Ns_m2 * L / 2), k


def integrate_free(q0, v0, m, c, k, dt, n):
    """Modal accelerations (n, modes) of ``m q'' + c q' + k q = 0`` at dt, 2 dt, .., n dt."""
    nm = len(q0)

    def rhs(_, x):
        q, v = x[:nm], x[nm:]
        return np.concatenate([v, -(c * v + k * q) / m])

    t = dt * np.arange(1, n + 1)
    scale = np.concatenate([np.abs(q0), np.abs(v0)]).max()
    sol = solve_ivp(rhs, (0.0, t[-1]), np.concatenate([q0, v0]), method="DOP853", t_eval=t,
                    rtol=1e-12, atol=1e-14 * scale)
    assert sol.success
    q, v = sol.y[:nm].T, sol.y[nm:].T
    return -(c * v + k * q) / m


def exit_time(params, speed_kmh):
    """When the rear magnet leaves the last span, s (front magnet at -approach_m at t = 0)."""
    g, off = params.guideway, np.array(params.magnet_offsets_m)
    dist = g.n_spans * g.span_length_m + params.simulation.approach_m + off.max() - off.min()
    return dist / (speed_kmh / 3.6)


# ---- departure ---------------------------------------------------------------------------------

def test_departure_max_includes_the_free_vibration_after_exit(smooth_model):
    """a_mid_max_departure, its time and the per-mode maxima = the record followed by an
    independent (solve_ivp) integration of the last span's modal equations; the peak is
    after the vehicle has left and above the record's own maximum (the truncation fixed)."""
    model, P = smooth_model, smooth_model.params
    run = sim.simulate(model, SPEED).raise_if_failed()
    s, ds = run.summary, run.dataset
    p = model.run_inputs(SPEED)
    if P.simulation.girder_period_match:                 # as simulate runs Newmark
        p = p.replace(period_match=1.0)
    traj = run_newmark(model, Route(model, p.speed_m_s, p.dt_s), p, model.equilibrium(p))
    np.testing.assert_array_equal(traj["time"], ds.time.values)      # the same run
    q_end, v_end = traj["girder"][0][-1][:, -1], traj["girder"][1][-1][:, -1]
    if P.simulation.girder_period_match and P.guideway.n_spans - 1 not in traj["released_spans"]:
        # still in the window at the end: the pre-warped state, made physical
        psi = np.tan(model.omega_modes * p.dt_s / 2) / (model.omega_modes * p.dt_s / 2)
        q_end, v_end = q_end * psi ** 2, v_end * psi
    m, c, k = modal_constants(P)
    dt = p.dt_s
    n_tail = int(round(20 * 2 * math.pi / math.sqrt(k[0] / m) / dt))  # 20 periods of mode 1
    a_tail = integrate_free(q_end, v_end, m, c, k, dt, n_tail)        # (n, modes)
    shape = np.array([1.0, 0.0, -1.0])                                # sin(n pi / 2)
    record = np.abs(ds.midspan_acceleration.isel(span=-1).values)
    tail = np.abs(a_tail @ shape)
    assert tail.max() > 1.05 * record.max()         # the peak is in the free vibration
    assert s.a_mid_max_departure == pytest.approx(tail.max(), rel=1e-8)
    t_peak = ds.time.values[-1] + dt * (1 + int(np.argmax(tail)))
    assert s.t_a_mid_max == pytest.approx(t_peak, abs=1e-9)
    t_exit = exit_time(P, SPEED)                     # the record ends at the exit
    assert ds.time.values[-1] - dt < t_exit <= ds.time.values[-1] + 1e-12
    assert s.t_a_mid_max > t_exit + 5 * dt
    modes = np.maximum(np.abs(traj["girder"][2][-1] * shape[:, None]).max(axis=1),
                       np.abs(a_tail * shape).max(axis=0))
    np.testing.assert_allclose(s.a_mid_max_departure_modes, modes, rtol=1e-8)
    assert s.a_mid_max_departure_modes[1] == 0.0
    assert int(np.argmax(s.a_mid_max_departure_modes)) == 0           # mode 1 dominates here


def test_departure_max_agrees_with_idas_over_a_longer_run_out(smooth_model):
    """IDAS integrates every span: run 60 m further and the free vibration is in its record.
    The short run's summary (record + closed-form tail) gives the same maximum and time."""
    short = sim.simulate(smooth_model, SPEED, integrator="idas").raise_if_failed()
    long_model = Model(smooth_params().replace(**{"simulation.departure_m": 60.0}))
    long = sim.simulate(long_model, SPEED, integrator="idas").raise_if_failed()
    a_long = np.abs(long.dataset.midspan_acceleration.isel(span=-1).values)
    assert long.dataset.time.values[-1] > short.summary.t_a_mid_max + 0.2
    assert a_long.max() > 1.05 * float(np.abs(short.dataset.midspan_acceleration
                                              .isel(span=-1)).max())
    assert short.summary.a_mid_max_departure == pytest.approx(a_long.max(), rel=1e-6)
    assert short.summary.t_a_mid_max == pytest.approx(
        long.dataset.time.values[int(np.argmax(a_long))], abs=1e-9)
    # a longer Newmark run reports the same: record and tail hand over exactly
    nm_short = sim.simulate(smooth_model, SPEED).summary
    nm_long = sim.simulate(long_model, SPEED).summary
    assert nm_long.a_mid_max_departure == pytest.approx(nm_short.a_mid_max_departure, rel=1e-12)
    assert nm_long.t_a_mid_max == pytest.approx(nm_short.t_a_mid_max, abs=1e-9)
    np.testing.assert_allclose(nm_long.a_mid_max_departure_modes,
                               nm_short.a_mid_max_departure_modes, rtol=1e-12)


def fake_model(c):
    """What ``free_tail`` reads of a model: the paper's span, damping ``c`` per mode."""
    m, _, k = modal_constants(paper3())
    return SimpleNamespace(modal_mass=m, modal_stiffness=k, modal_damping=np.asarray(c, float))


@pytest.mark.parametrize("c", [[2e5, 1e4, 3e3], [0.0, 0.0, 0.0]], ids=["per-mode", "undamped"])
def test_free_tail_stops_only_when_no_later_value_can_be_larger(c):
    """The tail's maxima (total and per mode, from nothing so far) equal the brute-force
    maxima over TAIL_PERIODS_MAX periods of mode 1 of an independent integration."""
    model = fake_model(c)
    dt, q0, v0 = 1e-3, np.array([2e-4, 5e-5, -3e-5]), np.array([-1e-2, 2e-2, 8e-3])
    tail, tau, modes = run_report.free_tail(model, q0, v0, dt, 0.0, np.zeros(3))
    period = 2 * math.pi / math.sqrt(model.modal_stiffness[0] / model.modal_mass)
    n = math.ceil(run_report.TAIL_PERIODS_MAX * period / dt)
    a = integrate_free(q0, v0, model.modal_mass, model.modal_damping, model.modal_stiffness,
                       dt, n)
    total = np.abs(a @ np.array([1.0, 0.0, -1.0]))
    assert tail == pytest.approx(total.max(), rel=1e-8)
    assert tau == pytest.approx(dt * (1 + int(np.argmax(total))), abs=1e-12)
    np.testing.assert_allclose(modes, [np.abs(a[:, 0]).max(), 0.0, np.abs(a[:, 2]).max()],
                               rtol=1e-8)
    # a maximum so far above every later value: nothing is evaluated, nothing changes
    big = 10 * total.max()
    assert run_report.free_tail(model, q0, v0, dt, big, np.full(3, big))[:2] == (0.0, 0.0)


# ---- ride comfort and actuator -------------------------------------------------------------------

def test_comfort_is_ride_comfort_of_the_dataset_series(rough_run):
    """Centre u_v'' and the car body above magnets 1 and K (eq 15), whole record, run's dt."""
    s, ds = rough_run.summary, rough_run.dataset
    assert s.status == "ok"
    series = {"": ds.u_v_acc.values,
              "_front": ds.body_accel_at_magnet.sel(magnet=1).values,
              "_rear": ds.body_accel_at_magnet.sel(magnet=int(ds.magnet.max())).values}
    seen = set()
    for where, acc in series.items():
        want = ride_comfort(acc, s.dt)
        assert getattr(s, f"iso2631_awz_rms{where}_m_s2") == want["iso2631_awz_rms_m_s2"]
        assert getattr(s, f"sperling_wz{where}") == want["sperling_wz"]
        seen.add(round(want["iso2631_awz_rms_m_s2"], 9))
    assert len(seen) == 3 and min(seen) > 0         # three different records, all excited


def test_actuator_figures_are_the_dataset_maxima(rough_run):
    s, ds = rough_run.summary, rough_run.dataset
    V, i = ds.voltage.values, ds.current.values
    assert s.voltage_peak_V == float(np.abs(V).max())
    assert s.current_peak_A == float(np.abs(i).max())
    assert s.power_peak_W == float(np.abs(V * i).max())
    assert s.power_peak_W > s.voltage_peak_V > 10 * abs(float(V[0, 0]))   # far above V0
    assert math.isinf(paper3().magnet.voltage_limit_V)
    assert s.saturated_fraction == 0.0


def test_saturated_fraction_counts_steps_with_any_magnet_at_the_limit():
    """Steps (samples after t = 0) with any |V| >= limit (1 - 1e-9), over all steps."""
    lim = 100.0
    V = np.full((11, 3), 25.0)
    V[0] = 500.0                                 # t = 0 is not a step
    V[1, 0] = lim                                # at the limit
    V[2, 2] = -lim * (1 - 1e-12)                 # at it within round-off, negative
    V[3, 1] = lim * (1 - 1e-6)                   # below
    V[4, :] = 2 * lim                            # beyond (all magnets: counts once)
    out = run_report.actuator(V, np.ones_like(V), lim)
    assert out["saturated_fraction"] == pytest.approx(3 / 10, rel=1e-15)
    assert run_report.actuator(V, np.ones_like(V), math.inf)["saturated_fraction"] == 0.0
    assert out["voltage_peak_V"] == 500.0


def test_a_run_that_stopped_early_has_no_comfort_figures():
    """A contact (negative Kp) stops the run: comfort None, extremes over what was computed."""
    P = paper3().replace(**{"guideway.n_spans": 2})
    run = sim.simulate(Model(P), 300.0, gains={"kp": -P.controller.kp})
    s, ds = run.summary, run.dataset
    assert s.status == "ContactError" and 0 < s.steps < 200
    for name in ("iso2631_awz_rms_m_s2", "iso2631_awz_rms_front_m_s2",
                 "iso2631_awz_rms_rear_m_s2", "sperling_wz", "sperling_wz_front",
                 "sperling_wz_rear"):
        assert getattr(s, name) is None, name
    assert s.voltage_peak_V == float(np.abs(ds.voltage.values).max())
    # the vehicle never reached the departure girder: its maximum is not 0 but not reached
    assert math.isnan(s.a_mid_max_departure) and s.a_mid_dominant_mode is None
    assert "never reached span 2" in s.not_reached["a_mid_max_departure"]
    assert json.loads(json.dumps(s.to_json()))["sperling_wz"] is None
    assert json.loads(json.dumps(s.to_json()))["a_mid_max_departure"] is None


@pytest.mark.parametrize("case", ["completed", "contact"])
def test_summary_without_the_record_is_the_same_to_the_last_digit(case):
    """``record=False`` (a sweep's runs) evaluates only the last span after the vehicle has
    left the others and builds no dataset: its summary is the full run's, every field
    equal (twelve spans, 500 km/h, irregularity and aero on; and a run stopped by contact)."""
    P = paper3().replace(**{"guideway.n_spans": 12})
    gains = {"kp": -P.controller.kp} if case == "contact" else None
    model = Model(P)
    full = sim.simulate(model, 500.0, gains=gains)
    light = sim.simulate(model, 500.0, gains=gains, record=False)
    assert light.dataset is None and full.dataset.sizes["span"] == 12
    a, b = full.summary.to_json(), light.summary.to_json()
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    assert (full.error is None) == (case == "completed") == (light.error is None)


# ---- summary.json and the sweep -----------------------------------------------------------------

def test_summary_json_carries_the_new_fields(tmp_path, rough_run):
    pfile = write(tmp_path / "short.toml", SHORT + "modes_per_span = 3\n")
    assert cli_main(["simulate", "--params", pfile, "--speed", 300, "--out", tmp_path / "o"]) == 0
    written = json.loads((tmp_path / "o" / "summary.json").read_text())
    want = rough_run.summary.to_json()
    for name in (*NEW_SCALARS, "iso2631_awz_rms_front_m_s2", "sperling_wz_rear",
                 "a_mid_max_departure_modes", "a_mid_max_departure"):
        assert written[name] == pytest.approx(want[name], rel=1e-12), name


def test_sweep_records_and_dataset_carry_the_new_responses(tmp_path):
    """Each run file and sweep.nc hold every response of RESPONSES, equal to the run's
    summary; a run file of the previous format (no such keys) is computed again."""
    assert set(NEW_SCALARS) <= set(RESPONSES)
    out = tmp_path / "sw"
    ds = run_sweep(loads(SHORT), [300.0], aero="on", out=out, workers=1, progress=False)
    rec_file = out / "runs" / "v300.0_on_s1.json"
    rec = json.loads(rec_file.read_text())
    want = sim.simulate(Model(loads(SHORT)), 300.0, aero=True).summary
    for name, (units, _) in RESPONSES.items():
        assert rec[name] == pytest.approx(getattr(want, name), rel=1e-12), name
        assert ds[name].attrs["units"] == units
        assert float(ds[name].sel(speed_kmh=300.0, aero="on").item()) == pytest.approx(rec[name])
    assert rec["version"] == RUN_FILE_VERSION
    old = {k: v for k, v in rec.items() if k not in NEW_SCALARS} | {"version": 1}
    rec_file.write_text(json.dumps(old))
    again = run_sweep(loads(SHORT), [300.0], aero="on", out=out, workers=1, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["n_computed"], summary["n_reused"]) == (1, 0)
    assert json.loads(rec_file.read_text())["sperling_wz"] == pytest.approx(rec["sperling_wz"])
    xr.testing.assert_allclose(again.drop_vars("wall_time_s"), ds.drop_vars("wall_time_s"))
