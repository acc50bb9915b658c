"""Operating points over speed for the stability study, and the margins at each of them.

This module owns:

* the loop studied (:func:`loop_gains`, :func:`study_loop`: the controller gains, with
  overrides, and the parameters that carry them);
* the operating points and the branch they lie on (:class:`Point`, :class:`Scan`,
  :func:`scan_grid`): one linearisation per speed, cached, and the operating branch
  connected to the lowest speed;
* the closed loop at one point: eigenvalues and their unstable count, mode shapes and the
  DOF that dominates a mode (:func:`eigenvalues`, :func:`n_unstable`, :func:`mode_info`,
  :func:`dominant_dof`), and the steady state of the trim (:class:`SteadyState`: the steady
  aerodynamic lift and moment and the trimmed gaps, forces, currents);
* eigenvalues followed over speed (:func:`track`) and :func:`margins_vs_speed`, the
  ``margins.nc`` Dataset.

Units: speeds km/h, gaps m, forces N, currents A, moments N m, eigenvalues 1/s and rad/s;
lift upward positive, pitching moment and pitch nose-up positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import xarray as xr

from ..design.crossings import UNSTABLE_TOL
from ..design.linearise import LinearPlant, linearize
from ..design.loop import Loop, closed_loop_eigenvalues
from ..design.modes import DOF_LABELS, closed_loop_modes, dominant_dof
from ..design.margins import margins
from ..errors import EquilibriumError, MaglevError, ParameterError
from ..physics import parameters as prm
from ..physics.model import Model

__all__ = ["MARGIN_VARS", "DOF_LABELS", "loop_gains", "study_loop", "Point", "Scan",
           "scan_grid", "eigenvalues", "n_unstable", "mode_info", "dominant_dof",
           "SteadyState", "steady_state", "track", "margins_vs_speed", "progress_bar",
           "ascii_text"]

#: the margin variables of ``margins.nc`` (names as in :class:`~maglev_ctrl.design.margins.Margins`)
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
#: the other per-speed variables of ``margins.nc``: name -> (units, long_name)
_EXTRA_ATTRS = {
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


def ascii_text(text) -> str:
    """``text`` as ASCII (other characters replaced by ``?``), for files and reports."""
    return str(text).encode("ascii", "replace").decode("ascii")


def progress_bar(iterable=None, *, desc: str, progress: bool | None, **kw):
    """A tqdm bar that disappears when done; ``progress`` None: shown on a terminal only."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, leave=False,
                disable=None if progress is None else not progress, **kw)


# ---- the loop studied ---------------------------------------------------------------------------

def loop_gains(params: prm.Parameters, gains: dict | None = None) -> dict:
    """The PI(D) gains of the loop studied: ``params.controller`` with ``gains`` overriding
    (keys kp, ki, kd; gap_gain, gap_rate_gain change the gap-feedback part of the plant).
    Units: Kp V m/A, Ki V m/(A s), Kd V m s/A, g_h A/m per m, g_d A s/m per m."""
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


def study_loop(params: prm.Parameters, gains: dict | None) -> tuple[prm.Parameters, dict, float]:
    """``(params with the gains in, the gains, the derivative filter time constant in s)``:
    what every study function starts from."""
    from ..physics.model import require_one_gain_set

    require_one_gain_set(params.controller, "the stability study")
    params = _with_gains(params, gains)
    return params, loop_gains(params), params.controller.derivative_filter_s


# ---- operating points and the branch ---------------------------------------------------------------

@dataclass
class Point:
    """One operating point: the plant (None when no trim exists) and why not."""

    speed_kmh: float
    plant: LinearPlant | None
    status: str = "ok"          # ok | no_trim | other_branch
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.plant is not None and self.status == "ok"


class Scan:
    """Linearisations of one model over speed, cached; the operating branch is the one
    connected to the lowest speed asked for: a trim found above a speed where none exists
    is another equilibrium branch (the trim's Newton starts from the standstill guess and can
    land on it, e.g. a nose-down state under a downward load) and is flagged, not used."""

    def __init__(self, params: prm.Parameters, aero: bool, at: str):
        self.params, self.aero, self.at = params, aero, at
        self.model = Model(params)
        self._cache: dict[float, Point] = {}
        self.branch_end: float = math.inf   # lowest speed known to have no trim

    def _compute(self, v: float) -> Point:
        try:
            pl = linearize(self.model, float(v), self.at, aero=self.aero)
        except EquilibriumError as exc:
            return Point(v, None, "no_trim", ascii_text(exc))
        except MaglevError as exc:
            if "out of range" in str(exc) or "choose one of" in str(exc):
                raise
            return Point(v, None, "no_trim", ascii_text(exc))
        pl.speed_kmh = float(v)
        return Point(v, pl)

    def point(self, v: float) -> Point:
        """The operating point at ``v`` km/h (``other_branch`` above the branch's end)."""
        v = float(round(v, 9))
        pt = self._cache.get(v)
        if pt is None:
            pt = self._cache[v] = self._compute(v)
            if not pt.ok and pt.status == "no_trim":
                self.branch_end = min(self.branch_end, v)
        if pt.plant is not None and v > self.branch_end:
            return Point(v, None, "other_branch",
                         f"a trim exists at {v:g} km/h but no trim exists at "
                         f"{self.branch_end:g} km/h below it: it is another equilibrium "
                         "branch, not reachable by accelerating from the operating point")
        return pt

    def walk(self, speeds) -> list[Point]:
        """Points in increasing speed (so that the branch end is known before it matters)."""
        return [self.point(v) for v in sorted(speeds)]


def scan_grid(speeds: np.ndarray, step: float) -> np.ndarray:
    """The speeds asked for (km/h, increasing), with points added so that no interval
    exceeds ``step`` km/h."""
    pts = [speeds[0]]
    for a, b in zip(speeds[:-1], speeds[1:]):
        n = max(1, int(math.ceil((b - a) / step - 1e-9)))
        pts.extend(a + (b - a) * np.arange(1, n + 1) / n)
    return np.round(np.array(pts), 6)


# ---- the closed loop at one point ----------------------------------------------------------------

def eigenvalues(pl: LinearPlant, g: dict, tf: float, factor: float = 1.0) -> np.ndarray:
    """Closed-loop eigenvalues (1/s) with ``factor`` times the PI(D) gains ``g``;
    ``tf``: derivative filter time constant (s)."""
    return closed_loop_eigenvalues(pl, Loop(), factor * g["kp"], factor * g["ki"],
                                   factor * g["kd"], tf)


def n_unstable(ev: np.ndarray) -> int:
    """The number of eigenvalues with Re > ``UNSTABLE_TOL``."""
    return int(np.sum(ev.real > UNSTABLE_TOL))


def mode_info(pl: LinearPlant, g: dict, tf: float):
    """Eigenvalues, eigenvectors (columns), per mode whether it is an uncoupled girder mode,
    and the closed loop's state names (:func:`~maglev_ctrl.design.modes.closed_loop_modes`)."""
    m = closed_loop_modes(pl, g, tf)
    return m.eigenvalues, m.vectors, m.uncoupled, m.names


@dataclass(frozen=True)
class SteadyState:
    """The steady state at a trim: the steady aerodynamic load and the trimmed extremes."""

    lift_N: float               # steady aerodynamic lift, upward positive
    moment_Nm: float            # steady aerodynamic pitching moment, nose-up positive
    lift_to_weight: float       # lift / vehicle weight
    gap_min_m: float
    gap_max_m: float
    force_min_N: float          # smallest trimmed magnet force
    force_max_N: float
    current_min_A: float        # signed: < 0 is a reversed current
    pitch_body_deg: float       # trimmed car-body pitch (angle of attack), nose up
    heave_frame_m: float        # trimmed levitation-frame heave, up

    @property
    def load(self) -> str:
        """The load in words, e.g. ``"upward lift, nose-down moment"``."""
        lift, moment = self.lift_N, self.moment_Nm
        return (("upward" if lift > 0 else "downward" if lift < 0 else "no") + " lift, "
                + ("nose-up" if moment > 0 else "nose-down" if moment < 0 else "no") + " moment")


def _steady_loads(model: Model, pl: LinearPlant) -> tuple[float, float]:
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
    return float(d[0] + d[2]), float(d[1] + d[3])


def steady_state(model: Model, pl: LinearPlant) -> SteadyState:
    """The :class:`SteadyState` of the trim of ``pl`` (a plant of ``model``)."""
    tr = pl.trim
    lift, moment = _steady_loads(model, pl)
    return SteadyState(
        lift_N=lift, moment_Nm=moment, lift_to_weight=lift / model.weight_N,
        gap_min_m=float(tr.h.min()), gap_max_m=float(tr.h.max()),
        force_min_N=float(tr.G.min()), force_max_N=float(tr.G.max()),
        current_min_A=float(tr.i.min()), pitch_body_deg=math.degrees(float(tr.qv[3])),
        heave_frame_m=float(tr.qv[0]))


# ---- margins over speed -----------------------------------------------------------------------------

def track(eigs: list[np.ndarray | None]) -> np.ndarray:
    """Eigenvalues per speed re-ordered so that each column follows one mode: at the first
    speed sorted by real part (largest first), then |imag|; afterwards each eigenvalue is
    assigned to the nearest one of the last valid speed (minimum total relative distance).
    Speeds without eigenvalues (None) are NaN rows."""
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


@dataclass
class _Row:
    """One speed of ``margins.nc``: its status, and at a trim its values and eigenvalues."""

    status: str
    reason: str
    values: dict | None = None       # the MARGIN_VARS and _EXTRA_ATTRS variables
    eig: np.ndarray | None = None


def _row(model: Model, pt: Point, g: dict, tf: float) -> _Row:
    """Margins, eigenvalues and steady state at one operating point."""
    if not pt.ok:
        return _Row(pt.status, pt.reason)
    pl = pt.plant
    m = margins(pl, Loop(), g["kp"], g["ki"], g["kd"], tf)
    ev, _, uncoupled, _ = mode_info(pl, g, tf)
    ss = steady_state(model, pl)
    values = {k: getattr(m, k) for k in MARGIN_VARS}
    values["max_real_eig_vehicle"] = float(ev[~uncoupled].real.max())
    values.update({f.name: getattr(ss, f.name) for f in fields(ss)})
    return _Row(pt.status, pt.reason, values, ev)


def _margins_dataset(speeds: np.ndarray, rows: list[_Row]) -> xr.Dataset:
    """``margins.nc`` without its global attributes."""
    n = len(speeds)
    cols = {k: np.full(n, np.nan) for k in (*MARGIN_VARS, *_EXTRA_ATTRS)}
    n_unst = np.full(n, -1, dtype=np.int32)
    for i, r in enumerate(rows):
        if r.values is not None:
            for k, x in r.values.items():
                cols[k][i] = x
            n_unst[i] = n_unstable(r.eig)
    tracked = track([r.eig for r in rows])
    ds = xr.Dataset(
        {k: (("speed_kmh",), cols[k], _MARGIN_ATTRS[k]) for k in MARGIN_VARS},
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
    for k, (u, ln) in _EXTRA_ATTRS.items():
        ds[k] = (("speed_kmh",), cols[k], dict(units=u, long_name=ln))
    ds["status"] = (("speed_kmh",), np.array([r.status for r in rows], dtype=object),
                    dict(long_name="ok | no_trim (no trimmed equilibrium: EquilibriumError) | "
                         "other_branch (a trim above a speed without one)"))
    ds["reason"] = (("speed_kmh",), np.array([r.reason for r in rows], dtype=object),
                    dict(long_name="why a speed has no margins"))
    return ds


def margins_vs_speed(params: prm.Parameters, speeds_kmh, *, gains: dict | None = None,
                     aero: bool = True, at: str = "approach", progress: bool | None = None,
                     scan_step_kmh: float = 5.0) -> xr.Dataset:
    """Margins and closed-loop eigenvalues of the tuned loop at each speed (km/h).

    At each speed: ``linearize(model, speed, at, aero=aero)`` about that speed's trimmed
    equilibrium, the loop closed with ``gains`` (default ``params.controller`` kp, ki, kd;
    ``gains`` overrides any of them), :func:`~maglev_ctrl.design.margins.margins` (gm_lower,
    gm_upper, pm_deg, delay_margin_s, ms, max_real_eig) and the closed-loop eigenvalues
    (``eig_real`` 1/s, ``eig_imag`` rad/s on a ``mode`` dim, each column following one mode
    over speed, see :func:`track`), with the steady state of the trim (lift up and moment
    nose-up positive, smallest gap, force and current). Speeds without a trim are NaN with
    ``status`` and ``reason``.

    The operating branch is the trim connected to the lowest speed: the trim is also
    computed between the speeds asked for (steps of at most ``scan_step_kmh``), and a trim
    above a speed without one is flagged ``other_branch`` (see :class:`Scan`).

    ``progress``: tqdm bar over speeds (None: shown on a terminal only).
    """
    params, g, tf = study_loop(params, gains)
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    if speeds.size == 0:
        raise ParameterError("speeds: at least one speed is needed")
    scan = Scan(params, aero, at)
    if len(speeds) > 1:    # trims between the speeds asked for: where the operating branch ends
        scan.walk(scan_grid(speeds, scan_step_kmh))
    rows = []
    bar = progress_bar(speeds, desc="margins", unit="speed", progress=progress)
    for v in bar:
        bar.set_postfix_str(f"{v:g} km/h")
        rows.append(_row(scan.model, scan.point(v), g, tf))
    bar.close()
    ds = _margins_dataset(speeds, rows)
    ds.attrs.update(_attrs(scan, g))
    return ds


def _attrs(scan: Scan, g: dict) -> dict:
    """The global attributes of ``margins.nc``: the loop, the operating point, the load."""
    params, model = scan.params, scan.model
    c = params.controller
    return dict(
        title="stability margins of the EMS levitation loop vs speed",
        loop=Loop().name, kp=g["kp"], ki=g["ki"], kd=g["kd"], gap_gain=g["gap_gain"],
        gap_rate_gain=g["gap_rate_gain"], derivative_filter_s=c.derivative_filter_s,
        loop_delay_s=c.loop_delay_s, pade_order=c.pade_order,
        gain_units="Kp V m/A, Ki V m/(A s), Kd V m s/A, g_h A/m per m, g_d A s/m per m",
        operating_point=scan.at, aero=int(bool(scan.aero)), aero_scale=params.aero.scale,
        aero_table=ascii_text(model.table.source), weight_N=float(model.weight_N),
        nominal_gap_m=params.magnet.nominal_gap_m, contact_gap_m=params.magnet.contact_gap_m,
        eigenvalue_order="each mode column is followed over speed by nearest-eigenvalue "
                         "assignment; ordered at the lowest trimmed speed by real part",
    )
