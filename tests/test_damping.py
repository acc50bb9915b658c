"""Girder damping models (``guideway.damping_model``: mass, modal, rayleigh).

* each model's modal damping ratios, read off the eigenvalues of the linearised plant's
  girder block on the rigid approach (uncoupled there: zeta = -Re(lambda)/|lambda|), are the
  requested ones: one value, a list per mode, the Rayleigh fit (both anchors exactly, a/(2w) +
  b w/2 elsewhere with a, b solved here), and c / (2 m omega_n) for the paper's model;
* a released span under modal damping vibrates as an independent integration (scipy
  solve_ivp) of m q'' + c q' + k q = 0 from its release state says, to 1e-8;
* the moving-force closed form follows the damping model (and differs from the mass model's);
* ``linearize`` reports the girder modes; bad inputs give one-line errors.
"""

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import cli_main, one_line_error
from maglev_ctrl.design.linearise import linearize
from maglev_ctrl.errors import ParameterError
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import loads, paper


def paper3():
    """The preset with three girder modes per span (what these tests were written for)."""
    return paper().replace(**{"guideway.modes_per_span": 3})

P = paper3()
G = P.guideway
L, EI, MU, C = G.span_length_m, G.flexural_rigidity_Nm2, G.mass_per_length_kg_m, G.damping_Ns_m2


def omega_exact(n_modes: int) -> np.ndarray:
    """omega_n = (n pi / L)^2 sqrt(EI / m) of a simply supported beam, rad/s."""
    n = np.arange(1, n_modes + 1)
    return (n * math.pi / L) ** 2 * math.sqrt(EI / MU)


def girder_eigen(params):
    """(omega, zeta) per mode and window span, shape (modes, spans), from the eigenvalues of
    the girder block of the plant linearised on the rigid approach."""
    pl = linearize(Model(params), 0.0, "approach")
    A, names = pl.A, pl.state_names
    gi = [i for i, s in enumerate(names) if s.startswith(("q_w", "dq_w"))]
    other = [i for i in range(len(names)) if i not in gi]
    assert np.all(A[np.ix_(gi, other)] == 0) and np.all(A[np.ix_(other, gi)] == 0)
    lam = np.linalg.eigvals(A[np.ix_(gi, gi)])
    full = np.linalg.eigvals(A)
    assert all(np.min(np.abs(full - z)) < 1e-9 * abs(z) for z in lam)   # eigenvalues of A too
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))]
    nm = params.guideway.modes_per_span
    lam = lam.reshape(nm, -1)
    return np.abs(lam), -lam.real / np.abs(lam)


def with_damping(**kw):
    return P.replace(**{f"guideway.{k}": v for k, v in kw.items()})


@pytest.mark.parametrize("kw, expected", [
    (dict(modes_per_span=4, damping_model="modal", modal_damping_ratio=(0.02,)),
     [0.02] * 4),
    (dict(modes_per_span=6, damping_model="modal",
          modal_damping_ratio=(0.05, 0.01, 0.03, 0.002, 0.2, 0.07)),
     [0.05, 0.01, 0.03, 0.002, 0.2, 0.07]),
    (dict(modes_per_span=4, damping_model="mass"),
     C / (2 * MU * omega_exact(4))),
], ids=["modal-one-value", "modal-list", "mass"])
def test_modal_damping_ratios_from_eigenvalues(kw, expected):
    """Every girder mode of every window span has the requested ratio (1e-6) at its exact
    frequency; the model's ``modal_damping_ratio`` says the same."""
    params = with_damping(**kw)
    omega, zeta = girder_eigen(params)
    nm = kw["modes_per_span"]
    np.testing.assert_allclose(omega, omega_exact(nm)[:, None] * np.ones_like(omega), rtol=1e-9)
    np.testing.assert_allclose(zeta, np.broadcast_to(np.asarray(expected)[:, None], zeta.shape),
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(Model(params).modal_damping_ratio, expected, rtol=0, atol=1e-12)


def test_mass_model_is_the_papers_c_per_length():
    """The default ('mass') keeps the scalar c L/2 of every mode, exactly."""
    m = Model(P)
    assert P.guideway.damping_model == "mass"
    assert m.modal_damping.shape == (3,) and np.all(m.modal_damping == C * L / 2)


def test_rayleigh_hits_the_anchors_and_follows_the_fit():
    """Anchors at modes 1 and 3: those ratios exactly (1e-6), the others a/(2w) + b w/2 with
    a, b solved independently; the Rayleigh ratios are not the mass model's."""
    w = omega_exact(6)
    za, zb = 0.03, 0.015
    fa, fb = w[0] / (2 * math.pi), w[2] / (2 * math.pi)
    params = with_damping(modes_per_span=6, damping_model="rayleigh",
                          rayleigh_damping_ratios=(za, zb), rayleigh_frequencies_hz=(fa, fb))
    a, b = np.linalg.solve([[1 / (2 * w[0]), w[0] / 2], [1 / (2 * w[2]), w[2] / 2]], [za, zb])
    fit = a / (2 * w) + b * w / 2
    _, zeta = girder_eigen(params)
    assert zeta[0] == pytest.approx(np.full(zeta.shape[1], za), abs=1e-6)
    assert zeta[2] == pytest.approx(np.full(zeta.shape[1], zb), abs=1e-6)
    np.testing.assert_allclose(zeta, np.broadcast_to(fit[:, None], zeta.shape), rtol=0, atol=1e-6)
    assert np.max(np.abs(fit - C / (2 * MU * w))) > 0.01
    # the parameters' own fit through anchors off the mode frequencies
    g = with_damping(damping_model="rayleigh", rayleigh_damping_ratios=(0.01, 0.04),
                     rayleigh_frequencies_hz=(100.0, 3.0)).guideway
    a, b = g.rayleigh_coefficients()
    wa, wb = 2 * math.pi * 100.0, 2 * math.pi * 3.0
    assert [a / (2 * wa) + b * wa / 2, a / (2 * wb) + b * wb / 2] == pytest.approx([0.01, 0.04],
                                                                                  rel=1e-12)


def test_released_span_vibrates_as_an_independent_integration():
    """Two spans at 50 km/h, modal damping per mode: after the vehicle leaves span 1 its modal
    coordinates match solve_ivp of m q'' + c q' + k q = 0 (c = 2 zeta w m, from the requested
    ratios) from the release state, to 1e-8 of each mode's peak."""
    from maglev_ctrl.solvers.route import Route
    from maglev_ctrl.solvers.newmark_run import run_newmark

    zeta = np.array([0.02, 0.05, 0.1])
    params = P.replace(**{"guideway.n_spans": 2, "guideway.damping_model": "modal",
                          "guideway.modal_damping_ratio": tuple(zeta)})
    model = Model(params)
    p = model.run_inputs(50.0)
    route = Route(model, p.speed_m_s, p.dt_s)
    traj = run_newmark(model, route, p, model.equilibrium(p))
    assert traj["error"] is None
    x_rear = route.magnet_positions(traj["time"]).min(axis=0)
    k_rel = int(np.argmax(x_rear >= L - 1e-9))                # rear magnet leaves span 1
    q, v = traj["girder"][0, 0], traj["girder"][1, 0]          # (modes, T)
    t = traj["time"][k_rel:] - traj["time"][k_rel]
    assert t[-1] > 0.5 and np.all(np.abs(q[:, k_rel]) > 0)
    w = omega_exact(3)
    m = MU * L / 2
    c, k = 2 * zeta * w * m, w ** 2 * m
    for n in range(3):
        sol = solve_ivp(lambda _t, x, cn=c[n], kn=k[n]: [x[1], -(cn * x[1] + kn * x[0]) / m],
                        (0, t[-1]),
                        [q[n, k_rel], v[n, k_rel]], method="DOP853", t_eval=t, rtol=1e-13,
                        atol=1e-16 * max(1.0, abs(v[n, k_rel])))
        peak = np.max(np.abs(sol.y[0]))
        np.testing.assert_allclose(q[n, k_rel:], sol.y[0], rtol=0, atol=1e-8 * peak)
        np.testing.assert_allclose(v[n, k_rel:], sol.y[1], rtol=0,
                                   atol=1e-8 * np.max(np.abs(sol.y[1])))


def test_moving_force_closed_form_follows_the_damping_model():
    """Newmark on the model's girder vs the closed form, both with modal damping (1 % of the
    peak); the closed form is not the mass model's there (the check can tell them apart)."""
    from maglev_ctrl.solvers.moving_force import moving_force, moving_force_closed_form

    params = with_damping(damping_model="modal", modal_damping_ratio=(0.3, 0.2, 0.1))
    ds = moving_force(Model(params), 150.0, 1.0e5)
    exact = ds.midspan_deflection_closed_form.values
    peak = np.max(np.abs(exact))
    assert np.max(np.abs(ds.midspan_deflection.values - exact)) < 0.01 * peak
    mid = np.sin(np.arange(1, 4) * math.pi / 2)
    mass = moving_force_closed_form(P.guideway, 150.0, 1.0e5, ds.time.values) @ mid
    assert np.max(np.abs(mass - exact)) > 0.05 * peak


def test_linearize_reports_girder_modes(tmp_path, capsys):
    """``linearize`` prints each mode's frequency and ratio; linear.json has girder_modes."""
    f = tmp_path / "p.toml"
    f.write_text('[guideway]\nmodes_per_span = 4\ndamping_model = "modal"\n'
                 'modal_damping_ratio = [0.01, 0.02, 0.03, 0.04, 0.05]\n')
    assert cli_main(["linearize", "--params", f, "--out", tmp_path / "lin"]) == 0
    out = capsys.readouterr().out
    assert "girder modes (modal damping): 1: 6.481 Hz 1 %" in out and "4: 103.7 Hz 4 %" in out
    modes = json.loads((tmp_path / "lin" / "linear.json").read_text())["girder_modes"]
    assert [g["mode"] for g in modes] == [1, 2, 3, 4]
    np.testing.assert_allclose([g["frequency_hz"] for g in modes], omega_exact(4) / (2 * math.pi),
                               rtol=1e-12)
    np.testing.assert_allclose([g["damping_ratio"] for g in modes], [0.01, 0.02, 0.03, 0.04],
                               rtol=1e-12)


@pytest.mark.parametrize("kw, words", [
    (dict(damping_model="modal", modal_damping_ratio=(0.01, 0.02)),
     ["guideway.modal_damping_ratio", "guideway.modes_per_span = 3"]),
    (dict(damping_model="rayleigh", rayleigh_frequencies_hz=(6.0, 6.0)),
     ["guideway.rayleigh_frequencies_hz", "differ"]),
    (dict(damping_model="rayleigh", rayleigh_damping_ratios=(0.05, 0.001),
          rayleigh_frequencies_hz=(6.0, 30.0)),
     ["guideway.rayleigh_damping_ratios", "mode 3", ">= 0"]),
    (dict(modes_per_span=6, damping_model="rayleigh", rayleigh_damping_ratios=(0.02, 0.5),
          rayleigh_frequencies_hz=(6.0, 30.0)),
     ["guideway.rayleigh_damping_ratios", "mode 4", "< 1"]),
    (dict(damping_model="modal", modal_damping_ratio=(1.0,)),
     ["guideway.modal_damping_ratio", "< 1"]),
    (dict(damping_model="viscous"), ["guideway.damping_model", "'rayleigh'"]),
], ids=["modal-list-short", "rayleigh-same-f", "rayleigh-negative", "rayleigh-overcritical",
        "modal-critical", "unknown-model"])
def test_bad_damping_inputs_are_one_line(kw, words, tmp_path, capsys):
    """ParameterError with one line naming the fields; the CLI exits 2 with one line."""
    with pytest.raises(ParameterError) as exc:
        with_damping(**kw)
    msg = str(exc.value)
    assert "\n" not in msg and all(w_ in msg for w_ in words), msg
    toml = "[guideway]\n" + "".join(
        f"{k} = {json.dumps(list(v) if isinstance(v, tuple) else v)}\n" for k, v in kw.items())
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(ParameterError):
        loads(toml)
    code = cli_main(["params", "check", f])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert words[0] in line


def test_longer_modal_list_and_the_other_models_fields_are_accepted():
    """A list longer than modes_per_span uses its first values; the inactive models' fields
    are not checked against each other (Rayleigh frequencies equal under 'modal')."""
    p = with_damping(modes_per_span=2, damping_model="modal", modal_damping_ratio=(0.01, 0.02, 0.5),
                     rayleigh_frequencies_hz=(6.0, 6.0))
    np.testing.assert_allclose(Model(p).modal_damping_ratio, [0.01, 0.02], rtol=1e-12)
