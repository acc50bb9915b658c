"""One closed-loop run of the one model over the guideway: :func:`simulate` and its result.

Spans are independent simple beams: only the spans under the magnets (a window of
``layout.n_window`` spans that moves with the vehicle) are integrated with the vehicle by the
Newmark step (:mod:`~maglev_ctrl.solvers.newmark`); a span the vehicle has left vibrates
freely, evaluated in closed form (:func:`~maglev_ctrl.solvers.route.free_vibration`), and a
span it has not reached is at rest. ``integrator="idas"`` runs the reference instead
(:mod:`~maglev_ctrl.solvers.reference`).
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..errors import MaglevError
from ..physics.model import Model, VEHICLE_DOFS
from .failure import first_failure
from .newmark import newmark_for
from .reference import run_idas
from .route import Route, free_vibration

__all__ = ["simulate", "RunResult", "RunSummary"]


@dataclass
class RunSummary:
    """The numbers of one run (``summary.json``)."""

    speed_kmh: float                    #: vehicle speed, km/h
    aero: bool                          #: aerodynamic loads applied
    integrator: str                     #: "newmark" or "idas"
    dt: float                           #: time step / output interval, s
    steps: int                          #: steps computed
    a_v_max: float                      #: max car-body |acceleration| over the magnets (eq 15), m/s^2
    a_mid_max_departure: float          #: max |midspan acceleration| of the last span, m/s^2
    gap_min: float                      #: smallest gap of any magnet, m
    gap_max: float                      #: largest gap of any magnet, m
    newton_iterations_max: int | None   #: most Newton iterations in a step (Newmark only)
    unbalanced_max: float | None        #: largest RMS scaled residual after Newton (Newmark)
    status: str                         #: "ok" or the error's class name
    message: str                        #: the error's message ("" when ok)
    wall_time_s: float = math.nan       #: wall time of the run, s

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class RunResult:
    """A run's named time series (``dataset``), its ``summary`` and, if it stopped early, the
    ``error`` (ContactError / ConvergenceError); the dataset then holds what was computed."""

    dataset: xr.Dataset
    summary: RunSummary
    error: MaglevError | None = None

    def raise_if_failed(self) -> "RunResult":
        if self.error is not None:
            raise self.error
        return self



def simulate(model: Model, speed_kmh: float | None = None, aero: bool | None = None,
             dt: float | None = None, integrator: str = "newmark", gains: dict | None = None,
             reference_tol: float = 1e-9) -> RunResult:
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
    """
    P = model.params
    speed_kmh = P.simulation.speed_kmh if speed_kmh is None else speed_kmh
    p = model.run_inputs(speed_kmh, aero, dt, gains)
    route = Route(model, p.speed_m_s, p.dt_s)
    t_wall = _time.perf_counter()
    eq = model.equilibrium(p)
    if integrator == "newmark":
        traj = _run_newmark(model, route, p, eq)
    elif integrator == "idas":
        traj = run_idas(model, route, p, eq, reference_tol)
    else:
        raise MaglevError(f"integrator = {integrator!r}: choose 'newmark' or 'idas'",
                          argument="integrator")
    ds, summary, error = _assemble(model, route, p, traj, integrator)
    summary.wall_time_s = _time.perf_counter() - t_wall
    ds.attrs["wall_time_s"] = summary.wall_time_s
    return RunResult(ds, summary, error)


def _run_newmark(model: Model, route: Route, p, eq) -> dict:
    nw = newmark_for(model)
    lay = model.layout
    n2, n1, K, ng, nm = nw.n2, nw.n1, lay.n_magnets, lay.n_girder, lay.n_modes
    n_steps = route.n_steps
    t = np.arange(1, n_steps + 1) * route.dt
    rear = route.rear_span(t)
    # X0 = [q, v, a, y, y'] at rest in the trimmed equilibrium
    X = np.zeros(nw.nX)
    X[:4] = eq.qv
    X[3 * n2:3 * n2 + n1] = eq.y
    s0 = int(route.rear_span(np.array([0.0]))[0])
    released = []           # (span index, time, q, v) of spans the vehicle has left
    segments = []           # (first step, first window span, X history, diag, out)
    window0 = s0
    n = 0
    failure = None
    while n < n_steps:
        s = int(rear[n])
        if s != window0:  # the rear magnet moved onto the next span: shift the window
            for shift in range(s - window0):
                j = window0 + shift
                qg, vg = X[4:4 + nm].copy(), X[n2 + 4:n2 + 4 + nm].copy()
                released.append((j, n * route.dt, qg, vg))
                for base in (0, n2, 2 * n2):
                    blk = X[base + 4:base + 4 + ng].copy()
                    X[base + 4:base + 4 + ng] = np.concatenate([blk[nm:], np.zeros(nm)])
            window0 = s
        m_end = n + int(np.argmax(rear[n:] != s)) if np.any(rear[n:] != s) else n_steps
        tt = t[n:m_end]
        fr = route.forcing(tt, np.full(len(tt), s), lay.n_window)
        f = np.concatenate([fr["Phi"].transpose(0, 2, 1).reshape(len(tt), -1),
                            fr["dPhi"].transpose(0, 2, 1).reshape(len(tt), -1),
                            fr["r"], fr["rdot"]], axis=1).T
        Xs, diag, out = nw.run_steps(X, f, p.vector())
        idx, err = first_failure(model, out[K:2 * K], diag, tt)
        if err is not None:
            Xs, diag, out = Xs[:, :idx], diag[:, :idx], out[:, :idx]
            failure = err
        segments.append((n, s, Xs, diag, out))
        if failure is not None or Xs.shape[1] == 0:
            n += Xs.shape[1]
            break
        X = Xs[:, -1].copy()
        n = m_end
    n_done = n
    # ---- assemble global histories (index 0: t = 0) ------------------------------------------
    N = model.params.guideway.n_spans
    T = n_done + 1
    time = np.arange(T) * route.dt
    Xall = np.zeros((nw.nX, T))
    Xall[:4, 0] = eq.qv
    Xall[3 * n2:3 * n2 + n1, 0] = eq.y
    diag_all = np.zeros((2, T))
    out_all = np.zeros((4 * K, T))
    out_all[:, 0] = np.concatenate([eq.G, eq.h, eq.V, eq.i])
    qg_all = np.zeros((3, N, nm, T))           # q, v, a of every span's modes
    for (n0, s, Xs, diag, out) in segments:
        sl = slice(n0 + 1, n0 + 1 + Xs.shape[1])
        Xall[:, sl], diag_all[:, sl], out_all[:, sl] = Xs, diag, out
        for iw in range(lay.n_window):
            j = s + iw
            if 0 <= j < N:
                for c, base in enumerate((0, n2, 2 * n2)):
                    qg_all[c, j, :, sl] = Xs[base + 4 + iw * nm:base + 4 + (iw + 1) * nm]
    mgd = model.params.guideway
    for (j, t_rel, qg, vg) in released:
        if not (0 <= j < N) or mgd.model != "modal":
            continue
        k_rel = int(round(t_rel / route.dt))
        tau = (time[k_rel:] - t_rel)[:, None]
        qf, vf, af = free_vibration(qg, vg, tau, model.modal_mass, model.modal_damping,
                                    model.modal_stiffness)
        qg_all[0, j, :, k_rel:], qg_all[1, j, :, k_rel:], qg_all[2, j, :, k_rel:] = qf.T, vf.T, af.T
    return dict(time=time, qv=Xall[:4], vv=Xall[n2:n2 + 4], av=Xall[2 * n2:2 * n2 + 4],
                y=Xall[3 * n2:3 * n2 + n1], girder=qg_all, out=out_all, diag=diag_all,
                error=failure)



def _assemble(model: Model, route: Route, p, traj: dict, integrator: str):
    P = model.params
    K, N = model.layout.n_magnets, P.guideway.n_spans
    nm = model.layout.n_modes
    out = traj["out"]
    G, h, V, i = out[:K], out[K:2 * K], out[2 * K:3 * K], out[3 * K:]
    av = traj["av"]
    a_body = av[2][None, :] + model.offsets[:, None] * av[3][None, :]    # eq 15
    mid = np.sin(np.arange(1, nm + 1) * math.pi / 2)                      # mode shapes at L/2
    gq, ga = traj["girder"][0], traj["girder"][2]
    w_mid = np.einsum("jnt,n->jt", gq, mid)
    a_mid = np.einsum("jnt,n->jt", ga, mid)
    time = traj["time"]
    mag = np.arange(1, K + 1)
    spans = np.arange(1, N + 1)
    dims_m, dims_s = ("time", "magnet"), ("time", "span")
    data = {
        "gap": (dims_m, h.T, dict(units="m", long_name="levitation gap h_k")),
        "flux": (dims_m, traj["y"][:K].T, dict(units="A/m", long_name="flux variable gamma_k = i_k/h_k")),
        "voltage": (dims_m, V.T, dict(units="V", long_name="coil voltage V_k (after the loop delay)")),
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
        magnet=("magnet", mag, dict(long_name="magnet number, front first")),
        span=("span", spans, dict(long_name="span number")),
        magnet_offset=("magnet", model.offsets, dict(units="m", long_name="d_k, ahead of the frame midpoint"))))
    error = traj["error"]
    speed_kmh = float(p.speed_kmh)
    ds.attrs.update(speed_kmh=speed_kmh, aero=int(p.aero_on), integrator=integrator, dt_s=float(p.dt_s),
                    kp=float(p.kp), ki=float(p.ki), gap_gain=float(p.gap_gain),
                    gap_rate_gain=float(p.gap_rate_gain),
                    status="ok" if error is None else type(error).__name__,
                    message="" if error is None else str(error))
    summary = RunSummary(
        speed_kmh=speed_kmh, aero=p.aero, integrator=integrator, dt=float(p.dt_s),
        steps=int(len(time) - 1),
        a_v_max=float(np.max(np.abs(a_body))) if a_body.size else float("nan"),
        a_mid_max_departure=float(np.max(np.abs(a_mid[N - 1]))) if a_mid.size else float("nan"),
        gap_min=float(np.min(h)), gap_max=float(np.max(h)),
        newton_iterations_max=int(np.max(traj["diag"][0])) if integrator == "newmark" else None,
        unbalanced_max=float(np.max(traj["diag"][1])) if integrator == "newmark" else None,
        status="ok" if error is None else type(error).__name__,
        message="" if error is None else str(error),
    )
    return ds, summary, error
