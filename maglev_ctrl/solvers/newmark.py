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
inputs), built once per model structure and reused (compiled once per machine; a later
process loads it from its record, :mod:`~maglev_ctrl.solvers.step_cache`); a run is a
handful of calls of the C loop over it (:mod:`~maglev_ctrl.solvers.step_loop`), or of
``mapaccum`` where it is not compiled.
"""

from __future__ import annotations

import math
from functools import cached_property

import casadi as ca
import numpy as np

from ..physics.inputs import RunInputs
from ..physics.model import N_INPUTS, Model
from .sparse_lu import elimination_growth, lu_solve, minimum_degree_order

#: the Newton matrix's rows may grow at most this much in the elimination without pivoting
#: for the step to use it (:meth:`NewmarkIntegrator.for_model`; measured 1.000 with the
#: ideal amplifier, 73 at 1 ms with a 440 V limit)
LU_GROWTH_MAX = 10.0
#: the steps (s) at which :meth:`NewmarkIntegrator.elimination_growth` samples the matrix
LU_SAMPLE_DT = (1e-4, 1e-3, 4e-3)

__all__ = ["NewmarkIntegrator", "newmark_for", "model_rhs"]


class NewmarkIntegrator:
    """A Newmark-consistent collocation step for ``M q'' = F(q, q', y, f, p)``, ``y' = g(...)``.

    ``rhs(q, v, y, f, p) -> (F, g, out)`` is a CasADi Function (``f``: the per-step forcing
    at t1, ``p``: the run-time vector of :class:`~maglev_ctrl.physics.inputs.RunInputs`), ``mass``
    the constant diagonal of M. ``scales(p) -> (mech, first)`` make the residual rows
    dimensionless.

    ``step(X, u, p) -> (X1, diag, out)`` with ``X = [q, v, a, y, y']`` at t0 and ``u`` the
    step's input at t1: ``f`` itself, or with a ``forcing`` Function ``forcing(u) -> f``
    evaluated inside the step (the model's: the mode shapes from the vehicle's position,
    :func:`model_forcing`); ``diag = [Newton iterations, RMS scaled residual]``; ``out`` is
    ``rhs``'s third output at the converged t1. Built once; :meth:`run_steps` advances a
    chunk of steps (:attr:`step_loop`, or :meth:`accumulated` without compilation).
    """

    def __init__(self, rhs: ca.Function, mass: np.ndarray, scales, beta: float, gamma: float,
                 max_iter: int, linear_solver: str = "qr", forcing: ca.Function | None = None):
        self.rhs, self.mass, self.scales = rhs, np.asarray(mass, float), scales
        self.forcing = forcing
        self.linear_solver = linear_solver
        self.beta, self.gamma, self.max_iter = beta, gamma, max_iter
        self.n2 = rhs.size1_in(0)
        self.n1 = rhs.size1_in(2)
        self.nf = rhs.size1_in(3)
        self.nu = forcing.size1_in(0) if forcing is not None else self.nf     #: step input rows
        self.nout = rhs.size1_out(2)
        self.nX = 3 * self.n2 + 2 * self.n1
        self._accum: dict[int, ca.Function] = {}
        self._buffers: dict[int, tuple] = {}
        self._pc_cache: tuple = (None, None)       # (p bytes, [p; c]) of the last run
        self._tiled = None                          # ([p; c], tiled) for mapaccum
        self._record = None          # the compiled step found in the cache (for_model)
        self._params = None          # the model's parameters (for_model: its record's key)
        self._chosen = None          # the linear solver for_model chose (what is recorded)

    @classmethod
    def for_model(cls, model: Model) -> "NewmarkIntegrator":
        """The vehicle + window-girder step of a model (forcing: vec Phi, vec dPhi, r, rdot,
        from the step's input ``u = [x_mid, s, r, rdot]``, :func:`model_forcing`).

        Its Newton iterations solve with the unrolled elimination without pivoting
        (:func:`~maglev_ctrl.solvers.sparse_lu.lu_solve`, linear_solver "lu") when that
        grows no row of the Newton matrix by more than :data:`LU_GROWTH_MAX` at the trimmed
        equilibrium, at every step of :data:`LU_SAMPLE_DT` (:meth:`elimination_growth`);
        otherwise with CasADi's pivoting sparse QR ("qr")."""
        from . import step_cache

        sim = model.params.simulation
        nw = cls(model_rhs(model), model.mass_diagonal(), model.residual_scales,
                 sim.newmark_beta, sim.newmark_gamma, sim.max_newton_iter,
                 forcing=model_forcing(model))
        nw._params = model.params
        record = step_cache.load(model.params)
        if record is not None and nw._fits(record):
            nw._record = record
            nw.linear_solver = record.linear_solver
        elif nw.elimination_growth(model) <= LU_GROWTH_MAX:
            nw.linear_solver = "lu"
        nw._chosen = nw.linear_solver
        return nw

    def _fits(self, record) -> bool:
        """A step record (:mod:`~maglev_ctrl.solvers.step_cache`) fits this step's sizes."""
        step, consts = record.step, record.constants
        return (step.n_in() == 3 and step.n_out() == 3 and consts.n_in() == 1
                and consts.size1_in(0) == N_INPUTS
                and [step.size1_in(i) for i in range(3)]
                == [self.nX, self.nu, N_INPUTS + consts.size1_out(0)]
                and [step.size1_out(i) for i in range(3)] == [self.nX, 2, self.nout]
                and record.linear_solver in ("lu", "qr"))

    def rest_state(self, eq) -> np.ndarray:
        """``X = [q, v, a, y, y']`` at rest in the trimmed equilibrium ``eq``
        (:meth:`~maglev_ctrl.physics.model.Model.equilibrium`)."""
        X = np.zeros(self.nX)
        X[:4] = eq.qv
        X[3 * self.n2:3 * self.n2 + self.n1] = eq.y
        return X

    def elimination_growth(self, model: Model) -> float:
        """The largest :func:`~maglev_ctrl.solvers.sparse_lu.elimination_growth` of the
        Newton matrix (:meth:`newton_matrix`) at the trimmed equilibrium of ``model`` (its
        default speed and gains), every magnet at the antinode of every window mode
        (``Phi = 1``: the girder rows coupled), at each step of :data:`LU_SAMPLE_DT`."""
        S = self.newton_matrix()
        pattern = np.asarray(ca.DM(S.sparsity_out(0), 1)) != 0
        if not np.all(np.diag(pattern)):                  # lu_solve needs a full diagonal
            return float("inf")
        order = minimum_degree_order(pattern)
        p0 = model.run_inputs(model.params.simulation.speed_kmh)
        X = self.rest_state(model.equilibrium(p0))
        f = np.zeros(self.nf)
        f[:model.layout.n_magnets * model.layout.n_girder] = 1.0
        worst = 1.0
        for dt in LU_SAMPLE_DT:
            pv = p0.replace(dt_s=dt).vector()
            Sn = np.asarray(S(np.zeros(self.n2 + self.n1), X, f, pv, self._constants(pv)))
            worst = max(worst, elimination_growth(Sn, order))
        return worst

    def _collocation(self):
        """The step's residual at t1 in the unknowns ``w = [a1, y'1]`` (SX), its scaled
        RMS norm and the plant's outputs there, and the update of the state once ``w`` is
        known."""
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
        # the outputs come with the residual (one evaluation of the plant at the iterate);
        # the state update is linear in w and needs no plant evaluation
        rfun = ca.Function("collocation_residual", [w, X, f, p], [res, rnorm, out])
        post = ca.Function("advance", [w, X, p], [ca.vertcat(q1, v1, a1, y1, yd1)])
        return (w, X, f, p), res, rfun, post

    def _newton_iteration(self, syms, res, rfun) -> ca.Function:
        """One Newton iteration ``w <- w - J(w)^-1 r(w)`` and the residual (and outputs) at
        the new ``w``, skipped (``Function.conditional``) once converged."""
        w, X, f, p = syms
        nres = self.n2 + self.n1
        wM, rM, nM = ca.MX.sym("w", nres), ca.MX.sym("r_in", nres), ca.MX.sym("n_in")
        XM, fM, pM = ca.MX.sym("X", self.nX), ca.MX.sym("f", self.nf), ca.MX.sym("p", N_INPUTS)
        nc = self._constants.size1_out(0)
        cM, oM = ca.MX.sym("c", nc), ca.MX.sym("out_in", self.nout)
        r_s, c_s = ca.SX.sym("r_in", nres), ca.SX.sym("c", nc)
        linear, solver = self._linear, self.linear_solver
        if linear:
            S, rhs, finish = self._schur_parts(syms, res, linear, r_s, c_s)
        if solver in ("lu", "symbolic"):               # the whole iteration as one SX
            if linear:
                delta = finish(lu_solve(S, rhs) if solver == "lu" else ca.solve(S, rhs))
            else:
                J = ca.jacobian(res, w)
                delta = lu_solve(J, r_s) if solver == "lu" else ca.solve(J, r_s)
            w_next = w - delta
            sx = ca.Function("newton_step_sx", [w, r_s, X, f, p, c_s], [w_next, *rfun(w_next, X, f, p)])
            outs = sx(wM, rM, XM, fM, pM, cM)
        else:                                          # CasADi's run-time sparse QR
            if linear:
                dN = ca.SX.sym("dN", S.size1())
                red = ca.Function("newton_reduce", [w, r_s, X, f, p, c_s], [S, rhs])
                back = ca.Function("newton_back", [dN, w, r_s, X, f, p, c_s], [finish(dN)])
                SM, rhsM = red(wM, rM, XM, fM, pM, cM)
                w_new = wM - back(ca.solve(SM, rhsM, solver), wM, rM, XM, fM, pM, cM)
            else:
                jfun = ca.Function("collocation_jacobian", [w, X, f, p], [ca.jacobian(res, w)])
                w_new = wM - ca.solve(jfun(wM, XM, fM, pM), rM, solver)
            outs = [w_new, *rfun(w_new, XM, fM, pM)]
        ins = [wM, rM, nM, oM, XM, fM, pM, cM]
        update = ca.Function("newton_update", ins, outs)
        keep = ca.Function("newton_keep", ins, [wM, rM, nM, oM])
        return ca.Function.conditional("newton_iteration", [keep], update)

    def linear_rows(self, syms, res) -> list[int]:
        """The first-order unknowns that enter every residual row linearly with coefficients
        that depend on ``p`` only (their Jacobian columns do not depend on the unknowns, the
        state or the forcing): with the ideal amplifier the controller's integrals and the
        Pade delay states. A finite voltage limit saturates the delayed command: then the
        integrals and the delay states that feed the voltage vary with the state and stay
        in Newton (only the delay states that do not feed it directly leave).
        Found from the residual itself (CasADi's dependency test), no equation restated."""
        w, X, f, _ = syms
        J = ca.jacobian(res, w)
        varying = ca.vertcat(w, X, f)
        return [i for i in range(self.n2, self.n2 + self.n1)
                if not ca.depends_on(J[:, i], varying)]

    def _schur_parts(self, syms, res, lin: list[int], r_s: ca.SX, c_s: ca.SX):
        """The Newton step ``J^-1 r`` by block elimination of the ``lin`` unknowns
        (:meth:`linear_rows`), in ``syms``, the residual ``r_s`` and the run's constants
        ``c_s`` (SX): with ``J = [[A, B], [C, D]]`` (``D`` the ``lin`` block, a function of
        ``p`` only), ``S dN = rN - B D^-1 rL`` with ``S = A - B D^-1 C``, then
        ``dL = D^-1 (rL - C dN)``. Returns ``(S, rN - B D^-1 rL, finish)``, ``finish(dN)``
        the whole step. The same step as a factorisation of the whole ``J`` up to round-off
        (the iterates, and when Newton stops, do not change) on 18 x 18 instead of 50 x 50."""
        w = syms[0]
        nres = self.n2 + self.n1
        non = [i for i in range(nres) if i not in set(lin)]
        J = ca.jacobian(res, w)
        T, Dinv = self._schur_constants(syms, res, lin)
        nT = T.nnz()
        T_s, Di_s = ca.SX(T.sparsity()), ca.SX(Dinv.sparsity())
        if nT:                                        # (an uncoupled block: B = 0)
            T_s.nz[:] = c_s[:nT]
        Di_s.nz[:] = c_s[nT:]
        C = J[lin, non]
        rN, rL = r_s[non], r_s[lin]

        def finish(dN):
            delta = ca.SX.zeros(nres)
            delta[non] = dN
            delta[lin] = ca.mtimes(Di_s, rL - ca.mtimes(C, dN))
            return delta

        return J[non, non] - ca.mtimes(T_s, C), rN - ca.mtimes(T_s, rL), finish

    def newton_matrix(self) -> ca.Function:
        """``newton_matrix(w, X, f, p, c) -> S``: the matrix each Newton iteration solves
        (the reduced ``S`` of :meth:`_schur_parts`, or the whole Jacobian when nothing is
        eliminated), for checking the linear solver."""
        syms, res, lin = self._structure[0], self._structure[1], self._linear
        c_s = ca.SX.sym("c", self._constants.size1_out(0))
        S = (self._schur_parts(syms, res, lin, ca.SX.zeros(self.n2 + self.n1), c_s)[0]
             if lin else ca.jacobian(res, syms[0]))
        return ca.Function("newton_matrix", [*syms, c_s], [S])

    def _schur_constants(self, syms, res, lin):
        """``B D^-1`` and ``D^-1`` of :meth:`_schur_solve` as SX of ``p`` alone (they depend
        on the run's inputs only: computed once per run, :meth:`run_constants`)."""
        w, X, f, p = syms
        nres = self.n2 + self.n1
        non = [i for i in range(nres) if i not in set(lin)]
        J = ca.jacobian(res, w)
        zero = [ca.SX.zeros(w.sparsity()), ca.SX.zeros(X.sparsity()), ca.SX.zeros(f.sparsity())]
        D, B = ca.Function("newton_linear_blocks", [w, X, f, p], [J[lin, lin], J[non, lin]])(*zero, p)
        Dinv = ca.solve(D, ca.SX.eye(len(lin)))
        return ca.mtimes(B, Dinv), Dinv

    @cached_property
    def _structure(self):
        """The collocation and the eliminated unknowns (:meth:`linear_rows`)."""
        syms, res, rfun, post = self._collocation()
        lin = self.linear_rows(syms, res) if self.linear_solver != "symbolic" else []
        if lin:
            T, Dinv = self._schur_constants(syms, res, lin)
            consts = ca.vertcat(T.nz[:] if T.nnz() else ca.SX(0, 1), Dinv.nz[:])
        else:
            consts = ca.SX(0, 1)
        cfun = ca.Function("newton_run_constants", [syms[3]], [ca.vertcat(consts)])
        return syms, res, rfun, post, lin, cfun

    @property
    def _linear(self) -> list[int]:
        return self._structure[4]

    @property
    def _constants(self) -> ca.Function:
        if self._found is not None:           # the same Function, serialised: no SX built
            return self._found.constants
        return self._structure[5]

    @property
    def _found(self):
        """The record this step was loaded with, while its linear solver is still chosen."""
        rec = self._record
        return rec if rec is not None and rec.linear_solver == self.linear_solver else None

    def _run_constants_of(self, p) -> np.ndarray:
        """:meth:`run_constants` of ``p``, kept for the next chunk of the same run (a run
        calls :meth:`run_steps` once per window position)."""
        key = np.asarray(p, float).tobytes()
        if self._pc_cache[0] != key:
            self._pc_cache = (key, np.ascontiguousarray(self.run_constants(p)))
        return self._pc_cache[1]

    def _tiled_constants(self, p, rows: int) -> np.ndarray:
        """:meth:`_run_constants_of` ``p`` repeated on ``rows`` rows (mapaccum maps every
        input), kept likewise."""
        pc = self._run_constants_of(p)
        if self._tiled is None or self._tiled[0] is not pc or self._tiled[1].shape[0] < rows:
            self._tiled = (pc, np.tile(pc, (max(rows, 1024), 1)))
        return self._tiled[1]

    def run_constants(self, p) -> np.ndarray:
        """``[p; c]``, the input of :attr:`step_core`: ``c`` the Newton step's constants of
        the run (``B D^-1``, ``D^-1`` of :meth:`_schur_solve`; none without elimination)."""
        p = np.asarray(p, float).ravel()
        return np.concatenate([p, np.asarray(self._constants(p), float).ravel()])

    @cached_property
    def step(self) -> ca.Function:
        """``newmark_step(X, u, p) -> (X1, diag, out)``: :attr:`step_core` with the run's
        constants computed from ``p``."""
        Xm, um = ca.MX.sym("X", self.nX), ca.MX.sym("u", self.nu)
        pm = ca.MX.sym("p", N_INPUTS)
        outs = self.step_core(Xm, um, ca.vertcat(pm, self._constants(pm)))
        return ca.Function("newmark_step", [Xm, um, pm], outs, ["X", "u", "p"], ["X1", "diag", "out"])

    @cached_property
    def step_core(self) -> ca.Function:
        """``newmark_step(X, u, pc) -> (X1, diag, out)``: the forcing from ``u`` (once), the
        predictor, then the Newton iterations unrolled (MX); once converged, the rest are
        skipped at no cost."""
        n2, n1 = self.n2, self.n1
        syms, res, rfun, post = self._structure[:4]
        newton = self._newton_iteration(syms, res, rfun)
        Xm, um = ca.MX.sym("X", self.nX), ca.MX.sym("u", self.nu)
        fm = self.forcing(um) if self.forcing is not None else um
        pe = ca.MX.sym("pc", N_INPUTS + self._constants.size1_out(0))
        pm, cm = pe[:N_INPUTS], pe[N_INPUTS:]
        wm = ca.vertcat(Xm[2 * n2:3 * n2], Xm[3 * n2 + n1:])      # predictor: a1 = a0, y'1 = y'0
        rm, norm, outm = rfun(wm, Xm, fm, pm)
        count = 0
        tol = RunInputs.of(pm).tol
        for _ in range(self.max_iter):
            flag = norm > tol
            wm, rm, norm, outm = newton(flag, wm, rm, norm, outm, Xm, fm, pm, cm)
            count = count + flag
        X1 = post(wm, Xm, pm)
        return ca.Function("newmark_step", [Xm, um, pe], [X1, ca.vertcat(count, norm), outm],
                           ["X", "u", "pc"], ["X1", "diag", "out"])

    @property
    def step_fast(self) -> ca.Function:
        """:attr:`step_core` compiled to machine code (CasADi C code generation + gcc -O2),
        or :attr:`step_core` itself when compilation is off (``MAGLEV_CTRL_COMPILE=0``) or
        fails; its third input is :meth:`run_constants` ``(p)``. A model's step whose
        structure was compiled before (by any process) is loaded from its record
        (:mod:`~maglev_ctrl.solvers.step_cache`) without building :attr:`step_core`; a
        step compiled here with the linear solver :meth:`for_model` chose leaves its
        record."""
        return self._compiled[0]

    @cached_property
    def _compiled(self) -> tuple:
        """(:attr:`step_fast`, its library or None)."""
        from . import step_cache
        from .codegen import compiled_library

        if self._found is not None:
            return self._found.step, self._found.library
        step, lib = compiled_library(self.step_core)
        if lib is not None and self._params is not None and self.linear_solver == self._chosen:
            step_cache.save(self._params, step, lib, self.linear_solver, self._constants)
        return step, lib

    @cached_property
    def step_loop(self):
        """The C loop over the compiled step (:class:`~maglev_ctrl.solvers.step_loop.
        StepLoop`), or None (not compiled: :meth:`run_steps` uses :meth:`accumulated`)."""
        from .step_loop import loop_for

        return loop_for(*self._compiled)

    def accumulated(self, n: int) -> ca.Function:
        """``n`` steps in one call (``mapaccum`` over :attr:`step_fast`), cached by ``n``."""
        if n not in self._accum:
            self._accum[n] = self.step_fast.mapaccum(f"newmark_{n}", n, [0], [0])
        return self._accum[n]

    def run_steps(self, X0: np.ndarray, f: np.ndarray, p: np.ndarray):
        """Advance ``f.shape[1]`` steps from ``X0`` (``f``: the step inputs ``u``, one column
        per step): one call of :attr:`step_loop`, or power-of-two mapaccum chunks
        (:meth:`accumulated`) where the step is not compiled. Both call the same step with
        the same inputs: the same numbers.

        Returns ``(X history, diag, out)``, one column per step. The steps read and write
        numpy memory directly (``Function.buffer`` for mapaccum): no conversion to and from
        CasADi matrices, whose cost was as large as the step's own."""
        f = np.asarray(f, float)
        n = f.shape[1]
        fT = np.ascontiguousarray(f.T)                  # column-major f: step j contiguous
        X = np.ascontiguousarray(np.asarray(X0, float).ravel())
        # results, row = step (C order): their memory is CasADi's column-major layout
        Xs, diag, out = np.empty((n, self.nX)), np.empty((n, 2)), np.empty((n, self.nout))
        if self.step_loop is not None:
            failed = self.step_loop(X, fT, self._run_constants_of(p), [Xs, diag, out])
            if failed:
                raise RuntimeError(f"newmark step loop: evaluation failed ({failed})")
            return Xs.T, diag.T, out.T
        pT = self._tiled_constants(p, 1 << max(n, 1).bit_length() - 1)   # mapaccum maps p too
        start = 0
        for bit in reversed(range(max(n, 1).bit_length())):
            size = 1 << bit
            if n - start >= size:
                sl = slice(start, start + size)
                if size not in self._buffers:
                    self._buffers[size] = self.accumulated(size).buffer()
                buf, run = self._buffers[size]
                views = [X, fT[sl], pT[:size], Xs[sl], diag[sl], out[sl]]
                for i, a in enumerate(views[:3]):
                    buf.set_arg(i, memoryview(a))
                for i, a in enumerate(views[3:]):
                    buf.set_res(i, memoryview(a))
                run()
                if buf.ret() != 0:
                    raise RuntimeError(f"newmark_{size}: evaluation failed ({buf.ret()})")
                X = Xs[start + size - 1].copy()
                start += size
        return Xs.T, diag.T, out.T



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


def model_forcing(model: Model, n_window: int | None = None) -> ca.Function:
    """``vehicle_forcing(u) -> f``: the forcing of :func:`model_rhs` from the step's input
    ``u = [x_mid, s, r (K), rdot (K)]`` (frame midpoint, m; the window's first span, 0-based;
    the rail irregularity under each magnet, m, and its rate, m/s): the mode shapes of
    :func:`~maglev_ctrl.physics.model.window_shape_function` (``n_window`` spans, default the
    layout's), then ``r`` and ``rdot`` as given."""
    from ..physics.model import window_shape_function

    g, K = model.params.guideway, model.layout.n_magnets
    S = model.layout.n_window if n_window is None else n_window
    shapes = window_shape_function(g.span_length_m, g.modes_per_span, model.offsets, S,
                                   g.n_spans, g.model == "modal")
    u = ca.SX.sym("u", 2 + 2 * K)
    return ca.Function("vehicle_forcing", [u], [ca.vertcat(shapes(u[:2]), u[2:])], ["u"], ["f"])


#: one integrator per model structure (:attr:`~maglev_ctrl.physics.model.Model.structural_key`:
#: speed, dt, gains and the irregularity reach the step as inputs), shared across models
_shared: dict[str, NewmarkIntegrator] = {}


def newmark_for(model: Model) -> NewmarkIntegrator:
    """The Newmark integrator of a model, built on first use and kept with the model.

    Models whose parameters differ only in what the step receives as inputs or forcing (the
    irregularity profile and seed, the speed, the step, the gains) share one integrator, so
    a sweep over speeds or seeds builds the step Function once per process.
    """
    def build():
        key = model.structural_key
        if key not in _shared:
            _shared[key] = NewmarkIntegrator.for_model(model)
        return _shared[key]

    return model.cached("newmark", build)
