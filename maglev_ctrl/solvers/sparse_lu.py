"""Gaussian elimination of a small sparse SX system, unrolled when the step is built.

The Newton step of the collocation (:mod:`~maglev_ctrl.solvers.newmark`) solves, once or twice
per time step, the reduced system ``S dN = r`` (18 x 18 for the paper preset, 151 non-zeros).
CasADi's run-time sparse QR took 5 us of the 11 us step; the same solve written out as
scalar operations on the structural non-zeros (:func:`lu_solve`) is a few hundred
multiply-adds, compiled with the rest of the step.

No pivoting: the elimination takes the diagonal in a fill-reducing order
(:func:`minimum_degree_order`). That is safe where the matrix is the identity's pattern plus
couplings that vanish with ``dt``, as the collocation's reduced Newton matrix is with the
ideal amplifier (each row scaled by its own unknown's coefficient: the mass for an
acceleration, ``gamma dt`` for a flux rate): there the elimination grows no row
(:func:`elimination_growth` 1.000 at 0.1-4 ms, pivots within 1.2 % of the diagonal). It is
not safe with a finite voltage limit, where the controller's integrals and the Pade delay
states stay in Newton: growth 73 at 1 ms, 5771 at 4 ms. The integrator therefore measures
the growth on its own Newton matrix before it chooses this solve
(:meth:`~maglev_ctrl.solvers.newmark.NewmarkIntegrator.for_model`) and keeps CasADi's
pivoting QR otherwise; ``tests/test_sparse_lu.py`` has both cases.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["minimum_degree_order", "lu_solve", "has_full_diagonal", "elimination_growth"]


def _pattern(A: ca.SX) -> np.ndarray:
    """The structural non-zeros of ``A`` as a boolean matrix."""
    sp = A.sparsity()
    P = np.zeros(A.shape, dtype=bool)
    rows, cols = sp.get_triplet()
    P[rows, cols] = True
    return P


def has_full_diagonal(A: ca.SX) -> bool:
    """Whether every diagonal entry of the square ``A`` is a structural non-zero (what the
    elimination without pivoting needs)."""
    return A.is_square() and bool(np.all(np.diag(_pattern(A))))


def minimum_degree_order(pattern: np.ndarray) -> list[int]:
    """A fill-reducing elimination order of the symmetrised ``pattern`` (greedy minimum
    degree: eliminate the unknown with the fewest remaining neighbours, ties by index, and
    join its neighbours into a clique)."""
    n = pattern.shape[0]
    adj = [set(np.flatnonzero(pattern[i] | pattern[:, i])) - {i} for i in range(n)]
    left, order = set(range(n)), []
    while left:
        k = min(left, key=lambda i: (len(adj[i] & left), i))
        nb = adj[k] & left
        for i in nb:
            adj[i] |= nb - {i}
        order.append(k)
        left.remove(k)
    return order


def lu_solve(A: ca.SX, b: ca.SX, order: list[int] | None = None) -> ca.SX:
    """``A^-1 b`` by Gaussian elimination on the structural non-zeros of the square SX
    ``A`` (diagonal pivots in ``order``, default :func:`minimum_degree_order`), as an SX
    expression of ``A``'s and ``b``'s entries. Raises ValueError when a diagonal entry is a
    structural zero."""
    n = A.size1()
    if not has_full_diagonal(A) or b.size1() != n:
        raise ValueError("lu_solve needs a square matrix with a structurally full diagonal "
                         "and a right-hand side of its size")
    P = _pattern(A)
    order = minimum_degree_order(P) if order is None else list(order)
    rows = {i: {j: A[i, j] for j in np.flatnonzero(P[i])} for i in range(n)}
    rhs = {i: b[i] for i in range(n)}
    done: list[int] = []
    for k in order:                                   # forward elimination
        piv_row = rows[k]
        for i in order[len(done) + 1:]:
            if k not in rows[i]:
                continue
            lik = rows[i].pop(k) / piv_row[k]
            for j, akj in piv_row.items():
                if j != k and j not in done:
                    rows[i][j] = rows[i][j] - lik * akj if j in rows[i] else -lik * akj
            rhs[i] = rhs[i] - lik * rhs[k]
        done.append(k)
    x: dict[int, ca.SX] = {}
    for k in reversed(order):                         # back substitution
        acc = rhs[k]
        for j, akj in rows[k].items():
            if j != k:
                acc = acc - akj * x[j]
        x[k] = acc / rows[k][k]
    return ca.vertcat(*[x[i] for i in range(n)])


def elimination_growth(A: np.ndarray, order) -> float:
    """How far the elimination without pivoting of the numeric ``A`` in ``order`` grows its
    rows: the largest ratio, over rows and elimination stages, of a row's largest entry to
    the same row's largest entry at the start (1: no growth; ``inf`` for a zero pivot)."""
    M = np.asarray(A, float)[np.ix_(list(order), list(order))].copy()
    start = np.abs(M).max(axis=1)
    start[start == 0] = 1.0
    worst = 1.0
    with np.errstate(all="ignore"):
        for k in range(len(M)):
            if M[k, k] == 0:
                return float("inf")
            M[k + 1:, k] /= M[k, k]
            M[k + 1:, k + 1:] -= np.outer(M[k + 1:, k], M[k, k + 1:])
            worst = max(worst, float(np.max(np.abs(M[k + 1:, k + 1:]).max(axis=1, initial=0)
                                            / start[k + 1:], initial=1.0)))
    return worst if np.isfinite(worst) else float("inf")
