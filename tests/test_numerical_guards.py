"""Non-finite values stop a run as a NumericalError (exit 7), never as a "contact"; the run
keeps its finite part; figures the run did not reach are NaN / null with a reason; trim
failures say which condition failed; CasADi's printed warnings end up in the message.

A NaN is injected by replacing the rail irregularity with a profile that is NaN beyond
x = 10 m (the front magnet gets there at step 420 at 300 km/h), so the tests do not depend
on which parameter values validation lets through.
"""

import json
import math

import casadi as ca
import numpy as np
import pytest
from conftest import SHORT, cli_main, one_line_error, open_nc, run_cli, write

from maglev_ctrl.errors import ContactError, EquilibriumError, NumericalError
from maglev_ctrl.physics import irregularity as irr
from maglev_ctrl.physics.irregularity import evaluate
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers.failure import first_failure
from maglev_ctrl.solvers.simulate import simulate

X_BAD = 10.0                                   #: m: the poisoned profile is NaN beyond
SPEED = 300.0                                  #: km/h
STEP_BAD = 420                                 #: the front magnet (x0 = -25 m) reaches X_BAD


def _profile_nan_beyond(x_bad: float):
    def build(self):
        x = ca.SX.sym("x")
        r = ca.if_else(x > x_bad, np.nan, 1e-4 * ca.sin(x))
        return ca.Function("rail_irregularity", [x], [r, ca.jacobian(r, x)], ["x"],
                           ["r", "drdx"])
    return property(build)


def _poison(monkeypatch, x_bad: float) -> None:
    """Every Model built from here on has the NaN-beyond-``x_bad`` rail profile, as its
    Function and on its tabulation grid."""
    monkeypatch.setattr(Model, "rail_irregularity", _profile_nan_beyond(x_bad))
    monkeypatch.setattr(Model, "rail_irregularity_grid", property(
        lambda self: lambda x0, h, n: evaluate(self.rail_irregularity, x0 + h * np.arange(n))))
    # the tables this process holds are keyed by the irregularity's parameters, which the
    # poison leaves as they are: start from none
    monkeypatch.setattr(irr, "_tables", irr.OrderedDict())


@pytest.fixture
def poisoned(monkeypatch):
    """Every Model built in the test has the NaN-beyond-10-m rail profile."""
    _poison(monkeypatch, X_BAD)


def _short():
    return paper().replace(**{"guideway.n_spans": 2})


def _finite(ds) -> bool:
    return all(np.all(np.isfinite(v.values)) for v in ds.data_vars.values() if v.dtype.kind == "f")


# ---- the check itself ------------------------------------------------------------------------

def test_a_nan_gap_is_not_a_contact_and_comes_first():
    """first_failure: a NaN gap is a NumericalError naming the gap, a finite gap below the
    contact gap a ContactError; at the same step the NaN wins; step numbers count from
    step0, and the kept time is t_before for a failure in the first column."""
    model = Model(_short())
    t = np.arange(1, 6) * 1e-3
    h = np.full((8, 5), 0.03)
    h[1, 3] = np.nan
    idx, err = first_failure(model, h, None, t, step0=100, t_before=0.1)
    assert idx == 3 and isinstance(err, NumericalError) and not isinstance(err, ContactError)
    assert err.name == "h_2 (gap)" and err.step == 104 and err.time_s == pytest.approx(0.004)
    h[5, 3] = 0.0                                      # contact at the same step: NaN first
    assert isinstance(first_failure(model, h, None, t)[1], NumericalError)
    h[0, 2] = 0.0005                                   # an earlier, finite contact
    idx, err = first_failure(model, h, None, t)
    assert idx == 2 and isinstance(err, ContactError) and err.magnet == 1
    state = np.ones((2, 5))
    state[1, 0] = np.inf                               # a named channel before the gaps
    idx, err = first_failure(model, np.full((8, 5), 0.03), None, t, t_before=0.1,
                             channels=((["a", "b"], state),))
    assert idx == 0 and err.name == "b" and "results up to t = 0.1000 s kept" in str(err)


# ---- both integrators -------------------------------------------------------------------------

def test_newmark_stops_at_the_first_non_finite_forcing(poisoned):
    """NaN in the rail under magnet 1 at step 420: NumericalError (not contact), the forcing
    channel named, the dataset finite and ending at the step before."""
    run = simulate(Model(_short()), SPEED)
    err = run.error
    assert isinstance(err, NumericalError), run.summary.message
    assert err.name.startswith("r_1") and err.step == STEP_BAD
    assert err.time_s == pytest.approx(STEP_BAD * 1e-3)
    assert "contact" not in str(err) and "t = 0.4200 s (step 420)" in str(err)
    ds, s = run.dataset, run.summary
    assert s.steps == STEP_BAD - 1 and ds.sizes["time"] == STEP_BAD and _finite(ds)
    assert (s.status, s.completed, s.stopped) == ("NumericalError", False, "non-finite")


def test_idas_stops_at_the_first_non_finite_step_with_casadi_quoted(poisoned, capfd):
    """The same in IDAS: a NumericalError at the failing output step, the state named from
    CasADi's NaN warning, which is quoted in the message and not printed; finite record."""
    run = simulate(Model(_short()), SPEED, integrator="idas", reference_tol=1e-6)
    err = run.error
    assert isinstance(err, NumericalError), run.summary.message
    assert STEP_BAD <= err.step <= STEP_BAD + 2 and err.name.startswith("d/dt ")
    assert "NaN detected" in str(err)
    printed = capfd.readouterr()
    assert "WARNING" not in printed.out + printed.err
    assert run.summary.steps == err.step - 1 and _finite(run.dataset)


def test_cli_exits_7_with_one_line_and_writes_the_finite_part(poisoned, tmp_path, capsys):
    """simulate exits 7 (one stderr line naming the channel), summary.json says not completed
    and not reached with nulls, timeseries.nc holds the finite steps."""
    pfile = write(tmp_path / "p.toml", SHORT)
    code = cli_main(["simulate", "--params", pfile, "--speed", SPEED, "--dt", 2.5e-4,
                     "--out", tmp_path / "o"])
    cap = capsys.readouterr()
    line = one_line_error(code, cap.err, 7)
    assert "non-finite value" in line and "r_1" in line
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["completed"] is False and summary["stopped"] == "non-finite"
    assert summary["a_mid_max_departure"] is None and summary["sperling_wz"] is None
    assert "never reached span 2" in summary["not_reached"]["a_mid_max_departure"]
    assert "not reached (the vehicle never reached span 2" in cap.out
    ds = open_nc(tmp_path / "o" / "timeseries.nc")
    assert ds.sizes["time"] == summary["steps"] + 1 and _finite(ds)


# ---- figures not reached ----------------------------------------------------------------------

@pytest.mark.parametrize("x_bad, reached", [(10.0, False), (30.0, True)])
def test_a_run_that_stopped_has_no_departure_maximum(monkeypatch, x_bad, reached):
    """Stopped before span 2 or on it: the departure girder's maximum over the crossing is
    not known (NaN, the reason says which case, with the partial maximum when on it), the
    comfort figures None, the other figures finite, JSON null."""
    _poison(monkeypatch, x_bad)
    run = simulate(Model(_short()), SPEED)
    s = run.summary
    assert s.status == "NumericalError" and not s.completed and s.stopped == "non-finite"
    assert (-25.0 + s.steps * 1e-3 * SPEED / 3.6 >= 25.0) == reached
    assert math.isnan(s.a_mid_max_departure) and math.isnan(s.t_a_mid_max)
    assert all(math.isnan(m) for m in s.a_mid_max_departure_modes)
    assert s.a_mid_dominant_mode is None and s.iso2631_awz_rms_m_s2 is None
    why = s.not_reached["a_mid_max_departure"]
    assert ("before the vehicle had left span 2 (its maximum so far" in why) == reached
    assert ("never reached span 2" in why) == (not reached)
    assert set(s.not_reached) >= {"a_mid_max_departure", "t_a_mid_max", "sperling_wz"}
    assert math.isfinite(s.a_v_max) and math.isfinite(s.gap_min)
    as_json = json.loads(json.dumps(s.to_json()))
    assert as_json["t_a_mid_max"] is None and as_json["a_mid_max_departure"] is None


def test_a_complete_run_has_every_figure():
    run = simulate(Model(_short()), 400.0, aero=False)
    s = run.summary
    assert s.completed and s.stopped is None and s.not_reached == {}
    assert math.isfinite(s.a_mid_max_departure) and s.sperling_wz is not None


# ---- trim: the message says what failed -------------------------------------------------------

def test_a_huge_kp_trim_failure_names_the_gain_not_the_aero_load():
    """Kp = 1e9 (in range): the forces balance but the flux rates do not vanish; the message
    says so and names controller.kp, not "the steady aerodynamic load may exceed"."""
    model = Model(_short().replace(**{"controller.kp": 1e9}))
    with pytest.raises(EquilibriumError) as info:
        model.equilibrium(model.run_inputs(SPEED))
    msg = str(info.value)
    assert "controller.kp = 1e+09" in msg and "fluxes do not settle" in msg
    assert "aerodynamic load may exceed" not in msg


def test_an_overflowing_aero_table_is_one_line_without_casadi_warnings(tmp_path):
    """A table whose loads overflow: exit 2, one stderr line about the aerodynamic loads, no
    raw CasADi WARNING and no numpy RuntimeWarning lines."""
    write(tmp_path / "big.csv", "alpha_deg,C_y,C_M\n-5,1e308,1e308\n5,-1e308,1e308\n")
    write(tmp_path / "p.toml", SHORT + '[aero]\ntable = "big.csv"\n')
    proc = run_cli("simulate", "--params", "p.toml", "--out", "o", cwd=tmp_path)
    line = one_line_error(proc, 2)
    assert "aero" in line
    assert "WARNING" not in proc.stderr + proc.stdout and "RuntimeWarning" not in proc.stderr
