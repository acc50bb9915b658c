"""One closed-loop run of the one model over the guideway: :func:`simulate` and its result.

Spans are independent simple beams: only the spans under the magnets (a window of
``layout.n_window`` spans that moves with the vehicle) are integrated with the vehicle by the
Newmark step (:mod:`~maglev_ctrl.solvers.newmark`); a span the vehicle has left vibrates
freely, evaluated in closed form (:func:`~maglev_ctrl.solvers.route.free_vibration`), and a
span it has not reached is at rest. ``integrator="idas"`` runs the reference instead
(:mod:`~maglev_ctrl.solvers.reference`).

Besides the extremes, :class:`RunSummary` reports the departure girder's maximum including
its free vibration after the run (closed form, evaluated until no later value can exceed
it), each mode's share of it, the ride comfort of the car body (ISO 2631-1, Sperling) and
the actuator peaks (docs/model.md, "What a run reports"); a figure the run did not reach
(it stopped early) is NaN / None with the reason in ``not_reached``.

A run steps in chunks of at most :data:`CHUNK_STEPS`: after each, the chunk is checked for
non-finite values, contact and non-convergence (:func:`~maglev_ctrl.solvers.failure.
first_failure`), a progress bar moves, and a Ctrl-C (SIGINT, or SIGTERM under the CLI)
stops the run there: :func:`simulate` then raises
:class:`~maglev_ctrl.errors.RunInterrupted` carrying the partial :class:`RunResult`. A step
above :func:`~maglev_ctrl.solvers.resolution.step_advice` is reported in ``warnings``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..errors import MaglevError, RunInterrupted
from ..files import json_clean
from ..physics.comfort import ride_comfort
from ..physics.model import Model, VEHICLE_DOFS
from ..physics.plant import period_match_handover
from .budget import check_run
from .failure import InterruptWatch, first_failure, interrupted_error, stopped_label
from .newmark import newmark_for
from .reference import run_idas
from .resolution import step_advice
from .route import Route, free_vibration

__all__ = ["simulate", "RunResult", "RunSummary"]


#: the departure girder's free vibration after the record: at most this many periods of mode 1
TAIL_PERIODS_MAX = 20
#: a magnet is saturated when |V| >= magnet.voltage_limit_V * (1 - SATURATION_RTOL)
SATURATION_RTOL = 1e-9
#: steps per call of the compiled Newmark step (checks, progress and a Ctrl-C act between
#: calls; 1024 steps take about 20-40 ms, and the step time does not depend on it)
CHUNK_STEPS = 1024
#: steps whose forcing (mode shapes at the magnets, rail profile) is computed in one call at
#: most (whole chunks): a call costs about 100 steps' forcing, and larger blocks than this
#: leave the caches (1.6 us/step at 1024 steps, 2.4 at 2048 or more, 300 km/h)
FORCING_STEPS = CHUNK_STEPS
#: ``progress=None`` shows a bar (on a terminal) only once a run has stepped this long, s
PROGRESS_DELAY_S = 2.0


@dataclass
class RunSummary:
    """The numbers of one run (``summary.json``); docs/model.md, "What a run reports".

    Peaks and extremes are over what was computed (a run that stopped early included). The
    figures of the whole crossing (the departure girder's maximum, the ride comfort) are NaN
    or None for a run that stopped early, each with its reason in ``not_reached``; see also
    ``completed``, ``stopped``, ``status``, ``message``.
    """

    speed_kmh: float                    #: vehicle speed, km/h
    aero: bool                          #: aerodynamic loads applied
    integrator: str                     #: "newmark" or "idas"
    dt: float                           #: time step / output interval, s
    steps: int                          #: steps computed
    a_v_max: float                      #: max car-body |acceleration| over the magnets (eq 15), m/s^2
    #: max |midspan acceleration| of the last span, m/s^2, over the run and (completed runs)
    #: the span's free vibration after the vehicle has left it
    a_mid_max_departure: float
    gap_min: float                      #: smallest gap of any magnet, m
    gap_max: float                      #: largest gap of any magnet, m
    newton_iterations_max: int | None   #: most Newton iterations in a step (Newmark only)
    unbalanced_max: float | None        #: largest RMS scaled residual after Newton (Newmark)
    status: str                         #: "ok" or the error's class name
    message: str                        #: the error's message ("" when ok)
    wall_time_s: float = math.nan       #: wall time of the run, s
    #: time of ``a_mid_max_departure``, s since the start (after the record's end when the
    #: peak is in the free vibration after the vehicle has left)
    t_a_mid_max: float = math.nan
    #: max |midspan acceleration| of each mode of the last span alone (a_n sin(n pi/2)),
    #: m/s^2, mode 1 first (0 for even modes), over the same record as a_mid_max_departure
    a_mid_max_departure_modes: list = dataclasses.field(default_factory=list)
    #: the mode n with the largest of ``a_mid_max_departure_modes`` (None: no girder modes)
    a_mid_dominant_mode: int | None = None
    #: ISO 2631-1 W_k weighted rms of the car-body acceleration at its centre (u_v''), m/s^2
    iso2631_awz_rms_m_s2: float | None = None
    iso2631_awz_rms_front_m_s2: float | None = None   #: the same above magnet 1 (eq 15), m/s^2
    iso2631_awz_rms_rear_m_s2: float | None = None    #: the same above magnet K (eq 15), m/s^2
    sperling_wz: float | None = None        #: Sperling ride index Wz at the centre, -
    sperling_wz_front: float | None = None  #: Sperling Wz above magnet 1, -
    sperling_wz_rear: float | None = None   #: Sperling Wz above magnet K, -
    voltage_peak_V: float = math.nan        #: max |V_k| over magnets and time, V
    current_peak_A: float = math.nan        #: max |i_k| over magnets and time, A
    power_peak_W: float = math.nan          #: max |V_k i_k| over magnets and time, W
    #: fraction of the steps with any |V_k| >= magnet.voltage_limit_V (1 - 1e-9), -
    saturated_fraction: float = math.nan
    completed: bool = True              #: the vehicle ran the whole route
    #: why the run stopped early: "contact", "non-convergence", "non-finite", "interrupted"
    stopped: str | None = None
    #: e.g. the step is coarser than the figures need (:func:`~maglev_ctrl.solvers.
    #: resolution.step_advice`); the CLI prints each as ``maglev-ctrl: warning: ...``
    warnings: list = dataclasses.field(default_factory=list)
    #: name -> reason for each figure that is NaN / None because the run did not reach it
    not_reached: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        """The fields as JSON values: NaN and inf become None (null)."""
        return json_clean(dataclasses.asdict(self))


@dataclass
class RunResult:
    """A run's named time series (``dataset``), its ``summary`` and, if it stopped early, the
    ``error`` (ContactError, ConvergenceError, NumericalError, RunInterrupted); the dataset
    then holds what was computed, up to the last good step."""

    dataset: xr.Dataset | None          #: None for a run with ``record=False``
    summary: RunSummary
    error: MaglevError | RunInterrupted | None = None

    def raise_if_failed(self) -> "RunResult":
        if self.error is not None:
            raise self.error
        return self



def simulate(model: Model, speed_kmh: float | None = None, *, aero: bool | None = None,
             dt: float | None = None, integrator: str = "newmark", gains: dict | None = None,
             reference_tol: float = 1e-9, progress: bool | None = False,
             record: bool = True) -> RunResult:
    """One closed-loop run over the guideway at constant speed, from the trimmed equilibrium.

    Parameters
    ----------
    model : the :class:`Model` (built once, reused across runs)
    speed_kmh : speed, km/h (default ``simulation.speed_kmh``)
    aero : aerodynamic loads on/off (default ``aero.enabled``)
    dt : time step / output interval, s (default ``simulation.dt_s``)
    integrator : ``"newmark"`` (the collocation) or ``"idas"`` (SUNDIALS IDAS reference)
    gains : override of ``kp, ki, gap_gain, gap_rate_gain``
    reference_tol : relative tolerance of the IDAS reference (absolute: 1e-3 of it)
    progress : a tqdm bar of the steps on stderr: False none, True always, None (the CLI)
        on a terminal once the run has stepped :data:`PROGRESS_DELAY_S` (a few seconds)
    record : False: only the summary (a sweep's run): ``dataset`` is None and the spans
        before the last are not evaluated once the vehicle has left them; the summary is
        the same to the last digit

    Returns the :class:`RunResult`; a run that stopped early (contact, non-convergence, a
    non-finite value) carries its error. A SIGINT (or the CLI's SIGTERM) while it steps
    raises :class:`~maglev_ctrl.errors.RunInterrupted` (a KeyboardInterrupt) whose
    ``result`` is the run up to there (``completed`` False, ``stopped`` "interrupted").
    """
    P = model.params
    speed_kmh = P.simulation.speed_kmh if speed_kmh is None else speed_kmh
    check_run(model, speed_kmh, dt=dt, integrator=integrator)  # ranges, memory: before any work
    if integrator not in ("newmark", "idas"):
        raise MaglevError(f"integrator = {integrator!r}: choose 'newmark' or 'idas'",
                          argument="integrator")
    p = model.run_inputs(speed_kmh, aero, dt, gains)
    if integrator == "newmark" and P.simulation.girder_period_match:
        p = p.replace(period_match=1.0)          # girder modes pre-warped (docs/model.md s.4)
    route = Route(model, p.speed_m_s, p.dt_s)
    t_wall = _time.perf_counter()
    warning = step_advice(model, p.speed_kmh, integrator=integrator).warning(p.dt_s)
    eq = model.equilibrium(p)
    with _progress_bar(progress, route.n_steps, integrator) as advance:
        if integrator == "newmark":
            traj = _run_newmark(model, route, p, eq, progress=advance, record=record)
        else:
            traj = run_idas(model, route, p, eq, reference_tol, progress=advance)
    ds, summary, error = _assemble(model, route, p, traj, integrator, record)
    summary.warnings = [warning] if warning else []
    summary.wall_time_s = _time.perf_counter() - t_wall
    if ds is not None:
        ds.attrs["wall_time_s"] = summary.wall_time_s
    result = RunResult(ds, summary, error)
    if isinstance(error, RunInterrupted):
        error.result = result
        raise error
    return result


@contextlib.contextmanager
def _progress_bar(progress: bool | None, total: int, integrator: str):
    """``advance(steps)`` of a tqdm bar on stderr (see :func:`simulate`), or a no-op."""
    show = progress is True or (progress is None and total > CHUNK_STEPS
                                and sys.stderr.isatty())
    if not show:
        yield lambda steps: None
        return
    from tqdm import tqdm

    tqdm.monitor_interval = 0           # no monitor thread left behind: sweep._Progress.started
    bar = tqdm(total=total, desc=integrator, unit="step", file=sys.stderr, leave=False,
               delay=0.0 if progress is True else PROGRESS_DELAY_S, mininterval=0.5,
               dynamic_ncols=True)
    try:
        yield bar.update
    finally:
        # an interrupt raised while tqdm draws its first line leaves it believing it never
        # drew (so close() would not clear the line): clear whatever it may have drawn
        bar.delay = 0.0
        bar.close()


def _run_newmark(model: Model, route: Route, p, eq, *, progress=None, record=True) -> dict:
    """The Newmark run's trajectory dict (what :func:`_assemble` takes), from the trimmed
    equilibrium ``eq``; ``progress(steps)`` after each chunk."""
    nw = newmark_for(model)
    _ = nw.step_fast                    # compiled and tabulated before the stepping starts (a
    with np.errstate(all="ignore"):     # Ctrl-C during the build: an ordinary KeyboardInterrupt;
        _ = model.rail_irregularity_fast    # an overflowing profile is named by the checks)
    X = nw.rest_state(eq)           # X0 = [q, v, a, y, y'] at rest in the trimmed equilibrium
    segments, released, failure = _step_newmark(model, nw, route, p, X,
                                                progress or (lambda steps: None))
    return _newmark_histories(model, nw, route, eq, segments, released, failure, record)


def _step_newmark(model: Model, nw, route: Route, p, X: np.ndarray, progress):
    """Step the window of spans under the vehicle in chunks until the end, a failure or an
    interrupt: ``(segments, released, error)``. ``segments``: (first step, first window
    span, X history, diag, out) per chunk; ``released``: (span, time, q, v) of each span the
    rear magnet has left. A chunk ends where the window shifts (or after
    :data:`CHUNK_STEPS`); the forcing is computed for :data:`FORCING_STEPS` steps at a time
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
    F, f0 = np.zeros((0, nw.nf)), 0           # forcing rows (step, f) of steps f0, f0 + 1, ..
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
                    F = _forcing_vector(route, t[blk], rear[blk], lay.n_window).T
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


def _forcing_vector(route: Route, tt: np.ndarray, s, n_window: int) -> np.ndarray:
    """The step's forcing ``f = [vec Phi, vec dPhi, r, rdot]`` (columns: the steps ``tt``)
    for the window starting at span ``s`` (one span, or one per step; :func:`~maglev_ctrl.
    solvers.newmark.model_rhs`): a transposed view of the C-ordered (step, f) array of
    :meth:`~maglev_ctrl.solvers.route.Route.forcing`."""
    return route.forcing(tt, s, n_window).T


def _newmark_channels(model: Model, nw) -> tuple[list, list, list]:
    """Names of the rows of the forcing ``f``, the state ``X = [q, v, a, y, y']`` and the
    outputs ``[G, h, V, i]`` (what a NumericalError names)."""
    lay = model.layout
    K, ng = lay.n_magnets, lay.n_girder
    mag = range(1, K + 1)
    forcing = ([f"Phi_{k}_w{j}" for j in range(1, ng + 1) for k in mag]
               + [f"dPhi_{k}_w{j}" for j in range(1, ng + 1) for k in mag]
               + [f"r_{k} (rail irregularity)" for k in mag]
               + [f"rdot_{k} (rail irregularity rate)" for k in mag])
    q, y = lay.second_order_names(), lay.first_order_names()
    state = q + [f"{a}'" for a in q] + [f"{a}''" for a in q] + y + [f"{a}'" for a in y]
    out = ([f"G_{k} (magnet force)" for k in mag] + [f"h_{k} (gap)" for k in mag]
           + [f"V_{k} (coil voltage)" for k in mag] + [f"i_{k} (coil current)" for k in mag])
    return forcing, state, out


def _newmark_histories(model: Model, nw, route: Route, eq, segments, released,
                       failure, record: bool = True) -> dict:
    """The run's global histories (index 0: t = 0) from the stepped chunks, every span's
    modal q, v, a (the window's from the chunks, released spans in closed form); with
    ``record`` False only the last span's (``girder`` of shape (3, 1, modes, T))."""
    lay = model.layout
    n2, n1, K, nm = nw.n2, nw.n1, lay.n_magnets, lay.n_modes
    N = model.params.guideway.n_spans
    first = 0 if record else N - 1           # the spans kept: first .. N - 1
    T = sum(seg[2].shape[1] for seg in segments) + 1
    time = np.arange(T) * route.dt
    Xall = np.zeros((nw.nX, T))
    Xall[:, 0] = nw.rest_state(eq)
    diag_all = np.zeros((2, T))
    out_all = np.zeros((4 * K, T))
    out_all[:, 0] = np.concatenate([eq.G, eq.h, eq.V, eq.i])
    qg_all = np.zeros((3, N - first, nm, T))   # q, v, a of the kept spans' modes
    for (n0, s, Xs, diag, out) in segments:
        sl = slice(n0 + 1, n0 + 1 + Xs.shape[1])
        Xall[:, sl], diag_all[:, sl], out_all[:, sl] = Xs, diag, out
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
    return dict(time=time, qv=Xall[:4], vv=Xall[n2:n2 + 4], av=Xall[2 * n2:2 * n2 + 4],
                y=Xall[3 * n2:3 * n2 + n1], girder=qg_all, out=out_all, diag=diag_all,
                error=failure, handover=handover, released_spans={r[0] for r in released})


def _assemble(model: Model, route: Route, p, traj: dict, integrator: str, record: bool = True):
    """The run's Dataset (None without ``record``) and :class:`RunSummary` from an
    integrator's trajectory dict."""
    ser = _series(model, traj)
    ds = _dataset(model, p, traj, ser, integrator) if record else None
    error = traj["error"]
    h, a_body = ser["gap"], ser["body_accel_at_magnet"]
    summary = RunSummary(
        speed_kmh=float(p.speed_kmh), aero=p.aero, integrator=integrator, dt=float(p.dt_s),
        steps=int(len(traj["time"]) - 1),
        a_v_max=float(np.max(np.abs(a_body))) if a_body.size else float("nan"),
        a_mid_max_departure=float("nan"),
        gap_min=float(np.min(h)), gap_max=float(np.max(h)),
        newton_iterations_max=int(np.max(traj["diag"][0])) if integrator == "newmark" else None,
        unbalanced_max=float(np.max(traj["diag"][1])) if integrator == "newmark" else None,
        status="ok" if error is None else type(error).__name__,
        message="" if error is None else str(error),
        completed=error is None, stopped=stopped_label(error),
    )
    fields = {**_departure(model, traj, ser["a_mid_last"], float(p.dt_s), error is None),
              **_comfort(ser, float(p.dt_s), error is None),
              **_actuator(ser["voltage"], ser["current"], model.params.magnet.voltage_limit_V)}
    summary = dataclasses.replace(summary, **fields)
    if error is not None:
        summary.not_reached = _not_reached(model, route, summary, traj["time"][-1])
    return ds, summary, error


#: the figures of the whole crossing: NaN / None for a run that stopped early
CROSSING_FIGURES = ("a_mid_max_departure", "t_a_mid_max", "a_mid_max_departure_modes",
                    "a_mid_dominant_mode", "iso2631_awz_rms_m_s2", "iso2631_awz_rms_front_m_s2",
                    "iso2631_awz_rms_rear_m_s2", "sperling_wz", "sperling_wz_front",
                    "sperling_wz_rear")


def _not_reached(model: Model, route: Route, s: RunSummary, t_end: float) -> dict:
    """For a run that stopped at ``t_end`` (s): blank the figures of the whole crossing in
    ``s`` (NaN, None) and return name -> why for each."""
    g = model.params.guideway
    x_front = float(route.magnet_positions(np.array([t_end])).max())
    start = (g.n_spans - 1) * g.span_length_m
    if x_front < start:
        girder = (f"the vehicle never reached span {g.n_spans} (the run stopped at t = "
                  f"{t_end:.4f} s with the front magnet at x = {x_front:.2f} m; the span "
                  f"starts at {start:g} m)")
    else:
        girder = (f"the run stopped at t = {t_end:.4f} s before the vehicle had left span "
                  f"{g.n_spans} (its maximum so far {s.a_mid_max_departure:.4g} m/s^2)")
    comfort = (f"the run stopped at t = {t_end:.4f} s: the weighted rms and Wz of a shorter "
               "record compare with nothing")
    s.a_mid_max_departure = s.t_a_mid_max = math.nan
    s.a_mid_max_departure_modes = [math.nan] * len(s.a_mid_max_departure_modes)
    s.a_mid_dominant_mode = None
    for name in CROSSING_FIGURES[4:]:
        setattr(s, name, None)
    return {name: girder if name.startswith(("a_mid", "t_a_mid")) else comfort
            for name in CROSSING_FIGURES}


def _series(model: Model, traj: dict) -> dict:
    """What the summary reads (numpy, (time, magnet) like the dataset): ``gap``,
    ``body_accel_at_magnet`` (eq 15), ``u_v_acc``, ``voltage``, ``current`` and
    ``a_mid_last``, the last span's midspan acceleration (T,)."""
    K = model.layout.n_magnets
    out, av = traj["out"], traj["av"]
    a_body = av[2][None, :] + model.offsets[:, None] * av[3][None, :]    # eq 15
    return {"gap": out[K:2 * K].T, "body_accel_at_magnet": a_body.T, "u_v_acc": av[2],
            "voltage": out[2 * K:3 * K].T, "current": out[3 * K:].T,
            "a_mid_last": _midspan(traj["girder"][2][-1])}


def _midspan(modal: np.ndarray) -> np.ndarray:
    """``sum_n x_n sin(n pi / 2)`` of one span's modal history (modes, T): its midspan
    value (eq 10), (T,)."""
    return _midspan_shapes(modal.shape[0]) @ modal


def _dataset(model: Model, p, traj: dict, ser: dict, integrator: str) -> xr.Dataset:
    """The named time series of a run (``timeseries.nc``), units in the attributes."""
    K, N = model.layout.n_magnets, model.params.guideway.n_spans
    out = traj["out"]
    G, V, i = out[:K], out[2 * K:3 * K], out[3 * K:]
    h, a_body = ser["gap"].T, ser["body_accel_at_magnet"].T
    av = traj["av"]
    gq, ga = traj["girder"][0], traj["girder"][2]
    w_mid = np.stack([_midspan(g) for g in gq])
    a_mid = np.stack([_midspan(g) for g in ga])
    time = traj["time"]
    dims_m, dims_s = ("time", "magnet"), ("time", "span")
    data = {
        "gap": (dims_m, h.T, dict(units="m", long_name="levitation gap h_k")),
        "flux": (dims_m, traj["y"][:K].T, dict(units="A/m", long_name="flux variable gamma_k = i_k/h_k")),
        "voltage": (dims_m, V.T, dict(units="V", long_name="coil voltage V_k: the delayed command, saturated by the amplifier when magnet.voltage_limit_V is finite")),
        "current": (dims_m, i.T, dict(units="A", long_name="coil current i_k")),
        "magnet_force": (dims_m, G.T, dict(units="N", long_name="magnet force G_k (up on the vehicle)")),
        "body_accel_at_magnet": (dims_m, a_body.T, dict(units="m/s^2", long_name="car-body vertical acceleration above magnet k, eq 15")),
        "midspan_displacement": (dims_s, w_mid.T, dict(units="m", long_name="girder midspan deflection, downward positive")),
        "midspan_acceleration": (dims_s, a_mid.T, dict(units="m/s^2", long_name="girder midspan acceleration, downward positive")),
        "newton_iterations": (("time",), traj["diag"][0], dict(units="1", long_name="Newton iterations of the step ending here")),
        "unbalanced": (("time",), traj["diag"][1], dict(units="1", long_name="RMS scaled residual after Newton (fraction of G0)")),
    }
    units = dict(u_b="m", theta_b="rad", u_v="m", theta_v="rad")
    for k, name in enumerate(VEHICLE_DOFS):
        data[name] = (("time",), traj["qv"][k], dict(units=units[name], long_name=f"{name} (up / nose-up positive)"))
        data[f"{name}_acc"] = (("time",), av[k], dict(units=units[name] + "/s^2", long_name=f"acceleration of {name}"))
    ds = xr.Dataset(data, coords=dict(
        time=("time", time, dict(units="s", long_name="time since the trimmed start")),
        magnet=("magnet", np.arange(1, K + 1), dict(long_name="magnet number, front first")),
        span=("span", np.arange(1, N + 1), dict(long_name="span number")),
        magnet_offset=("magnet", model.offsets, dict(units="m", long_name="d_k, ahead of the frame midpoint"))))
    error = traj["error"]
    ds.attrs.update(speed_kmh=float(p.speed_kmh), aero=int(p.aero_on), integrator=integrator,
                    dt_s=float(p.dt_s), kp=float(p.kp), ki=float(p.ki),
                    gap_gain=float(p.gap_gain), gap_rate_gain=float(p.gap_rate_gain),
                    status="ok" if error is None else type(error).__name__,
                    message="" if error is None else str(error))
    return ds


def _midspan_shapes(n_modes: int) -> np.ndarray:
    """sin(n pi / 2), n = 1..n_modes: the mode shapes at midspan (eq 10; 0 for even n)."""
    return np.sin(np.arange(1, n_modes + 1) * math.pi / 2)


# ---- what a run reports (docs/model.md, "What a run reports") -------------------------------

def _departure(model: Model, traj: dict, a_mid_last: np.ndarray, dt: float,
               completed: bool) -> dict:
    """Max |midspan acceleration| of the last span, its time, and each mode's own maximum.

    Over the computed record and, for a completed run on modal spans, the span's free
    vibration after the record ends (:func:`_free_tail`): the run stops when the rear magnet
    leaves the last span (plus ``simulation.departure_m``), so the span's peak may come later.
    Midspan acceleration ``sum_n a_n sin(n pi / 2)`` (eq 10), m/s^2, downward positive.
    """
    time = traj["time"]
    a_mid = np.abs(a_mid_last)                                          # (T,)
    k = int(np.argmax(a_mid))
    best, t_best = float(a_mid[k]), float(time[k])
    ga = traj["girder"][2][-1]                                          # (modes, T)
    modes = np.max(np.abs(ga * np.rint(_midspan_shapes(ga.shape[0]))[:, None]), axis=1)
    if completed and model.params.guideway.model == "modal":
        q_end, v_end = traj["girder"][0][-1][:, -1], traj["girder"][1][-1][:, -1]
        handover, last = traj.get("handover"), model.params.guideway.n_spans - 1
        if handover is not None and last not in traj.get("released_spans", ()):
            q_end, v_end = q_end * handover[0], v_end * handover[1]
        tail, tau, modes = _free_tail(model, q_end, v_end, dt, best, modes)
        if tail > best:
            best, t_best = tail, float(time[-1]) + tau
    return {"a_mid_max_departure": best, "t_a_mid_max": t_best,
            "a_mid_max_departure_modes": [float(m) for m in modes],
            "a_mid_dominant_mode": int(np.argmax(modes)) + 1 if len(modes) else None}


def _free_tail(model: Model, q0, v0, dt: float, best: float, modes: np.ndarray):
    """The last span's free vibration after the record: ``(max |a_mid| of the evaluated tail
    (0 if none was needed), its delay after the record's end s, per-mode maxima including
    ``modes``, the maxima so far)``.

    From the span's modal state ``(q0, v0)`` at the record's end (for a released span this is
    the closed form from the state at the moment the rear magnet left it), evaluated with
    :func:`~maglev_ctrl.solvers.route.free_vibration` on the run's grid ``t_end + j dt``, one
    period of mode 1 at a time. It stops when no later value can beat the maxima so far: the
    modal energy ``E_n = m v^2/2 + k_n q^2/2`` does not grow (``c_n >= 0``), so every later
    ``|a_n| = |c_n v + k_n q| / m <= sqrt(2 E_n) (sqrt(k_n) + c_n / sqrt(m)) / m``; the sum of
    these bounds (times ``|sin(n pi/2)|``) must be below ``best`` and each mode's bound below
    that mode's maximum. At most :data:`TAIL_PERIODS_MAX` periods of mode 1 (undamped spans).
    """
    m, k = model.modal_mass, np.asarray(model.modal_stiffness, float)
    c = np.broadcast_to(np.asarray(model.modal_damping, float), k.shape)
    mid = _midspan_shapes(k.size)
    sign = np.rint(mid)                     # exactly 0, +-1: a mode alone (even modes: 0)
    coef = np.abs(sign) * math.sqrt(2.0) * (np.sqrt(k) + c / math.sqrt(m)) / m
    period = 2 * math.pi / math.sqrt(k[0] / m)
    chunk = max(1, math.ceil(period / dt))
    n_max = math.ceil(TAIL_PERIODS_MAX * period / dt)
    tail, tau_best, modes = 0.0, 0.0, np.array(modes, float)
    q, v, j = np.asarray(q0, float), np.asarray(v0, float), 0
    while j < n_max:
        bound = coef * np.sqrt(0.5 * m * v ** 2 + 0.5 * k * q ** 2)
        if bound.sum() <= max(best, tail) and np.all(bound <= modes):
            break
        jj = np.arange(j + 1, min(j + chunk, n_max) + 1)
        qs, vs, acc = free_vibration(q0, v0, (jj * dt)[:, None], m, c, k)
        total = np.abs(acc @ mid)           # as the dataset's midspan_acceleration
        i = int(np.argmax(total))
        if total[i] > tail:
            tail, tau_best = float(total[i]), float(jj[i] * dt)
        modes = np.maximum(modes, np.max(np.abs(acc * sign), axis=0))
        q, v, j = qs[-1], vs[-1], int(jj[-1])
    return tail, tau_best, modes


def _comfort(ser: dict, dt: float, completed: bool) -> dict:
    """ISO 2631-1 W_k weighted rms and Sperling Wz of the car-body vertical acceleration
    (:func:`~maglev_ctrl.physics.comfort.ride_comfort`) at the centre (``u_v_acc``) and above
    the front and rear magnets (``body_accel_at_magnet`` of magnet 1 and K, eq 15), over the
    whole record; None for a run that stopped early (a shorter record is not comparable:
    the weighted rms and Wz depend on its length) or a non-finite record."""
    series = {"": ser["u_v_acc"], "_front": ser["body_accel_at_magnet"][:, 0],
              "_rear": ser["body_accel_at_magnet"][:, -1]}
    out = {}
    for where, acc in series.items():
        ok = completed and acc.size > 0 and bool(np.all(np.isfinite(acc)))
        rc = ride_comfort(acc, dt) if ok else {}
        out[f"iso2631_awz_rms{where}_m_s2"] = rc.get("iso2631_awz_rms_m_s2")
        out[f"sperling_wz{where}"] = rc.get("sperling_wz")
    return out


def _actuator(voltage: np.ndarray, current: np.ndarray, limit_V: float) -> dict:
    """Peaks of the coil voltage, current and electrical power ``|V i|`` over magnets and the
    whole record, and the fraction of the steps (samples after t = 0) at which any magnet's
    ``|V| >= limit_V (1 - SATURATION_RTOL)`` (0 for an infinite limit; NaN with no step).
    ``voltage``, ``current``: (time, magnet) in V and A."""
    V, i = np.abs(np.asarray(voltage, float)), np.abs(np.asarray(current, float))
    steps = V[1:]
    if steps.shape[0] == 0:
        frac = float("nan")
    elif not math.isfinite(limit_V):
        frac = 0.0
    else:
        frac = float(np.mean(np.any(steps >= limit_V * (1 - SATURATION_RTOL), axis=1)))
    return {"voltage_peak_V": float(np.max(V)), "current_peak_A": float(np.max(i)),
            "power_peak_W": float(np.max(V * i)), "saturated_fraction": frac}
