"""The steps of a chunk in one C loop over the compiled Newmark step.

A run advances the compiled step (:attr:`~maglev_ctrl.solvers.newmark.NewmarkIntegrator.
step_fast`, a shared library from :mod:`~maglev_ctrl.solvers.codegen`) step after step, each
step's state ``X1`` the next one's ``X``. CasADi's ``mapaccum`` does that in its virtual
machine, but building a ``mapaccum`` of ``n`` steps costs time in proportion to ``n`` (it
is unrolled: 135 ms for 1024 steps on this project's machine), once per chunk size, per
model structure and per process; and each step pays the virtual machine's dispatch.

:data:`LOOP_C` is a loop in C that calls the library's step function through its pointer,
for any compiled Function of the form ``f(X, u, p) -> (X1, r_1, ..., r_m)`` with dense
arguments: step ``i`` reads ``X`` (``x0``, then row ``i - 1`` of the first output), row
``i`` of ``u`` and the same ``p``, and writes row ``i`` of every output. It is compiled
once per machine (the compile cache, keyed by its source and the compiler) and called with
:mod:`ctypes`, which releases the GIL while it runs. The step function is the one the
virtual machine calls, with the same inputs, so the results are the same bit for bit
(``tests/test_step_loop.py``).

Where there is no library (compilation off or failed) or the loop cannot be compiled,
:func:`loop_for` returns None and the integrator uses ``mapaccum``.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca
import numpy as np

from . import codegen

__all__ = ["LOOP_C", "StepLoop", "loop_for"]

#: the loop (C89); ``casadi_int`` is CasADi's default integer type (checked: :func:`_int_type`)
LOOP_C = r"""
/* maglev_ctrl: n steps of a compiled CasADi step f(X, u, p) -> (X1, r_1, ..., r_m) */
#include <stdlib.h>
typedef long long int casadi_int;
typedef double casadi_real;
typedef int (*step_fn)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_fn)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef int (*checkout_fn)(void);
typedef void (*release_fn)(int);

/* 0 when all n steps ran; i + 1 when step i failed; -1 when memory ran out */
long long maglev_step_loop(step_fn step, work_fn work, checkout_fn checkout,
                           release_fn release, casadi_int n, const casadi_real* x0,
                           const casadi_real* u, casadi_int nu, const casadi_real* p,
                           casadi_int n_res, casadi_real** out, const casadi_int* size) {
  casadi_int sz_arg = 3, sz_res = n_res, sz_iw = 0, sz_w = 0, i, j;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  long long flag = 0;
  int mem = 0;
  if (work && work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return -1;
  arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (sz_arg > 3 ? sz_arg : 3));
  res = (casadi_real**) malloc(sizeof(casadi_real*) * (sz_res > n_res ? sz_res : n_res));
  iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  w = (casadi_real*) malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  if (!arg || !res || !iw || !w) flag = -1;
  if (!flag && checkout) mem = checkout();
  for (i = 0; !flag && i < n; ++i) {
    arg[0] = i ? out[0] + (i - 1) * size[0] : x0;
    arg[1] = u + i * nu;
    arg[2] = p;
    for (j = 0; j < n_res; ++j) res[j] = out[j] + i * size[j];
    if (step(arg, res, iw, w, mem)) flag = i + 1;
  }
  if (checkout && release) release(mem);
  free(arg); free(res); free(iw); free(w);
  return flag;
}
"""


@functools.cache
def _int_type() -> bool:
    """CasADi's generated code declares ``casadi_int`` as the loop does (``long long int``)."""
    x = ca.SX.sym("x")
    gen = ca.CodeGenerator("probe.c", {"with_header": False})
    gen.add(ca.Function("probe", [x], [x]))
    return "#define casadi_int long long int" in gen.dump()


@functools.cache
def _loop_library():
    """The compiled loop's ``maglev_step_loop`` (ctypes), or None."""
    if not _int_type():
        return None
    lib = codegen.library("maglev_step_loop", LOOP_C)
    if lib is None:
        return None
    fn = ctypes.CDLL(str(lib)).maglev_step_loop
    fn.restype = ctypes.c_longlong
    fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p,
                                           ctypes.c_longlong, ctypes.c_void_p, ctypes.c_longlong,
                                           ctypes.c_void_p, ctypes.c_void_p]
    return fn


class StepLoop:
    """``n`` steps of the compiled Function ``name`` of ``library`` in one call of the loop
    (:data:`LOOP_C`). Its inputs are ``(X, u, p)``, its outputs ``(X1, r_1, ..., r_m)``,
    all dense columns, ``X1`` of the size of ``X``."""

    def __init__(self, loop, library: Path, fun: ca.Function):
        self._loop = loop
        self._lib = ctypes.CDLL(str(library))          # the same handle CasADi opened
        name = fun.name()
        self._fns = [ctypes.cast(getattr(self._lib, name), ctypes.c_void_p)]
        for suffix in ("_work", "_checkout", "_release"):
            f = getattr(self._lib, name + suffix, None)
            self._fns.append(ctypes.cast(f, ctypes.c_void_p) if f is not None else None)
        self.sizes_in = [fun.nnz_in(i) for i in range(3)]
        self.sizes_out = [fun.nnz_out(i) for i in range(fun.n_out())]
        self._size = (ctypes.c_longlong * len(self.sizes_out))(*self.sizes_out)

    def __call__(self, X0: np.ndarray, u: np.ndarray, p: np.ndarray, outs: list[np.ndarray]) -> int:
        """Run ``u.shape[0]`` steps from ``X0``: ``u`` (steps, nu) and every ``outs[j]``
        (steps, size of output j) C-contiguous float64, written in place. Returns 0, or
        the failed step's index + 1 (-1: no memory)."""
        n = u.shape[0]
        for a, rows, cols in [(X0, 1, self.sizes_in[0]), (u, n, self.sizes_in[1]),
                              (p, 1, self.sizes_in[2])] + [
                (o, n, s) for o, s in zip(outs, self.sizes_out)]:
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.size != rows * cols:
                raise ValueError(f"step loop: an array of shape {a.shape} where "
                                 f"({rows}, {cols}) float64 in C order is needed")
        if len(outs) != len(self.sizes_out):
            raise ValueError(f"step loop: {len(outs)} outputs, the step has {len(self.sizes_out)}")
        ptrs = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
        return int(self._loop(*self._fns, n, X0.ctypes.data, u.ctypes.data, self.sizes_in[1],
                              p.ctypes.data, len(outs), ctypes.addressof(ptrs),
                              ctypes.addressof(self._size)))


def loop_for(fun: ca.Function, library: Path | None) -> StepLoop | None:
    """A :class:`StepLoop` over ``fun`` compiled in ``library``, or None (no library, the
    loop not compiled, or ``fun`` not of the loop's form)."""
    if library is None or fun.n_in() != 3 or fun.n_out() < 1:
        return None
    if any(not fun.sparsity_in(i).is_dense() for i in range(3)) or any(
            not fun.sparsity_out(i).is_dense() for i in range(fun.n_out())):
        return None
    if fun.nnz_out(0) != fun.nnz_in(0):
        return None
    loop = _loop_library()
    if loop is None:
        return None
    try:
        return StepLoop(loop, library, fun)
    except (OSError, AttributeError):
        return None
