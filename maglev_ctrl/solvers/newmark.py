"""The Newmark-consistent collocation step (the paper's predictor / corrector / equilibrium check).

Second-order DOFs ``q`` (vehicle, girder modes of the spans under the vehicle) follow
Newmark-beta, first-order states ``y`` (fluxes, flux-error integrals, delay states) the
one-step rule with the same weight gamma (trapezoidal for gamma = 1/2):

    q1 = q0 + dt v0 + dt^2 ((1/2 - beta) a0 + beta a1)
    v1 = v0 + dt ((1 - gamma) a0 + gamma a1)
    y1 = y0 + dt ((1 - gamma) y'0 + gamma y'1)

The unknowns ``(a1, y'1)`` solve, together, the residuals collocated at t1:
``M a1 - F(q1, v1, y1, t1) = 0`` and ``y'1 - g(q1, v1, y1, t1) = 0``, by Newton from the
predictor ``(a0, y'0)``. Newton stops when the RMS of the scaled residual (the unbalanced
forces as a fraction of the static magnet force G0, see ``Model.residual_scales``) is below
``simulation.unbalanced_tol``. The step is one CasADi Function (speed, step and gains are
inputs), built once per model structure and reused; a run is a handful of ``mapaccum``
calls over it (:mod:`~maglev_ctrl.solvers.simulate`).
"""

from __future__ import annotations

import math
from functools import cached_property

import casadi as ca
import numpy as np

from ..physics.inputs import RunInputs
from ..physics.model import N_INPUTS, Model

__all__ = ["NewmarkIntegrator", "newmark_for", "structural_key", "model_rhs"]


class NewmarkIntegrator:
    """A Newmark-consistent collocation step for ``M q'' = F(q, q', y, f, p)``, ``y' = g(...)``.

    ``rhs(q, v, y, f, p) -> (F, g, out)`` is a CasADi Function (``f``: the per-step forcing
    at t1, ``p``: the run-time vector of :class:`~maglev_ctrl.physics.inputs.RunInputs`), ``mass``
    the constant diagonal of M. ``scales(p) -> (mech, first)`` make the residual rows
    dimensionless.

    ``step(X, f, p) -> (X1, diag, out)`` with ``X = [q, v, a, y, y']`` at t0;
    ``diag = [Newton iterations, RMS scaled residual]``; ``out`` is ``rhs``'s third output
    at the converged t1. Built once; :meth:`accumulated` gives ``mapaccum`` over it.
    """

    def __init__(self, rhs: ca.Function, mass: np.ndarray, scales, beta: float, gamma: float,
                 max_iter: int, linear_solver: str = "qr"):
        self.rhs, self.mass, self.scales = rhs, np.asarray(mass, float), scales
        self.linear_solver = linear_solver
        self.beta, self.gamma, self.max_iter = beta, gamma, max_iter
        self.n2 = rhs.size1_in(0)
        self.n1 = rhs.size1_in(2)
        self.nf = rhs.size1_in(3)
        self.nout = rhs.size1_out(2)
        self.nX = 3 * self.n2 + 2 * self.n1
        self._accum: dict[int, ca.Function] = {}

    @classmethod
    def for_model(cls, model: Model) -> "NewmarkIntegrator":
        """The vehicle + window-girder step of a model (forcing: vec Phi, vec dPhi, r, rdot)."""
        sim = model.params.simulation
        return cls(model_rhs(model), model.mass_diagonal(), model.residual_scales,
                   sim.newmark_beta, sim.newmark_gamma, sim.max_newton_iter)

    def _collocation(self):
        """The step's residual at t1 in the unknowns ``w = [a1, y'1]`` (SX), its scaled
        RMS norm, and the update of the state once ``w`` is known."""
        beta, gam = self.beta, self.gamma
        n2, n1 = self.n2, self.n1
        X = ca.SX.sym("X", self.nX)
        f = ca.SX.sym("f", self.nf)
        p = ca.SX.sym("p", N_INPUTS)
        w = ca.SX.sym("w", n2 + n1)
        q0, v0, a0 = X[:n2], X[n2:2 * n2], X[2 * n2:3 * n2]
        y0, yd0 = X[3 * n2:3 * n2 + n1], X[3 * n2 + n1:]
        dt = RunInputs.of(p).dt_s
        a1, yd1 = w[:n2, 0], w[n2:, 0]      # 2-D slices: a 1x1 w must not give a 1x0 yd1
        q1 = q0 + dt * v0 + dt ** 2 * ((0.5 - beta) * a0 + beta * a1)
        v1 = v0 + dt * ((1 - gam) * a0 + gam * a1)
        y1 = y0 + dt * ((1 - gam) * yd0 + gam * yd1)
        F, g, out = self.rhs(q1, v1, y1, f, p)
        mech_scale, first_scale = self.scales(p)
        res = ca.vertcat((ca.DM(self.mass) * a1 - F) * mech_scale,
                         (yd1 - g) * first_scale * (gam * dt))
        rnorm = ca.norm_2(res) / math.sqrt(n2 + n1)
        rfun = ca.Function("collocation_residual", [w, X, f, p], [res, rnorm])
        post = ca.Function("advance", [w, X, f, p], [ca.vertcat(q1, v1, a1, y1, yd1), out])
        return (w, X, f, p), res, rfun, post

    def _newton_iteration(self, syms, res, rfun) -> ca.Function:
        """One Newton iteration ``w <- w - J(w)^-1 r(w)`` and the residual at the new ``w``,
        skipped (``Function.conditional``) once converged."""
        w, X, f, p = syms
        nres = self.n2 + self.n1
        jfun = ca.Function("collocation_jacobian", [w, X, f, p], [ca.jacobian(res, w)])
        wM, rM, nM = ca.MX.sym("w", nres), ca.MX.sym("r_in", nres), ca.MX.sym("n_in")
        XM, fM, pM = ca.MX.sym("X", self.nX), ca.MX.sym("f", self.nf), ca.MX.sym("p", N_INPUTS)
        if self.linear_solver == "symbolic":
            r_in = ca.SX.sym("r_in", nres)
            w_upd = ca.Function("w_upd", [w, X, f, p, r_in], [w - ca.solve(ca.jacobian(res, w), r_in)])
            w_new = w_upd(wM, XM, fM, pM, rM)
        else:
            w_new = wM - ca.solve(jfun(wM, XM, fM, pM), rM, self.linear_solver)
        r_new, n_new = rfun(w_new, XM, fM, pM)
        update = ca.Function("newton_update", [wM, rM, nM, XM, fM, pM], [w_new, r_new, n_new])
        keep = ca.Function("newton_keep", [wM, rM, nM, XM, fM, pM], [wM, rM, nM])
        return ca.Function.conditional("newton_iteration", [keep], update)

    @cached_property
    def step(self) -> ca.Function:
        """``newmark_step(X, f, p) -> (X1, diag, out)``: predictor, then the Newton
        iterations unrolled (MX); once converged, the rest are skipped at no cost."""
        n2, n1 = self.n2, self.n1
        syms, res, rfun, post = self._collocation()
        newton = self._newton_iteration(syms, res, rfun)
        Xm, fm = ca.MX.sym("X", self.nX), ca.MX.sym("f", self.nf)
        pm = ca.MX.sym("p", N_INPUTS)
        wm = ca.vertcat(Xm[2 * n2:3 * n2], Xm[3 * n2 + n1:])      # predictor: a1 = a0, y'1 = y'0
        rm, norm = rfun(wm, Xm, fm, pm)
        count = 0
        tol = RunInputs.of(pm).tol
        for _ in range(self.max_iter):
            flag = norm > tol
            wm, rm, norm = newton(flag, wm, rm, norm, Xm, fm, pm)
            count = count + flag
        X1, outm = post(wm, Xm, fm, pm)
        return ca.Function("newmark_step", [Xm, fm, pm], [X1, ca.vertcat(count, norm), outm],
                           ["X", "f", "p"], ["X1", "diag", "out"])

    @cached_property
    def step_fast(self) -> ca.Function:
        """:attr:`step` compiled to machine code (CasADi C code generation + gcc -O2), or
        :attr:`step` itself when compilation is off (``MAGLEV_CTRL_COMPILE=0``) or fails."""
        from .codegen import compiled

        return compiled(self.step)

    def accumulated(self, n: int) -> ca.Function:
        """``n`` steps in one call (``mapaccum`` over :attr:`step_fast`), cached by ``n``."""
        if n not in self._accum:
            self._accum[n] = self.step_fast.mapaccum(f"newmark_{n}", n, [0], [0])
        return self._accum[n]

    def run_steps(self, X0: np.ndarray, f: np.ndarray, p: np.ndarray):
        """Advance ``f.shape[1]`` steps from ``X0``; calls power-of-two mapaccum chunks."""
        n = f.shape[1]
        Xs, diags, outs = [], [], []
        X = X0
        start = 0
        for bit in reversed(range(max(n, 1).bit_length())):
            size = 1 << bit
            if n - start >= size:
                Xo, d, o = self.accumulated(size)(X, f[:, start:start + size], p)
                Xo, d, o = np.asarray(Xo), np.asarray(d), np.asarray(o)
                Xs.append(Xo), diags.append(d), outs.append(o)
                X = Xo[:, -1]
                start += size
        if not Xs:
            return np.zeros((self.nX, 0)), np.zeros((2, 0)), np.zeros((self.nout, 0))
        return np.hstack(Xs), np.hstack(diags), np.hstack(outs)



def model_rhs(model: Model) -> ca.Function:
    """``vehicle_rhs(q, v, y, f, p) -> (F, g, [G; h; V; i])``: the model's window plant with
    the per-step forcing packed in ``f = [vec Phi, vec dPhi, r, rdot]``."""
    lay = model.layout
    K, ng = lay.n_magnets, lay.n_girder
    q, v = ca.SX.sym("q", lay.n_second), ca.SX.sym("v", lay.n_second)
    y = ca.SX.sym("y", lay.n_first)
    f = ca.SX.sym("f", 2 * K * ng + 2 * K)
    p = ca.SX.sym("p", N_INPUTS)
    Phi = ca.reshape(f[:K * ng], K, ng)
    dPhi = ca.reshape(f[K * ng:2 * K * ng], K, ng)
    r, rdot = f[2 * K * ng:2 * K * ng + K], f[2 * K * ng + K:]
    F, g, G, h, V, i, _ = model.plant(q, v, y, Phi, dPhi, r, rdot, ca.DM.zeros(K), p)
    return ca.Function("vehicle_rhs", [q, v, y, f, p], [F, g, ca.vertcat(G, h, V, i)])


#: one integrator per model structure (:func:`structural_key`), shared across models
_shared: dict[str, NewmarkIntegrator] = {}


def newmark_for(model: Model) -> NewmarkIntegrator:
    """The Newmark integrator of a model, built on first use and kept with the model.

    Models whose parameters differ only in what the step receives as inputs or forcing (the
    irregularity profile and seed, the speed, the step, the gains) share one integrator, so
    a sweep over speeds or seeds builds the step Function once per process.
    """
    def build():
        key = structural_key(model.params)
        if key not in _shared:
            _shared[key] = NewmarkIntegrator.for_model(model)
        return _shared[key]

    return model.cached("newmark", build)


def structural_key(params) -> str:
    """The parameters that shape the step Function (:func:`~maglev_ctrl.physics.parameters.
    structural_text`: speed, dt, gains and the irregularity reach the step as inputs)."""
    from ..physics.parameters import structural_text

    return structural_text(params)
