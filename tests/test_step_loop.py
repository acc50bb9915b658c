"""The C loop over the compiled step (``solvers.step_loop``):

* a run's chunk stepped by the loop equals, bit for bit, the same chunk stepped by CasADi's
  ``mapaccum`` of the same compiled step (the path without the loop), on a chunk whose
  length is not a power of two, with the rear magnet on a girder;
* the loop is a recurrence ``X_{i+1} = f(X_i, u_i, p)``: checked on a small compiled
  Function against numpy;
* arrays of the wrong shape, order or type are refused before any step; a Function not of
  the loop's form, or one without a library, gets no loop (the integrator then uses
  ``mapaccum``: a whole run that way is ``tests/test_codegen.py``'s virtual-machine run).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers import codegen, step_loop
from maglev_ctrl.solvers.newmark import newmark_for
from maglev_ctrl.solvers.newmark_run import step_inputs
from maglev_ctrl.solvers.route import Route


@pytest.fixture(scope="module")
def chunk():
    model = Model(paper())
    nw = newmark_for(model)
    pi = model.run_inputs(500.0, aero_on=True, dt=1e-3)
    route = Route(model, pi.speed_m_s, pi.dt_s)
    t = np.arange(1, route.n_steps + 1) * pi.dt_s
    tt = t[np.flatnonzero(route.rear_span(t) == 0)[0]:][:777]
    X0 = nw.rest_state(model.equilibrium(pi))
    return nw, X0, step_inputs(route, tt, 0), pi.vector()


def test_the_loop_steps_a_chunk_as_mapaccum_does_bit_for_bit(chunk):
    nw, X0, u, p = chunk
    assert nw.step_loop is not None and u.shape[1] == 777
    looped = nw.run_steps(X0, u, p)
    nw.__dict__["step_loop"] = None                  # the path without the loop
    try:
        mapped = nw.run_steps(X0, u, p)
    finally:
        del nw.__dict__["step_loop"]
    assert nw._accum                                  # mapaccum did run
    for a, b in zip(looped, mapped):
        assert a.shape == b.shape and np.array_equal(a, b)
    assert np.all(looped[1][0] >= 1)                 # Newton iterated at every step
    assert np.ptp(looped[0][0]) > 0                  # and the vehicle moved


def _small():
    X, u, p = ca.SX.sym("X", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 3)
    X1 = ca.vertcat(p[0] * X[0] + u[0], ca.sin(X[1]) + p[1] * X[0])
    return ca.Function("small_step", [X, u, p], [X1, p[2] * ca.sum1(X), X[0] * u[0]])


def test_the_loop_is_the_recurrence(tmp_path, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path))
    fun, lib = codegen.compiled_library(_small())
    loop = step_loop.loop_for(fun, lib)
    assert lib is not None and loop is not None
    n = 50
    u = np.ascontiguousarray(np.linspace(-1.0, 2.0, n)[:, None])
    p = np.array([0.9, 0.3, -2.0])
    X0 = np.array([0.5, -0.25])
    outs = [np.empty((n, 2)), np.empty((n, 1)), np.empty((n, 1))]
    assert loop(X0, u, p, outs) == 0
    X = X0.copy()
    for i in range(n):
        r1, r2 = p[2] * X.sum(), X[0] * u[i, 0]
        X = np.array([p[0] * X[0] + u[i, 0], np.sin(X[1]) + p[1] * X[0]])
        np.testing.assert_allclose(outs[0][i], X, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose([outs[1][i, 0], outs[2][i, 0]], [r1, r2], rtol=1e-14)


def test_wrong_arrays_are_refused_and_other_forms_get_no_loop(tmp_path, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path))
    fun, lib = codegen.compiled_library(_small())
    loop = step_loop.loop_for(fun, lib)
    u, p, X0 = np.zeros((4, 1)), np.zeros(3), np.zeros(2)
    good = [np.empty((4, 2)), np.empty((4, 1)), np.empty((4, 1))]
    bad = {"a row too few": [np.empty((3, 2))] + good[1:],
           "Fortran order": [np.asfortranarray(np.empty((4, 2)))] + good[1:],
           "float32": [np.empty((4, 2), np.float32)] + good[1:],
           "an output missing": good[:2]}
    for name, outs in bad.items():
        with pytest.raises(ValueError, match="step loop"):
            loop(X0, u, p, outs)
    with pytest.raises(ValueError, match="step loop"):
        loop(np.zeros(3), u, p, good)
    assert step_loop.loop_for(fun, None) is None
    X, v = ca.SX.sym("X", 2), ca.SX.sym("u", 1)
    two_in = ca.Function("two_in", [X, v], [X])
    assert step_loop.loop_for(*codegen.compiled_library(two_in)) is None
    p3 = ca.SX.sym("p", 3)
    resized = ca.Function("resized", [X, v, p3], [ca.vertcat(X, v)])
    assert step_loop.loop_for(*codegen.compiled_library(resized)) is None

