"""The paper study's checks of its own numbers: the failed runs, the step-size check and
whether the study's step is fine enough.

* :func:`sweep_failures`: the runs of a sweep that did not complete (which, why, when),
  from its ``status`` and its ``summary.json``; :func:`confirm_contacts` re-runs the
  contacts at dt/2 (a contact that disappears is an artifact of the step);
* :func:`step_size_check`: the maxima and gaps at dt, dt/2, dt/4, aero on and off, at a
  few speeds (a run that fails is recorded, its values are None, nothing is divided by a
  value that was not reached); :func:`ratio_rows`: the aero-on / aero-off ratios of the
  same; errors against the Richardson extrapolation of dt/2 and dt/4 (second order);
* :func:`step_errors`: the step error at dt of each figure (the largest over the checked
  speeds; None when the check could not measure it where the sweep needs it), which
  :func:`~maglev_ctrl.studies.paper_verdicts.judge` compares with each verdict's margin;
* :func:`step_flag`: whether dt is coarser than the figures need (an error above
  :data:`STEP_TOLERANCE`, a failure that is an artifact of the step, or the resolution
  rule of :mod:`maglev_ctrl.solvers.resolution` when that module exists), the step
  they need, and a one-line warning.

A response not reached (None, NaN, 0) and a run with an error are treated alike: no value.
"""

from __future__ import annotations

import json
import math
import re
from functools import partial
from pathlib import Path

import numpy as np

from ..errors import MaglevError
from .paper_verdicts import figure_label, status_names

__all__ = ["STEP_TOLERANCE", "STEP_QUANTITIES", "STUDY_ACCURACY", "converged_step",
           "sweep_failures", "confirm_contacts",
           "step_size_check", "ratio_rows", "fallback_speeds", "step_errors", "step_flag"]

#: relative error at dt above which a figure (Figs. 6-7, the aero ratio) needs a finer step
STEP_TOLERANCE = 0.01
#: the quantities the step-size check compares (m/s^2, m)
STEP_QUANTITIES = ("a_v_max", "a_mid_max_departure", "gap_min", "gap_max")
#: what the figures draw
FIGURE_QUANTITIES = ("a_v_max", "a_mid_max_departure")
DIVS = (1, 2, 4)
#: contacts re-run at dt/2 at most
CONFIRM_MAX = 8
#: observed orders (log2 of the error at dt over the error at dt/2) taken as the asymptotic
#: range of the second-order scheme; outside it the extrapolation is not trusted unless the
#: error at dt is below :data:`NOISE_ERROR`
ORDER_RANGE = (1.0, 4.0)
#: an error at dt this small (relative) is taken as it is whatever the observed order
NOISE_ERROR = 0.0025

_TIME = re.compile(r"\bt = ([-+0-9.eE]+) s")


def _reached(x) -> float | None:
    """A response as a float, or None when not reached (None, NaN, inf, 0, not a number)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) and x != 0.0 else None


def _time_of(reason: str) -> float | None:
    """The first ``t = ... s`` of a failure's message, s (None: none)."""
    m = _TIME.search(reason or "")
    return float(m.group(1)) if m else None


def _failure(part: str, speed, aero: bool, dt: float, exc, seed=None) -> dict:
    """A failed run as the study reports it (speed km/h, dt s, time s of the failure)."""
    msg = " ".join(str(exc).split())
    t = getattr(exc, "time_s", None)
    return dict(part=part, speed_kmh=float(speed), aero="on" if aero else "off", seed=seed,
                dt_s=float(dt), status=type(exc).__name__, reason=msg,
                time_s=float(t) if t is not None else _time_of(msg))


# ---- failed runs ------------------------------------------------------------------------------

def sweep_failures(ds, folder: Path | None, part: str, dt: float) -> list[dict]:
    """The runs of a sweep that did not complete: ``part`` (which sweep of the study),
    speed km/h, aero, seed, dt s, status, reason (from ``folder/summary.json`` when it
    has one, else the status) and the time of the failure, s (from the reason; None if it
    names none), sorted by speed."""
    reasons = {}
    try:
        for f in json.loads((Path(folder) / "summary.json").read_text())["failed"]:
            reasons[(float(f["speed_kmh"]), str(f["aero"]), int(f["seed"]))] = str(f["reason"])
    except (OSError, TypeError, ValueError, KeyError):
        pass
    names = status_names(ds)
    dims = ds["status"].dims
    out = []
    for idx in np.ndindex(names.shape):
        if names[idx] == "ok":
            continue
        c = {d: ds[d].values[i] for d, i in zip(dims, idx)}
        seed = int(c["seed"]) if "seed" in c else None
        status = str(names[idx])
        reason = reasons.get((float(c["speed_kmh"]), str(c["aero"]), seed), status)
        if reason.startswith(status + ": ") or reason.startswith("MaglevError: "):
            reason = reason.split(": ", 1)[1]
        out.append(dict(part=part, speed_kmh=float(c["speed_kmh"]), aero=str(c["aero"]),
                        seed=seed, dt_s=float(dt), status=status, reason=reason,
                        time_s=_time_of(reason)))
    return sorted(out, key=lambda f: (f["speed_kmh"], f["aero"]))


def _run(model, speed: float, aero: bool, dt: float):
    """``(summary, None)`` of a completed run, or ``(None, error)``."""
    from ..solvers.simulate import simulate

    try:
        run = simulate(model, speed, aero=aero, dt=dt, record=False)
    except MaglevError as exc:
        return None, exc
    if run.error is not None:
        return None, run.error
    if getattr(run.summary, "status", "ok") != "ok":
        return None, MaglevError(run.summary.message or run.summary.status)
    return run.summary, None


def confirm_contacts(params, failures: list[dict], dt: float) -> None:
    """Re-run each contact of ``failures`` (at most :data:`CONFIRM_MAX`) at dt/2; set its
    ``at_half_step``: "contact" (the contact is real), "completes" (an artifact of the step)
    or the status of another failure."""
    from ..physics.model import Model

    models = {}
    for f in [f for f in failures if f["status"] == "ContactError"][:CONFIRM_MAX]:
        seed = f.get("seed")
        if seed not in models:
            p = params if seed is None else params.replace(**{"irregularity.seed": int(seed)})
            models[seed] = Model(p)
        _, err = _run(models[seed], f["speed_kmh"], f["aero"] == "on", dt / 2)
        name = None if err is None else type(err).__name__
        f["at_half_step"] = ("completes" if err is None else
                             "contact" if name == "ContactError" else name)


# ---- the step-size check ----------------------------------------------------------------------

def _converged(values: dict, why: dict) -> dict:
    """A quantity at dt/1, dt/2, dt/4 (``values``: div -> value or None), its Richardson
    extrapolation, the relative errors and the observed order; None where not known, with
    ``undetermined`` saying why. ``asymptotic``: the observed order is in
    :data:`ORDER_RANGE` (or the error is below :data:`NOISE_ERROR`); if not, the
    extrapolation and the errors are not trusted."""
    q = {f"dt/{d}": values[d] for d in DIVS}
    missing = [d for d in DIVS if values[d] is None]
    f1, f2, f4 = (values[d] for d in DIVS)
    ref = None if missing else f4 + (f4 - f2) / 3.0            # Richardson, p = 2
    if missing or not ref:
        q.update(extrapolated=None, error={f"dt/{d}": None for d in DIVS}, observed_order=None,
                 undetermined="; ".join(f"dt/{d}: {why.get(d) or 'not reached'}" for d in missing)
                 or "the extrapolation is 0")
        return q
    q["extrapolated"] = ref
    q["error"] = {f"dt/{d}": abs(values[d] / ref - 1) for d in DIVS}
    e1, e2 = abs(f1 - ref), abs(f2 - ref)
    order = math.log2(e1 / e2) if e1 > 0 and e2 > 0 else float("nan")
    q["observed_order"] = order
    q["asymptotic"] = bool(q["error"]["dt/1"] <= NOISE_ERROR
                           or ORDER_RANGE[0] <= order <= ORDER_RANGE[1])
    return q


def _step_run(model, speed: float, aero: bool, dt: float) -> tuple:
    """One run of the step-size check: ``(values, None)``, the :data:`STEP_QUANTITIES` of a
    completed run (:func:`_reached`), or ``(None, failure)`` (:func:`_failure`)."""
    s, err = _run(model, speed, aero, dt)
    if err is not None:
        return None, _failure("step-size check", speed, aero, dt, err)
    return {q: _reached(getattr(s, q, None)) for q in STEP_QUANTITIES}, None


def step_size_check(params, speeds, dt: float, model=None, parallel: bool = True) -> list[dict]:
    """The study's quantities at dt, dt/2, dt/4 (dt in s), aero on and off, at each speed
    (km/h): one row per (speed, aero), aero on first, with ``speed_kmh``, ``aero`` (bool),
    ``failed`` (the runs that did not complete) and for each of :data:`STEP_QUANTITIES`
    (m/s^2, m) the values, the extrapolation, the relative errors and the observed order
    (:func:`_converged`). ``model``: ``Model(params)`` if already built. ``parallel``: the
    runs are shared with a forked process, the finest steps first
    (:func:`~maglev_ctrl.design.jobs.run_jobs`: the same numbers as one by one here)."""
    from ..design.jobs import Job, run_jobs
    from ..physics.model import Model

    model = Model(params) if model is None else model
    cases = [(float(v), aero, d) for v in speeds for aero in (True, False) for d in DIVS]
    got = run_jobs([Job("", [(c, partial(_step_run, model, c[0], c[1], dt / c[2]))])
                    for c in sorted(cases, key=lambda c: (-c[2], c[0]))], parallel=parallel)
    rows = []
    for v in speeds:
        for aero in (True, False):
            values, why, failed = {}, {}, []
            for d in DIVS:
                values[d], fail = got[(float(v), aero, d)]
                if fail is not None:
                    failed.append(fail)
                    t = fail["time_s"]
                    why[d] = fail["status"] + ("" if t is None else f" at t = {t:.4g} s")
            row = dict(speed_kmh=float(v), aero=aero, failed=failed)
            for q in STEP_QUANTITIES:
                row[q] = _converged({d: None if values[d] is None else values[d][q]
                                     for d in DIVS}, why)
            rows.append(row)
    return rows


def ratio_rows(rows: list[dict]) -> list[dict]:
    """The aero-on / aero-off ratios of the figures at each checked speed where both rows
    exist: ``speed_kmh`` and for each of a_v_max and a_mid_max_departure the ratio at each
    step, its extrapolation, errors and observed order (:func:`_converged`)."""
    by = {(r["speed_kmh"], r["aero"]): r for r in rows}
    out = []
    for v in sorted({r["speed_kmh"] for r in rows}):
        on, off = by.get((v, True)), by.get((v, False))
        if on is None or off is None:
            continue
        row = dict(speed_kmh=v)
        for q in FIGURE_QUANTITIES:
            vals, why = {}, {}
            for d in DIVS:
                a, b = on[q][f"dt/{d}"], off[q][f"dt/{d}"]
                vals[d] = a / b if a is not None and b is not None else None
                if vals[d] is None:
                    why[d] = "aero on or off has no value"
            row[q] = _converged(vals, why)
        out.append(row)
    return out


def fallback_speeds(rows: list[dict], completed) -> list[float]:
    """For each checked speed whose run fails at dt (so the check cannot measure the step
    error there), the highest speed of ``completed`` (km/h: the sweep's speeds where every
    run completed) below it that is not checked yet."""
    checked = {r["speed_kmh"] for r in rows}
    bad = sorted({r["speed_kmh"] for r in rows if r["failed"] and r["a_v_max"]["dt/1"] is None})
    out = []
    for v in bad:
        cand = [float(s) for s in completed if s < v and s not in checked and s not in out]
        if cand:
            out.append(max(cand))
    return out


# ---- what the check says about the study's step ----------------------------------------------

def _error_entry(quantity: str, aero: str, items: list) -> dict:
    """The step error at dt of one figure: the largest over the checked speeds; None when
    a speed the sweep needs has no error (``items``: (speed, quantity dict, the sweep's run
    failed there too))."""
    known, unknown, skipped = [], [], []
    for v, q, skip in items:
        e = q["error"]["dt/1"]
        if e is not None and not q.get("asymptotic", True):
            unknown.append((v, f"not converging as dt^2 (observed order "
                               f"{q['observed_order']:.2f}, values {q['dt/1']:.4g}, "
                               f"{q['dt/2']:.4g}, {q['dt/4']:.4g} at dt, dt/2, dt/4)"))
        elif e is not None:
            known.append((e, v))
        elif skip:
            skipped.append(v)
        else:
            unknown.append((v, q.get("undetermined", "")))
    entry = dict(quantity=quantity, aero=aero, error=None, speed_kmh=None, reason="",
                 skipped_kmh=skipped)
    if unknown:
        v, why = unknown[0]
        entry.update(speed_kmh=v, reason=f"the step-size check at {v:g} km/h: {why}")
    elif not known:
        entry["reason"] = ("the step-size check ran only at speeds where the sweep's runs fail"
                           if skipped else "not checked")
    else:
        entry["error"], entry["speed_kmh"] = max(known)
    return entry


def step_errors(rows: list[dict], ratios: list[dict], sweep_failed=()) -> dict:
    """``(quantity, aero)`` -> the step error at dt (:func:`_error_entry`), aero "on",
    "off", "any" (both) and "ratio" (aero-on / aero-off). A speed whose check fails where
    the sweep's run fails too (``sweep_failed``: (speed km/h, aero) pairs) is skipped: the
    verdicts do not use that run."""
    failed = set(sweep_failed)
    out = {}
    for q in STEP_QUANTITIES:
        items = {a: [(r["speed_kmh"], r[q], (r["speed_kmh"], a) in failed)
                     for r in rows if r["aero"] == (a == "on")] for a in ("on", "off")}
        for a in ("on", "off"):
            out[(q, a)] = _error_entry(q, a, items[a])
        out[(q, "any")] = _error_entry(q, "any", items["on"] + items["off"])
    for q in FIGURE_QUANTITIES:
        out[(q, "ratio")] = _error_entry(q, "ratio", [
            (r["speed_kmh"], r[q], any((r["speed_kmh"], a) in failed for a in ("on", "off")))
            for r in ratios])
    return out


def _needed(dt: float, q: dict, tol: float) -> float:
    """The step a quantity needs for ``tol``: the largest of dt, dt/2, dt/4 within it, else
    dt/4 scaled by the second-order rule; dt/8 (below dt/4, a bound) when the check is not
    in its asymptotic range."""
    if not q.get("asymptotic", True):
        return dt / 8
    for d in DIVS:
        if q["error"][f"dt/{d}"] <= tol:
            return dt / d
    return dt / 4 * math.sqrt(tol / q["error"]["dt/4"])


#: what the study's default step keeps every figure within (issue 12: 1 % of converged)
STUDY_ACCURACY = 0.01


def converged_step(params, speeds_kmh=(100.0, 300.0, 500.0, 700.0),
                   accuracy: float = STUDY_ACCURACY) -> tuple[float, str]:
    """The study's default time step (s) and what sets it: the largest "nice" step
    (:func:`nice_step`) not above :func:`~maglev_ctrl.solvers.resolution.step_advice` at
    ``accuracy`` at any of ``speeds_kmh`` (km/h); ``params.simulation.dt_s`` itself when
    it is that fine already. Paper preset with the girder modes
    pre-warped (``simulation.girder_period_match``): 0.5 ms, set by the car body's
    shortest rail wavelength at 700 km/h (0.57 ms; the girder's peak sampling needs
    0.77 ms); plain Newmark: 0.1 ms (mode 3's period error, 0.19 ms)."""
    from ..physics.model import Model
    from ..solvers.resolution import step_advice

    model = Model(params)
    advice = min((step_advice(model, v, accuracy=accuracy) for v in speeds_kmh),
                 key=lambda a: a.dt_max_s)
    dt = params.simulation.dt_s
    if not math.isfinite(advice.dt_max_s) or dt <= advice.dt_max_s:
        return dt, "the parameters' own step (fine enough)"
    return nice_step(advice.dt_max_s), advice.reason


def nice_step(x: float) -> float:
    """The largest 1, 2, 2.5 or 5 x 10^k not above ``x`` (s)."""
    k = math.floor(math.log10(x))
    return max(m * 10.0 ** k for m in (1, 2, 2.5, 5) if m * 10.0 ** k <= x * (1 + 1e-12))


def _items(rows: list[dict], ratios: list[dict], dt: float, tol: float) -> list[dict]:
    """Each figure quantity at each checked speed with its error at dt (known ones)."""
    out = []
    for r in [*rows, *ratios]:
        aero = "ratio" if "aero" not in r else ("on" if r["aero"] else "off")
        for q in FIGURE_QUANTITIES:
            c = r[q]
            if c["error"]["dt/1"] is not None:
                ok = c.get("asymptotic", True)
                spread = abs(c["dt/1"] / c["dt/4"] - 1)
                out.append(dict(quantity=q, aero=aero, speed_kmh=r["speed_kmh"],
                                error=c["error"]["dt/1"] if ok else spread,
                                asymptotic=ok, value=c["dt/1"], finest=c["dt/4"],
                                order=c["observed_order"],
                                converged=c["extrapolated"] if ok else None,
                                needed_s=_needed(dt, c, tol)))
    return out


def _artifacts(rows: list[dict], dt: float) -> tuple[list, list]:
    """Checked runs that fail at dt but complete at a finer step (artifacts of the step),
    and those that fail at every step."""
    arts, always = [], []
    for r in rows:
        if not r["failed"] or r["a_v_max"]["dt/1"] is not None:
            continue
        first = r["failed"][0]
        fine = [d for d in DIVS[1:] if r["a_v_max"][f"dt/{d}"] is not None]
        base = dict(speed_kmh=r["speed_kmh"], aero="on" if r["aero"] else "off",
                    status=first["status"], time_s=first["time_s"])
        if fine:
            arts.append(dict(base, completes_at_s=dt / fine[0]))
        else:
            always.append(base)
    return arts, always


def step_flag(rows: list[dict], ratios: list[dict], dt: float, advice: list | None = None,
              tol: float = STEP_TOLERANCE) -> dict:
    """Is the study's step ``dt`` (s) coarser than its figures need?

    Returns ``too_coarse``, ``dt_s``, ``tolerance``, ``exceed`` and ``within`` (each figure
    quantity at each checked speed: error at dt above / within ``tol``, its value, the
    converged value, the step it needs, s; for one not converging as dt^2 the error is the
    spread between dt and dt/4), ``unconverged`` (those not converging), ``artifacts``
    (runs failing at dt, completing
    finer), ``always_failing``, ``advice`` (the rule of ``solvers.resolution``: speed,
    dt_max_s, reason; None if that module is not there), ``dt_needed_s`` (None: dt is fine),
    ``suggest_s`` (a round step below it) and ``message`` (one line, "" when fine)."""
    items = _items(rows, ratios, dt, tol)
    exceed = sorted([i for i in items if i["error"] > tol], key=lambda i: -i["error"])
    unconverged = [i for i in items if not i["asymptotic"]]
    arts, always = _artifacts(rows, dt)
    adv_bad = [a for a in (advice or []) if dt > a["dt_max_s"]]
    needs = ([i["needed_s"] for i in exceed] + [a["completes_at_s"] for a in arts]
             + [a["dt_max_s"] for a in adv_bad])
    needed = min(needs) if needs else None
    parts = [f"{figure_label((i['quantity'], i['aero']))} {i['error']:.1%} off at "
             f"{i['speed_kmh']:g} km/h" if i["asymptotic"] else
             f"{figure_label((i['quantity'], i['aero']))} not converging at {i['speed_kmh']:g} "
             f"km/h ({i['value']:.4g} at dt, {i['finest']:.4g} at dt/4)" for i in exceed[:3]]
    if parts:
        parts[-1] += f" (tolerance {tol:.0%})"
    parts += [f"the run at {a['speed_kmh']:g} km/h aero {a['aero']} fails ({a['status']}) but "
              f"completes at dt = {a['completes_at_s'] * 1e3:g} ms" for a in arts[:2]]
    parts += [f"solvers.resolution asks for dt <= {a['dt_max_s'] * 1e3:.3g} ms at "
              f"{a['speed_kmh']:g} km/h ({a['reason']})" for a in adv_bad[:1]]
    again = any(not i["asymptotic"] for i in exceed)
    message = "" if needed is None else (
        f"dt = {dt * 1e3:g} ms is coarser than the study's figures need: " + "; ".join(parts)
        + "; use " + ("at most" if again else "about")
        + f" {needed * 1e3:.3g} ms (--dt {nice_step(needed):g})"
        + (" and check again: not every figure converges at the steps checked" if again
           else ""))
    return dict(too_coarse=needed is not None, dt_s=dt, tolerance=tol, exceed=exceed,
                within=[i for i in items if i["error"] <= tol and i["asymptotic"]],
                unconverged=unconverged, artifacts=arts,
                always_failing=always, advice=advice, dt_needed_s=needed,
                suggest_s=None if needed is None else nice_step(needed), message=message)
