"""One closed-loop run of the one model over the guideway: :func:`simulate` and its result.

Spans are independent simple beams: only the spans under the magnets (a window of
``layout.n_window`` spans that moves with the vehicle) are integrated with the vehicle by the
Newmark step (:mod:`~maglev_ctrl.solvers.newmark_run`: the window stepped in chunks); a span
the vehicle has left vibrates freely, evaluated in closed form
(:func:`~maglev_ctrl.solvers.route.free_vibration`), and a span it has not reached is at
rest. ``integrator="idas"`` runs the reference instead (:mod:`~maglev_ctrl.solvers.reference`).

Besides the extremes, :class:`RunSummary` reports the departure girder's maximum including
its free vibration after the run (closed form, evaluated until no later value can exceed
it), each mode's share of it, the ride comfort of the car body (ISO 2631-1, Sperling) and
the actuator peaks (:mod:`~maglev_ctrl.solvers.run_report`; docs/model.md, "What a run
reports"); a figure the run did not reach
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
from ..physics.model import Model, VEHICLE_DOFS
from .budget import check_run
from .failure import stopped_label
from .newmark_run import CHUNK_STEPS, run_newmark
from .reference import run_idas
from .resolution import step_advice
from .route import Route
from .run_report import actuator, comfort, departure, midspan

__all__ = ["simulate", "RunResult", "RunSummary"]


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
            traj = run_newmark(model, route, p, eq, progress=advance, record=record)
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
    fields = {**departure(model, traj, ser["a_mid_last"], float(p.dt_s), error is None),
              **comfort(ser, float(p.dt_s), error is None),
              **actuator(ser["voltage"], ser["current"], model.params.magnet.voltage_limit_V)}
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
            "a_mid_last": midspan(traj["girder"][2][-1])}


def _dataset(model: Model, p, traj: dict, ser: dict, integrator: str) -> xr.Dataset:
    """The named time series of a run (``timeseries.nc``), units in the attributes."""
    K, N = model.layout.n_magnets, model.params.guideway.n_spans
    out = traj["out"]
    G, V, i = out[:K], out[2 * K:3 * K], out[3 * K:]
    h, a_body = ser["gap"].T, ser["body_accel_at_magnet"].T
    av = traj["av"]
    gq, ga = traj["girder"][0], traj["girder"][2]
    w_mid = np.stack([midspan(g) for g in gq])
    a_mid = np.stack([midspan(g) for g in ga])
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
