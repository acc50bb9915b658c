"""Stability-margin studies: how the levitation loop's margins and critical speeds move with
speed, steady aerodynamic load and controller gains.

Everything here comes from the model's own functions: :func:`~maglev_ctrl.linearise.linearize`
about the trimmed equilibrium at each speed (which carries the steady aerodynamic lift and
moment of that speed and the aerodynamic stiffness dC/dalpha, both growing with v^2),
:func:`~maglev_ctrl.tune.margins` and the closed-loop eigenvalues of the tuned loop, the trim
(:meth:`~maglev_ctrl.model.Model.trim`, through ``linearize``) and nonlinear runs
(:func:`~maglev_ctrl.integrate.simulate`). Nothing restates the physics.

Failure modes, named as in Wu, Zeng, Gao, Lai, "Dynamic stability of an electromagnetic
suspension maglev vehicle under steady aerodynamic load", Appl. Math. Modelling (2021):

* **dynamic instability** (their mode i): a complex pair of closed-loop eigenvalues crosses
  the imaginary axis (oscillatory, flutter-type; ``kind = "flutter"``);
* **static instability** (their mode ii): a real eigenvalue crosses zero (divergence,
  ``kind = "divergence"``);
* **lock-up** (their mode iii): the steady aerodynamic share of a magnet reaches the weight
  it carries, i.e. its trimmed force falls to zero (``kind = "force-zero"``: attractive
  magnets cannot push), or, with this model's proportional gap feedback, the trimmed gap
  closes to ``magnet.contact_gap_m`` first (``kind = "steady-contact"``), or the trim stops
  existing at all (``kind = "no-trim"``).

Wu et al. associate mode i with an upward load or pitching moment and mode ii with a
downward load; here the classification is by the crossing eigenvalue (real or complex) and
the steady load at the crossing is reported next to it, so the association can be checked.

Public API: :func:`margins_vs_speed` (xarray Dataset over ``speed_kmh``),
:func:`critical_speeds` (eigenvalue crossings located by bisection on speed, lock-up from the
trim, each verified by nonlinear runs just below and above), :func:`critical_speed_map`
(first critical speed over aero scale x a gain factor), :func:`run_study` and
:func:`write_study` (``margins.nc``, ``critical_speeds.json``, figures,
``stability_report.md``) and :func:`register` (the ``maglev-ctrl margins`` command).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from ..physics import parameters as prm
from ..errors import EquilibriumError, MaglevError, ParameterError
from ..design.linearise import LinearPlant, linearize
from ..physics.model import Model
from ..design.crossings import UNSTABLE_TOL
from ..design.loop import Loop, close_loop, closed_loop_eigenvalues
from ..design.margins import margins

__all__ = ["FAILURE_MODES", "CriticalSpeed", "StabilityStudy", "margins_vs_speed",
           "critical_speeds", "verify_critical_speed", "critical_speed_map", "run_study",
           "write_study", "margin_study", "loop_gains"]

#: failure modes as Wu et al. (2021) name them, by the ``kind`` that produces them
FAILURE_MODES = {
    "flutter": "dynamic instability",
    "divergence": "static instability",
    "force-zero": "lock-up",
    "steady-contact": "lock-up",
    "no-trim": "lock-up",
}
WU_MODE = {"dynamic instability": "i", "static instability": "ii", "lock-up": "iii"}

#: the margin variables of ``margins.nc`` (names as in :class:`~maglev_ctrl.tune.Margins`)
MARGIN_VARS = ("gm_lower", "gm_upper", "pm_deg", "delay_margin_s", "ms", "max_real_eig")
_MARGIN_ATTRS = {
    "gm_lower": dict(units="1", long_name="lower gain margin: smallest factor on the whole "
                     "controller that keeps the loop stable"),
    "gm_upper": dict(units="1", long_name="upper gain margin: largest factor on the whole "
                     "controller that keeps the loop stable"),
    "pm_deg": dict(units="deg", long_name="phase margin, common to all channels "
                   "(characteristic loci of L = -C P)"),
    "delay_margin_s": dict(units="s", long_name="delay margin: extra common loop delay to "
                           "instability"),
    "ms": dict(units="1", long_name="peak sensitivity max_w sigma_max((I + L)^-1)"),
    "max_real_eig": dict(units="1/s", long_name="largest real part of the closed-loop "
                         "eigenvalues (all modes, incl. uncoupled girder modes)"),
}
_OMEGA_REAL = 1e-6          # rad/s: a crossing eigenvalue with |Im| below this is real
_UNCOUPLED = 1e-8           # eigenvector share outside the girder states of an uncoupled mode
_DOF_LABELS = {"u_b": "levitation-frame heave", "theta_b": "levitation-frame pitch",
               "u_v": "car-body heave", "theta_v": "car-body pitch"}


# ---- speeds and the linearisation -------------------------------------------------------------

def _ascii(text: str) -> str:
    return str(text).encode("ascii", "replace").decode("ascii")


def loop_gains(params: prm.Parameters, gains: dict | None = None) -> dict:
    """The PI(D) gains of the loop studied: ``params.controller`` with ``gains`` overriding
    (keys kp, ki, kd; gap_gain, gap_rate_gain change the gap-feedback part of the plant)."""
    c = params.controller
    out = dict(kp=c.kp, ki=c.ki, kd=c.kd, gap_gain=c.gap_gain, gap_rate_gain=c.gap_rate_gain)
    for k, v in (gains or {}).items():
        if k not in out:
            raise ParameterError(f"gains: unknown gain {k!r}: allowed {', '.join(out)}")
        out[k] = float(v)
    return out


def _with_gains(params: prm.Parameters, gains: dict | None) -> prm.Parameters:
    """The parameters with the studied gains in ``controller`` (a derivative gain adds the
    derivative-filter states to the nonlinear model, as in the Tune workflow)."""
    if not gains:
        return params
    g = loop_gains(params, gains)
    return params.replace(**{f"controller.{k}": v for k, v in g.items()})


@dataclass
class _Point:
    """One operating point: the plant (None when no trim exists) and why not."""

    speed_kmh: float
    plant: LinearPlant | None
    status: str = "ok"          # ok | no_trim | other_branch
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.plant is not None and self.status == "ok"


class _Scan:
    """Linearisations of one model over speed, cached; the operating branch is the one
    connected to the lowest speed asked for: a trim found above a speed where none exists
    is another equilibrium branch (the trim's Newton starts from the standstill guess and can
    land on it, e.g. a nose-down state under a downward load) and is flagged, not used."""

    def __init__(self, params: prm.Parameters, aero: bool, at: str):
        self.params, self.aero, self.at = params, aero, at
        self.model = Model(params)
        self._cache: dict[float, _Point] = {}
        self.branch_end: float = math.inf   # lowest speed known to have no trim

    def _compute(self, v: float) -> _Point:
        try:
            pl = linearize(self.model, float(v), self.at, self.aero)
        except EquilibriumError as exc:
            return _Point(v, None, "no_trim", _ascii(exc))
        except MaglevError as exc:
            if "out of range" in str(exc) or "choose one of" in str(exc):
                raise
            return _Point(v, None, "no_trim", _ascii(exc))
        pl.speed_kmh = float(v)
        return _Point(v, pl)

    def point(self, v: float) -> _Point:
        v = float(round(v, 9))
        pt = self._cache.get(v)
        if pt is None:
            pt = self._cache[v] = self._compute(v)
            if not pt.ok and pt.status == "no_trim":
                self.branch_end = min(self.branch_end, v)
        if pt.plant is not None and v > self.branch_end:
            return _Point(v, None, "other_branch",
                          f"a trim exists at {v:g} km/h but no trim exists at "
                          f"{self.branch_end:g} km/h below it: it is another equilibrium "
                          "branch, not reachable by accelerating from the operating point")
        return pt

    def walk(self, speeds) -> list[_Point]:
        """Points in increasing speed (so that the branch end is known before it matters)."""
        return [self.point(v) for v in sorted(speeds)]


def _eig(pl: LinearPlant, g: dict, tf: float, factor: float = 1.0) -> np.ndarray:
    return closed_loop_eigenvalues(pl, Loop(), factor * g["kp"], factor * g["ki"],
                                   factor * g["kd"], tf)


def _n_unstable(ev: np.ndarray) -> int:
    return int(np.sum(ev.real > UNSTABLE_TOL))


def _closed_loop(pl: LinearPlant, g: dict, tf: float):
    """Closed-loop state matrix and its state names ([plant, controller])."""
    ctrl = Loop().controller(pl.K, g["kp"], g["ki"], g["kd"], tf)
    A = close_loop(pl, ctrl)
    names = list(pl.state_names) + [f"controller_{j + 1}" for j in range(A.shape[0] - pl.A.shape[0])]
    return A, names


def _mode_info(pl: LinearPlant, g: dict, tf: float):
    """Eigenvalues, eigenvectors and, per mode, whether it is an uncoupled girder mode."""
    A, names = _closed_loop(pl, g, tf)
    ev, vec = np.linalg.eig(A)
    girder = np.array([n.startswith(("q_w", "dq_w")) for n in names])
    outside = np.linalg.norm(vec[~girder], axis=0) / np.linalg.norm(vec, axis=0)
    return ev, vec, outside < _UNCOUPLED, names


def _dominant_dof(pl: LinearPlant, vec: np.ndarray, names: list[str]) -> tuple[str, str]:
    """(state name, description) of the mechanical DOF that dominates a mode shape: vehicle
    heave in m, pitch times l/2 (m at the car ends), girder modal coordinates in m; a mode
    whose relative flux change is ten times its relative gap change is a flux-loop mode."""
    P = pl.trim
    n2 = len(P.q)
    mech = np.abs(vec[:n2]).astype(float)
    scale = np.ones(n2)
    for j, n in enumerate(names[:n2]):
        if n.startswith("theta"):
            scale[j] = pl.half_length_m
    mech = mech * scale
    j = int(np.argmax(mech))
    flux = [i for i, n in enumerate(names) if n.startswith("gamma_")]
    h0 = pl.h0
    gamma0 = float(np.mean(P.y[:pl.K]))
    rel_flux = float(np.max(np.abs(vec[flux]))) / max(gamma0, 1e-12) if flux else 0.0
    rel_gap = float(mech.max()) / h0
    if rel_flux > 10 * rel_gap:
        return "gamma", "magnet flux loop (flux-dominated)"
    name = names[j]
    if name in _DOF_LABELS:
        return name, _DOF_LABELS[name]
    return name, f"girder mode {name}"


def _steady_loads(model: Model, pl: LinearPlant) -> dict:
    """Steady aerodynamic lift (N, up) and moment (N m, nose up) at a trim: the model's own
    vehicle forces with aero on minus those with aero off, at the same state."""
    p = model.run_inputs(float(pl.speed_kmh), aero_on=True)
    K = model.layout.n_magnets
    z = np.zeros(K)
    tr = pl.trim
    args = (tr.qv, np.zeros(4), tr.y, z, z, z, z, z)
    on = np.asarray(model.core(*args, p.vector())[0]).ravel()
    off = np.asarray(model.core(*args, p.replace(aero_on=0.0).vector())[0]).ravel()
    d = (on - off) if pl.aero else np.zeros(4)
    return dict(lift_N=float(d[0] + d[2]), moment_Nm=float(d[1] + d[3]))




# ---- 1. margins over speed --------------------------------------------------------------------

def _track(eigs: list[np.ndarray | None]) -> np.ndarray:
    """Eigenvalues per speed re-ordered so that each column follows one mode: at the first
    speed sorted by real part (largest first), then |imag|; afterwards each eigenvalue is
    assigned to the nearest one of the last valid speed (minimum total relative distance)."""
    from scipy.optimize import linear_sum_assignment

    n = next((len(e) for e in eigs if e is not None), 0)
    out = np.full((len(eigs), n), np.nan + 1j * np.nan)
    prev = None
    for i, e in enumerate(eigs):
        if e is None:
            continue
        if prev is None:
            order = np.lexsort((-e.imag, -np.abs(e.imag), -np.round(e.real, 9)))
            cur = e[order]
        else:
            cost = np.abs(prev[:, None] - e[None, :]) / np.maximum(1.0, np.abs(prev))[:, None]
            _, cols = linear_sum_assignment(cost)
            cur = e[cols]
        out[i] = cur
        prev = cur
    return out


def margins_vs_speed(params: prm.Parameters, speeds_kmh, gains: dict | None = None,
                     aero: bool = True, at: str = "approach", progress: bool | None = None,
                     scan_step_kmh: float = 5.0) -> xr.Dataset:
    """Margins and closed-loop eigenvalues of the tuned loop at each speed.

    At each speed: ``linearize(model, speed, at, aero)`` about that speed's trimmed
    equilibrium, the loop closed with ``gains`` (default ``params.controller`` kp, ki, kd;
    ``gains`` overrides any of them), :func:`~maglev_ctrl.tune.margins` (gm_lower, gm_upper,
    pm_deg, delay_margin_s, ms, max_real_eig) and the closed-loop eigenvalues (``eig_real``,
    ``eig_imag`` on a ``mode`` dim, each column following one mode over speed, see
    :func:`_track`). Speeds without a trim are NaN with ``status`` and ``reason``.

    The operating branch is the trim connected to the lowest speed: the trim is also
    computed between the speeds asked for (steps of at most ``scan_step_kmh``), and a trim
    above a speed without one is flagged ``other_branch`` (see :class:`_Scan`).

    ``progress``: tqdm bar over speeds (None: shown on a terminal only).
    """
    from tqdm import tqdm

    params = _with_gains(params, gains)
    g = loop_gains(params)
    tf = params.controller.derivative_filter_s
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    if speeds.size == 0:
        raise ParameterError("speeds: at least one speed is needed")
    scan = _Scan(params, aero, at)
    model = scan.model
    if len(speeds) > 1:    # trims between the speeds asked for: where the operating branch ends
        scan.walk(_scan_grid(speeds, scan_step_kmh))
    n = len(speeds)
    data = {k: np.full(n, np.nan) for k in MARGIN_VARS}
    extra = {k: np.full(n, np.nan) for k in (
        "max_real_eig_vehicle", "gap_min_m", "gap_max_m", "force_min_N", "force_max_N",
        "current_min_A", "lift_N", "moment_Nm", "lift_to_weight", "pitch_body_deg",
        "heave_frame_m")}
    n_unst = np.full(n, -1, dtype=np.int32)
    status, reason = [], []
    eigs = []
    bar = tqdm(speeds, desc="margins", unit="speed", leave=False,
               disable=None if progress is None else not progress)
    for i, v in enumerate(bar):
        bar.set_postfix_str(f"{v:g} km/h")
        pt = scan.point(v)
        status.append(pt.status)
        reason.append(pt.reason)
        if not pt.ok:
            eigs.append(None)
            continue
        pl = pt.plant
        m = margins(pl, Loop(), g["kp"], g["ki"], g["kd"], tf)
        for k in MARGIN_VARS:
            data[k][i] = getattr(m, k)
        ev, _, uncoupled, _ = _mode_info(pl, g, tf)
        eigs.append(ev)
        n_unst[i] = _n_unstable(ev)
        extra["max_real_eig_vehicle"][i] = float(ev[~uncoupled].real.max())
        tr = pl.trim
        loads = _steady_loads(model, pl)
        extra["gap_min_m"][i], extra["gap_max_m"][i] = float(tr.h.min()), float(tr.h.max())
        extra["force_min_N"][i], extra["force_max_N"][i] = float(tr.G.min()), float(tr.G.max())
        extra["current_min_A"][i] = float(tr.i.min())
        extra["lift_N"][i], extra["moment_Nm"][i] = loads["lift_N"], loads["moment_Nm"]
        extra["lift_to_weight"][i] = loads["lift_N"] / model.weight_N
        extra["pitch_body_deg"][i] = math.degrees(float(tr.qv[3]))
        extra["heave_frame_m"][i] = float(tr.qv[0])
    bar.close()
    tracked = _track(eigs)
    ds = xr.Dataset(
        {k: (("speed_kmh",), data[k], _MARGIN_ATTRS[k]) for k in MARGIN_VARS},
        coords=dict(speed_kmh=("speed_kmh", speeds, dict(units="km/h", long_name="vehicle speed")),
                    mode=("mode", np.arange(tracked.shape[1]),
                          dict(long_name="closed-loop mode, followed over speed by continuity "
                               "(ordered at the lowest trimmed speed by real part, largest first)"))))
    ds["eig_real"] = (("speed_kmh", "mode"), tracked.real,
                      dict(units="1/s", long_name="real part of the closed-loop eigenvalue"))
    ds["eig_imag"] = (("speed_kmh", "mode"), tracked.imag,
                      dict(units="rad/s", long_name="imaginary part of the closed-loop eigenvalue"))
    ds["n_unstable"] = (("speed_kmh",), n_unst,
                        dict(units="1", long_name=f"closed-loop eigenvalues with Re > {UNSTABLE_TOL:g} "
                             "1/s (-1: no trim)"))
    meta = {
        "max_real_eig_vehicle": ("1/s", "largest real part over the modes coupled to the vehicle "
                                 "and loop (excludes uncoupled girder modes, whose decay c/2m "
                                 "sets max_real_eig on the approach)"),
        "gap_min_m": ("m", "smallest trimmed gap"), "gap_max_m": ("m", "largest trimmed gap"),
        "force_min_N": ("N", "smallest trimmed magnet force"),
        "force_max_N": ("N", "largest trimmed magnet force"),
        "current_min_A": ("A", "smallest trimmed coil current (signed: < 0 is a reversed current)"),
        "lift_N": ("N", "steady aerodynamic lift at the trim, upward positive"),
        "moment_Nm": ("N m", "steady aerodynamic pitching moment at the trim, nose-up positive"),
        "lift_to_weight": ("1", "steady lift / vehicle weight"),
        "pitch_body_deg": ("deg", "trimmed car-body pitch (angle of attack), nose up"),
        "heave_frame_m": ("m", "trimmed levitation-frame heave, up"),
    }
    for k, (u, ln) in meta.items():
        ds[k] = (("speed_kmh",), extra[k], dict(units=u, long_name=ln))
    ds["status"] = (("speed_kmh",), np.array(status, dtype=object),
                    dict(long_name="ok | no_trim (no trimmed equilibrium: EquilibriumError) | "
                         "other_branch (a trim above a speed without one)"))
    ds["reason"] = (("speed_kmh",), np.array(reason, dtype=object),
                    dict(long_name="why a speed has no margins"))
    ds.attrs.update(_attrs(params, g, aero, at, model))
    return ds


def _attrs(params: prm.Parameters, g: dict, aero: bool, at: str, model: Model) -> dict:
    c = params.controller
    return dict(
        title="stability margins of the EMS levitation loop vs speed",
        loop=Loop().name, kp=g["kp"], ki=g["ki"], kd=g["kd"], gap_gain=g["gap_gain"],
        gap_rate_gain=g["gap_rate_gain"], derivative_filter_s=c.derivative_filter_s,
        loop_delay_s=c.loop_delay_s, pade_order=c.pade_order,
        gain_units="Kp V m/A, Ki V m/(A s), Kd V m s/A, g_h A/m per m, g_d A s/m per m",
        operating_point=at, aero=int(bool(aero)), aero_scale=params.aero.scale,
        aero_table=_ascii(model.table.source), weight_N=float(model.weight_N),
        nominal_gap_m=params.magnet.nominal_gap_m, contact_gap_m=params.magnet.contact_gap_m,
        eigenvalue_order="each mode column is followed over speed by nearest-eigenvalue "
                         "assignment; ordered at the lowest trimmed speed by real part",
    )


# ---- 2. critical speeds -----------------------------------------------------------------------

@dataclass
class CriticalSpeed:
    """A speed where stability is lost (or regained) or the suspension locks up."""

    speed_kmh: float
    bracket_kmh: tuple[float, float]
    kind: str                  # flutter | divergence | force-zero | steady-contact | no-trim
    mode: str                  # the mode or magnet concerned
    direction: str             # destabilising | stabilising (as speed grows) | "-"
    eigenvalue: complex | None = None
    n_before: int | None = None
    n_after: int | None = None
    dof: str = ""
    steady: dict = field(default_factory=dict)
    note: str = ""
    verification: dict | None = None

    @property
    def failure_mode(self) -> str:
        fm = FAILURE_MODES[self.kind]
        if self.direction == "stabilising":
            return f"{fm} ends (stability regained as speed grows)"
        return fm

    @property
    def omega_rad_s(self) -> float | None:
        return None if self.eigenvalue is None else abs(self.eigenvalue.imag)

    @property
    def destabilising(self) -> bool:
        return self.direction != "stabilising"

    def to_json(self) -> dict:
        fm = FAILURE_MODES[self.kind]
        return dict(
            speed_kmh=self.speed_kmh, bracket_kmh=list(self.bracket_kmh), mode=self.mode,
            kind=self.kind, failure_mode=self.failure_mode, wu_et_al_mode=WU_MODE[fm],
            direction=self.direction,
            eigenvalue=None if self.eigenvalue is None else [self.eigenvalue.real, self.eigenvalue.imag],
            omega_rad_s=self.omega_rad_s,
            frequency_hz=None if self.eigenvalue is None else self.omega_rad_s / (2 * math.pi),
            unstable_before=self.n_before, unstable_after=self.n_after, dominant_dof=self.dof,
            steady_state=self.steady, note=self.note, verification=self.verification,
            units=dict(speed_kmh="km/h", eigenvalue="1/s, rad/s", omega_rad_s="rad/s",
                       lift_N="N", moment_Nm="N m", gap_min_m="m", force_min_N="N"))


def _scan_grid(speeds: np.ndarray, step: float) -> np.ndarray:
    """The speeds asked for, with points added so that no interval exceeds ``step``."""
    pts = [speeds[0]]
    for a, b in zip(speeds[:-1], speeds[1:]):
        n = max(1, int(math.ceil((b - a) / step - 1e-9)))
        pts.extend(a + (b - a) * np.arange(1, n + 1) / n)
    return np.round(np.array(pts), 6)


def _bisect(f, a: float, b: float, tol: float):
    """Shrink [a, b] where the label f changes (f(a) != f(b)) to width <= tol."""
    fa = f(a)
    while b - a > tol:
        m = 0.5 * (a + b)
        if f(m) == fa:
            a = m
        else:
            b = m
    return a, b


def _steady_summary(scan: _Scan, pl: LinearPlant) -> dict:
    tr = pl.trim
    loads = _steady_loads(scan.model, pl)
    return dict(lift_N=loads["lift_N"], moment_Nm=loads["moment_Nm"],
                lift_to_weight=loads["lift_N"] / scan.model.weight_N,
                load=("upward" if loads["lift_N"] > 0 else "downward" if loads["lift_N"] < 0
                      else "no") + " lift, " + ("nose-up" if loads["moment_Nm"] > 0 else
                                                "nose-down" if loads["moment_Nm"] < 0 else "no")
                + " moment",
                gap_min_m=float(tr.h.min()), force_min_N=float(tr.G.min()),
                current_min_A=float(tr.i.min()),
                pitch_body_deg=math.degrees(float(tr.qv[3])))


def _eigen_crossings(scan: _Scan, pts: list[_Point], g: dict, tf: float, tol: float,
                     factor: float = 1.0, first_only: bool = False) -> list[CriticalSpeed]:
    """Every crossing of the imaginary axis between consecutive trimmed speeds, located by
    bisection on speed using the number of unstable closed-loop eigenvalues."""
    out = []
    counts = {}

    def count(v):
        pt = scan.point(v)
        if not pt.ok:
            return ("no trim",)
        key = round(v, 9)
        if key not in counts:
            counts[key] = _n_unstable(_eig(pt.plant, g, tf, factor))
        return counts[key]

    ok = [p for p in pts if p.ok]
    for pa, pb in zip(ok[:-1], ok[1:]):
        if count(pa.speed_kmh) == count(pb.speed_kmh):
            continue
        a, b = _bisect(count, pa.speed_kmh, pb.speed_kmh, tol)
        ca, cb = count(a), count(b)
        if not (isinstance(ca, int) and isinstance(cb, int)):
            continue                      # the trim ceases inside: reported as lock-up
        v = 0.5 * (a + b)
        pm = scan.point(v)
        pl = pm.plant if pm.ok else scan.point(b).plant
        gg = {k: factor * g[k] for k in ("kp", "ki", "kd")}
        ev, vec, _, names = _mode_info(pl, gg, tf)
        # the crossing eigenvalue: the (m+1)-th largest real part, m = unstable count on the
        # stable side (as in tune.gain_sweep); of a complex pair, the one with Im > 0
        order = np.argsort(-ev.real, kind="stable")
        m = min(ca, cb)
        j = int(order[m])
        if ev[j].imag < 0 and m + 1 < len(order) and abs(ev[order[m + 1]] - np.conj(ev[j])) < 1e-6 * (1 + abs(ev[j])):
            j = int(order[m + 1])
        lam = complex(ev[j])
        real = abs(lam.imag) <= _OMEGA_REAL
        kind = "divergence" if real else "flutter"
        dof, desc = _dominant_dof(pl, vec[:, j], names)
        mode = desc + ("" if real else f", {abs(lam.imag) / (2 * math.pi):.3g} Hz")
        cs = CriticalSpeed(round(v, 3), (round(a, 4), round(b, 4)), kind, mode,
                           "destabilising" if cb > ca else "stabilising", lam, ca, cb, dof,
                           _steady_summary(scan, pl))
        out.append(cs)
        if first_only and cs.destabilising:
            break
    return out


def _no_trim_diagnosis(scan: _Scan, pl: LinearPlant, g: dict | None, tf: float) -> str:
    """Why the trim ends, from the last trim: the gap closed, a fold (a real eigenvalue
    reaching zero: static instability), or neither (the trim's Newton, started from the
    standstill state, finds nothing: possibly the solver's limit, not the physics)."""
    tr = pl.trim
    hmin = float(tr.h.min())
    alpha = math.degrees(float(tr.qv[3] if scan.params.aero.applied_to == "car_body"
                               and not scan.params.simulation.paper_literal else tr.qv[1]))
    tab = scan.model.table.alpha_deg
    beyond = (f"; the angle of attack ({alpha:.3g} deg) is beyond the aerodynamic table "
              f"({tab[0]:g} to {tab[-1]:g} deg, held constant outside)"
              if not tab[0] <= alpha <= tab[-1] else "")
    if hmin <= 2 * scan.params.magnet.contact_gap_m:
        return f"the last trim's smallest gap is {hmin * 1e3:.3g} mm: the magnet is at the rail" + beyond
    lam = None
    if g is not None:
        lam = float(np.min(np.abs(_eig(pl, g, tf))))
        if lam < 0.05:
            return (f"a closed-loop eigenvalue reaches zero at the last trim (|lambda| = "
                    f"{lam:.2g} 1/s): the equilibrium branch folds (static instability)" + beyond)
    return (f"the last trim has open gaps (smallest {hmin * 1e3:.3g} mm)"
            + (f" and no eigenvalue near zero (smallest |lambda| {lam:.3g} 1/s)" if lam is not None else "")
            + ": not a fold; the trim's Newton (started from the standstill state) finds no "
            "equilibrium above, which may be a limit of the solver rather than of the physics" + beyond)


def _lock_up(scan: _Scan, pts: list[_Point], tol: float, g: dict | None = None,
             tf: float = 1e-3) -> list[CriticalSpeed]:
    """Lock-up along the operating branch: where the smallest trimmed magnet force falls to
    zero (the current of some magnet reaches zero: beyond it the trim needs a reversed
    current, a push an attractive magnet cannot give), where the smallest trimmed gap reaches
    the contact gap, and where the trim stops existing."""
    contact = scan.params.magnet.contact_gap_m
    out = []
    ok = [p for p in pts if p.ok]
    if not ok:
        return out

    def state(v):
        pt = scan.point(v)
        return pt.plant.trim if pt.ok else None

    def located(kind, a, b, f_magnet, note):
        tr = state(a)
        pl = scan.point(a).plant
        k = int(f_magnet(tr))
        mode = f"magnet {k + 1}" + (" (front)" if k == 0 else " (rear)" if k == scan.model.layout.n_magnets - 1 else "")
        return CriticalSpeed(round(0.5 * (a + b), 3), (round(a, 4), round(b, 4)), kind, mode, "-",
                             steady=_steady_summary(scan, pl), note=note)

    # the trim ceases: last trimmed speed of the operating branch and the first without
    end = next((p for p in pts if not p.ok and p.speed_kmh > ok[0].speed_kmh), None)
    hi_ok = ok[-1].speed_kmh
    if end is not None:
        lo = max(p.speed_kmh for p in ok if p.speed_kmh < end.speed_kmh)
        a, b = _bisect(lambda v: scan.point(v).ok, lo, end.speed_kmh, tol)
        hi_ok = a
        reason = scan.point(b).reason or scan.point(end.speed_kmh).reason
        cs = located("no-trim", a, b, lambda tr: np.argmin(tr.h),
                     "no trimmed equilibrium above (" + reason.rstrip(".") + "); "
                     + _no_trim_diagnosis(scan, scan.point(a).plant, g, tf))
        out.append(cs)
    seg = [p for p in ok if p.speed_kmh <= hi_ok]
    if seg[-1].speed_kmh < hi_ok:
        seg.append(scan.point(hi_ok))
    for kind, fun, arg, note in (
            ("force-zero", lambda tr: tr.i.min() > 0, lambda tr: np.argmin(tr.i),
             "the smallest trimmed magnet force falls to zero (its current reaches zero): the "
             "magnet's steady aerodynamic share equals the weight it carries; beyond, the trim "
             "needs a reversed current"),
            ("steady-contact", lambda tr: tr.h.min() > contact, lambda tr: np.argmin(tr.h),
             f"the smallest trimmed gap reaches magnet.contact_gap_m = {contact * 1e3:g} mm: the "
             "magnet is drawn to the rail under the steady load (the gap feedback has no "
             "integral action, so the gap closes as the magnet is unloaded)")):
        flags = [fun(p.plant.trim) for p in seg]
        if all(flags) or not flags[0]:
            continue
        i = flags.index(False)
        a, b = _bisect(lambda v: bool(fun(state(v))) if state(v) is not None else False,
                       seg[i - 1].speed_kmh, seg[i].speed_kmh, tol)
        out.append(located(kind, a, b, arg, note))
    return out


def _pick_below_above(scan, cs: CriticalSpeed, g, tf, dv_min=1.0):
    """Verification speeds: just below and just above, far enough apart that the unstable
    side grows visibly within a run of at most ``_T_MAX`` s (at most 10 % of the speed away)."""
    lam_cr = cs.eigenvalue

    def nearest(v):
        pt = scan.point(v)
        if not pt.ok:
            return None
        ev = _eig(pt.plant, g, tf)
        return complex(ev[np.argmin(np.abs(ev - lam_cr))])

    v0 = cs.speed_kmh
    step = 0.5
    lo, hi = nearest(v0 - step), nearest(v0 + step)
    slope = abs((hi.real - lo.real) / (2 * step)) if (lo is not None and hi is not None) else 0.0
    target = _E_FOLDS / _T_MAX
    dv = target / slope if slope > 0 else 0.1 * v0
    dv = float(np.clip(dv, dv_min, max(dv_min, 0.1 * v0)))
    while dv > dv_min / 4:
        below, above = v0 - dv, v0 + dv
        lb, la = nearest(below), nearest(above)
        if lb is not None and la is not None and below >= 0:
            return below, above, lb, la
        dv /= 2
    return None


_T_MAX, _T_MIN, _E_FOLDS = 20.0, 2.0, 6.0


def _signal(ds: xr.Dataset, dof: str, omega: float = 0.0, smooth_s: float = 0.5
            ) -> tuple[np.ndarray, np.ndarray, str]:
    """The run's deviation from its trimmed start in the quantity that dominates the mode
    (a vehicle DOF, the fluxes or the gaps; several channels: the largest), measured apart
    from the broadband forced response: for an oscillatory mode (``omega`` > 0, rad/s) its
    amplitude at ``omega`` (the deviation demodulated at ``omega`` and averaged over about
    20 periods), for a real mode the deviation averaged over ``smooth_s`` (longer than the
    periods the rail forces); either window at most 1/16 of the run."""
    t = ds.time.values
    if dof in _DOF_LABELS:
        x, name = ds[dof].values[:, None], dof
    elif dof == "gamma":
        x, name = ds.flux.values, "flux"
    else:
        x, name = ds.gap.values, "gap"
    dx = x - x[0]
    if len(t) < 32:
        return t, np.max(np.abs(dx), axis=1), name
    dt = float(t[1] - t[0])
    win = 20 * 2 * math.pi / omega if omega > 0 else smooth_s
    n = int(max(1, min(round(win / dt), len(t) // 16)))
    kern = np.ones(n) / n
    if omega > 0:
        z = dx * np.exp(-1j * omega * t)[:, None]
        label = f"{name} at {omega / (2 * math.pi):.3g} Hz"
        scale = 2.0
    else:
        z, label, scale = dx, f"{name}, {n * dt:.2g} s average", 1.0
    amp = np.max([scale * np.abs(np.convolve(z[:, k], kern, mode="same"))
                  for k in range(z.shape[1])], axis=0)
    return t, amp, label


def _growth(t: np.ndarray, s: np.ndarray, n_win: int = 8) -> dict:
    """Envelope of a deviation in ``n_win`` windows: the ratio of the last to the second
    window maximum, and the growth rate (1/s, least squares on the log of the window maxima
    over the growth phase, see below; all windows after the first when it does not grow)."""
    if len(t) < 2 * n_win:
        return dict(growth_rate_1_s=None, amplitude_ratio=None)
    edges = np.linspace(t[0], t[-1], n_win + 1)
    amp, mid = [], []
    for e0, e1 in zip(edges[:-1], edges[1:]):
        sel = (t >= e0) & (t <= e1)
        amp.append(float(np.max(s[sel])))
        mid.append(0.5 * (e0 + e1))
    amp = np.maximum(np.array(amp), 1e-300)
    mid = np.array(mid)
    # the growth phase: the longest run of windows each > 1.2 x the one before (above the
    # forced-response floor, before any saturation); otherwise all windows after the first
    grow = amp[1:] > 1.2 * amp[:-1]
    best, run = (0, 0), None
    for i, gflag in enumerate(grow, start=1):
        if gflag:
            run = (run[0], i) if run else (i, i)
            if run[1] - run[0] > best[1] - best[0]:
                best = run
        else:
            run = None
    sel = slice(best[0], best[1] + 1) if best[1] - best[0] >= 1 else slice(1, n_win)
    rate = float(np.polyfit(mid[sel], np.log(amp[sel]), 1)[0])
    i0, i1 = sel.start, sel.stop - 1
    return dict(growth_rate_1_s=rate, amplitude_ratio=float(amp[-1] / amp[1]),
                fit_from_s=float(mid[i0]), fit_to_s=float(mid[i1]),
                fit_amplitude_ratio=float(amp[i1] / amp[i0]),
                window_max=amp.tolist(), window_mid_s=mid.tolist())


#: the rail irregularity's PSD level is scaled by this in the runs that verify an eigenvalue
#: crossing (amplitude x 1e-3, ~1 um rms): a small perturbation, so that the runs test the
#: linear prediction and not the nonlinear forced response
PERTURBATION_PSD_FACTOR = 1e-6


def _verification_params(params: prm.Parameters, at: str, speed_kmh: float, T: float,
                         irregularity: bool = True, dt: float | None = None) -> prm.Parameters:
    """A run of about ``T`` s at ``speed_kmh`` on the rail the linearisation sees: for the
    approach a rigid rail (one rigid span and a rigid run-out); for ``midspan`` flexible
    spans all the way (as many as the run needs, at most 1000)."""
    g, s, v = params.guideway, params.simulation, params.vehicle
    extent = (v.n_magnets - 1) * v.magnet_spacing_m
    length = g.n_spans * g.span_length_m + s.approach_m + extent
    over = {"simulation.departure_m": max(0.0, round(speed_kmh / 3.6 * T - length, -1))}
    if at == "approach":
        over["guideway.model"] = "rigid"
        over["guideway.n_spans"] = 1
        length = g.span_length_m + s.approach_m + extent
        over["simulation.departure_m"] = max(0.0, round(speed_kmh / 3.6 * T - length, -1))
    else:
        n = int(math.ceil((speed_kmh / 3.6 * T - s.approach_m - extent) / g.span_length_m))
        over["guideway.n_spans"] = int(np.clip(n, g.n_spans, 1000))
        over["simulation.departure_m"] = 0.0
    if not irregularity:
        over["irregularity.enabled"] = False
    else:
        over["irregularity.enabled"] = True
        over["irregularity.psd_amplitude"] = params.irregularity.psd_amplitude * PERTURBATION_PSD_FACTOR
    if dt is not None:
        over["simulation.dt_s"] = dt
    return params.replace(**over)


def _run(model: Model, v: float, aero: bool) -> dict:
    from ..solvers.simulate import simulate

    try:
        run = simulate(model, float(v), aero=aero)
    except EquilibriumError as exc:
        return dict(speed_kmh=float(v), status="no_trim", message=_ascii(exc), run=None)
    s = run.summary
    return dict(speed_kmh=float(v), status=s.status, message=_ascii(s.message),
                gap_min_m=s.gap_min, gap_max_m=s.gap_max,
                current_min_A=float(run.dataset.current.min()),
                duration_s=float(run.dataset.time[-1]), steps=s.steps, run=run)


def verify_critical_speed(params: prm.Parameters, cs: CriticalSpeed, gains: dict | None = None,
                          aero: bool = True, at: str = "approach", scan: _Scan | None = None
                          ) -> dict:
    """Nonlinear runs just below and just above a critical speed, side by side with the
    linear prediction.

    Eigenvalue crossings: runs from the trim on the rail the linearisation sees, with the
    rail irregularity scaled down to a small perturbation (:data:`PERTURBATION_PSD_FACTOR`),
    long enough for the unstable side to grow by ~``_E_FOLDS`` e-folds; the deviation of the
    quantity dominating the crossing mode (demodulated at the mode's frequency for a
    flutter) is compared between the two speeds (envelope growth rate and amplitude ratio
    against the eigenvalue's real part). Confirmed when the unstable side grows (amplitude ratio > 3, or contact /
    non-convergence) and the stable side completes without growing.

    Lock-up: a static boundary; runs of 1 s from the trim without irregularity (only the
    steady load acts). Confirmed when the run below keeps every gap above the contact gap
    and the run above cannot hold it (contact, or no trim to start from).
    """
    params = _with_gains(params, gains)
    g = loop_gains(params)
    tf = params.controller.derivative_filter_s
    scan = scan or _Scan(params, aero, at)
    contact = params.magnet.contact_gap_m
    if cs.eigenvalue is None:
        dv = 1.0
        below, above = cs.bracket_kmh[0] - dv, cs.bracket_kmh[1] + dv
        vp = _verification_params(params, at, cs.speed_kmh, 1.0, irregularity=False)
        model = Model(vp)
        rb, ra = _run(model, below, aero), _run(model, above, aero)
        for r in (rb, ra):
            r.pop("run")
        holds = {  # the run below holds the boundary's quantity, the run above does not
            "force-zero": ("current_min_A", 0.0, "every coil current stays > 0",
                           "a coil current <= 0 (the magnet would have to push), contact or no trim"),
            "steady-contact": ("gap_min_m", contact, f"every gap stays > {contact * 1e3:g} mm",
                               f"a gap <= {contact * 1e3:g} mm (contact) or no trim"),
            "no-trim": ("gap_min_m", 0.0, "a trimmed start exists",
                        "no trimmed equilibrium to start from"),
        }[cs.kind]
        key, limit, pred_below, pred_above = holds

        def held(r):
            if cs.kind == "no-trim":
                return r["status"] != "no_trim"
            return r["status"] == "ok" and r.get(key) is not None and r[key] > limit

        ok_below = held(rb)
        fails_above = ra["status"] in ("ContactError", "no_trim") or not held(ra)
        note = ""
        if cs.kind == "force-zero" and ra["status"] == "ok":
            note = ("above, the run holds the trim with a reversed current in that magnet: the "
                    "model's force kappa0 gamma^2 still attracts with a negative current (no "
                    "chopper saturation), so it does not lock; a unipolar amplifier could not "
                    "supply it")
        return dict(method="runs from the trim without rail irregularity (a static boundary: "
                           "only the steady load acts)",
                    below=rb, above=ra, confirmed=bool(ok_below and fails_above), note=note,
                    linear_prediction=dict(below=pred_below, above=pred_above))
    picked = _pick_below_above(scan, cs, g, tf)
    if picked is None:
        return dict(method="none", confirmed=False,
                    note="no trimmed speeds on both sides of the crossing to run from")
    below, above, lb, la = picked
    unstable_rate = max(lb.real, la.real)
    T = float(np.clip(_E_FOLDS / max(unstable_rate, 1e-9), _T_MIN, _T_MAX))
    omega = cs.omega_rad_s or 0.0
    dt = params.simulation.dt_s if omega <= 0 else min(params.simulation.dt_s, 2 * math.pi / omega / 10)
    vp = _verification_params(params, at, cs.speed_kmh, T, dt=dt)
    model = Model(vp)
    method = (f"runs of about {T:.3g} s on the "
              f"{'rigid approach rail' if at == 'approach' else 'flexible girders (the vehicle passes over them: the frozen midspan point is quasi-static)'} from the "
              f"trim, dt {dt * 1e3:.3g} ms, with the rail irregularity at "
              f"{math.sqrt(PERTURBATION_PSD_FACTOR):g} of its amplitude as a small perturbation")
    res = {}
    for side, v, lam in (("below", below, lb), ("above", above, la)):
        r = _run(model, v, aero)
        run = r.pop("run")
        r["linear_eigenvalue"] = [lam.real, lam.imag]
        r["linear_growth_rate_1_s"] = lam.real
        if run is not None:
            lam_max = params.irregularity.wavelength_max_m
            t, s, sig = _signal(run.dataset, cs.dof, omega, max(0.5, 10 * lam_max / (v / 3.6)))
            gr = _growth(t, s)
            r.update(signal=sig, max_deviation=float(np.max(s)), **gr)
            if gr.get("fit_from_s") is not None:
                span = gr["fit_to_s"] - gr["fit_from_s"]
                r["linear_fit_amplitude_ratio"] = float(math.exp(min(lam.real * span, 700.0)))
        res[side] = r
    secondary = min(cs.n_before, cs.n_after) > 0
    for side, v in (("below", below), ("above", above)):
        ev = _eig(scan.point(v).plant, g, tf)
        res[side]["linear_max_real_eig"] = float(ev.real.max())
        res[side]["linear_unstable"] = _n_unstable(ev)
    if secondary:
        return dict(method=method, offset_kmh=float(above - cs.speed_kmh), below=res["below"],
                    above=res["above"], confirmed=None,
                    note=(f"the loop is already unstable on both sides ({cs.n_before} -> "
                          f"{cs.n_after} unstable eigenvalues): another mode crossed at a lower "
                          "speed, so the runs show the growth of the leading mode (compare with "
                          "linear_max_real_eig), not of this crossing alone"))
    unstable_side = "above" if la.real > lb.real else "below"
    stable_side = "below" if unstable_side == "above" else "above"
    u, s_ = res[unstable_side], res[stable_side]
    if unstable_rate * T < 2.0:
        return dict(method=method, offset_kmh=float(above - cs.speed_kmh), below=res["below"],
                    above=res["above"], unstable_side=unstable_side, confirmed=None,
                    note=(f"inconclusive: within 10 % of the critical speed the unstable side "
                          f"grows at only {unstable_rate:.3g} 1/s, {unstable_rate * T:.2g} "
                          f"e-folds over the {T:.3g} s run"))
    grows = u["status"] in ("ContactError", "ConvergenceError") or (
        u.get("amplitude_ratio") is not None and u["amplitude_ratio"] > 3.0)
    calm = s_["status"] == "ok" and s_.get("amplitude_ratio") is not None and s_["amplitude_ratio"] < 3.0
    return dict(method=method, offset_kmh=float(above - cs.speed_kmh), below=res["below"], above=res["above"],
                unstable_side=unstable_side, confirmed=bool(grows and calm))


def critical_speeds(params: prm.Parameters, speeds_kmh, gains: dict | None = None,
                    aero: bool = True, at: str = "approach", verify: bool = True,
                    scan_step_kmh: float = 5.0, tol_kmh: float = 1e-3,
                    progress: bool | None = None) -> list[CriticalSpeed]:
    """Every critical speed in ``[min(speeds), max(speeds)]``.

    Eigenvalue crossings: the closed-loop eigenvalues on the speeds asked for, refined to
    steps of at most ``scan_step_kmh``; every change in the number of unstable eigenvalues is
    bisected on speed to ``tol_kmh`` (well inside 1 km/h) and classified (real crossing:
    divergence / static; complex pair: flutter / dynamic). Lock-up from the trim (see
    :func:`_lock_up`), located the same way. ``verify``: nonlinear runs just below and above
    each (:func:`verify_critical_speed`).
    """
    params = _with_gains(params, gains)
    g = loop_gains(params)
    tf = params.controller.derivative_filter_s
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    scan = _Scan(params, aero, at)
    pts = scan.walk(_scan_grid(speeds, scan_step_kmh) if len(speeds) > 1 else speeds)
    found = _eigen_crossings(scan, pts, g, tf, tol_kmh) + _lock_up(scan, pts, tol_kmh, g, tf)
    found.sort(key=lambda c: c.speed_kmh)
    if verify:
        from tqdm import tqdm

        for cs in tqdm(found, desc="verification runs", unit="speed", leave=False,
                       disable=None if progress is None else not progress):
            cs.verification = verify_critical_speed(params, cs, None, aero, at, scan)
    return found


# ---- the sensitivity map ----------------------------------------------------------------------

def critical_speed_map(params: prm.Parameters, aero_scales, gain_factors, speeds_kmh,
                       gains: dict | None = None, aero: bool = True, at: str = "approach",
                       scan_step_kmh: float = 10.0, tol_kmh: float = 0.01,
                       progress: bool | None = None) -> xr.Dataset:
    """The first critical speed over (aero scale, factor on the whole controller).

    ``aero.scale = s`` scales both coefficient tables; the factor multiplies Kp, Ki (and Kd),
    the same factor the gain margins are expressed in. The first critical speed is the lowest
    speed of ``[min(speeds), max(speeds)]`` at which the loop stops being stable: the lowest
    speed itself if it is unstable there, a destabilising eigenvalue crossing, or lock-up
    (which does not depend on the PI gains: the trim holds the flux error at zero). NaN: none
    in the range.
    """
    from tqdm import tqdm

    params = _with_gains(params, gains)
    g = loop_gains(params)
    tf = params.controller.derivative_filter_s
    scales = np.asarray(aero_scales, dtype=float)
    factors = np.asarray(gain_factors, dtype=float)
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    grid = _scan_grid(speeds, scan_step_kmh) if len(speeds) > 1 else speeds
    first = np.full((len(scales), len(factors)), np.nan)
    kind = np.full((len(scales), len(factors)), "none", dtype=object)
    lock = np.full(len(scales), np.nan)
    lock_kind = np.full(len(scales), "none", dtype=object)
    bar = tqdm(total=len(scales) * len(factors), desc="critical-speed map", leave=False,
               disable=None if progress is None else not progress)
    for i, s in enumerate(scales):
        scan = _Scan(params.replace(**{"aero.scale": float(s)}), aero, at)
        pts = scan.walk(grid)
        lk = _lock_up(scan, pts, tol_kmh, g, tf)
        if lk:
            lk = [min(lk, key=lambda c: c.speed_kmh)]
            lock[i], lock_kind[i] = lk[0].speed_kmh, lk[0].kind
        for j, f in enumerate(factors):
            bar.update(1)
            p0 = next((p for p in pts if p.ok), None)
            if p0 is None:
                continue
            if _n_unstable(_eig(p0.plant, g, tf, f)) > 0:
                first[i, j], kind[i, j] = p0.speed_kmh, "unstable at the lowest speed"
                continue
            cr = [c for c in _eigen_crossings(scan, pts, g, tf, tol_kmh, f, first_only=True)
                  if c.destabilising]
            cands = [(c.speed_kmh, c.kind) for c in cr[:1]] + ([(lk[0].speed_kmh, lk[0].kind)] if lk else [])
            if cands:
                first[i, j], kind[i, j] = min(cands)
    bar.close()
    ds = xr.Dataset(
        dict(first_critical_speed_kmh=(("aero_scale", "gain_factor"), first,
                                       dict(units="km/h", long_name="lowest speed at which the "
                                            "suspension stops being stable (NaN: none in range)")),
             first_kind=(("aero_scale", "gain_factor"), kind,
                         dict(long_name="flutter | divergence | force-zero | steady-contact | "
                              "no-trim | unstable at the lowest speed | none")),
             lock_up_speed_kmh=(("aero_scale",), lock, dict(units="km/h", long_name="first lock-up event")),
             lock_up_kind=(("aero_scale",), lock_kind, dict(long_name="kind of the first lock-up event"))),
        coords=dict(aero_scale=("aero_scale", scales, dict(units="1", long_name="aero.scale")),
                    gain_factor=("gain_factor", factors,
                                 dict(units="1", long_name="factor on Kp, Ki, Kd"))))
    ds.attrs.update(speed_min_kmh=float(speeds.min()), speed_max_kmh=float(speeds.max()),
                    kp=g["kp"], ki=g["ki"], kd=g["kd"], operating_point=at, aero=int(bool(aero)))
    return ds


# ---- the study: compute, write ----------------------------------------------------------------

@dataclass
class StabilityStudy:
    params: prm.Parameters
    gains: dict
    aero: bool
    at: str
    margins: xr.Dataset
    critical: list[CriticalSpeed]
    map: xr.Dataset | None = None
    search_kmh: tuple[float, float] = (0.0, 0.0)

    def critical_json(self) -> list[dict]:
        return [c.to_json() for c in self.critical]


def run_study(params: prm.Parameters, speeds_kmh, gains: dict | None = None, aero: bool = True,
              at: str = "approach", verify: bool = True, map_scales=None, map_factors=None,
              map_speeds_kmh=None, progress: bool | None = None) -> StabilityStudy:
    """Margins over ``speeds_kmh``, every critical speed in their range (verified by nonlinear
    runs), and optionally the critical-speed map over ``map_scales`` x ``map_factors``."""
    params = _with_gains(params, gains)
    ds = margins_vs_speed(params, speeds_kmh, None, aero, at, progress)
    sp = ds.speed_kmh.values
    crit = critical_speeds(params, sp, None, aero, at, verify=verify, progress=progress)
    mp = None
    if map_scales is not None and map_factors is not None:
        mp = critical_speed_map(params, map_scales, map_factors,
                                sp if map_speeds_kmh is None else map_speeds_kmh, None, aero, at,
                                progress=progress)
    return StabilityStudy(params, loop_gains(params), aero, at, ds, crit, mp,
                          (float(sp.min()), float(sp.max())))


def _figures(st: StabilityStudy, folder: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = st.margins
    v = ds.speed_kmh.values
    names = []
    crit = [c for c in st.critical]

    def mark(ax):
        for c in crit:
            ax.axvline(c.speed_kmh, color="r" if c.destabilising else "g", ls="--", lw=0.8)
        bad = ds.status.values != "ok"
        if bad.any():
            ax.fill_between(v, 0, 1, where=bad, color="0.85", transform=ax.get_xaxis_transform(),
                            step="mid", label="no trim")
        unst = ds.n_unstable.values > 0
        if unst.any():
            ax.fill_between(v, 0, 1, where=unst, color="mistyrose",
                            transform=ax.get_xaxis_transform(), step="mid",
                            label="closed loop unstable")

    fig, axs = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    ax = axs[0, 0]
    ax.plot(v, ds.gm_lower, "o-", ms=2, label="lower")
    ax.plot(v, ds.gm_upper, "s-", ms=2, label="upper")
    ax.axhline(1, color="k", lw=0.5)
    ax.set_ylabel("gain margin (factor on controller, -)")
    ax.legend()
    axs[0, 1].plot(v, ds.pm_deg, "o-", ms=2)
    axs[0, 1].set_ylabel("phase margin (deg)")
    axs[1, 0].plot(v, ds.delay_margin_s * 1e3, "o-", ms=2)
    axs[1, 0].set_ylabel("delay margin (ms)")
    axs[1, 1].plot(v, ds.ms, "o-", ms=2)
    axs[1, 1].set_ylabel("peak sensitivity Ms (-)")
    ax = axs[2, 0]
    ax.plot(v, ds.max_real_eig, "o-", ms=2, label="all modes")
    ax.plot(v, ds.max_real_eig_vehicle, "s-", ms=2, label="vehicle and loop modes")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("max Re of closed-loop eigenvalues (1/s)")
    ax.legend()
    ax = axs[2, 1]
    ax.plot(v, ds.lift_to_weight, "o-", ms=2, color="C2", label="lift / weight")
    ax.set_ylabel("steady lift / weight (-)")
    ax2 = ax.twinx()
    ax2.plot(v, ds.gap_min_m * 1e3, "s-", ms=2, color="C3", label="smallest gap")
    ax2.set_ylabel("smallest trimmed gap (mm)", color="C3")
    for a in axs.ravel():
        mark(a)
        a.grid(True, lw=0.3)
    for a in axs[-1]:
        a.set_xlabel("speed (km/h)")
    fig.suptitle(f"Stability margins vs speed ({st.at}, aero {'on' if st.aero else 'off'}, "
                 f"aero.scale {st.params.aero.scale:g}; dashed: critical speeds; grey: no trim; "
                 "red: closed loop unstable, margins 1 by convention)", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / "margins_vs_speed.png", dpi=110)
    plt.close(fig)
    names.append("margins_vs_speed.png")

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5))
    er, ei = ds.eig_real.values, ds.eig_imag.values
    for j in range(er.shape[1]):
        a1.plot(v, er[:, j], lw=0.7)
    a1.axhline(0, color="k", lw=0.6)
    lo = np.nanmin(ds.max_real_eig_vehicle.values) if np.isfinite(ds.max_real_eig_vehicle).any() else -5
    a1.set_ylim(min(-25.0, lo - 5), max(3.0, float(np.nanmax(er)) + 1) if np.isfinite(er).any() else 3)
    for c in crit:
        if c.eigenvalue is not None:
            a1.plot([c.speed_kmh], [0], "rx", ms=10, mew=2)
            a1.annotate(f"{c.kind} {c.speed_kmh:.1f} km/h", (c.speed_kmh, 0), fontsize=7,
                        xytext=(4, 6), textcoords="offset points")
        else:
            a1.axvline(c.speed_kmh, color="m", ls=":", lw=0.8)
            a1.annotate(c.kind, (c.speed_kmh, 0), fontsize=7, rotation=90, xytext=(2, -60),
                        textcoords="offset points")
    a1.set_xlabel("speed (km/h)")
    a1.set_ylabel("Re of closed-loop eigenvalues (1/s)")
    a1.set_title("Eigenvalue real parts vs speed (x: axis crossings)")
    a1.grid(True, lw=0.3)
    vv = np.repeat(v[:, None], er.shape[1], axis=1)
    sc = a2.scatter(er.ravel(), ei.ravel(), c=vv.ravel(), s=3, cmap="viridis")
    for c in crit:
        if c.eigenvalue is not None:
            a2.plot([0, 0], [c.omega_rad_s, -c.omega_rad_s], "rx", ms=10, mew=2)
    a2.axvline(0, color="k", lw=0.6)
    a2.set_xlim(-160, 10)
    a2.set_ylim(-900, 900)
    a2.set_xlabel("Re s (1/s)")
    a2.set_ylabel("Im s (rad/s)")
    a2.set_title("Closed-loop eigenvalue loci over speed (x: crossings)")
    fig.colorbar(sc, ax=a2, label="speed (km/h)")
    fig.tight_layout()
    fig.savefig(folder / "eigenvalue_loci.png", dpi=110)
    plt.close(fig)
    names.append("eigenvalue_loci.png")

    if st.map is not None:
        mp = st.map
        fig, ax = plt.subplots(figsize=(8, 5))
        z = mp.first_critical_speed_kmh.values
        im = ax.imshow(z, origin="lower", aspect="auto", cmap="magma",
                       vmin=mp.attrs["speed_min_kmh"], vmax=mp.attrs["speed_max_kmh"])
        ax.set_xticks(range(len(mp.gain_factor)), [f"{f:g}" for f in mp.gain_factor.values])
        ax.set_yticks(range(len(mp.aero_scale)), [f"{s:g}" for s in mp.aero_scale.values])
        for i in range(z.shape[0]):
            for j in range(z.shape[1]):
                txt = "-" if not np.isfinite(z[i, j]) else f"{z[i, j]:.0f}\n{mp.first_kind.values[i, j][:10]}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=6, color="c")
        ax.set_xlabel("factor on the controller gains Kp, Ki (-)")
        ax.set_ylabel("aero.scale (-)")
        ax.set_title(f"First critical speed (km/h) in {mp.attrs['speed_min_kmh']:g}-"
                     f"{mp.attrs['speed_max_kmh']:g} km/h ('-': none)")
        fig.colorbar(im, label="first critical speed (km/h)")
        fig.tight_layout()
        fig.savefig(folder / "critical_speed_map.png", dpi=110)
        plt.close(fig)
        names.append("critical_speed_map.png")
    return names


def _f(x, spec=".4g", scale=1.0):
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return "-" if math.isnan(x) else "inf"
    return format(x * scale, spec)


def _selected_speeds(v: np.ndarray) -> list[float]:
    """Round speeds across the grid (0, 300, 500, 700 among them when in range), mapped to
    the nearest grid speed."""
    lo, hi = float(v.min()), float(v.max())
    step = 100.0 if hi - lo <= 1000 else 250.0
    want = set(np.arange(math.ceil(lo / step) * step, hi + 1e-9, step).tolist()) | {lo, hi}
    want |= {w for w in (0.0, 300.0, 500.0, 700.0) if lo <= w <= hi}
    return sorted({float(v[np.argmin(np.abs(v - w))]) for w in want})


def report_markdown(st: StabilityStudy, figures: list[str]) -> str:
    ds, P, g = st.margins, st.params, st.gains
    c = P.controller
    L = ["# Stability-margin study: EMS maglev levitation loop vs speed and aerodynamic load\n"]
    lo, hi = st.search_kmh
    destab = [x for x in st.critical if x.destabilising]
    if destab:
        first = destab[0]
        L.append(f"**First critical speed: {first.speed_kmh:.1f} km/h ({first.failure_mode}, "
                 f"{first.kind}, {first.mode}).** Searched {lo:g}-{hi:g} km/h.\n")
    else:
        L.append(f"**No critical speed in {lo:g}-{hi:g} km/h**: the loop stays stable and no "
                 "magnet locks up on the operating branch.\n")
    L.append("## Operating points\n")
    wt = float(ds.attrs["weight_N"])
    L.append(f"* Vehicle: {P.vehicle.n_magnets} magnets, car length {P.vehicle.length_m:g} m, "
             f"weight {wt / 1e3:.1f} kN; nominal gap {P.magnet.nominal_gap_m * 1e3:g} mm, "
             f"contact gap {P.magnet.contact_gap_m * 1e3:g} mm.")
    L.append(f"* Linearised at each speed about the trimmed equilibrium "
             f"{'on the rigid approach (girders uncoupled)' if st.at == 'approach' else 'with the vehicle centred on a girder (mode shapes frozen there)'}"
             f", aerodynamics {'on' if st.aero else 'off'}; speeds {lo:g}-{hi:g} km/h "
             f"({ds.sizes['speed_kmh']} points).")
    L.append(f"* Aerodynamic table: `{ds.attrs['aero_table']}`, aero.scale = {P.aero.scale:g} "
             f"(rho {P.aero.air_density_kg_m3:g} kg/m^3, S {P.aero.frontal_area_m2:g} m^2, "
             f"h_v {P.aero.reference_height_m:g} m, loads on the {P.aero.applied_to.replace('_', ' ')})."
             + (" **The shipped table is illustrative** (the source paper's Fig. 3 data is not "
                "available): the speeds below are those of that table." if not P.aero.table else ""))
    bad = [(float(s), r) for s, st_, r in zip(ds.speed_kmh.values, ds.status.values, ds.reason.values)
           if st_ != "ok"]
    if bad:
        L.append(f"* No margins at {len(bad)} speed(s) ({bad[0][0]:g}-{bad[-1][0]:g} km/h): "
                 f"{bad[0][1]}")
    L.append("")
    L.append("## Loop\n")
    L.append(f"{Loop().name}. Kp = {g['kp']:.5g} V m/A, Ki = {g['ki']:.5g} V m/(A s), "
             f"Kd = {g['kd']:.5g} V m s/A; gap feedback g_h = {g['gap_gain']:.4g} A/m per m, "
             f"g_d = {g['gap_rate_gain']:.4g} A s/m per m (inside the plant); loop delay "
             f"{c.loop_delay_s * 1e3:g} ms (Pade order {c.pade_order}).\n")
    L.append("## Margins at selected speeds\n")
    L.append("| speed (km/h) | lift/weight | smallest gap (mm) | smallest force (kN) | gm lower | gm upper | PM (deg) | delay margin (ms) | Ms | max Re vehicle/loop (1/s) | max Re all (1/s) |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in _selected_speeds(ds.speed_kmh.values):
        r = ds.sel(speed_kmh=s)
        if str(r.status.values) != "ok":
            L.append(f"| {s:g} | {str(r.status.values)} | | | | | | | | | |")
            continue
        L.append(f"| {s:g} | {_f(r.lift_to_weight.values, '.3f')} | {_f(r.gap_min_m.values, '.2f', 1e3)} | "
                 f"{_f(r.force_min_N.values, '.1f', 1e-3)} | {_f(r.gm_lower.values)} | {_f(r.gm_upper.values)} | "
                 f"{_f(r.pm_deg.values, '.3g')} | {_f(r.delay_margin_s.values, '.3g', 1e3)} | "
                 f"{_f(r.ms.values, '.3g')} | {_f(r.max_real_eig_vehicle.values, '.3g')} | "
                 f"{_f(r.max_real_eig.values, '.3g')} |")
    L.append("")
    L.append("Gain margins are factors on the whole controller between which the loop is "
             "stable; phase and delay margins are common to all channels. On the approach the "
             "girder modes are uncoupled from the vehicle, so the largest real part over all "
             "modes is their decay -c/2m; the vehicle/loop column excludes them.\n")
    L.append("## Critical speeds\n")
    if not st.critical:
        L.append(f"None in {lo:g}-{hi:g} km/h: no closed-loop eigenvalue crosses the imaginary "
                 "axis, no trimmed magnet force reaches zero, no trimmed gap reaches the contact "
                 "gap and the trim exists at every speed.\n")
    else:
        L.append("| speed (km/h) | located in (km/h) | kind | failure mode (Wu et al.) | mode | eigenvalue at the crossing | steady load | smallest gap (mm) | smallest force (kN) |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for x in st.critical:
            d = x.to_json()
            ev = "-" if x.eigenvalue is None else f"{x.eigenvalue.real:.2g} {x.eigenvalue.imag:+.4g}j"
            sd = x.steady
            L.append(f"| {x.speed_kmh:.2f} | {x.bracket_kmh[0]:.3f}-{x.bracket_kmh[1]:.3f} | {x.kind} | "
                     f"{x.failure_mode} ({d['wu_et_al_mode']}) | {x.mode} | {ev} | "
                     f"{sd.get('load', '-')}, lift/weight {_f(sd.get('lift_to_weight'), '.3f')} | "
                     f"{_f(sd.get('gap_min_m'), '.2f', 1e3)} | {_f(sd.get('force_min_N'), '.2f', 1e-3)} |")
        L.append("")
        for x in st.critical:
            if x.note:
                L.append(f"* {x.speed_kmh:.2f} km/h ({x.kind}): {x.note}.")
        L.append("")
    L.append("## Verification by direct integration\n")
    ver = [x for x in st.critical if x.verification]
    if not ver:
        L.append("Nothing to verify." if not st.critical else "Not run (verification off).")
        L.append("")
    else:
        L.append("| critical speed (km/h) | kind | run speed (km/h) | linear prediction: Re (1/s) | run status | signal | measured growth rate (1/s) | growth over the fitted windows: measured / linear | last / second window | gap range (mm) | confirmed |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for x in ver:
            vr = x.verification
            for side in ("below", "above"):
                r = vr.get(side)
                if r is None:
                    continue
                gap = (f"{r['gap_min_m'] * 1e3:.2f}-{r['gap_max_m'] * 1e3:.2f}"
                       if r.get("gap_min_m") is not None else "-")
                if x.eigenvalue is None:
                    lin_re = vr["linear_prediction"][side]
                else:
                    lin_re = _f(r.get("linear_growth_rate_1_s"), ".3g")
                    lead = r.get("linear_max_real_eig")
                    if lead is not None and r.get("linear_unstable", 0) and abs(lead - r["linear_growth_rate_1_s"]) > 1e-9:
                        lin_re += f" (leading mode {lead:.3g})"
                conf = {True: "yes", False: "NO", None: "n/a"}[vr["confirmed"]]
                L.append(f"| {x.speed_kmh:.2f} | {x.kind} | {r['speed_kmh']:.2f} ({side}) | {lin_re} | "
                         f"{r['status']} | {r.get('signal', '-')} | {_f(r.get('growth_rate_1_s'), '.3g')} | "
                         f"{_f(r.get('fit_amplitude_ratio'), '.3g')} / {_f(r.get('linear_fit_amplitude_ratio'), '.3g')} | "
                         f"{_f(r.get('amplitude_ratio'), '.3g')} | {gap} | {conf} |")
        L.append("")
        for x in ver:
            vr = x.verification
            note = vr.get("note") or ""
            L.append(f"* {x.speed_kmh:.2f} km/h: {vr['method']}."
                     + (f" {note[0].upper()}{note[1:]}." if note else ""))
            for side in ("below", "above"):
                r = vr.get(side) or {}
                if r.get("message"):
                    L.append(f"  * {side}: {r['message']}")
        L.append("")
    if st.map is not None:
        mp = st.map
        L.append("## Sensitivity: first critical speed over aero scale and controller gain\n")
        L.append("| aero.scale \\ gain factor | " + " | ".join(f"{f:g}" for f in mp.gain_factor.values) + " | lock-up |")
        L.append("|---" * (len(mp.gain_factor) + 2) + "|")
        for i, s in enumerate(mp.aero_scale.values):
            cells = []
            for j in range(len(mp.gain_factor)):
                z = mp.first_critical_speed_kmh.values[i, j]
                cells.append("-" if not np.isfinite(z) else f"{z:.0f} ({mp.first_kind.values[i, j]})")
            lk = mp.lock_up_speed_kmh.values[i]
            L.append(f"| {s:g} | " + " | ".join(cells) + f" | {_f(lk, '.0f')} ({mp.lock_up_kind.values[i]}) |")
        L.append("")
        L.append(f"Range searched: {mp.attrs['speed_min_kmh']:g}-{mp.attrs['speed_max_kmh']:g} km/h; "
                 "'-': no critical speed in it. The gain factor multiplies the whole controller "
                 "(the unit of the gain margins).\n")
    from ..render import closing_sections as markdown_tail
    L += markdown_tail(assumptions(st), figures)
    return "\n".join(L)


def assumptions(st: StabilityStudy) -> list[str]:
    P = st.params
    return [
        "quasi-steady aerodynamics (eq 13): the steady lift and moment of each speed enter the "
        "trim, their slopes dC/dalpha the linearisation; no unsteady aerodynamics",
        "each speed is a frozen operating point: " + ("the vehicle on the rigid approach (the "
        "girders do not interact with it)" if st.at == "approach" else "the vehicle centred on a "
        "girder with the mode shapes frozen there (quasi-static in the position)"),
        "the operating branch is the trim connected to the lowest speed; a trim found above a "
        "speed without one is another equilibrium branch and is not used",
        f"loop delay {P.controller.loop_delay_s * 1e3:g} ms as a Pade approximant of order "
        f"{P.controller.pade_order}, in the linear loop and the nonlinear runs alike",
        "decentralised controller, the same PI(D) on every magnet; margins common to all channels",
        "critical speeds: changes of the number of closed-loop eigenvalues with Re > "
        f"{UNSTABLE_TOL:g} 1/s between speed steps of at most 5 km/h, bisected on speed to "
        "1e-3 km/h; two crossings within one step that cancel would be missed",
        "lock-up from the trim: the magnet force G = kappa0 gamma^2 falls to zero when the "
        "current does; the model lets a reversed current attract (no chopper saturation)",
        "verification runs on " + ("a rigid rail with a rigid run-out (the rail the approach "
        "linearisation sees)" if st.at == "approach" else "flexible girders all the way (the "
        "moving vehicle is not frozen at midspan: indicative)") + ", "
        f"dt <= {P.simulation.dt_s * 1e3:g} ms; eigenvalue crossings use the rail irregularity "
        f"at {math.sqrt(PERTURBATION_PSD_FACTOR):g} of its amplitude as a small perturbation "
        "(the linear prediction is about small perturbations), lock-up runs start from the "
        "trim without it",
    ]


def write_study(st: StabilityStudy, out: Path) -> list[str]:
    """``margins.nc``, ``critical_speeds.json``, figures and ``stability_report.md`` into
    ``out``, written to a temporary folder first and then moved (nothing half-written)."""
    from ..files import write_json, write_netcdf

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        write_netcdf(tmp / "margins.nc", st.margins)
        write_json(tmp / "critical_speeds.json", st.critical_json())
        files = ["margins.nc", "critical_speeds.json"]
        if st.map is not None:
            write_netcdf(tmp / "critical_speed_map.nc", st.map)
            files.append("critical_speed_map.nc")
        figs = _figures(st, tmp)
        (tmp / "stability_report.md").write_text(report_markdown(st, figs))
        files += figs + ["stability_report.md"]
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            f.replace(out / f.name)
    except OSError as exc:
        raise MaglevError(f"cannot write '{out}': {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return files


# ---- the margin study (studies/margin_study.py) ------------------------------------------------

STUDY_SELECTED_KMH = (0.0, 300.0, 500.0, 700.0)
STUDY_MAP_SCALES = (0.5, 1.0, 2.0, 2.5, 4.0, 8.0, 16.0)
STUDY_MAP_FACTORS = (0.16, 0.5, 1.0, 1.5, 1.8)


def _study_row(ds: xr.Dataset, v: float) -> dict:
    r = ds.sel(speed_kmh=v)
    return dict(speed_kmh=float(v), status=str(r.status.values),
                **{k: float(r[k]) for k in MARGIN_VARS + ("max_real_eig_vehicle", "lift_to_weight",
                                                         "gap_min_m", "force_min_N")})


def _study_brief(cs: CriticalSpeed) -> dict:
    v = cs.verification or {}
    keys = ("speed_kmh", "status", "linear_growth_rate_1_s", "growth_rate_1_s", "amplitude_ratio")
    return dict(speed_kmh=cs.speed_kmh, kind=cs.kind, failure_mode=cs.failure_mode, mode=cs.mode,
                load=cs.steady.get("load"), lift_to_weight=cs.steady.get("lift_to_weight"),
                confirmed=v.get("confirmed"),
                below={k: v["below"].get(k) for k in keys} if "below" in v else None,
                above={k: v["above"].get(k) for k in keys} if "above" in v else None)


def _study_map(mp: xr.Dataset) -> dict:
    return dict(aero_scale=mp.aero_scale.values.tolist(), gain_factor=mp.gain_factor.values.tolist(),
                first_critical_speed_kmh=mp.first_critical_speed_kmh.values.tolist(),
                first_kind=mp.first_kind.values.tolist())


def _write_table(path: Path, rows) -> str:
    path.write_text("alpha_deg,C_y,C_M\n" + "".join(f"{a:g},{cy:g},{cm:g}\n" for a, cy, cm in rows))
    return str(path)


def margin_study(params: prm.Parameters, out: Path, quick: bool = False,
                 progress: bool | None = None) -> dict:
    """The numerical examples of ``docs/stability.md`` on ``params`` (the preset), written
    into ``out``; returns the summary (also ``out/summary.json`` and ``out/summary.md``).

    1. margins vs speed on the approach, 0-1000 km/h every 10 km/h (50 with ``quick``), aero
       on, and at the selected speeds without aero (``preset/``);
    2. every critical speed in 0-1000 km/h (verified), and the search extended to 2000 km/h;
    3. the first critical speed over aero scale x a factor on the gains, for the shipped
       table and for the same table with the lift reversed;
    4. each failure mode made to appear (``synthetic_*/``): a divergence (pure nose-up
       moment slope, scale 10), a flutter (downward lift, scale 50, gains x 1.7) and a
       force-zero lock-up (g_h = 4.5e4 A/m per m, scale 10);
    5. the margins at a girder's midspan at the selected speeds.
    """
    from ..physics.aero import load_table
    from ..files import write_json, write_netcdf

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    speeds = np.arange(0.0, 1001.0, 50.0 if quick else 10.0)
    sel = STUDY_SELECTED_KMH
    summary: dict = {}
    # examples 1-3 on the shipped table
    st = run_study(params, speeds, map_scales=STUDY_MAP_SCALES, map_factors=STUDY_MAP_FACTORS,
                   map_speeds_kmh=[0.0, 1000.0], progress=progress)
    write_study(st, out / "preset")
    summary["preset_margins"] = [_study_row(st.margins, v) for v in sel]
    summary["preset_critical_below_1000"] = [_study_brief(c) for c in st.critical]
    ref = margins_vs_speed(params, sel, aero=False, progress=progress)
    summary["preset_margins_no_aero"] = [_study_row(ref, v) for v in sel]
    ext = critical_speeds(params, [0.0, 2000.0], verify=True, progress=progress)
    summary["preset_critical_to_2000"] = [_study_brief(c) for c in ext]
    write_json(out / "preset" / "critical_speeds_to_2000kmh.json", [c.to_json() for c in ext])
    summary["map_shipped_table"] = _study_map(st.map)
    # example 3, continued: the lift reversed
    tables = out / "tables"
    tables.mkdir(exist_ok=True)
    tab = load_table(params.aero.table)
    flipped = _write_table(tables / "lift_reversed.csv", zip(tab.alpha_deg, -tab.c_y, tab.c_m))
    mp2 = critical_speed_map(params.replace(**{"aero.table": flipped}), STUDY_MAP_SCALES,
                             STUDY_MAP_FACTORS, [0.0, 1000.0], progress=progress)
    write_netcdf(out / "preset" / "critical_speed_map_lift_reversed.nc", mp2)
    summary["map_lift_reversed"] = _study_map(mp2)
    # example 4: each failure mode on purpose
    c = params.controller
    cases = {
        "divergence": (params.replace(**{"aero.table": _write_table(
            tables / "pitch_moment_only.csv", [(-10, 0, -0.1), (10, 0, 0.1)]), "aero.scale": 10.0}),
            None),
        "flutter": (params.replace(**{"aero.table": _write_table(
            tables / "downward_lift.csv", [(-10, -0.15, 0), (10, -0.15, 0)]), "aero.scale": 50.0}),
            dict(kp=1.7 * c.kp, ki=1.7 * c.ki)),
        "lock-up": (params.replace(**{"aero.scale": 10.0, "controller.gap_gain": 4.5e4}), None),
    }
    summary["synthetic"] = {}
    for name, (pc, gains) in cases.items():
        sc = run_study(pc, np.arange(0.0, 1001.0, 100.0), gains=gains, progress=progress)
        write_study(sc, out / f"synthetic_{name}")
        summary["synthetic"][name] = [_study_brief(x) for x in sc.critical]
    # example 5: the midspan operating point
    mid = margins_vs_speed(params, sel, at="midspan", progress=progress)
    summary["preset_margins_midspan"] = [_study_row(mid, v) for v in sel]
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    (out / "summary.md").write_text(_study_markdown(summary))
    return summary


def _study_markdown(s: dict) -> str:
    L = ["# Margin study: the numbers\n", "## Margins on the approach, aero on\n",
         "| speed (km/h) | lift/weight | smallest gap (mm) | gm lower | gm upper | PM (deg) | DM (ms) | Ms | max Re vehicle (1/s) |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in s["preset_margins"]:
        L.append(f"| {r['speed_kmh']:g} | {r['lift_to_weight']:.3f} | {r['gap_min_m'] * 1e3:.2f} | "
                 f"{r['gm_lower']:.4f} | {r['gm_upper']:.4f} | {r['pm_deg']:.2f} | "
                 f"{r['delay_margin_s'] * 1e3:.3f} | {r['ms']:.3f} | {r['max_real_eig_vehicle']:.3f} |")
    for key, title in (("preset_margins_no_aero", "without aerodynamics"),
                       ("preset_margins_midspan", "at a girder's midspan, aero on")):
        L += ["", f"## Margins {title}\n",
              "| speed (km/h) | gm lower | gm upper | PM (deg) | DM (ms) | Ms |", "|---|---|---|---|---|---|"]
        for r in s[key]:
            L.append(f"| {r['speed_kmh']:g} | {r['gm_lower']:.4f} | {r['gm_upper']:.4f} | "
                     f"{r['pm_deg']:.2f} | {r['delay_margin_s'] * 1e3:.3f} | {r['ms']:.3f} |")
    L += ["", "## Critical speeds\n"]
    for key, rng in (("preset_critical_below_1000", "0-1000"), ("preset_critical_to_2000", "0-2000")):
        cs = s[key]
        L.append(f"* {rng} km/h: " + ("none" if not cs else "; ".join(
            f"{x['speed_kmh']:.1f} km/h {x['kind']} ({x['failure_mode']}, {x['mode']}, {x['load']}, "
            f"lift/weight {x['lift_to_weight']:.3f}, confirmed by the runs: {x['confirmed']})"
            for x in cs)))
    for key, title in (("map_shipped_table", "table as given"), ("map_lift_reversed", "lift reversed")):
        m = s[key]
        L += ["", f"## First critical speed (km/h) in 0-1000 km/h, {title}\n",
              "| aero.scale \\ gain factor | " + " | ".join(f"{f:g}" for f in m["gain_factor"]) + " |",
              "|---" * (len(m["gain_factor"]) + 1) + "|"]
        for sc, row, kinds in zip(m["aero_scale"], m["first_critical_speed_kmh"], m["first_kind"]):
            L.append(f"| {sc:g} | " + " | ".join(
                "-" if (z is None or z != z) else f"{z:.0f} {k}" for z, k in zip(row, kinds)) + " |")
    L += ["", "## Synthetic cases\n"]
    for name, cs in s["synthetic"].items():
        for x in cs:
            b, a = x["below"] or {}, x["above"] or {}
            rates = (f"; growth rate below / above: linear {_f(b.get('linear_growth_rate_1_s'), '.3g')} / "
                     f"{_f(a.get('linear_growth_rate_1_s'), '.3g')}, measured "
                     f"{_f(b.get('growth_rate_1_s'), '.3g')} / {_f(a.get('growth_rate_1_s'), '.3g')} 1/s"
                     if b.get("linear_growth_rate_1_s") is not None else "")
            L.append(f"* {name}: {x['speed_kmh']:.2f} km/h {x['kind']} ({x['failure_mode']}, {x['mode']}); "
                     f"runs below / above: {b.get('status')} / {a.get('status')}{rates}; "
                     f"confirmed: {x['confirmed']}")
    L.append(f"\nWall time {s['wall_time_s']:.0f} s.\n")
    return "\n".join(L)
