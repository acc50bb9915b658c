"""The robust levitation design's objective and optimiser: the gains that minimise ride
discomfort (or gap motion) under the hard constraints at every envelope point
(docs/design.md).

* **Design variables**: ``theta = log(gains / reference)`` of ``(kp, ki, g_h, g_d)``, the
  flux PI and the gap-feedback reference of the one model, the same on every magnet.
* **Objective** (:class:`Objective`): a linear surrogate, the exact frequency-domain H2
  integral of the closed loop on the rigid approach at each objective speed,

      J = sum_v [ a_wz,rms(v)^2 / a_ref(v)^2 + rho_V u_rms(v)^2 / V_ref^2 ] / N,
      a_wz,rms^2 = int |W_k(jw) T_a(jw) w(w)|^2 S(w / v) / v dw  over the profile's band,

  plus the girders' deflection under the passing vehicle (its harmonics); ``T_a`` the
  closed-loop response of the car-body centre's acceleration to the rail vector
  ``w(w) = [e^{j w d_k / v}; j w e^{j w d_k / v}]`` (exact time lags, no Pade), ``u_rms`` the
  rms voltage command per magnet. ``--objective gap`` replaces ``a_wz`` by the gaps' rms. The
  loop is algebraic in the gains at each frequency (``u = c (I - c P_e)^-1 q_e``,
  ``c = kp + ki / s``, ``P_e = P0 + g_h P_h + g_d P_h'``), so J is a CasADi expression of
  ``theta`` over precomputed open-loop responses and its gradient is CasADi's AD
  (``tests/test_robust.py`` checks it against central differences). The voltage rms of each
  speed is also a constraint row (:meth:`Objective.voltage_rows`).
* **Constraints**: :class:`~maglev_ctrl.design.robust_constraints.Constraints` (the peaks
  refined between grid points), judged at the end by the exact
  :func:`~maglev_ctrl.design.envelope.evaluate`.
* **Optimiser** (:func:`optimise`): a feasibility phase, then SLSQP on the active set of
  envelope points (those near a bound; any other point the full check finds violated joins),
  from deterministic starts (:data:`START_FACTORS`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..physics import irregularity as irr
from ..physics.comfort import wk_transfer
from .envelope import GAIN_KEYS, DesignPlant, gains_of
from .robust_constraints import Constraints

__all__ = [
    "A_REF",
    "COMFORT_MARGIN",
    "OBJECTIVES",
    "RHO_V",
    "V_REF_FRACTION",
    "Constraints",
    "Objective",
    "OptimiserResult",
    "comfort_rows",
    "default_starts",
    "optimise",
    "stack_rows",
]

OBJECTIVES = ("comfort", "gap")
#: normalisation of the objective: car-body W_k-weighted rms (m/s^2) and gap rms (m)
A_REF = {"comfort": 0.1, "gap": 1e-3}
#: the voltage rms per magnet is normalised by this fraction of the amplifier's limit in
#: the objective (the limit at 4 sigma)
V_REF_FRACTION = 0.25
#: weight of the voltage term (dimensionless, on the normalised voltage rms squared)
RHO_V = 1.0
#: the per-speed comfort rows hold the surrogate this fraction below its target (the spread
#: of the surrogate-to-nonlinear ratio over the designs measured: 0.5 % at 100 km/h, 2 % at
#: 20 km/h; docs/design.md, s.1)
COMFORT_MARGIN = 0.01


def _disturbance_responses(dp: DesignPlant, omega: np.ndarray, wv: np.ndarray) -> dict:
    """Open-loop responses on ``omega`` (rad/s) to the voltage command and to the
    disturbance vector ``wv[i] = [r_1..K; r'_1..K]`` of each frequency: P (e0, gap, gap
    rate) and q (e0, gap, gap rate, car-body acceleration) (complex arrays)."""
    n, K = dp.A.shape[0], dp.K
    C = np.vstack([dp.Ce0, dp.Ch, dp.Cdh, dp.Ca])
    F = np.vstack([dp.Fe0, dp.Fh, dp.Fdh, dp.Fa])
    eye = np.eye(n)
    X = np.linalg.solve(1j * omega[:, None, None] * eye[None] - dp.A[None],
                        np.concatenate([dp.B[None].repeat(len(omega), 0),
                                        (dp.E @ wv.T).T[:, :, None]], axis=2))
    Y = C[None] @ X                                  # (w, 3K + 1, K + 1)
    Y[:, :, K] += (F @ wv.T).T
    return {"P0": Y[:, :K, :K], "Ph": Y[:, K:2 * K, :K], "Pdh": Y[:, 2 * K:3 * K, :K],
                "Pa": Y[:, 3 * K, :K], "q0": Y[:, :K, K], "qh": Y[:, K:2 * K, K],
                "qdh": Y[:, 2 * K:3 * K, K], "qa": Y[:, 3 * K, K]}


def irregularity_excitation(dp: DesignPlant, ir, n: int) -> tuple:
    """``(omega, wv, weight)``: the eq 14 irregularity at the speed of ``dp`` as ``n``
    quadrature nodes (rad/s) over the profile's band, the vector each magnet sees
    (``r_k = e^{j w d_k / v}``, ``r_k' = j w r_k``: exact time lags) and the weights
    ``dw S(w / v) / v`` (m^2 per unit |r|^2), so that a response's mean square is
    ``sum weight |H wv|^2``."""
    v = dp.speed_kmh / 3.6
    lo, hi = 2 * math.pi / ir.wavelength_max_m, 2 * math.pi / ir.wavelength_min_m
    omega, q = _quadrature(v * lo, v * hi, n)
    phase = np.exp(1j * omega[:, None] * dp.offsets[None, :] / v)
    wv = np.concatenate([phase, 1j * omega[:, None] * phase], axis=1)
    return omega, wv, q * irr.psd(omega / v, ir) / v


def girder_excitation(model, dp: DesignPlant, f_max_hz: float = 200.0,
                      samples: int = 4096, max_harmonics: int = 120) -> tuple:
    """``(omega, wv, weight)``: the girders' deflection under the passing vehicle as the
    magnets see it, one-way coupled (the moving-force solution of each span under the
    trimmed magnet forces, Fryba's modal equations with the model's modal constants), in the
    periodic regime over identical spans: harmonics of ``v / L`` up to ``f_max_hz``, at most
    ``max_harmonics`` (the comfort figure converges by the 60th at 20-100 km/h),
    ``r_k = -w_k`` (h = ... + r - w) and its rate, weight 2 (a real periodic signal's mean
    square is twice the sum of its positive harmonics' squared magnitudes)."""
    from scipy.signal import lsim

    v = dp.speed_kmh / 3.6
    L = model.params.guideway.span_length_m
    d = dp.offsets
    # one span [0, L]: modal coordinates while any magnet is on it, vs vehicle midpoint xm
    xm = np.linspace(-d.max(), L - d.min(), samples)
    t = (xm - xm[0]) / v
    xi = xm[:, None] + d[None, :]                               # magnets, local to the span
    on = (xi >= 0) & (xi < L)
    nm = len(model.omega_modes)
    modes = np.arange(1, nm + 1)
    force = np.asarray(dp.trim.G, float)
    q = np.empty((samples, nm))
    for j, nn in enumerate(modes):
        f = np.sum(np.where(on, np.sin(nn * math.pi * xi / L), 0.0) * force, axis=1)
        m_, c_, k_ = model.modal_mass, model.modal_damping[j], model.modal_stiffness[j]
        q[:, j] = lsim(([1.0], [m_, c_, k_]), f, t)[1]
    # the periodic regime: vehicle midpoint at s L, s in [0, 1), magnet k on span floor(.)
    n_per = 512
    s = np.arange(n_per) / n_per * L
    w = np.zeros((n_per, dp.K))
    for k in range(dp.K):
        for shift in range(-2, 3):                # the spans the magnet can be on
            loc = s + d[k] - shift * L           # position on that span
            ok = (loc >= 0) & (loc < L)
            qi = np.array([np.interp(s[ok] - shift * L, xm, q[:, j]) for j in range(nm)]).T
            w[ok, k] += np.sum(qi * np.sin(modes[None, :] * math.pi * loc[ok, None] / L), axis=1)
    c = np.fft.rfft(w, axis=0) / n_per                         # two-sided coefficients
    n_h = min(int(f_max_hz / (v / L)), n_per // 2 - 1, max_harmonics)
    omega = 2 * math.pi * v / L * np.arange(1, n_h + 1)
    r = -c[1:n_h + 1]
    wv = np.concatenate([r, 1j * omega[:, None] * r], axis=1)
    return omega, wv, np.full(n_h, 2.0)


def _quadrature(lo: float, hi: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Log-spaced nodes on [lo, hi] and their trapezoid weights (same units as lo)."""
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    dw = np.diff(w)
    q = np.zeros(n)
    q[:-1] += dw / 2
    q[1:] += dw / 2
    return w, q


def _cplx(z):
    return np.concatenate([np.real(z).ravel(), np.imag(z).ravel()])


def _point_function(K: int, kind: str) -> ca.Function:
    """CasADi Function of one frequency: ``(theta, ref, data) -> (output^2, u^2)`` where the
    output is the car-body acceleration (comfort) or the mean-square gap (gap) and ``u^2``
    the mean-square voltage command per magnet; all complex quantities split in re / im.
    MX with LAPACK's LU for the 2K x 2K solve (its derivatives by CasADi's AD through the
    factorisation): 6 times faster with the Jacobian than the symbolic SX solve."""
    th = ca.MX.sym("theta", 4)
    ref = ca.MX.sym("ref", 4)
    n_mat, n_vec = 2 * K * K, 2 * K
    data = ca.MX.sym("data", 3 * n_mat + 4 * n_vec + 2 + 1)
    g = ref * ca.exp(th)
    kp, ki, gh, gd = g[0], g[1], g[2], g[3]

    def mat(i):
        s = data[i * n_mat:(i + 1) * n_mat]
        return (ca.reshape(s[:K * K], K, K).T, ca.reshape(s[K * K:], K, K).T)

    def vec(i):
        s = data[3 * n_mat + i * n_vec:3 * n_mat + (i + 1) * n_vec]
        return s[:K], s[K:]

    (P0r, P0i), (Phr, Phi_), (Pdr, Pdi) = mat(0), mat(1), mat(2)
    (q0r, q0i), (qhr, qhi), (qdr, qdi), (par, pai) = vec(0), vec(1), vec(2), vec(3)
    base = 3 * n_mat + 4 * n_vec
    qar, qai, omega = data[base], data[base + 1], data[base + 2]
    cr, ci = kp, -ki / omega                      # c = kp + ki / (j w)
    Pr, Pi = P0r + gh * Phr + gd * Pdr, P0i + gh * Phi_ + gd * Pdi
    qr, qi = q0r + gh * qhr + gd * qdr, q0i + gh * qhi + gd * qdi
    # (I - c P) u = c q, in real form
    Mr, Mi = ca.MX.eye(K) - (cr * Pr - ci * Pi), -(cr * Pi + ci * Pr)
    M = ca.vertcat(ca.horzcat(Mr, -Mi), ca.horzcat(Mi, Mr))
    rhs = ca.vertcat(cr * qr - ci * qi, cr * qi + ci * qr)
    u = ca.solve(M, rhs, "lapacklu")
    ur, ui = u[:K], u[K:]
    if kind == "comfort":
        yr = ca.dot(par, ur) - ca.dot(pai, ui) + qar
        yi = ca.dot(par, ui) + ca.dot(pai, ur) + qai
        out2 = yr ** 2 + yi ** 2
    else:                                         # gaps: P_h u + q_h, mean square
        hr = Phr @ ur - Phi_ @ ui + qhr
        hi = Phr @ ui + Phi_ @ ur + qhi
        out2 = ca.sumsqr(hr) / K + ca.sumsqr(hi) / K
    u2 = (ca.sumsqr(ur) + ca.sumsqr(ui)) / K
    return ca.Function("objective_point", [th, ref, data], [out2, u2])


class Objective:
    """The surrogate over the objective speeds (module docstring), on the approach plants
    ``dps`` (one per speed > 0): ``J = sum_v [(y_v / a_ref_v)^2 + rho_V (u_v / V_ref)^2] / N``.

    ``a_ref``: the output's normalisation, one value or one per plant (default ``A_REF`` of
    the kind; the design uses Z-N's surrogate value at each speed, so that ``J`` counts each
    speed relative to Z-N); ``V_ref = voltage_limit_V / voltage_sigma``. ``value(theta)``,
    ``gradient(theta)`` (CasADi AD of every speed's mean squares), ``voltage_rows(theta,
    caps)``, ``per_speed(gains)``: the surrogate's rms figures at each speed."""

    def __init__(self, dps: list[DesignPlant], ir, ref: dict, *, model=None,
                 kind: str = "comfort", voltage_limit_V: float = 440.0, rho_v: float = RHO_V,
                 n: int = 160, a_ref=None, voltage_sigma: float = 1 / V_REF_FRACTION):
        self.kind, self.ref = kind, gains_of(ref)
        self.v_ref = (voltage_limit_V / voltage_sigma if math.isfinite(voltage_limit_V)
                      else math.inf)
        self.rho_v = rho_v
        self.speeds = [dp.speed_kmh for dp in dps]
        fun = _point_function(dps[0].K, kind)
        r = ca.DM([self.ref[k] for k in GAIN_KEYS])
        th = ca.MX.sym("theta", 4)
        y2s, u2s = [], []
        for dp in dps:
            exc = [irregularity_excitation(dp, ir, n)]
            if model is not None and model.params.guideway.model != "rigid":
                exc.append(girder_excitation(model, dp))
            omega = np.concatenate([e[0] for e in exc])
            wv = np.concatenate([e[1] for e in exc])
            weight = np.concatenate([e[2] for e in exc])
            wk2 = np.abs(wk_transfer(1j * omega)) ** 2 if kind == "comfort" else 1.0
            d = _disturbance_responses(dp, omega, wv)
            cols = [np.concatenate([_cplx(d["P0"][i]), _cplx(d["Ph"][i]), _cplx(d["Pdh"][i]),
                                    _cplx(d["q0"][i]), _cplx(d["qh"][i]), _cplx(d["qdh"][i]),
                                    _cplx(d["Pa"][i]), [d["qa"][i].real, d["qa"][i].imag,
                                                        omega[i]]]) for i in range(len(omega))]
            o2, u2 = fun.map(len(omega))(th, r, ca.DM(np.array(cols).T))
            y2s.append(ca.mtimes(o2, ca.DM(weight * wk2)))
            u2s.append(ca.mtimes(u2, ca.DM(weight)))
        y2, u2 = ca.vertcat(*y2s), ca.vertcat(*u2s)
        self._f = ca.Function("mean_squares", [th], [y2, u2])
        self._df = ca.Function("mean_squares_jac", [th], [y2, u2, ca.jacobian(y2, th),
                                                          ca.jacobian(u2, th)])
        self._last = (None, None)
        self.set_reference(A_REF[kind] if a_ref is None else a_ref)

    def set_reference(self, a_ref, rho_v: float | None = None) -> None:
        """The output normalisation (one value, same units as the output rms, or one per
        speed) and, if given, the weight of the voltage term."""
        if rho_v is not None:
            self.rho_v = rho_v
        a = np.broadcast_to(np.asarray(a_ref, float), (len(self.speeds),)).copy()
        self.a_ref = a
        N = len(self.speeds)
        self._wy = 1.0 / (a ** 2 * N)
        self._wu = (np.full(N, self.rho_v / (self.v_ref ** 2 * N)) if math.isfinite(self.v_ref)
                    else np.zeros(N))

    def mean_squares(self, theta, jacobian: bool = True) -> tuple:
        """``(y2, u2, dy2/dtheta, du2/dtheta)``: each speed's output and voltage mean square
        and their Jacobians (CasADi AD), or ``(y2, u2, None, None)`` without ``jacobian``
        (7 times cheaper: the line searches need no derivative); the last theta's values
        are kept."""
        theta = np.asarray(theta, float)
        hit = self._last[0] is not None and np.array_equal(self._last[0], theta)
        if hit and (self._last[1][2] is not None or not jacobian):
            return self._last[1]
        out = [np.asarray(v) for v in (self._df if jacobian else self._f)(theta)]
        self._last = (theta.copy(), (out[0].ravel(), out[1].ravel(),
                                     *(out[2:] if jacobian else (None, None))))
        return self._last[1]

    def theta(self, gains: dict) -> np.ndarray:
        g = gains_of(gains)
        return np.array([math.log(g[k] / self.ref[k]) for k in GAIN_KEYS])

    def gains(self, theta) -> dict:
        return {k: float(self.ref[k] * math.exp(t)) for k, t in zip(GAIN_KEYS, theta, strict=True)}

    def value(self, theta) -> float:
        y2, u2, _, _ = self.mean_squares(theta, jacobian=False)
        return float(self._wy @ y2 + self._wu @ u2)

    def gradient(self, theta) -> np.ndarray:
        _, _, Jy, Ju = self.mean_squares(theta)
        return self._wy @ Jy + self._wu @ Ju

    def rms(self, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(y, u, dy/dtheta, du/dtheta)``: the output and voltage rms at each speed."""
        y2, u2, Jy, Ju = self.mean_squares(theta)
        y, u = np.sqrt(y2), np.sqrt(u2)
        return y, u, Jy / (2 * y[:, None]), Ju / (2 * u[:, None])

    def voltage_rows(self, theta, caps=None) -> tuple[np.ndarray, np.ndarray]:
        """``(c, dc/dtheta)`` of the voltage requirement ``u_rms(v) <= cap_v`` at each speed,
        scaled (``1 - u_rms / cap``); ``caps`` default ``V_ref`` at every speed."""
        caps = np.broadcast_to(np.asarray(self.v_ref if caps is None else caps, float),
                               (len(self.speeds),))
        if not np.all(np.isfinite(caps)):
            return np.zeros(0), np.zeros((0, 4))
        _, u, _, Ju = self.rms(theta)
        return 1.0 - u / caps, -Ju / caps[:, None]

    def per_speed(self, gains: dict) -> list[dict]:
        """The surrogate's rms at each speed: ``output_rms`` (W_k-weighted car-body
        acceleration, m/s^2, or gap rms, m) and ``voltage_rms_V`` (per magnet)."""
        y, u, _, _ = self.rms(self.theta(gains))
        return [{"speed_kmh": v, "output_rms": float(a), "voltage_rms_V": float(b)}
                for v, a, b in zip(self.speeds, y, u, strict=True)]


def comfort_rows(obj: Objective, targets):
    """``theta -> (c, dc/dtheta)``: the per-speed comfort requirement ``y_v <= t_v`` as rows
    ``1 - y_v / t_v`` at each speed of ``obj`` whose target ``t_v`` (the output's units) is
    finite (the others have no row)."""
    t = np.asarray(targets, float)
    ok = np.isfinite(t)

    def rows(theta):
        y, _, Jy, _ = obj.rms(theta)
        return 1.0 - y[ok] / t[ok], -Jy[ok] / t[ok, None]

    return rows


def stack_rows(*fns):
    """The rows of every ``theta -> (c, dc/dtheta)`` of ``fns`` (None ones left out), one
    after the other; None when there are none."""
    fns = [f for f in fns if f is not None]
    if not fns:
        return None

    def rows(theta):
        got = [f(theta) for f in fns]
        return (np.concatenate([g[0] for g in got]),
                np.vstack([np.reshape(g[1], (-1, 4)) for g in got]))

    return rows


# ------------------------------------------------------------------------------------------
#: the deterministic starts, factors on the reference (Z-N) gains (kp, ki, g_h, g_d): a
#: lower-bandwidth loop with a softer gap-rate reference, and a soft levitation (g_h 0.4 x
#: Z-N) with a slow integral. (Z-N itself and Tyreus-Luyben are unstable over the girders
#: with one more mode, and their feasibility phase cost 46 of the 97 s of the first version's
#: optimisation without ever becoming feasible: docs/design.md, s.3.)
START_FACTORS = {"low-bandwidth": (0.3, 0.1, 1.0, 0.5),
                 "soft": (0.2, 0.01, 0.4, 0.1)}
#: bounds of theta = log(gain / reference)
THETA_BOUNDS = (math.log(1e-3), math.log(10.0))
#: a point joins the optimiser's active set when its smallest row is below this
ACTIVE_SLACK = 0.05
#: rows above -FEASIBLE_TOL count as met
FEASIBLE_TOL = 1e-6


def default_starts() -> dict:
    """Start name -> theta (log factors on the reference gains)."""
    return {k: np.log(np.array(v)) for k, v in START_FACTORS.items()}


@dataclass
class OptimiserResult:
    """One SLSQP run: where it started, where it ended, the surrogate values there."""

    start: str
    theta0: np.ndarray
    theta: np.ndarray
    objective: float
    min_constraint: float           #: smallest scaled surrogate row, all points (>= 0: met)
    iterations: int
    success: bool
    message: str
    wall_s: float = 0.0
    active_points: int = 0          #: envelope points in the final active set
    rounds: int = 0                 #: active-set rounds (SLSQP runs)
    history: list = field(default_factory=list, repr=False)

    @property
    def feasible(self) -> bool:
        return self.min_constraint >= -FEASIBLE_TOL


def restore(rows, theta0: np.ndarray, *, target: float = 0.02,
            maxiter: int = 60, stop_at: float | None = None) -> np.ndarray:
    """Phase 1: from ``theta0``, a theta that makes every surrogate constraint
    (``rows(theta) -> (c, dc/dtheta)``) >= ``target`` if SLSQP finds one (maximises the
    smallest constraint, capped at ``target``); ``theta0`` itself when it is feasible.
    ``stop_at``: stop at the first iterate whose smallest row reaches it (a comfort row at
    its floor cannot reach ``target``: without it the phase spent 68 s of a 70 s run)."""
    from scipy.optimize import minimize

    theta0 = np.clip(np.asarray(theta0, float), *THETA_BOUNDS)
    c0 = rows(theta0)[0]
    if c0.min() >= 0:
        return theta0

    def cons(z):
        return rows(z[:4])[0] - z[4]

    def jac(z):
        J = rows(z[:4])[1]
        return np.hstack([J, -np.ones((J.shape[0], 1))])

    def halt(z):
        if stop_at is not None and rows(np.clip(z[:4], *THETA_BOUNDS))[0].min() >= stop_at:
            raise StopIteration

    res = minimize(lambda z: -z[4], np.r_[theta0, c0.min()], callback=halt,
                   jac=lambda z: np.r_[np.zeros(4), -1.0], method="SLSQP",
                   bounds=[THETA_BOUNDS] * 4 + [(None, target)],
                   constraints=[{"type": "ineq", "fun": cons, "jac": jac}],
                   options={"maxiter": maxiter, "ftol": 1e-10})
    return np.clip(np.asarray(res.x[:4], float), *THETA_BOUNDS)


def _rows_of(constraints, points, extra):
    """``theta -> (c, dc/dtheta)``: the rows of ``points`` and the ``extra`` rows."""

    def rows(th):
        c, J = constraints.evaluate(th, points)
        if extra is None:
            return c, J
        ce, Je = extra(th)
        return np.r_[c, ce], np.vstack([J, Je]) if len(ce) else J

    return rows


def _select(slack: np.ndarray, active=()) -> list[int]:
    """``active`` plus the points whose smallest row is below ``ACTIVE_SLACK`` (at least the
    worst point)."""
    return sorted(set(active) | set(np.nonzero(slack < ACTIVE_SLACK)[0].tolist())
                  | {int(np.argmin(slack))})


def optimise(objective, constraints, theta0: np.ndarray, *, start: str = "",
             maxiter: int = 40, extra=None, max_rounds: int = 6,
             ftol: float = 1e-9, restore_target: float = 0.02,
             restore_stop: float | None = None) -> OptimiserResult:
    """SLSQP from ``theta0``: minimise the objective (scaled by its value at the start)
    subject to the surrogate constraints ``c(theta) >= 0``, the ``extra`` rows
    (``theta -> (c, dc/dtheta)``, e.g. the voltage requirement) and ``THETA_BOUNDS``
    (``ftol``: SLSQP's tolerance on the scaled objective; ``restore_target``: the smallest row
    the feasibility phase aims at, below the largest any row can reach: a comfort row held
    at its floor + 1 % cannot reach 0.02, and the phase would spend its 60 iterations on it;
    ``restore_stop``: the phase stops at the first iterate whose smallest row reaches it).

    Active set: SLSQP sees the points whose smallest row is below ``ACTIVE_SLACK``; after it,
    every point is checked and the ones it violates (and any now near their bounds) join;
    repeated from the last theta until no other point is violated (at most ``max_rounds``)."""
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    theta = np.clip(np.asarray(theta0, float), *THETA_BOUNDS)
    active = _select(constraints.point_slack(theta))
    hist, nit, res = [], 0, None
    for rnd in range(1, max_rounds + 1):
        rows = _rows_of(constraints, active, extra)
        theta = restore(rows, theta, target=restore_target, stop_at=restore_stop)
        scale = 1.0 / max(objective.value(theta), 1e-300)

        def f(th, rows=rows, scale=scale):
            val = objective.value(th) * scale
            hist.append((th.copy(), val, float(rows(th)[0].min())))
            return val

        res = minimize(f, theta, jac=lambda th, scale=scale: objective.gradient(th) * scale,
                       method="SLSQP", bounds=[THETA_BOUNDS] * 4,
                       constraints=[{"type": "ineq", "fun": lambda th, rows=rows: rows(th)[0],
                                     "jac": lambda th, rows=rows: rows(th)[1]}],
                       options={"maxiter": maxiter, "ftol": ftol})
        theta, nit = np.clip(np.asarray(res.x, float), *THETA_BOUNDS), nit + int(res.nit)
        slack = constraints.point_slack(theta)
        missing = set(np.nonzero(slack < -FEASIBLE_TOL)[0].tolist()) - set(active)
        if not missing:
            break
        active = _select(slack, active)
    c_all = _rows_of(constraints, None, extra)(theta)[0]
    return OptimiserResult(start, np.asarray(theta0, float), theta, objective.value(theta),
                           float(c_all.min()), nit, bool(res.success), str(res.message),
                           time.perf_counter() - t0, len(active), rnd, hist)
