"""Frequency responses ``C (jw I - A)^-1 B`` of a linear plant, the one evaluator of them.

* :func:`direct_response`: LU solves of ``(jw I - A) X = B``, in batches of frequencies;
* :class:`ModalResponse`: the same from one eigendecomposition of the *balanced* state
  matrix, ``C D V diag(1 / (jw - lam)) V^-1 D^-1 B`` (``D``: the diagonal scaling of
  LAPACK's balancing, ``D^-1 A D = V diag(lam) V^-1``), for grids of many frequencies.

Why balanced: the plant's states span many decades of scale (fluxes in Wb, gaps in m, modal
coordinates, the delay's Pade states), so the eigenvector matrix of ``A`` itself has a
condition number near 1e6 and the modal form loses six digits. After balancing it is 50-400
and the modal form agrees with iteratively refined solves to 1e-13 relative over 1e-2 to 1e5
rad/s on the paper's plants, with three and four girder modes, at standstill and 700 km/h,
over a girder and on the approach; the plain batched solves agree with the same reference
to 1e-10 (tests/test_freqresp.py). A modal form is only as good as ``V`` is invertible: it
is checked when built, at the plant's lightly damped pole frequencies and three others,
against the direct solves of the balanced system, and a plant that fails the check (a
nearly defective ``A``) keeps the direct solves.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

__all__ = ["direct_response", "ModalResponse", "BATCH"]

#: frequencies one batched LU solve takes at once (memory: BATCH n^2 complex values)
BATCH = 256


def direct_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, omega) -> np.ndarray:
    """``C (jw I - A)^-1 B`` at each ``omega`` (rad/s) by LU solves, shape (len(w), ny, nu)."""
    omega = np.atleast_1d(np.asarray(omega, float))
    n = A.shape[0]
    out = np.empty((len(omega), C.shape[0], B.shape[1]), complex)
    diag = np.arange(n)
    M = np.empty((min(len(omega), BATCH), n, n), complex)
    for start in range(0, len(omega), BATCH):
        w = omega[start:start + BATCH]
        m = M[:len(w)]
        m.real = 0.0 - A            # j w I - A: real part -A, w added on the diagonal
        m.imag = 0.0
        m.imag[:, diag, diag] = w[:, None]
        out[start:start + BATCH] = C[None] @ np.linalg.solve(m, B[None])
    return out


class ModalResponse:
    """``C (jw I - A)^-1 B`` at any frequencies from the balanced eigendecomposition
    (module docstring), the constant parts computed once; :attr:`direct` when the plant
    failed the check and :meth:`__call__` solves instead."""

    #: the check's tolerance, relative to the response's norm at each probe frequency
    RTOL = 1e-9

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray):
        A, B, C = (np.asarray(m, float) for m in (A, B, C))
        Ab, (scale, _) = sla.matrix_balance(A, permute=False, separate=True)
        # D^-1 A D with D = diag(scale): the same responses with B / scale and C * scale
        self.A, self.B, self.C = Ab, B / scale[:, None], C * scale[None, :]
        self.ny, self.nu = C.shape[0], B.shape[1]
        self.lam, V = np.linalg.eig(Ab)
        self.direct = True
        try:
            VB = np.linalg.solve(V, self.B)
        except np.linalg.LinAlgError:
            return
        CV = self.C @ V
        # W[j, (i, k)] = (C V)_ij (V^-1 B)_jk: the response is one product (w, n) @ (n, .)
        self.W = (CV.T[:, :, None] * VB[:, None, :]).reshape(len(self.lam), -1)
        lam = self.lam
        light = np.abs(lam.imag[(lam.imag > 0) & (-lam.real < 0.1 * lam.imag)])
        probe = np.r_[1e-1, 1e2, 1e4, light]
        ref = direct_response(self.A, self.B, self.C, probe).reshape(len(probe), -1)
        got = self._modal(probe).reshape(len(probe), -1)
        err = np.linalg.norm(got - ref, axis=1)
        self.direct = bool(np.any(err > self.RTOL * np.linalg.norm(ref, axis=1)))

    def _modal(self, omega: np.ndarray) -> np.ndarray:
        r = 1.0 / (1j * omega[:, None] - self.lam[None, :])
        return (r @ self.W).reshape(len(omega), self.ny, self.nu)

    def __call__(self, omega) -> np.ndarray:
        """The response at ``omega`` (rad/s; an array or a scalar), shape (len(w), ny, nu)."""
        omega = np.atleast_1d(np.asarray(omega, float))
        if self.direct:
            return direct_response(self.A, self.B, self.C, omega)
        return self._modal(omega)
