"""Critical speeds: where the levitation loop loses (or regains) stability as speed grows, or
the suspension locks up, and the first of them over aero scale x controller gain.

This module owns:

* :data:`FAILURE_MODES` (Wu et al. 2021) and :class:`CriticalSpeed`, one critical speed as
  ``critical_speeds.json`` writes it;
* the eigenvalue crossings of the imaginary axis, located by bisection on speed on the
  number of unstable closed-loop eigenvalues and classified (real: divergence; complex
  pair: flutter) with the mode that crosses (:func:`eigen_crossings`);
* lock-up from the trim: the smallest trimmed force reaching zero, the smallest trimmed gap
  reaching the contact gap, the trim ceasing to exist, and why (:func:`lock_up`);
* :func:`find_critical_speeds`, both searches over a speed range (not verified: the
  verification runs are :mod:`.stability_verify`'s), and :func:`critical_speed_map`, the
  first critical speed over (aero scale, factor on the whole controller).

Units: speeds km/h, eigenvalues 1/s and rad/s, gaps m, forces N, moments N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from ..design.linearise import LinearPlant
from ..physics import parameters as prm
from .stability_scan import (Point, Scan, dominant_dof, eigenvalues, mode_info, n_unstable,
                             progress_bar, scan_grid, steady_state, study_loop)

__all__ = ["FAILURE_MODES", "WU_MODE", "CriticalSpeed", "eigen_crossings", "lock_up",
           "find_critical_speeds", "critical_speed_map"]

#: failure modes as Wu et al. (2021) name them, by the ``kind`` that produces them
FAILURE_MODES = {
    "flutter": "dynamic instability",
    "divergence": "static instability",
    "force-zero": "lock-up",
    "steady-contact": "lock-up",
    "no-trim": "lock-up",
}
#: Wu et al.'s numbering of the failure modes
WU_MODE = {"dynamic instability": "i", "static instability": "ii", "lock-up": "iii"}
_OMEGA_REAL = 1e-6          # rad/s: a crossing eigenvalue with |Im| below this is real


@dataclass
class CriticalSpeed:
    """A speed where stability is lost (or regained) or the suspension locks up.

    ``speed_kmh`` (km/h) is the middle of ``bracket_kmh``, where the search located it;
    ``eigenvalue`` (1/s + j rad/s) is the crossing eigenvalue (None for lock-up);
    ``n_before`` / ``n_after``: unstable eigenvalues below / above; ``steady``: the steady
    state there (lift_N up, moment_Nm nose-up, lift_to_weight, load, gap_min_m,
    force_min_N, current_min_A, pitch_body_deg); ``verification``: the nonlinear runs'
    result (:func:`~maglev_ctrl.studies.stability_verify.verify_critical_speed`).
    """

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


def _where(a: float, b: float) -> tuple[float, tuple[float, float]]:
    """(speed, bracket) of an event located in [a, b] km/h, as reported."""
    return round(0.5 * (a + b), 3), (round(a, 4), round(b, 4))


def _steady_summary(scan: Scan, pl: LinearPlant) -> dict:
    """The steady state at a critical speed as :attr:`CriticalSpeed.steady` holds it."""
    s = steady_state(scan.model, pl)
    return dict(lift_N=s.lift_N, moment_Nm=s.moment_Nm, lift_to_weight=s.lift_to_weight,
                load=s.load, gap_min_m=s.gap_min_m, force_min_N=s.force_min_N,
                current_min_A=s.current_min_A, pitch_body_deg=s.pitch_body_deg)


# ---- eigenvalue crossings -------------------------------------------------------------------------

def _crossing(scan: Scan, pl: LinearPlant, gg: dict, tf: float, *, a: float, b: float,
              ca: int, cb: int) -> CriticalSpeed:
    """The crossing located in [a, b] (unstable counts ``ca``, ``cb``) classified on ``pl``,
    the plant in it, with the gains ``gg``."""
    ev, vec, _, names = mode_info(pl, gg, tf)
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
    dof, desc = dominant_dof(pl, vec[:, j], names)
    mode = desc + ("" if real else f", {abs(lam.imag) / (2 * math.pi):.3g} Hz")
    return CriticalSpeed(*_where(a, b), kind, mode,
                         "destabilising" if cb > ca else "stabilising", lam, ca, cb, dof,
                         _steady_summary(scan, pl))


def eigen_crossings(scan: Scan, pts: list[Point], *, g: dict, tf: float, tol: float,
                    factor: float = 1.0, first_only: bool = False) -> list[CriticalSpeed]:
    """Every crossing of the imaginary axis between consecutive trimmed speeds of ``pts``,
    located by bisection on speed to ``tol`` km/h using the number of unstable closed-loop
    eigenvalues, with ``factor`` times the gains ``g`` (``tf``: derivative filter, s).
    ``first_only``: stop at the first destabilising one."""
    out = []
    counts = {}

    def count(v):
        pt = scan.point(v)
        if not pt.ok:
            return ("no trim",)
        key = round(v, 9)
        if key not in counts:
            counts[key] = n_unstable(eigenvalues(pt.plant, g, tf, factor))
        return counts[key]

    ok = [p for p in pts if p.ok]
    gg = {k: factor * g[k] for k in ("kp", "ki", "kd")}
    for pa, pb in zip(ok[:-1], ok[1:]):
        if count(pa.speed_kmh) == count(pb.speed_kmh):
            continue
        a, b = _bisect(count, pa.speed_kmh, pb.speed_kmh, tol)
        ca, cb = count(a), count(b)
        if not (isinstance(ca, int) and isinstance(cb, int)):
            continue                      # the trim ceases inside: reported as lock-up
        pm = scan.point(0.5 * (a + b))
        pl = pm.plant if pm.ok else scan.point(b).plant
        cs = _crossing(scan, pl, gg, tf, a=a, b=b, ca=ca, cb=cb)
        out.append(cs)
        if first_only and cs.destabilising:
            break
    return out


# ---- lock-up ---------------------------------------------------------------------------------------

def _no_trim_diagnosis(scan: Scan, pl: LinearPlant, g: dict, tf: float) -> str:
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
    lam = float(np.min(np.abs(eigenvalues(pl, g, tf))))
    if lam < 0.05:
        return (f"a closed-loop eigenvalue reaches zero at the last trim (|lambda| = "
                f"{lam:.2g} 1/s): the equilibrium branch folds (static instability)" + beyond)
    return (f"the last trim has open gaps (smallest {hmin * 1e3:.3g} mm)"
            f" and no eigenvalue near zero (smallest |lambda| {lam:.3g} 1/s)"
            ": not a fold; the trim's Newton (started from the standstill state) finds no "
            "equilibrium above, which may be a limit of the solver rather than of the physics" + beyond)


def _located(scan: Scan, kind: str, a: float, b: float, *, magnet, note: str) -> CriticalSpeed:
    """A lock-up located in [a, b]; ``magnet(trim)``: the index of the magnet concerned."""
    pl = scan.point(a).plant
    k = int(magnet(pl.trim))
    last = scan.model.layout.n_magnets - 1
    mode = f"magnet {k + 1}" + (" (front)" if k == 0 else " (rear)" if k == last else "")
    return CriticalSpeed(*_where(a, b), kind, mode, "-", steady=_steady_summary(scan, pl),
                         note=note)


def _trim_ends(scan: Scan, pts: list[Point], ok: list[Point], *, tol: float, g: dict,
               tf: float) -> tuple[float, CriticalSpeed | None]:
    """The last trimmed speed of the operating branch and, when the trim ceases in the
    range, the ``no-trim`` lock-up between it and the first speed without a trim."""
    end = next((p for p in pts if not p.ok and p.speed_kmh > ok[0].speed_kmh), None)
    if end is None:
        return ok[-1].speed_kmh, None
    lo = max(p.speed_kmh for p in ok if p.speed_kmh < end.speed_kmh)
    a, b = _bisect(lambda v: scan.point(v).ok, lo, end.speed_kmh, tol)
    reason = scan.point(b).reason or scan.point(end.speed_kmh).reason
    cs = _located(scan, "no-trim", a, b, magnet=lambda tr: np.argmin(tr.h),
                  note="no trimmed equilibrium above (" + reason.rstrip(".") + "); "
                  + _no_trim_diagnosis(scan, scan.point(a).plant, g, tf))
    return a, cs


def lock_up(scan: Scan, pts: list[Point], *, tol: float, g: dict, tf: float) -> list[CriticalSpeed]:
    """Lock-up along the operating branch, each located to ``tol`` km/h: where the smallest
    trimmed magnet force falls to zero (the current of some magnet reaches zero: beyond it
    the trim needs a reversed current, a push an attractive magnet cannot give), where the
    smallest trimmed gap reaches the contact gap, and where the trim stops existing (the
    gains ``g`` and ``tf`` only serve to tell why)."""
    contact = scan.params.magnet.contact_gap_m
    out = []
    ok = [p for p in pts if p.ok]
    if not ok:
        return out

    def state(v):
        pt = scan.point(v)
        return pt.plant.trim if pt.ok else None

    hi_ok, ceased = _trim_ends(scan, pts, ok, tol=tol, g=g, tf=tf)
    if ceased is not None:
        out.append(ceased)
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
        out.append(_located(scan, kind, a, b, magnet=arg, note=note))
    return out


def find_critical_speeds(scan: Scan, speeds: np.ndarray, *, g: dict, tf: float,
                         scan_step_kmh: float, tol_kmh: float) -> list[CriticalSpeed]:
    """Eigenvalue crossings and lock-up over ``[min(speeds), max(speeds)]`` (km/h, unique and
    increasing), scanned in steps of at most ``scan_step_kmh`` and located to ``tol_kmh``;
    in increasing speed, not verified."""
    pts = scan.walk(scan_grid(speeds, scan_step_kmh) if len(speeds) > 1 else speeds)
    found = (eigen_crossings(scan, pts, g=g, tf=tf, tol=tol_kmh)
             + lock_up(scan, pts, tol=tol_kmh, g=g, tf=tf))
    found.sort(key=lambda c: c.speed_kmh)
    return found


# ---- the sensitivity map -----------------------------------------------------------------------------

def _first_critical(scan: Scan, pts: list[Point], lk: list[CriticalSpeed], *, g: dict,
                    tf: float, factor: float, tol: float) -> tuple[float, str] | None:
    """(speed, kind) of the first critical speed with ``factor`` on the gains, given the
    first lock-up ``lk`` (empty: none); None: none in the range."""
    p0 = next((p for p in pts if p.ok), None)
    if p0 is None:
        return None
    if n_unstable(eigenvalues(p0.plant, g, tf, factor)) > 0:
        return p0.speed_kmh, "unstable at the lowest speed"
    cr = [c for c in eigen_crossings(scan, pts, g=g, tf=tf, tol=tol, factor=factor, first_only=True)
          if c.destabilising]
    cands = [(c.speed_kmh, c.kind) for c in cr[:1]] + ([(lk[0].speed_kmh, lk[0].kind)] if lk else [])
    return min(cands) if cands else None


def critical_speed_map(params: prm.Parameters, aero_scales, gain_factors, speeds_kmh, *,
                       gains: dict | None = None, aero: bool = True, at: str = "approach",
                       scan_step_kmh: float = 10.0, tol_kmh: float = 0.01,
                       progress: bool | None = None) -> xr.Dataset:
    """The first critical speed (km/h) over (aero scale, factor on the whole controller).

    ``aero.scale = s`` scales both coefficient tables; the factor multiplies Kp, Ki (and Kd),
    the same factor the gain margins are expressed in. The first critical speed is the lowest
    speed of ``[min(speeds), max(speeds)]`` at which the loop stops being stable: the lowest
    speed itself if it is unstable there, a destabilising eigenvalue crossing, or lock-up
    (which does not depend on the PI gains: the trim holds the flux error at zero). NaN: none
    in the range. The speeds are scanned in steps of at most ``scan_step_kmh`` and every
    event located to ``tol_kmh``.
    """
    params, g, tf = study_loop(params, gains)
    scales = np.asarray(aero_scales, dtype=float)
    factors = np.asarray(gain_factors, dtype=float)
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    grid = scan_grid(speeds, scan_step_kmh) if len(speeds) > 1 else speeds
    first = np.full((len(scales), len(factors)), np.nan)
    kind = np.full((len(scales), len(factors)), "none", dtype=object)
    lock = np.full(len(scales), np.nan)
    lock_kind = np.full(len(scales), "none", dtype=object)
    bar = progress_bar(total=len(scales) * len(factors), desc="critical-speed map",
                       progress=progress)
    for i, s in enumerate(scales):
        scan = Scan(params.replace(**{"aero.scale": float(s)}), aero, at)
        pts = scan.walk(grid)
        lk = lock_up(scan, pts, tol=tol_kmh, g=g, tf=tf)
        if lk:
            lk = [min(lk, key=lambda c: c.speed_kmh)]
            lock[i], lock_kind[i] = lk[0].speed_kmh, lk[0].kind
        for j, f in enumerate(factors):
            bar.update(1)
            fc = _first_critical(scan, pts, lk, g=g, tf=tf, factor=f, tol=tol_kmh)
            if fc is not None:
                first[i, j], kind[i, j] = fc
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
