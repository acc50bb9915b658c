"""The levitation loop and its controller, in one place.

The plant of :mod:`~maglev_ctrl.design.linearise` is open at the voltage command ``u`` and
outputs the flux error ``e``; the controller closes it with *positive* sign, eq 7:
``u = C(s) e``, ``C(s) = Kp + Ki/s + Kd s / (1 + Tf s)`` per magnet (decentralised). The
return ratio in the usual negative-feedback convention is ``L(s) = -C(s) P(s)``.

* :class:`Loop`: which magnets carry the swept / designed gain and what the others hold;
* :func:`pid_matrices`, :func:`pi_controller`: the controller's state-space matrices, exactly
  the controller states of the nonlinear model (integral z, derivative filter);
* :func:`close_loop`, :func:`closed_loop_eigenvalues`: the closed loop's state matrix and
  eigenvalues; :func:`loop_frequency_response`: ``G(jw) = C(jw) P(jw)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from ..errors import MaglevError
from .freqresp import ModalResponse, direct_response
from .linearise import LinearPlant

__all__ = ["Loop", "SWEPT_GAINS", "pid_matrices", "pi_controller", "close_loop",
           "closed_loop_eigenvalues", "closed_loop_eigenvalues_many", "ClosedLoop",
           "loop_frequency_response"]

#: the controller gains a sweep can run over (the others held at ``Loop.base``)
SWEPT_GAINS = ("kp", "ki", "kd")


@dataclass(frozen=True)
class Loop:
    """Which loop is tuned: the gain ``k`` is swept on ``channels`` (default all magnets,
    a common gain); the other magnets stay closed with ``others`` = (Kp, Ki, Kd)."""

    channels: tuple[int, ...] | None = None
    others: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "flux-error PI of eq 7, gap-feedback reference closed, all magnets (common gain)"
    swept: str = "kp"                                   # the gain of the ultimate-gain sweep
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (Kp, Ki, Kd) held while sweeping

    def swept_gains(self, k: float) -> tuple[float, float, float]:
        """(Kp, Ki, Kd) on the swept channels when the swept gain is ``k``."""
        if self.swept not in SWEPT_GAINS:
            raise MaglevError(f"swept gain = {self.swept!r}: choose one of {', '.join(SWEPT_GAINS)}")
        g = list(self.base)
        g[SWEPT_GAINS.index(self.swept)] = k
        return tuple(g)

    def channel_gains(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0) -> list[tuple]:
        """(Kp, Ki, Kd) of each magnet: the swept gains on ``channels``, ``others`` elsewhere."""
        chans = range(K) if self.channels is None else self.channels
        return [(kp, ki, kd) if k in chans else tuple(self.others) for k in range(K)]

    def controller(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0, tf: float = 1e-3):
        """The block-diagonal controller as a :class:`control.StateSpace`."""
        return control.ss(*self.controller_matrices(K, kp, ki, kd, tf))

    def controller_matrices(self, K: int, kp: float, ki: float = 0.0, kd: float = 0.0,
                            tf: float = 1e-3) -> tuple:
        """(A, B, C, D) of the controller: per magnet an integrator when Ki != 0 and a
        derivative filter when Kd != 0 (:func:`~maglev_ctrl.linearise.pid_matrices`),
        stacked block-diagonally (magnet by magnet)."""
        gains = self.channel_gains(K, kp, ki, kd)
        blocks = {g: pid_matrices(*g, tf=tf) for g in set(gains)}   # at most two distinct
        mats = [blocks[g] for g in gains]
        a = np.concatenate([np.diagonal(m[0]) for m in mats])
        rows = np.arange(len(a))
        owner = np.repeat(np.arange(K), [m[1].shape[0] for m in mats])
        A = np.zeros((len(a), len(a)))
        A[rows, rows] = a
        B = np.zeros((len(a), K))
        B[rows, owner] = np.concatenate([m[1][:, 0] for m in mats])
        C = np.zeros((K, len(a)))
        C[owner, rows] = np.concatenate([m[2][0, :] for m in mats])
        return A, B, C, np.diag([float(m[3][0, 0]) for m in mats])

    def frequency_response(self, K: int, omega: np.ndarray, kp: float, ki: float = 0.0,
                           kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
        """C(j w) (diagonal), shape (len(w), K, K): Kp + Ki/s + Kd s/(1 + Tf s) per magnet."""
        s = 1j * np.asarray(omega)[:, None]
        g = np.array(self.channel_gains(K, kp, ki, kd))
        c = g[None, :, 0] + g[None, :, 1] / s + g[None, :, 2] * s / (1 + tf * s)
        out = np.zeros((len(omega), K, K), complex)
        idx = np.arange(K)
        out[:, idx, idx] = c
        return out


def pid_matrices(kp: float, ki: float = 0.0, kd: float = 0.0, tf: float = 1e-3) -> tuple:
    """(A, B, C, D) of one magnet's u = (Kp + Ki/s + Kd s/(1 + Tf s)) e.

    States: the integral z (when Ki != 0) and the derivative filter (when Kd != 0), exactly
    the controller states of the nonlinear model.
    """
    a, b, c, d = _pid_values(kp, ki, kd, tf)
    return (np.diag(a).reshape(len(a), len(a)), np.array(b, float).reshape(-1, 1),
            np.array(c, float).reshape(1, -1), np.array([[d]]))


def _pid_values(kp: float, ki: float, kd: float, tf: float) -> tuple[list, list, list, float]:
    """The entries of :func:`pid_matrices`: the states' poles ``a``, input gains ``b``,
    output gains ``c`` (integral, then filter) and the feedthrough ``d``."""
    a, b, c = [], [], []
    if ki:
        a.append(0.0), b.append(1.0), c.append(ki)
    if kd:
        a.append(-1.0 / tf), b.append(1.0 / tf), c.append(-kd / tf)
    return a, b, c, kp + (kd / tf if kd else 0.0)


def pi_controller(K: int, kp: float, ki: float = 0.0, kd: float = 0.0,
                  tf: float = 1e-3) -> control.StateSpace:
    """The same PI(D) on every one of K magnets (:func:`pid_matrices`), as a StateSpace."""
    A, B, C, D = pid_matrices(kp, ki, kd, tf)
    eye = np.eye(K)
    if A.size == 0:
        return control.ss(np.zeros((0, 0)), np.zeros((0, K)), np.zeros((K, 0)), D[0, 0] * eye)
    return control.ss(np.kron(eye, A), np.kron(eye, B), np.kron(eye, C), D[0, 0] * eye)


def close_loop(plant: LinearPlant, controller: control.StateSpace,
               channels: list[int] | None = None) -> np.ndarray:
    """State matrix of the loop closed with ``u = controller(e)`` (positive sign, eq 7);
    ``controller`` is a StateSpace or its ``(A, B, C, D)``.

    ``channels``: magnets whose loop is closed (default all). Returns ``A_cl`` with states
    ``[plant, controller]``.
    """
    K = plant.K
    A, B, Ce = plant.A, plant.B, plant.Ce
    if isinstance(controller, tuple):
        Ac, Bc, Cc, Dc = controller
    else:
        Ac, Bc, Cc, Dc = (np.asarray(m) for m in (controller.A, controller.B, controller.C,
                                                  controller.D))
    if channels is not None:
        mask = np.zeros((K, K))
        for k in channels:
            mask[k, k] = 1.0
        B = B @ mask
    n, nc = A.shape[0], Ac.shape[0]
    out = np.empty((n + nc, n + nc), dtype=np.result_type(A, B, Ce, Ac, Bc, Cc, Dc))
    out[:n, :n] = A + B @ Dc @ Ce
    out[:n, n:] = B @ Cc
    out[n:, :n] = Bc @ Ce
    out[n:, n:] = Ac
    return out


def closed_loop_eigenvalues(plant: LinearPlant, loop: Loop, kp: float, ki: float = 0.0,
                            kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
    """Eigenvalues (1/s) of the loop closed with the given gains (:class:`ClosedLoop`)."""
    return ClosedLoop.of(plant, loop, tf).eigenvalues(kp, ki, kd)


#: frequencies from which :func:`loop_frequency_response` uses the modal form (below: solves)
MODAL_MIN_POINTS = 16

#: closed loops whose eigenvalues one LAPACK call takes at once (memory: 256 N^2 values)
EIG_BATCH = 256


def closed_loop_eigenvalues_many(plant: LinearPlant, loop: Loop, gains, tf: float = 1e-3) -> np.ndarray:
    """:func:`closed_loop_eigenvalues` for each ``(kp, ki, kd)`` of ``gains``, shape
    (len(gains), N) (:meth:`ClosedLoop.eigenvalues_many`)."""
    return ClosedLoop.of(plant, loop, tf).eigenvalues_many(gains)


class ClosedLoop:
    """The loop of ``plant`` closed by ``loop``'s controller (derivative filter ``tf``, s),
    for many gains: the plant's matrices read once, the closed loop's state matrix that of
    :func:`close_loop` (:meth:`matrix`) and its eigenvalues (1/s) taken block by block.

    The blocks are the strongly connected components of the closed loop's structure (which
    states act on which, whatever the gains' values: the plant's nonzeros and the
    controller's): ordered by them, the state matrix is block triangular, so its eigenvalues
    are those of its diagonal blocks, exactly. Before the first girder, the girder modes act
    on nothing: each is a 2-state block of its own, and the coupled block of the vehicle,
    magnets and controller is 40 states of the paper's 52 under P control, 48 of 60 under PI
    (an eigenvalue problem half as costly in flops). Over a girder the blocks are what the
    coupling leaves. Blocks of one size are taken in one ``eigvals`` call; one gain's
    eigenvalues are the same numbers whether taken alone or in a stack
    (:meth:`eigenvalues_many`)."""

    def __init__(self, plant: LinearPlant, loop: Loop, tf: float = 1e-3):
        self.plant, self.loop, self.tf = _Plant.read(plant), loop, tf
        self._kept: dict[tuple, dict] = {}      # per controller structure: _structure

    @classmethod
    def of(cls, plant: LinearPlant, loop: Loop, tf: float = 1e-3) -> "ClosedLoop":
        """The ClosedLoop of ``(plant, loop, tf)``, kept on the plant while its ``sys`` is
        the same object: callers that take one gain's eigenvalues at a time share its
        matrices and structure (finding the structure costs about what an eigenvalue
        problem does)."""
        kept = plant.__dict__.setdefault("_closed_loops", {})
        sys_, closed = kept.get((loop, tf), (None, None))
        if sys_ is not plant.sys:
            closed = cls(plant, loop, tf)
            kept[(loop, tf)] = (plant.sys, closed)
        return closed

    def matrix(self, kp: float, ki: float = 0.0, kd: float = 0.0) -> np.ndarray:
        """The closed loop's state matrix: :func:`close_loop` of the controller of
        ``loop.controller_matrices``, entry for entry (``tests/test_crossings.py``), from
        the parts the gains do not change (the controller's states and their rows, kept per
        structure) and the swept magnets' feedthrough and output gains
        (:func:`_pid_values`): ``B Dc`` is ``B`` times the feedthroughs by column, ``B Cc``
        the column of each state's magnet times its output gain."""
        parts = self._structure(ki != 0, kd != 0)
        _, _, c_swept, d_swept = _pid_values(kp, ki, kd, self.tf)
        d, c = parts["d"].copy(), parts["c"].copy()
        d[parts["swept"]] = d_swept
        if len(parts["swept_rows"]):
            c[parts["swept_rows"]] = np.tile(c_swept, len(parts["swept"]))
        pl, n = self.plant, self.plant.A.shape[0]
        out = parts["base"].copy()
        out[:n, :n] = pl.A + (pl.B * d) @ pl.Ce
        out[:n, n:] = pl.B[:, parts["owner"]] * c + 0.0      # + 0.0: a zero is +0 there too
        return out

    def blocks(self, ki: float = 0.0, kd: float = 0.0) -> list[np.ndarray]:
        """The diagonal blocks' state indices, grouped by size: one array (blocks, size)
        per size. The structure depends on the gains only through which are zero (Ki, Kd:
        which controller states exist); Kp is taken nonzero."""
        return self._structure(ki != 0, kd != 0)["blocks"]

    def _structure(self, with_ki: bool, with_kd: bool) -> dict:
        """What the gains leave alone, per controller structure (the controller with unit
        gains where the swept ones are nonzero): for :meth:`matrix` the closed loop's rows
        of the controller states (``Bc Ce``, ``Ac``), each state's magnet, the swept magnets
        and their states' positions, the held magnets' feedthroughs and output gains; for
        :meth:`blocks` the strongly connected components of the closed loop's structure."""
        key = (with_ki, with_kd)
        if key not in self._kept:
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import connected_components

            pl, loop = self.plant, self.loop
            unit = loop.controller_matrices(pl.K, 1.0, float(with_ki), float(with_kd), self.tf)
            Ac, Bc, Cc, Dc = unit
            n, nc = pl.A.shape[0], Ac.shape[0]
            base = np.zeros((n + nc, n + nc))
            base[n:, :n] = Bc @ pl.Ce
            base[n:, n:] = Ac
            owner = np.argmax(Bc != 0, axis=1) if nc else np.zeros(0, int)
            swept = np.array([k for k in range(pl.K)
                              if loop.channels is None or k in loop.channels], int)
            # |entries|: a sum of products of nonnegative numbers is zero only structurally
            pattern = close_loop(_Plant(np.abs(pl.A), np.abs(pl.B), np.abs(pl.Ce), pl.K),
                                 tuple(np.abs(m) for m in unit)) != 0
            m, labels = connected_components(csr_matrix(pattern), directed=True,
                                             connection="strong")
            members = [np.flatnonzero(labels == c) for c in range(m)]
            sizes = sorted({len(b) for b in members}, reverse=True)
            self._kept[key] = dict(
                base=base, owner=owner, swept=swept,
                swept_rows=np.flatnonzero(np.isin(owner, swept)),
                d=np.diag(Dc).copy(), c=Cc[owner, np.arange(nc)].copy(),
                blocks=[np.array([b for b in members if len(b) == s]) for s in sizes])
        return self._kept[key]

    def eigenvalues(self, kp: float, ki: float = 0.0, kd: float = 0.0) -> np.ndarray:
        """The eigenvalues of the loop closed with these gains (complex)."""
        return self._eig(self.matrix(kp, ki, kd)[None], ki, kd)[0]

    def eigenvalues_many(self, gains) -> np.ndarray:
        """:meth:`eigenvalues` for each ``(kp, ki, kd)`` of ``gains``, shape (len(gains), N),
        in stacks of :data:`EIG_BATCH` closed loops. All rows must give loops of one size
        (the same controller states: Ki, Kd zero or not alike)."""
        gains = list(gains)
        out = None
        for start in range(0, len(gains), EIG_BATCH):
            rows = gains[start:start + EIG_BATCH]
            ev = self._eig(np.array([self.matrix(*g) for g in rows]), *rows[0][1:3])
            out = np.empty((len(gains), ev.shape[1]), complex) if out is None else out
            out[start:start + len(ev)] = ev
        return out if out is not None else np.zeros((0, 0), complex)

    def _eig(self, stack: np.ndarray, ki: float, kd: float) -> np.ndarray:
        """Eigenvalues of each matrix of ``stack`` (m, N, N), from :meth:`blocks`."""
        groups = self.blocks(ki, kd)
        if len(groups) == 1 and groups[0].shape[0] == 1:
            return np.linalg.eigvals(stack).astype(complex, copy=False)
        parts = []
        for idx in groups:
            sub = stack[:, idx[:, :, None], idx[:, None, :]]           # (m, blocks, s, s)
            parts.append(np.linalg.eigvals(sub).reshape(len(stack), -1))
        return np.concatenate(parts, axis=1).astype(complex, copy=False)


class _Plant:
    """A plant's A, B, Ce and K, as :func:`close_loop` reads them."""

    def __init__(self, A: np.ndarray, B: np.ndarray, Ce: np.ndarray, K: int):
        self.A, self.B, self.Ce, self.K = A, B, Ce, K

    @classmethod
    def read(cls, plant: LinearPlant) -> "_Plant":
        """``plant``'s matrices read once (``LinearPlant`` converts them on every access)."""
        return cls(plant.A, plant.B, plant.Ce, plant.K)


def loop_frequency_response(plant: LinearPlant, loop: Loop, omega: np.ndarray, kp: float,
                            ki: float = 0.0, kd: float = 0.0, tf: float = 1e-3) -> np.ndarray:
    """G(jw) = C(jw) P(jw), shape (len(w), K, K); closed loop: det(I - G) = 0.

    The return ratio in the negative-feedback convention is L = -G (critical point -1).
    ``P(jw)`` comes from :mod:`~maglev_ctrl.design.freqresp`: the balanced modal form on
    grids of :data:`MODAL_MIN_POINTS` frequencies or more (one eigendecomposition, 1e-13
    accurate on the paper's plants), LU solves at fewer (a crossing, a margin's frequency).
    """
    omega = np.asarray(omega, dtype=float)
    Cs = loop.frequency_response(plant.K, omega, kp, ki, kd, tf)
    if len(omega) >= MODAL_MIN_POINTS:
        P = ModalResponse(plant.A, plant.B, plant.Ce)(omega)
    else:
        P = direct_response(plant.A, plant.B, plant.Ce, omega)
    return Cs @ P
