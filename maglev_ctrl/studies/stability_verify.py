"""Nonlinear verification of a critical speed: runs just below and just above it, side by
side with the linear prediction.

This module owns:

* the runs: the parameters of a verification run on the rail the linearisation sees
  (:func:`verification_params`, with :data:`PERTURBATION_PSD_FACTOR`), the speeds to run at
  (far enough apart for the unstable side to grow visibly) and one run's summary;
* the growth-rate estimate: the deviation of the quantity dominating the crossing mode,
  demodulated at the mode's frequency for a flutter (:func:`_signal`), and the envelope
  growth rate and amplitude ratio over windows (:func:`_growth`);
* :func:`verify_critical_speed`, the verdict for one :class:`CriticalSpeed` (lock-up: a
  static boundary; eigenvalue crossings: growth against the eigenvalue's real part).

Units: speeds km/h, times s, growth rates 1/s, frequencies rad/s, gaps m, currents A.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from ..errors import EquilibriumError
from ..physics import parameters as prm
from ..physics.model import Model
from .stability_critical import CriticalSpeed
from .stability_scan import DOF_LABELS, Scan, ascii_text, eigenvalues, n_unstable, study_loop

__all__ = ["PERTURBATION_PSD_FACTOR", "verification_params", "verify_critical_speed"]

#: the rail irregularity's PSD level is scaled by this in the runs that verify an eigenvalue
#: crossing (amplitude x 1e-3, ~1 um rms): a small perturbation, so that the runs test the
#: linear prediction and not the nonlinear forced response
PERTURBATION_PSD_FACTOR = 1e-6

#: longest and shortest crossing run (s), and the e-folds the unstable side should grow by
_T_MAX, _T_MIN, _E_FOLDS = 20.0, 2.0, 6.0


# ---- the runs ---------------------------------------------------------------------------------------

def verification_params(params: prm.Parameters, at: str, *, speed_kmh: float, T: float,
                        irregularity: bool = True, dt: float | None = None) -> prm.Parameters:
    """A run of about ``T`` s at ``speed_kmh`` on the rail the linearisation sees: for the
    approach a rigid rail (one rigid span and a rigid run-out); for ``midspan`` flexible
    spans all the way (as many as the run needs, at most 1000). ``irregularity``: the rail
    irregularity at :data:`PERTURBATION_PSD_FACTOR` of its PSD level (else none); ``dt``:
    the time step (s; default the parameters')."""
    g, s, v = params.guideway, params.simulation, params.vehicle
    extent = (v.n_magnets - 1) * v.magnet_spacing_m
    if at == "approach":
        length = g.span_length_m + s.approach_m + extent
        over = {"simulation.departure_m": max(0.0, round(speed_kmh / 3.6 * T - length, -1)),
                "guideway.model": "rigid", "guideway.n_spans": 1}
    else:
        n = int(math.ceil((speed_kmh / 3.6 * T - s.approach_m - extent) / g.span_length_m))
        over = {"simulation.departure_m": 0.0, "guideway.n_spans": int(np.clip(n, g.n_spans, 1000))}
    over["irregularity.enabled"] = bool(irregularity)
    if irregularity:
        over["irregularity.psd_amplitude"] = params.irregularity.psd_amplitude * PERTURBATION_PSD_FACTOR
    if dt is not None:
        over["simulation.dt_s"] = dt
    return params.replace(**over)


def _run(model: Model, v: float, aero: bool) -> dict:
    """One run at ``v`` km/h summarised (``run``: the RunResult, None without a trim)."""
    from ..solvers.simulate import simulate

    try:
        run = simulate(model, float(v), aero=aero)
    except EquilibriumError as exc:
        return dict(speed_kmh=float(v), status="no_trim", message=ascii_text(exc), run=None)
    s = run.summary
    return dict(speed_kmh=float(v), status=s.status, message=ascii_text(s.message),
                gap_min_m=s.gap_min, gap_max_m=s.gap_max,
                current_min_A=float(run.dataset.current.min()),
                duration_s=float(run.dataset.time[-1]), steps=s.steps, run=run)


def _pick_below_above(scan: Scan, cs: CriticalSpeed, g: dict, tf: float, dv_min: float = 1.0):
    """Verification speeds: just below and just above, far enough apart that the unstable
    side grows visibly within a run of at most ``_T_MAX`` s (at most 10 % of the speed away,
    at least ``dv_min`` / 4 km/h); with the eigenvalues nearest the crossing one there.
    None: no trimmed speeds on both sides."""
    lam_cr = cs.eigenvalue

    def nearest(v):
        pt = scan.point(v)
        if not pt.ok:
            return None
        ev = eigenvalues(pt.plant, g, tf)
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


# ---- growth of a deviation ------------------------------------------------------------------------------

def _signal(ds: xr.Dataset, dof: str, omega: float = 0.0, smooth_s: float = 0.5
            ) -> tuple[np.ndarray, np.ndarray, str]:
    """The run's deviation from its trimmed start in the quantity that dominates the mode
    (a vehicle DOF, the fluxes or the gaps; several channels: the largest), measured apart
    from the broadband forced response: for an oscillatory mode (``omega`` > 0, rad/s) its
    amplitude at ``omega`` (the deviation demodulated at ``omega`` and averaged over about
    20 periods), for a real mode the deviation averaged over ``smooth_s`` (longer than the
    periods the rail forces); either window at most 1/16 of the run."""
    t = ds.time.values
    if dof in DOF_LABELS:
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


def _growth_phase(amp: np.ndarray) -> slice:
    """The windows the growth rate is fitted over: the longest run of windows each > 1.2 x
    the one before (above the forced-response floor, before any saturation); otherwise all
    windows after the first."""
    grow = amp[1:] > 1.2 * amp[:-1]
    best, run = (0, 0), None
    for i, gflag in enumerate(grow, start=1):
        if gflag:
            run = (run[0], i) if run else (i, i)
            if run[1] - run[0] > best[1] - best[0]:
                best = run
        else:
            run = None
    return slice(best[0], best[1] + 1) if best[1] - best[0] >= 1 else slice(1, len(amp))


def _growth(t: np.ndarray, s: np.ndarray, n_win: int = 8) -> dict:
    """Envelope of a deviation in ``n_win`` windows: the ratio of the last to the second
    window maximum, and the growth rate (1/s, least squares on the log of the window maxima
    over the growth phase, see :func:`_growth_phase`)."""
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
    sel = _growth_phase(amp)
    rate = float(np.polyfit(mid[sel], np.log(amp[sel]), 1)[0])
    i0, i1 = sel.start, sel.stop - 1
    return dict(growth_rate_1_s=rate, amplitude_ratio=float(amp[-1] / amp[1]),
                fit_from_s=float(mid[i0]), fit_to_s=float(mid[i1]),
                fit_amplitude_ratio=float(amp[i1] / amp[i0]),
                window_max=amp.tolist(), window_mid_s=mid.tolist())


# ---- the verdicts ------------------------------------------------------------------------------------------

def _verify_lock_up(params: prm.Parameters, cs: CriticalSpeed, *, aero: bool, at: str) -> dict:
    """Runs of 1 s from the trim without irregularity 1 km/h outside the bracket: confirmed
    when the run below keeps the boundary's quantity and the run above cannot."""
    contact = params.magnet.contact_gap_m
    dv = 1.0
    below, above = cs.bracket_kmh[0] - dv, cs.bracket_kmh[1] + dv
    model = Model(verification_params(params, at, speed_kmh=cs.speed_kmh, T=1.0,
                                      irregularity=False))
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
    }
    key, limit, pred_below, pred_above = holds[cs.kind]

    def held(r):
        if cs.kind == "no-trim":
            return r["status"] != "no_trim"
        return r["status"] == "ok" and r.get(key) is not None and r[key] > limit

    ok_below = held(rb)
    fails_above = ra["status"] in ("ContactError", "no_trim") or not held(ra)
    note = ""
    if cs.kind == "force-zero" and ra["status"] == "ok":
        note = ("above, the run holds the trim with a reversed current in that magnet: the "
                "model's force kappa0 gamma^2 still attracts with a negative current (the ideal "
                "amplifier), so it does not lock; a two-quadrant chopper (a finite "
                "magnet.voltage_limit_V) could not supply it")
    return dict(method="runs from the trim without rail irregularity (a static boundary: "
                       "only the steady load acts)",
                below=rb, above=ra, confirmed=bool(ok_below and fails_above), note=note,
                linear_prediction=dict(below=pred_below, above=pred_above))


def _crossing_run(model: Model, cs: CriticalSpeed, v: float, lam: complex, *, aero: bool,
                  wavelength_max_m: float) -> dict:
    """One crossing run at ``v`` km/h (linear eigenvalue ``lam`` there): its summary, the
    deviation's growth and the linear growth over the fitted windows."""
    omega = cs.omega_rad_s or 0.0
    r = _run(model, v, aero)
    run = r.pop("run")
    r["linear_eigenvalue"] = [lam.real, lam.imag]
    r["linear_growth_rate_1_s"] = lam.real
    if run is not None:
        t, s, sig = _signal(run.dataset, cs.dof, omega, max(0.5, 10 * wavelength_max_m / (v / 3.6)))
        gr = _growth(t, s)
        r.update(signal=sig, max_deviation=float(np.max(s)), **gr)
        if gr.get("fit_from_s") is not None:
            span = gr["fit_to_s"] - gr["fit_from_s"]
            r["linear_fit_amplitude_ratio"] = float(math.exp(min(lam.real * span, 700.0)))
    return r


def _verify_crossing(params: prm.Parameters, cs: CriticalSpeed, *, g: dict, tf: float,
                     aero: bool, at: str, scan: Scan) -> dict:
    """Runs just below and above an eigenvalue crossing, with the small perturbation, long
    enough for ~``_E_FOLDS`` e-folds on the unstable side; see :func:`verify_critical_speed`."""
    picked = _pick_below_above(scan, cs, g, tf)
    if picked is None:
        return dict(method="none", confirmed=False,
                    note="no trimmed speeds on both sides of the crossing to run from")
    below, above, lb, la = picked
    unstable_rate = max(lb.real, la.real)
    T = float(np.clip(_E_FOLDS / max(unstable_rate, 1e-9), _T_MIN, _T_MAX))
    omega = cs.omega_rad_s or 0.0
    dt = params.simulation.dt_s if omega <= 0 else min(params.simulation.dt_s, 2 * math.pi / omega / 10)
    model = Model(verification_params(params, at, speed_kmh=cs.speed_kmh, T=T, dt=dt))
    method = (f"runs of about {T:.3g} s on the "
              f"{'rigid approach rail' if at == 'approach' else 'flexible girders (the vehicle passes over them: the frozen midspan point is quasi-static)'} from the "
              f"trim, dt {dt * 1e3:.3g} ms, with the rail irregularity at "
              f"{math.sqrt(PERTURBATION_PSD_FACTOR):g} of its amplitude as a small perturbation")
    res = {side: _crossing_run(model, cs, v, lam, aero=aero,
                               wavelength_max_m=params.irregularity.wavelength_max_m)
           for side, v, lam in (("below", below, lb), ("above", above, la))}
    for side, v in (("below", below), ("above", above)):
        ev = eigenvalues(scan.point(v).plant, g, tf)
        res[side]["linear_max_real_eig"] = float(ev.real.max())
        res[side]["linear_unstable"] = n_unstable(ev)
    out = dict(method=method, offset_kmh=float(above - cs.speed_kmh), below=res["below"],
               above=res["above"])
    return out | _crossing_verdict(cs, res, lb=lb, la=la, T=T)


def _crossing_verdict(cs: CriticalSpeed, res: dict, *, lb: complex, la: complex, T: float) -> dict:
    """``confirmed`` (None: not applicable or inconclusive, with a note) and the unstable
    side: the unstable side grows (amplitude ratio > 3, or contact / non-convergence) and
    the stable side completes without growing."""
    if min(cs.n_before, cs.n_after) > 0:
        return dict(confirmed=None,
                    note=(f"the loop is already unstable on both sides ({cs.n_before} -> "
                          f"{cs.n_after} unstable eigenvalues): another mode crossed at a lower "
                          "speed, so the runs show the growth of the leading mode (compare with "
                          "linear_max_real_eig), not of this crossing alone"))
    unstable_rate = max(lb.real, la.real)
    unstable_side = "above" if la.real > lb.real else "below"
    stable_side = "below" if unstable_side == "above" else "above"
    u, s_ = res[unstable_side], res[stable_side]
    if unstable_rate * T < 2.0:
        return dict(unstable_side=unstable_side, confirmed=None,
                    note=(f"inconclusive: within 10 % of the critical speed the unstable side "
                          f"grows at only {unstable_rate:.3g} 1/s, {unstable_rate * T:.2g} "
                          f"e-folds over the {T:.3g} s run"))
    grows = u["status"] in ("ContactError", "ConvergenceError") or (
        u.get("amplitude_ratio") is not None and u["amplitude_ratio"] > 3.0)
    calm = s_["status"] == "ok" and s_.get("amplitude_ratio") is not None and s_["amplitude_ratio"] < 3.0
    return dict(unstable_side=unstable_side, confirmed=bool(grows and calm))


def verify_critical_speed(params: prm.Parameters, cs: CriticalSpeed, *, gains: dict | None = None,
                          aero: bool = True, at: str = "approach", scan: Scan | None = None
                          ) -> dict:
    """Nonlinear runs just below and just above a critical speed, side by side with the
    linear prediction.

    Eigenvalue crossings: runs from the trim on the rail the linearisation sees, with the
    rail irregularity scaled down to a small perturbation (:data:`PERTURBATION_PSD_FACTOR`),
    long enough for the unstable side to grow by ~``_E_FOLDS`` e-folds; the deviation of the
    quantity dominating the crossing mode (demodulated at the mode's frequency for a
    flutter) is compared between the two speeds (envelope growth rate in 1/s and amplitude
    ratio against the eigenvalue's real part). Confirmed when the unstable side grows
    (amplitude ratio > 3, or contact / non-convergence) and the stable side completes
    without growing.

    Lock-up: a static boundary; runs of 1 s from the trim without irregularity (only the
    steady load acts). Confirmed when the run below keeps every gap above the contact gap
    and the run above cannot hold it (contact, or no trim to start from).

    ``scan``: the :class:`~maglev_ctrl.studies.stability_scan.Scan` the critical speed was
    found on (its linearisations are reused); default a new one.
    """
    params, g, tf = study_loop(params, gains)
    if cs.eigenvalue is None:
        return _verify_lock_up(params, cs, aero=aero, at=at)
    return _verify_crossing(params, cs, g=g, tf=tf, aero=aero, at=at,
                            scan=scan or Scan(params, aero, at))
