"""The Newmark run: the window of spans under the vehicle stepped in chunks.

Only the spans under the magnets (``layout.n_window`` of them, moving with the vehicle) are
integrated with the vehicle by the compiled Newmark step
(:mod:`~maglev_ctrl.solvers.newmark`). :func:`step_window` calls it on chunks of at most
:data:`CHUNK_STEPS` steps, with the step inputs (the vehicle's position, the window span,
the rail under the magnets: the step computes its mode shapes from them) of
:data:`FORCING_STEPS` steps at a time (:meth:`~maglev_ctrl.solvers.route.Route.
step_inputs`), checks each chunk
(:func:`~maglev_ctrl.solvers.failure.first_failure`), moves the window where the rear
magnet reaches the next span and stops at a Ctrl-C (:class:`~maglev_ctrl.solvers.failure.
InterruptWatch`). :func:`newmark_histories` joins the chunks into the run's histories: a
span the vehicle has left vibrates freely (closed form,
:func:`~maglev_ctrl.solvers.route.free_vibration`), one it has not reached is at rest.
:func:`run_newmark` does both; :func:`~maglev_ctrl.solvers.simulate.simulate` calls it.
"""

from __future__ import annotations

import numpy as np

from ..physics.model import Model
from ..physics.plant import period_match_handover
from .failure import InterruptWatch, first_failure, interrupted_error
from .newmark import newmark_for
from .route import Route, free_vibration

__all__ = ["run_newmark", "step_window", "newmark_histories", "step_inputs",
           "CHUNK_STEPS", "FORCING_STEPS"]


#: steps per call of the compiled Newmark step (checks, progress and a Ctrl-C act between
#: calls; 1024 steps take about 20-40 ms, and the step time does not depend on it)
CHUNK_STEPS = 1024
#: steps whose inputs (position, window span, rail profile) are computed in one call at
#: most (whole chunks): a call costs about 100 steps' inputs, and larger blocks than this
#: leave the caches (1.6 us/step at 1024 steps, 2.4 at 2048 or more, 300 km/h)
FORCING_STEPS = CHUNK_STEPS


def run_newmark(model: Model, route: Route, p, eq, *, progress=None, record=True) -> dict:
    """The Newmark run's trajectory dict (what :func:`~maglev_ctrl.solvers.simulate.simulate` assembles), from the trimmed
    equilibrium ``eq``; ``progress(steps)`` after each chunk."""
    nw = newmark_for(model)
    _ = nw.step_fast                    # compiled and tabulated before the stepping starts (a
    with np.errstate(all="ignore"):     # Ctrl-C during the build: an ordinary KeyboardInterrupt;
        _ = model.rail_irregularity_fast    # an overflowing profile is named by the checks)
    X = nw.rest_state(eq)           # X0 = [q, v, a, y, y'] at rest in the trimmed equilibrium
    segments, released, failure = step_window(model, nw, route, p, X,
                                                progress or (lambda steps: None))
    return newmark_histories(model, nw, route, eq, segments, released, failure, record)


def step_window(model: Model, nw, route: Route, p, X: np.ndarray, progress):
    """Step the window of spans under the vehicle in chunks until the end, a failure or an
    interrupt: ``(segments, released, error)``. ``segments``: (first step, first window
    span, X history, diag, out) per chunk; ``released``: (span, time, q, v) of each span the
    rear magnet has left. A chunk ends where the window shifts (or after
    :data:`CHUNK_STEPS`); the inputs are computed for :data:`FORCING_STEPS` steps at a time
    (several chunks, each step with its own window)."""
    lay = model.layout
    K = lay.n_magnets
    n_steps, dt = route.n_steps, route.dt
    t = np.arange(1, n_steps + 1) * dt
    rear = route.rear_span(t)
    names = model.cached("newmark_channels", lambda: _newmark_channels(model, nw))
    pv = p.vector()
    window0 = int(route.rear_span(np.array([0.0]))[0])
    segments, released, failure, n = [], [], None, 0
    F, f0 = np.zeros((0, nw.nu)), 0           # step inputs (step, u) of steps f0, f0 + 1, ..
    scratch = {}                              # the input blocks' memory, reused
    with InterruptWatch(defer=True) as watch, np.errstate(all="ignore"):
        try:
            while n < n_steps and failure is None and watch.signum is None:
                s = int(rear[n])
                if s != window0:    # the rear magnet moved onto the next span: shift the window
                    X = _shift_window(X, nw, lay, window0, s, n * dt, released)
                    window0 = s
                ahead = rear[n:n + CHUNK_STEPS]
                other = np.flatnonzero(ahead != s)
                m = int(other[0]) if other.size else len(ahead)
                if n + m > f0 + F.shape[0]:
                    f0, blk = n, slice(n, _forcing_stop(rear, n, m))
                    F = step_inputs(route, t[blk], rear[blk], scratch).T
                f, tt = F[n - f0:n - f0 + m].T, t[n:n + m]
                Xs, diag, out = nw.run_steps(X, f, pv)
                idx, failure = first_failure(
                    model, out[K:2 * K], diag, tt, step0=n, t_before=n * dt,
                    channels=((names[0], f), (names[1], Xs), (names[2], out)))
                if failure is not None:
                    Xs, diag, out = Xs[:, :idx], diag[:, :idx], out[:, :idx]
                segments.append((n, s, Xs, diag, out))
                progress(Xs.shape[1])
                if Xs.shape[1]:
                    X = Xs[:, -1].copy()
                n += Xs.shape[1]
        except BaseException as exc:
            if not watch.interrupted(exc):
                raise
    if failure is None and watch.signum is not None:
        done = sum(seg[2].shape[1] for seg in segments)
        failure = interrupted_error(watch.signum, done, n_steps, dt)
    return segments, released, failure


def _forcing_stop(rear: np.ndarray, n: int, m: int) -> int:
    """The end of the forcing block that starts with the chunk of steps ``n .. n + m - 1``:
    the last window shift at most :data:`FORCING_STEPS` steps after ``n`` (whole chunks; no
    step computed twice), or ``n + max(m, FORCING_STEPS)`` if there is none."""
    stop = n + max(m, FORCING_STEPS)
    if stop < len(rear):
        shifts = np.flatnonzero(rear[n + m:stop + 1] != rear[n + m - 1:stop])
        if shifts.size:
            stop = n + m + int(shifts[-1])
    return stop


def _shift_window(X: np.ndarray, nw, lay, window0: int, s: int, t_rel: float,
                  released: list) -> np.ndarray:
    """The state with the window moved from span ``window0`` to ``s``: each span left
    behind goes to ``released`` (span, time, q, v), new spans enter at rest."""
    X = X.copy()
    n2, nm, ng = nw.n2, lay.n_modes, lay.n_girder
    for j in range(window0, s):
        released.append((j, t_rel, X[4:4 + nm].copy(), X[n2 + 4:n2 + 4 + nm].copy()))
        for base in (0, n2, 2 * n2):
            blk = X[base + 4:base + 4 + ng].copy()
            X[base + 4:base + 4 + ng] = np.concatenate([blk[nm:], np.zeros(nm)])
    return X


def step_inputs(route: Route, tt: np.ndarray, s, scratch: dict | None = None) -> np.ndarray:
    """The step's inputs ``u = [x_mid, s, r, rdot]`` (columns: the steps ``tt``) for the
    window starting at span ``s`` (one span, or one per step), from which the step computes
    its forcing (:func:`~maglev_ctrl.solvers.newmark.model_forcing`): a transposed view of
    the C-ordered (step, u) array of :meth:`~maglev_ctrl.solvers.route.Route.step_inputs`
    (``scratch``: its reused memory)."""
    return route.step_inputs(tt, s, scratch).T


def _newmark_channels(model: Model, nw) -> tuple[list, list, list]:
    """Names of the rows of the step's inputs ``u``, the state ``X = [q, v, a, y, y']`` and
    the outputs ``[G, h, V, i]`` (what a NumericalError names)."""
    lay = model.layout
    K = lay.n_magnets
    mag = range(1, K + 1)
    forcing = (["x_mid (frame midpoint)", "s (window's first span)"]
               + [f"r_{k} (rail irregularity)" for k in mag]
               + [f"rdot_{k} (rail irregularity rate)" for k in mag])
    q, y = lay.second_order_names(), lay.first_order_names()
    state = q + [f"{a}'" for a in q] + [f"{a}''" for a in q] + y + [f"{a}'" for a in y]
    out = ([f"G_{k} (magnet force)" for k in mag] + [f"h_{k} (gap)" for k in mag]
           + [f"V_{k} (coil voltage)" for k in mag] + [f"i_{k} (coil current)" for k in mag])
    return forcing, state, out


def newmark_histories(model: Model, nw, route: Route, eq, segments, released,
                       failure, record: bool = True) -> dict:
    """The run's global histories (index 0: t = 0) from the stepped chunks, every span's
    modal q, v, a (the window's from the chunks, released spans in closed form); with
    ``record`` False only what the summary reads: the vehicle's accelerations ``av``, the
    outputs, the diagnostics and the last span's modes (``girder`` of shape (3, 1, modes,
    T)); ``qv``, ``vv`` and ``y`` are then None."""
    lay = model.layout
    n2, n1, K, nm = nw.n2, nw.n1, lay.n_magnets, lay.n_modes
    N = model.params.guideway.n_spans
    first = 0 if record else N - 1           # the spans kept: first .. N - 1
    T = sum(seg[2].shape[1] for seg in segments) + 1
    time = np.arange(T) * route.dt
    keep = slice(0, nw.nX) if record else slice(2 * n2, 2 * n2 + 4)   # the rows of X kept
    Xall = np.zeros((keep.stop - keep.start, T))
    Xall[:, 0] = nw.rest_state(eq)[keep]
    diag_all = np.zeros((2, T))
    out_all = np.zeros((4 * K, T))
    out_all[:, 0] = np.concatenate([eq.G, eq.h, eq.V, eq.i])
    qg_all = np.zeros((3, N - first, nm, T))   # q, v, a of the kept spans' modes
    for (n0, s, Xs, diag, out) in segments:
        sl = slice(n0 + 1, n0 + 1 + Xs.shape[1])
        Xall[:, sl], diag_all[:, sl], out_all[:, sl] = Xs[keep], diag, out
        for iw in range(lay.n_window):
            j = s + iw
            if first <= j < N:
                for c, base in enumerate((0, n2, 2 * n2)):
                    qg_all[c, j - first, :, sl] = Xs[base + 4 + iw * nm:base + 4 + (iw + 1) * nm]
    handover = model.cached(("period_match_handover", route.dt),
                            lambda: period_match_handover(model, route.dt))
    if model.params.guideway.model == "modal":
        for (j, t_rel, qg, vg) in released:
            if not first <= j < N:
                continue
            if handover is not None:             # pre-warped state -> physical (plant.py)
                qg, vg = qg * handover[0], vg * handover[1]
            k_rel = int(round(t_rel / route.dt))
            tau = (time[k_rel:] - t_rel)[:, None]
            qf, vf, af = free_vibration(qg, vg, tau, model.modal_mass, model.modal_damping,
                                        model.modal_stiffness)
            qg_all[:, j - first, :, k_rel:] = qf.T, vf.T, af.T
    kept = (dict(qv=Xall[:4], vv=Xall[n2:n2 + 4], av=Xall[2 * n2:2 * n2 + 4],
                 y=Xall[3 * n2:3 * n2 + n1]) if record else dict(qv=None, vv=None, av=Xall, y=None))
    return dict(time=time, **kept, girder=qg_all, out=out_all, diag=diag_all,
                error=failure, handover=handover, released_spans={r[0] for r in released})
