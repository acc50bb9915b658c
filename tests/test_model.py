"""The one CasADi model: static equilibrium, girder frequencies, signs, and Jacobians.

Each check is against something independent of the model code: hand-computed weights and
lifts, the Euler-Bernoulli beam frequency, numpy interpolation, finite differences.
"""

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.physics import aero as aero_mod
from maglev_ctrl.errors import EquilibriumError
from maglev_ctrl.physics.model import Model, kmh, mode_shape_function
from maglev_ctrl.physics.parameters import paper


@pytest.fixture(scope="module")
def model():
    return Model(paper())


def _weight(p):
    v = p.vehicle
    return (v.body_mass_per_length_kg_m * v.length_m + v.frame_mass_per_length_kg_m * v.length_m
            + v.n_magnets * v.magnet_mass_kg) * v.gravity_m_s2


@pytest.mark.parametrize("speed", [0.1, 300.0, 700.0])
def test_equilibrium_aero_off_is_exact(model, speed):
    """Aero off: forces sum to the weight, every gap is h0 and every flux gamma0."""
    p = model.params
    eq = model.equilibrium(model.run_inputs(speed, aero_on=False))
    W = _weight(p)
    assert abs(eq.G.sum() - W) <= 1e-9 * W
    np.testing.assert_allclose(eq.h, p.magnet.nominal_gap_m, rtol=1e-12)
    np.testing.assert_allclose(eq.y[:p.vehicle.n_magnets], p.magnet.nominal_current_A
                               / p.magnet.nominal_gap_m, rtol=1e-12)
    np.testing.assert_allclose(eq.i, p.magnet.nominal_current_A, rtol=1e-12)


@pytest.mark.parametrize("speed", [300.0, 450.0, 700.0])
def test_equilibrium_with_aero_balances_weight_minus_lift(model, speed):
    """Aero on: sum of magnet forces = weight - steady lift (eq 13 at the trimmed pitch), and
    the magnet moments balance the aerodynamic pitching moment."""
    p = model.params
    eq = model.equilibrium(model.run_inputs(speed, aero_on=True))
    tab = aero_mod.load_table(p.aero.table)
    alpha_deg = math.degrees(eq.qv[3])              # car-body pitch
    q = 0.5 * p.aero.air_density_kg_m3 * kmh(speed) ** 2 * p.aero.frontal_area_m2
    lift = q * np.interp(alpha_deg, tab.alpha_deg, tab.c_y)
    moment = q * p.aero.reference_height_m * np.interp(alpha_deg, tab.alpha_deg, tab.c_m)
    W = _weight(p)
    assert lift > 0.005 * W     # the check is not vacuous (1.7 % of W at 300 km/h)
    assert abs(eq.G.sum() - (W - lift)) <= 1e-9 * W
    d = np.array(p.magnet_offsets_m)
    assert abs(np.dot(d, eq.G) + moment) <= 1e-9 * W * p.vehicle.length_m
    # suspension carries the lift: k_v l (u_v - u_b) = lift
    kh = p.vehicle.suspension_stiffness_N_m2 * p.vehicle.length_m
    assert kh * (eq.qv[2] - eq.qv[0]) == pytest.approx(lift, rel=1e-9)


def test_flux_only_law_has_no_equilibrium_under_lift():
    """The paper's law (g_h = g_d = 0) holds the flux, so it cannot carry a steady lift."""
    m = Model(paper().replace(**{"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0}))
    assert m.equilibrium(m.run_inputs(300, aero_on=False)).h == pytest.approx(0.03)
    with pytest.raises(EquilibriumError, match="gap_gain = 0"):
        m.equilibrium(m.run_inputs(300, aero_on=True))


def _plant_jacobians(model, x, p):
    lay = model.layout
    n2, n1 = lay.n_second, lay.n_first
    K, ng = lay.n_magnets, lay.n_girder
    xs = ca.SX.sym("x", 2 * n2 + n1)
    z = ca.DM.zeros(K, ng)
    F, g, *_ = model.plant(xs[:n2], xs[n2:2 * n2], xs[2 * n2:], z, z, ca.DM.zeros(K),
                           ca.DM.zeros(K), ca.DM.zeros(K), p)
    f = ca.Function("f", [xs], [ca.vertcat(F, g)])
    J = ca.Function("J", [xs], [ca.jacobian(ca.vertcat(F, g), xs)])
    return f, np.asarray(J(x))


@pytest.mark.parametrize("n_modes", [1, 3, 8])
def test_mode_shapes_are_the_sines_of_eq_1(n_modes):
    """sin(n pi xi / L) and its slope (numpy's own sine) inside the span, zero outside: the
    angle-sum recurrence of the model stays within a few 1e-15."""
    L = 25.0
    xi = np.linspace(-2.0, L + 2.0, 5001)
    phi, dphi = (np.asarray(v) for v in mode_shape_function(L, n_modes)(xi[None, :]))
    n = np.arange(1, n_modes + 1)[:, None]
    on = (xi >= 0) & (xi < L)
    np.testing.assert_allclose(phi, np.sin(n * np.pi * xi / L) * on, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dphi * L / (n * np.pi), np.cos(n * np.pi * xi / L) * on,
                               rtol=0, atol=1e-14)
    assert not phi[:, ~on].any() and not dphi[:, ~on].any()


def test_girder_first_frequency_from_the_model(model):
    """The plant's girder block has f1 = (pi/2L^2) sqrt(EI/m) = 6.48 Hz (Table 1: 6.5 Hz)."""
    lay = model.layout
    n2 = lay.n_second
    x = np.zeros(2 * n2 + lay.n_first)
    _, J = _plant_jacobians(model, x, model.run_inputs(0.1, aero_on=False).vector())
    gi = np.arange(4, n2)
    Kq = -J[np.ix_(gi, gi)]
    Cq = -J[np.ix_(gi, n2 + gi)]
    M = model.mass_diagonal()[gi]
    A = np.block([[np.zeros_like(Kq), np.eye(len(gi))], [-Kq / M[:, None], -Cq / M[:, None]]])
    freqs = np.sort(np.abs(np.linalg.eigvals(A).imag)) / (2 * math.pi)
    f1 = freqs[freqs > 0][0]
    assert f1 == pytest.approx(6.48, rel=0.005)
    g = paper().guideway
    exact = math.pi / (2 * g.span_length_m ** 2) * math.sqrt(g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)
    # damped frequency of the first mode: sqrt(1 - zeta^2) below the undamped one
    zeta = g.damping_Ns_m2 / (2 * g.mass_per_length_kg_m * 2 * math.pi * exact)
    assert f1 == pytest.approx(exact * math.sqrt(1 - zeta ** 2), rel=1e-9)


def test_plant_jacobian_matches_finite_differences(model):
    """CasADi's Jacobian of the plant equals central differences at a perturbed state."""
    lay = model.layout
    n2, n1 = lay.n_second, lay.n_first
    p = model.run_inputs(500, aero_on=True)
    eq = model.equilibrium(p)
    rng = np.random.default_rng(0)
    x = np.zeros(2 * n2 + n1)
    x[:4] = eq.qv + rng.normal(scale=[1e-3, 1e-4, 1e-3, 1e-4])
    x[2 * n2:] = eq.y * (1 + rng.normal(scale=1e-3, size=n1))
    f, J = _plant_jacobians(model, x, p.vector())
    scale = np.concatenate([np.full(n2, 1e-4), np.full(n2, 1e-3), np.abs(eq.y) * 1e-4 + 1e-6])
    Jfd = np.zeros_like(J)
    for j in range(len(x)):
        e = np.zeros_like(x)
        e[j] = scale[j]
        Jfd[:, j] = (np.asarray(f(x + e)).ravel() - np.asarray(f(x - e)).ravel()) / (2 * scale[j])
    err = np.abs(J - Jfd) * scale[None, :]
    ref = np.abs(J) * scale[None, :]
    assert np.max(err) <= 1e-6 * np.max(ref)


def test_gap_sign_physical_and_paper_literal():
    """Raising the frame closes the gap (EMS, erratum 1); paper_literal opens it (eq 8)."""
    for literal, sign in ((False, -1.0), (True, +1.0)):
        pr = paper().replace(**{"simulation.paper_literal": literal, "controller.gap_gain": 0.0,
                                "controller.gap_rate_gain": 0.0})
        m = Model(pr)
        K = m.layout.n_magnets
        guess = m.initial_guess()
        z = np.zeros(K)
        qv = np.array([1e-3, 0, 0, 0])
        h = np.asarray(m.core(qv, np.zeros(4), guess["y"], z, z, z, z, z,
                              m.run_inputs(1, aero_on=False).vector())[3]).ravel()
        np.testing.assert_allclose(h - 0.03, sign * 1e-3, rtol=1e-12)
        # girder deflection (down) brings the rail to the magnet: the physical gap closes;
        # paper_literal ignores the girder
        w = np.full(K, 2e-3)
        h = np.asarray(m.core(np.zeros(4), np.zeros(4), guess["y"], w, z, z, z, z,
                              m.run_inputs(1, aero_on=False).vector())[3]).ravel()
        np.testing.assert_allclose(h - 0.03, 0.0 if literal else -2e-3, atol=1e-15)


def test_magnet_force_is_eq5(model):
    """G_k = kappa0 (i_k/h_k)^2 with kappa0 = f0 l (h0/i0)^2 / K (eq 5)."""
    p = model.params
    K = model.layout.n_magnets
    y = model.initial_guess()["y"].copy()
    y[:K] *= np.linspace(0.9, 1.1, K)
    z = np.zeros(K)
    out = model.core(np.zeros(4), np.zeros(4), y, z, z, z, z, z, model.run_inputs(1, aero_on=False).vector())
    G, h, i = (np.asarray(out[j]).ravel() for j in (2, 3, 5))
    kappa0 = _weight(p) / K * (0.03 / 25.0) ** 2
    np.testing.assert_allclose(G, kappa0 * (i / h) ** 2, rtol=1e-12)


@pytest.mark.parametrize("order", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("tau", [1e-4, 2e-3, 3.7e-3])
def test_pade_delay_is_python_controls_realisation(order, tau):
    """The loop delay's realisation: the matrices python-control gives (pade, then tf2ss
    without Slycot), bit for bit."""
    import control

    from maglev_ctrl.physics.model import pade_delay

    ss = control.tf2ss(control.tf(*control.pade(tau, order)))
    for ours, theirs in zip(pade_delay(tau, order), (ss.A, ss.B, ss.C, ss.D)):
        np.testing.assert_array_equal(ours, np.asarray(theirs))


def test_first_order_pade_closed_form():
    """(1 - s tau/2) / (1 + s tau/2): A = -2/tau, B = 1, C = 4/tau, D = -1; and the model's
    balanced realisation has the transfer function of the third-order approximant, whose
    phase is -omega tau to 1e-6 at omega tau = 0.1."""
    from maglev_ctrl.physics.model import pade_delay

    tau = 2e-3
    A, B, C, D = pade_delay(tau, 1)
    np.testing.assert_allclose([A[0, 0], B[0, 0], C[0, 0], D[0, 0]],
                               [-2 / tau, 1.0, 4 / tau, -1.0], rtol=1e-15)
    m = Model(paper())
    A, B, C, D = m.delay_ss
    t = m.params.controller.loop_delay_s
    for wt in (0.1, 1.0):
        s = 1j * wt / t
        H = (C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D)[0, 0]
        x = -s * t                                # [3/3] Pade of exp(x), closed form
        P = (1 + x / 2 + x ** 2 / 10 + x ** 3 / 120) / (1 - x / 2 + x ** 2 / 10 - x ** 3 / 120)
        assert abs(H - P) < 1e-12 and abs(abs(H) - 1) < 1e-12
    assert abs(np.angle((C @ np.linalg.solve(0.1j / t * np.eye(A.shape[0]) - A, B) + D)[0, 0])
               + 0.1) < 1e-6


def test_building_a_model_does_not_import_python_control():
    """python-control (1-2 s to import) is the tuning's; the model and a run do without."""
    import subprocess
    import sys

    code = ("import sys; from maglev_ctrl.physics.model import Model; "
            "from maglev_ctrl.physics.parameters import paper; "
            "m = Model(paper()); assert m.delay_ss is not None; "
            "print('control' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False"]
