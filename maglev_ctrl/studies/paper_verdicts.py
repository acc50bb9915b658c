"""The paper study's verdicts on the paper's four claims, from the sweep's numbers.

Each claim is a conjunction of *conditions* (:class:`Condition`): a stated comparison of
one of the study's figures with a threshold or with another figure, its *margin* (the
smallest relative change of that figure that would flip the comparison, -) and the runs it
needs. A condition is **unknown** when

* it needs a run that failed (contact, non-convergence, numerical error: the sweep's
  ``status``; its reason and time come from the study, :mod:`.paper_checks`), or
* the step error of its figure (the step-size check's error at the study's ``dt``) is not
  known, or is larger than its margin: the step alone could flip it.

A claim **does not hold** when a known condition fails (however the unknown ones turn
out), is **undetermined** when no known condition fails but one is unknown, and **holds**
when every condition passes (three-valued, Kleene conjunction). Each verdict keeps
``holds`` (True / False / None for undetermined), adds ``state`` ("holds", "does not hold",
"undetermined") and ``reason``, and lists its conditions.

Margins, to first order in the relative change ``e`` of the figures: ``a > c`` (``c`` a
fixed threshold) flips at ``e = |a - c| / a``; ``a > b`` (both figures) at ``|a - b| /
(a + b)``; a rank correlation above a threshold at the smallest ``e`` for which one of the
perturbation patterns of :func:`rank_margin` moves it across (an estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from . import paper_ensemble as ens

__all__ = ["CLAIMS", "BANDS", "STATES", "Condition", "judge", "claim_verdicts", "band_ratios",
           "status_names", "rank_margin", "figure_label", "failed_keys", "table_effect"]

CLAIMS = {
    1: "The Z-N-tuned PI controller keeps the vehicle levitated at every speed (100-700 km/h).",
    2: "The car-body a_v,max grows with speed.",
    3: "Aerodynamic forces amplify a_v,max, especially above 600 km/h.",
    4: "The departure girder's a_max with and without aero are almost identical below "
       "600 km/h and differ above.",
}

#: the 100 km/h speed bands of the aero-on / aero-off ratios, km/h ([lo, hi))
BANDS = [(100, 200), (200, 300), (300, 400), (400, 500), (500, 600), (600, 700.01)]

#: a verdict's states
STATES = ("holds", "does not hold", "undetermined")

#: failures that decide claim 1 by themselves (the vehicle touched the rail, or no levitated
#: equilibrium exists); other failures (non-convergence, numerical errors) leave it open
PHYSICAL_FAILURES = ("ContactError", "EquilibriumError")

_QUANTITY = {"a_v_max": "a_v,max (Fig. 6)", "a_mid_max_departure": "girder a_max (Fig. 7)",
             "gap_min": "the smallest gap", "gap_max": "the largest gap"}


def figure_label(key: tuple) -> str:
    """``(quantity, aero)`` as text: "girder a_max (Fig. 7), aero on", "... aero-on /
    aero-off ratio", "... aero on and off"."""
    q, aero = key
    tail = {"ratio": "aero-on / aero-off ratio", "any": "aero on and off"}.get(aero, f"aero {aero}")
    return f"{_QUANTITY.get(q, q)}, {tail}"


# ---- the sweep's numbers ------------------------------------------------------------------------

def _sel(ds: xr.Dataset, var: str, aero: str) -> xr.DataArray:
    """``var`` of the aero-on or aero-off runs against speed (mean over the seeds)."""
    da = ds[var].sel(aero=aero)
    if "seed" in da.dims:
        da = da.mean("seed")
    return da


def _aero_ratio(ds: xr.Dataset, var: str) -> xr.DataArray:
    """aero-on / aero-off ratio of ``var`` against speed (-): the mean over the seeds of the
    per-seed (paired) ratios, failed runs left out (NaN where every seed failed)."""
    r = ens.paired_ratio(ds, var)
    return xr.DataArray(ens.mean_over_seeds(r.values), dims=("speed_kmh",),
                        coords=dict(speed_kmh=r.speed_kmh.values))


def band_ratios(ds: xr.Dataset, var: str) -> list[dict]:
    """The aero-on / aero-off ratio of ``var`` per 100 km/h band, from the per-seed band
    means (:func:`~maglev_ctrl.studies.paper_ensemble.band_samples`; a seed with a failed
    run in the band is left out).

    Returns one dict per band that has a completed seed: ``band`` ("100-200", km/h),
    ``mean_ratio`` (mean over the seeds), ``ci_lo``, ``ci_hi`` (its confidence interval,
    :func:`~maglev_ctrl.studies.paper_ensemble.interval`; equal to the mean for one seed),
    ``seeds`` (seeds used), ``seeds_total``, ``min_ratio``, ``max_ratio`` (-: over the band's
    speeds of the seed-mean ratio) and ``n`` (speeds in the band)."""
    pr = ens.paired_ratio(ds, var)
    mean_curve = _aero_ratio(ds, var)
    out = []
    for lo, hi in BANDS:
        iv = ens.interval(ens.band_samples(pr, lo, hi))
        r = mean_curve.where((mean_curve.speed_kmh >= lo) & (mean_curve.speed_kmh < hi), drop=True)
        r = r[np.isfinite(r.values)]
        if iv["n"]:
            out.append(dict(band=f"{lo}-{int(hi)}", mean_ratio=iv["mean"], ci_lo=iv["lo"],
                            ci_hi=iv["hi"], seeds=iv["n"], seeds_total=pr.sizes["seed"],
                            min_ratio=float(r.min()), max_ratio=float(r.max()), n=int(r.size)))
    return out


def _spearman(x, y) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = np.asarray(x)[ok], np.asarray(y)[ok]
    if len(x) < 3:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def status_names(ds: xr.Dataset) -> np.ndarray:
    """The sweep's run statuses as names ("ok", "ContactError", ...), same shape."""
    st = ds["status"]
    if st.dtype.kind in "iu":
        names = np.array(str(st.attrs["flag_meanings"]).split())
        codes = list(np.asarray(st.attrs["flag_values"]).ravel())
        return np.vectorize(lambda c: names[codes.index(c)])(st.values)
    return st.values.astype(str)


def failed_keys(failures: list[dict]) -> dict:
    """``(speed km/h, aero)`` -> a description of the failed run(s) there."""
    out = {}
    for f in failures:
        at = "" if f.get("time_s") is None else f" at t = {f['time_s']:.4g} s"
        out.setdefault((float(f["speed_kmh"]), str(f["aero"])),
                       f"the run at {f['speed_kmh']:g} km/h aero {f['aero']} ({f['status']}{at})")
    return out


def _failures_from_status(ds: xr.Dataset) -> list[dict]:
    """The failed runs as the dataset's ``status`` alone tells (no reason, no time)."""
    names = status_names(ds)
    dims = ds["status"].dims
    out = []
    for idx in np.ndindex(names.shape):
        if names[idx] != "ok":
            c = {d: ds[d].values[i] for d, i in zip(dims, idx)}
            out.append(dict(speed_kmh=float(c["speed_kmh"]), aero=str(c["aero"]),
                            seed=int(c["seed"]) if "seed" in c else None,
                            status=str(names[idx]), reason=str(names[idx]), time_s=None))
    return out


def _not_reached(ds: xr.Dataset, var: str) -> dict:
    """``(speed km/h, aero)`` -> description, where a run that completed has no ``var``
    (not reached: NaN in the sweep)."""
    dims = ds["status"].dims
    names = xr.DataArray(status_names(ds), dims=dims, coords={d: ds[d] for d in dims})
    out = {}
    for v in ds.speed_kmh.values:
        for a in ds.aero.values:
            x = np.asarray(ds[var].sel(speed_kmh=v, aero=a).values, float)
            ok = np.asarray(names.sel(speed_kmh=v, aero=a).values) == "ok"
            if np.any(~np.isfinite(x)) and np.all(ok):
                out[(float(v), str(a))] = (f"the run at {v:g} km/h aero {a} (it completed "
                                           f"without a value of {var}: not reached)")
    return out


# ---- conditions and their judgement -----------------------------------------------------------

@dataclass
class Condition:
    """One comparison a claim rests on.

    ``passes``: its outcome on the completed runs (None: no data to evaluate it, ``why``
    says why); ``margin``: the smallest relative change of ``figure`` that flips it, -;
    ``figure``: the ``(quantity, aero)`` whose step error applies (None: none);
    ``needs``: the ``(speed km/h, aero)`` runs it rests on; ``interval``: the ensemble
    statistic it compares (mean, lo, hi, n, method, threshold, op, outcome; None: none)."""

    text: str
    passes: bool | None
    margin: float = math.inf
    figure: tuple | None = None
    needs: tuple = ()
    why: str = ""
    interval: dict | None = None


def _condition_state(c: Condition, failed: dict, step_errors: dict | None) -> tuple:
    """``("pass" | "fail" | "unknown", cause, detail)``: why unknown, in words shared by
    the conditions with the same cause, and what is this condition's own (its margin)."""
    missing = [failed[k] for k in c.needs if k in failed]
    if missing:
        more = f" and {len(missing) - 2} more" if len(missing) > 2 else ""
        return "unknown", f"needs {', '.join(missing[:2])}{more}", ""
    if c.passes is None:
        return "unknown", c.why, ""
    se = step_errors.get(c.figure) if (step_errors is not None and c.figure) else None
    if se is not None:
        if se["error"] is None:
            return "unknown", (f"the step error of {figure_label(c.figure)} is not known "
                               f"({se['reason']})"), ""
        if se["error"] > c.margin:
            return "unknown", (f"the step error of {figure_label(c.figure)} at the study's dt "
                               f"({se['error']:.2%} at {se['speed_kmh']:g} km/h) exceeds the "
                               "margin to the threshold"), f" (margin {c.margin:.2%})"
    return ("pass" if c.passes else "fail"), "", ""


def judge(conditions: list[Condition], failed: dict | None = None,
          step_errors: dict | None = None) -> dict:
    """A claim's verdict from its conditions (see module docstring).

    Parameters
    ----------
    conditions : the claim's conditions
    failed : ``(speed km/h, aero)`` -> description of the failed runs (:func:`failed_keys`)
    step_errors : ``(quantity, aero)`` -> ``dict(error, speed_kmh, reason)``: the relative
        step error at the study's dt (error None: not known); None: no step-error test

    Returns ``state``, ``holds`` (True / False / None), ``reason`` (the failing conditions,
    or why it is undetermined), ``margin`` (the verdict's margin, -: the smallest of the
    conditions' when it holds, the largest of the failing ones' when it does not, None
    when undetermined), ``step_error`` (the largest step error of the figures it rests on,
    None: not known or not tested) and ``conditions`` (text, state, margin, figure,
    step_error, reason of each)."""
    failed = failed or {}
    rows, causes = [], {}
    for c in conditions:
        state, cause, detail = _condition_state(c, failed, step_errors)
        se = (step_errors or {}).get(c.figure) if c.figure else None
        rows.append(dict(text=c.text, state=state, margin=c.margin,
                         figure=figure_label(c.figure) if c.figure else None,
                         step_error=None if se is None else se["error"],
                         reason=f"{cause}{detail}" if cause else "", interval=c.interval))
        if state == "unknown":
            causes.setdefault(cause, []).append(c.text + detail)
    fails = [r for r in rows if r["state"] == "fail"]
    if fails:
        state, reason = "does not hold", "fails: " + "; ".join(r["text"] for r in fails)
        margin = max(r["margin"] for r in fails)
    elif causes:
        state, margin = "undetermined", None
        reason = "; ".join(f"{', '.join(texts)}: {cause}" for cause, texts in causes.items())
    else:
        state, reason = "holds", ""
        margin = min((r["margin"] for r in rows), default=math.inf)
    errs = [r["step_error"] for r in rows if r["figure"]]
    step_error = None if not errs or any(e is None for e in errs) else max(errs)
    return dict(state=state, holds={"holds": True, "does not hold": False}.get(state),
                reason=reason, margin=margin, step_error=step_error, conditions=rows)


def _above(a: float, c: float) -> float:
    """Margin of ``a > c`` (``c`` fixed): the relative change of ``a`` that reaches ``c``."""
    return abs(a - c) / abs(a) if a else 0.0


def _larger(a: float, b: float) -> float:
    """Margin of ``a > b`` (both figures): the relative change of both that swaps them."""
    return abs(a - b) / (abs(a) + abs(b)) if (a or b) else 0.0


def _rank_patterns(n: int) -> np.ndarray:
    """+-1 patterns (rows): a step down after each index, its opposite, and alternations."""
    i = np.arange(n)
    steps = np.array([np.where(i < k, 1.0, -1.0) for k in range(1, n)])
    alt = np.where(i % 2 == 0, 1.0, -1.0)
    return np.vstack([steps, -steps, alt, -alt])


def _rank_corr_rows(y: np.ndarray) -> np.ndarray:
    """Spearman rank correlation of each row of ``y`` with its index."""
    r = np.argsort(np.argsort(y, axis=1), axis=1).astype(float)
    x = np.arange(y.shape[1], dtype=float)
    rc, xc = r - r.mean(axis=1, keepdims=True), x - x.mean()
    return (rc @ xc) / np.sqrt((rc ** 2).sum(axis=1) * (xc ** 2).sum())


def rank_margin(y, threshold: float) -> float:
    """Margin of "Spearman rank correlation of ``y`` (ordered by speed) > ``threshold``":
    the smallest relative change ``e`` (bisection) for which ``y (1 + e s)`` crosses the
    threshold for one of the patterns ``s`` of a step down after each speed, a step up, or
    alternating signs; inf if none does for ``e`` < 1. An estimate: other patterns could
    cross sooner."""
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if len(y) < 3:
        return 0.0
    base = _rank_corr_rows(y[None, :])[0] > threshold
    pats = _rank_patterns(len(y))

    def flips(e: float) -> bool:
        return bool(np.any((_rank_corr_rows(y * (1 + e * pats)) > threshold) != base))

    lo, hi = 0.0, 0.999
    if not flips(hi):
        return math.inf
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if flips(mid) else (mid, hi)
    return hi


# ---- the four claims --------------------------------------------------------------------------

def _num(x, spec: str) -> str:
    return "-" if x is None or not np.isfinite(x) else format(x, spec)


def _failure_condition(f: dict) -> Condition:
    """Claim 1's condition for one failed run: a contact or a missing equilibrium decides
    it (unless the same run completes at dt/2), a numerical failure leaves it open."""
    at = "" if f.get("time_s") is None else f" at t = {f['time_s']:.4g} s"
    seed = "" if f.get("seed") is None else f", seed {f['seed']}"
    text = f"the run at {f['speed_kmh']:g} km/h aero {f['aero']}{seed} failed ({f['status']}{at})"
    half = f.get("at_half_step")
    physical = f["status"] in PHYSICAL_FAILURES
    if physical and half in (None, "contact", f["status"]):
        return Condition(text + (", also at dt/2" if half else ""), False)
    if half == "completes":
        return Condition(text, None, why="at dt/2 the same run completes: the failure is an "
                                         "artifact of the step")
    if physical:
        return Condition(text, None, why=f"at dt/2 the same run fails otherwise ({half})")
    return Condition(text, None, why="a numerical failure, not the vehicle's: whether it stays "
                                     "levitated there is not known")


def _claim_1(ds: xr.Dataset, h0: float, failures: list[dict]) -> tuple[list, str]:
    conds = [_failure_condition(f) for f in failures]
    lo, hi = ds.gap_min.values, ds.gap_max.values
    have = bool(np.isfinite(lo).any() and np.isfinite(hi).any())
    gmin = float(np.nanmin(lo)) if have else math.nan
    gmax = float(np.nanmax(hi)) if have else math.nan
    if have:
        conds += [Condition(f"smallest gap {gmin * 1e3:.2f} mm > 0.5 h0", bool(gmin > 0.5 * h0),
                            _above(gmin, 0.5 * h0), ("gap_min", "any")),
                  Condition(f"largest gap {gmax * 1e3:.2f} mm < 1.5 h0", bool(gmax < 1.5 * h0),
                            _above(gmax, 1.5 * h0), ("gap_max", "any"))]
    else:
        conds.append(Condition("every gap in [0.5 h0, 1.5 h0]", None, why="no run completed"))
    n = ds.status.size
    ev = (f"{n - len(failures)} of {n} runs completed; gaps {_num(gmin * 1e3, '.2f')}-"
          f"{_num(gmax * 1e3, '.2f')} mm against h0 = {h0 * 1e3:g} mm"
          + (f"; {len(failures)} runs failed" if failures else ""))
    return conds, ev


def _ivtxt(iv: dict) -> str:
    """" [lo, hi]" of an interval of two or more seeds, "" otherwise."""
    return f" [{iv['lo']:.4g}, {iv['hi']:.4g}]" if iv["n"] >= 2 else ""


def _iv_condition(text: str, iv: dict, threshold: float, op: str, margin_of, figure,
                  needs: tuple, what: str) -> Condition:
    """A condition on an ensemble statistic: passes when the whole interval ``iv`` is on
    the side ``op`` of ``threshold``, fails when it is wholly on the other, unknown when it
    straddles; its margin ``margin_of(bound)`` from the interval end nearest the threshold."""
    outcome, bound = ens.compare(iv, threshold, op)
    why = f"no completed seed for {what}"
    if outcome == "straddle":
        why = (f"the {ens.CONFIDENCE:.0%} interval [{iv['lo']:.4g}, {iv['hi']:.4g}] of {what} "
               f"({iv['n']} seeds) straddles the threshold {threshold:g}")
    passes = None if outcome in (None, "straddle") else outcome == "pass"
    margin = float(margin_of(bound)) if np.isfinite(bound) else 0.0
    keep = {k: iv[k] for k in ("mean", "lo", "hi", "n", "method")}
    return Condition(text, passes, margin, figure, needs, why,
                     interval=dict(keep, quantity=what, threshold=threshold, op=op,
                                   outcome=outcome))


def _complete(y: np.ndarray, ensemble: bool) -> np.ndarray:
    """Per seed (last axis): True where every value is finite (all True for one seed: its
    failed runs are the conditions' ``needs``)."""
    return np.isfinite(y).all(axis=0) if ensemble else np.ones(y.shape[-1], bool)


def _claim_2(ds: xr.Dataset) -> tuple[list, str]:
    conds, ev = [], []
    ensemble = ens.n_seeds(ds) >= 2
    for aero in ("off", "on"):
        a = ens.per_seed(ds["a_v_max"].sel(aero=aero)).sortby("speed_kmh")
        v, y = a.speed_kmh.values, a.values                       # (speed, seed)
        full = _complete(y, ensemble)
        rho = np.array([_spearman(v, y[:, k]) if full[k] else np.nan for k in range(y.shape[1])])
        growth = np.where(full, y[-1] / y[0], np.nan)
        mean = ens.mean_over_seeds(y)
        riv, giv = ens.interval(rho), ens.interval(growth)
        fig = ("a_v_max", aero)
        needs_all = tuple((float(s), aero) for s in v)
        conds.append(_iv_condition(
            f"aero {aero}: Spearman {_num(riv['mean'], '.3f')}{_ivtxt(riv)} > 0.9", riv, 0.9,
            ">", lambda b, m=mean: rank_margin(m, 0.9), fig, needs_all,
            f"the Spearman rank correlation of a_v,max with speed, aero {aero}"))
        conds.append(_iv_condition(
            f"aero {aero}: a_v,max({v[-1]:g}) / a_v,max({v[0]:g}) {_num(giv['mean'], '.3g')}"
            f"{_ivtxt(giv)} > 1", giv, 1.0, ">", lambda b: abs(b - 1) / (abs(b) + 1), fig,
            ((float(v[0]), aero), (float(v[-1]), aero)),
            f"a_v,max({v[-1]:g}) / a_v,max({v[0]:g}), aero {aero}"))
        lo, hi = float(mean[0]), float(mean[-1])
        ev.append(f"aero {aero}: {_num(lo, '.3g')} m/s^2 at {v[0]:g} km/h to {_num(hi, '.3g')} "
                  f"m/s^2 at {v[-1]:g} km/h (x{_num(giv['mean'], '.2f')}{_ivtxt(giv)}), "
                  f"Spearman rank correlation with speed {_num(riv['mean'], '.3f')}{_ivtxt(riv)}")
    return conds, "; ".join(ev)


def _bands(ds: xr.Dataset, var: str) -> list[dict]:
    """Per band of :data:`BANDS` with speeds in the grid: name, the per-seed band means
    (``samples``; NaN for a seed with a failed run in the band), their interval (``iv``)
    and mean, whether it is the top band, the runs it needs."""
    pr = ens.paired_ratio(ds, var)
    v = pr.speed_kmh.values
    out = []
    for lo, hi in BANDS:
        inb = (v >= lo) & (v < hi)
        if not inb.any():
            continue
        samples = ens.band_samples(pr, lo, hi)
        iv = ens.interval(samples)
        needs = tuple((float(s), a) for s in v[inb] for a in ("on", "off"))
        out.append(dict(band=f"{lo}-{int(hi)}", samples=samples, iv=iv, mean=iv["mean"],
                        top=lo >= 600, needs=needs))
    return out


def _per_seed_max(bands: list[dict], f) -> np.ndarray:
    """Per seed, the largest ``f(band samples)`` over ``bands`` (NaN if one is NaN)."""
    return np.max(np.vstack([f(b["samples"]) for b in bands]), axis=0)


def _claim_3(ds: xr.Dataset, sensitivity: list[dict] | None) -> tuple[list, str]:
    fig = ("a_v_max", "ratio")
    bands = _bands(ds, "a_v_max")
    conds = [_iv_condition(f"{b['band']} km/h: ratio {_num(b['mean'], '.3f')}{_ivtxt(b['iv'])}"
                           " >= 1", b["iv"], 1.0, ">=", lambda x: _above(x, 1.0), fig,
                           b["needs"], f"the {b['band']} km/h a_v,max ratio")
             for b in bands]
    top = [b for b in bands if b["top"]]
    below = [b for b in bands if not b["top"]]
    if top and below:
        d = ens.interval(top[0]["samples"] - _per_seed_max(below, lambda x: x))
        m_top = top[0]["mean"]
        m_below = ens.interval(_per_seed_max(below, lambda x: x))["mean"]
        conds.append(_iv_condition(
            f"600-700 km/h ratio {_num(m_top, '.3f')} > every band below (largest "
            f"{_num(m_below, '.3f')}; difference {_num(d['mean'], '.3g')}{_ivtxt(d)})", d, 0.0,
            ">", lambda x: abs(x) / (abs(m_top) + abs(m_below)), fig,
            sum((b["needs"] for b in bands), ()),
            "the 600-700 km/h ratio minus the largest band below"))
    else:
        conds.append(Condition("the grid has a 600-700 km/h band and bands below", False))
    ev = "aero-on / aero-off a_v,max per band: " + ", ".join(
        f"{b['band']} km/h {_num(b['mean'], '.3f')}{_ivtxt(b['iv'])}" for b in bands)
    if sensitivity:
        ev += ". Sensitivity to the aerodynamic table (ratio at the top speed band): " + "; ".join(
            f"{s['variant']}: {_num(s['ratio_600_700'], '.3f')} ({table_effect(s)})"
            + (f" ({len(s['failed'])} runs failed)" if s.get("failed") else "")
            for s in sensitivity)
    return conds, ev


def table_effect(s: dict) -> str:
    """What a table variant's aero loads do to a_v,max at 600-700 km/h: "amplifies" /
    "reduces" when the interval of its ratio (``ci_600_700``, one seed: the mean alone) lies
    above / below 1, "undetermined" when it straddles 1 or is missing."""
    lo, hi = (s.get("ci_600_700") or [None, None])
    if s.get("seeds", 1) <= 1 or lo is None or lo != lo:
        lo = hi = s.get("ratio_600_700")
    if lo is None or hi is None or lo != lo or hi != hi:
        return "undetermined"
    return "amplifies" if lo > 1 else "reduces" if hi < 1 else "undetermined"


def _dev_condition(b: dict, fig) -> Condition:
    """Claim 4's condition on one band below 600 km/h: |ratio - 1| < 5 % for the whole
    interval (passes), for none of it (fails), or for part of it (unknown)."""
    iv, m = b["iv"], b["mean"]
    lo, hi = iv["lo"], iv["hi"]
    dev_hi = max(abs(lo - 1), abs(hi - 1))
    dev_lo = 0.0 if lo <= 1 <= hi else min(abs(lo - 1), abs(hi - 1))
    dev = ens.interval([])
    if iv["n"]:
        dev = dict(iv, mean=abs(m - 1), lo=dev_lo, hi=dev_hi)
    c = _iv_condition(f"{b['band']} km/h: |ratio - 1| = {_num(abs(m - 1), '.1%')}"
                      + (f" [{dev_lo:.1%}, {dev_hi:.1%}]" if iv["n"] >= 2 else "") + " < 5 %",
                      dev, 0.05, "<", lambda x: abs(0.05 - x) / m if m else 0.0, fig,
                      b["needs"], f"|girder ratio - 1| in {b['band']} km/h")
    return c


def _dev1(x: np.ndarray) -> np.ndarray:
    """Deviation of ratios from 1."""
    return np.abs(x - 1)


def _claim_4(ds: xr.Dataset) -> tuple[list, str]:
    fig = ("a_mid_max_departure", "ratio")
    bands = _bands(ds, "a_mid_max_departure")
    below = [b for b in bands if not b["top"]]
    top = [b for b in bands if b["top"]]
    conds = [_dev_condition(b, fig) for b in below]
    n = len(bands[0]["samples"]) if bands else 1
    d_below = _per_seed_max(below, _dev1) if below else np.zeros(n)
    d_above = _per_seed_max(top, _dev1) if top else np.zeros(n)
    m_b = max(below, key=lambda b: abs(b["mean"] - 1) if np.isfinite(b["mean"]) else -1)["mean"] \
        if below else 1.0
    m_t = top[0]["mean"] if top else 1.0
    d = ens.interval(d_above - 2 * d_below)
    dev_below, dev_above = ens.interval(d_below)["mean"], ens.interval(d_above)["mean"]
    conds.append(_iv_condition(
        f"deviation above 600 km/h {_num(dev_above, '.1%')} > twice the largest below "
        f"({_num(dev_below, '.1%')}; difference {_num(d['mean'], '.3g')}{_ivtxt(d)})", d, 0.0,
        ">", lambda x: abs(x) / (m_t + 2 * m_b), fig, sum((b["needs"] for b in bands), ()),
        "the deviation above 600 km/h minus twice the largest below"))
    ev = ("aero-on / aero-off departure a_max per band: " + ", ".join(
        f"{b['band']} km/h {_num(b['mean'], '.3f')}{_ivtxt(b['iv'])}" for b in bands)
        + f"; largest deviation below 600 km/h {_num(dev_below, '.1%')}, above "
          f"{_num(dev_above, '.1%')}")
    return conds, ev


_CRITERIA = {
    1: "every run completes and every gap stays in [0.5 h0, 1.5 h0] (every seed)",
    2: "Spearman rank correlation of a_v,max with speed > 0.9 and a_v,max(700) > "
       "a_v,max(100), aero on and off",
    3: "aero-on / aero-off a_v,max >= 1 in every 100 km/h band, > 1 and largest in 600-700 km/h",
    4: "band-mean aero-on / aero-off girder a_max within 5 % of 1 below 600 km/h, and "
       "deviating at least twice as much above",
}


def statistical_criterion(n: int) -> str:
    """How the verdicts use the ensemble of ``n`` seeds (stated in report.md and
    verdicts.json)."""
    if n < 2:
        return (f"{ens.ONE_SEED}; a condition is decided by the single sample's value (a "
                "failed run it needs leaves it undetermined)")
    return (f"per-seed statistics (paired aero-on / aero-off ratios, band means, rank "
            f"correlations, growth ratios) over {n} seeds, {ens.METHOD}; a condition holds "
            "when the whole interval is on its side of the threshold, fails when the whole "
            "interval is on the other side, and is undetermined when the interval straddles "
            "the threshold; a seed with a failed run is left out of the statistics that "
            "need that run (claim 1 still counts every failed run)")


def claim_verdicts(ds: xr.Dataset, h0: float, sensitivity: list[dict] | None = None, *,
                   failures: list[dict] | None = None,
                   step_errors: dict | None = None) -> list[dict]:
    """A verdict for each claim from the sweep dataset (see module docstring).

    Parameters
    ----------
    ds : the sweep's Dataset (dims speed_kmh, aero and optionally seed; failed runs NaN).
        With two or more seeds the conditions of claims 2-4 compare the confidence
        interval of their per-seed statistic with the threshold
        (:func:`statistical_criterion`); with one seed its values
    h0 : nominal gap, m (claim 1's bounds are 0.5 h0 and 1.5 h0)
    sensitivity : the aerodynamic-table variants (quoted in claim 3's evidence)
    failures : the sweep's failed runs (speed_kmh, aero, status, reason, time_s and, for
        a contact re-run at dt/2, ``at_half_step``); default: from ``ds.status``
    step_errors : ``(quantity, aero)`` -> ``dict(error, speed_kmh, reason)`` from the
        step-size check (:func:`~maglev_ctrl.studies.paper_checks.step_errors`); None: no
        step-error test

    Returns one dict per claim: ``claim``, ``text``, ``holds`` (True / False / None),
    ``state``, ``reason``, ``margin``, ``step_error``, ``conditions``, ``criterion``,
    ``evidence``, ``seeds`` (the ensemble's size), ``statistical_criterion``, ``intervals``
    (the conditions' intervals) (and ``note`` for claim 3).
    """
    failures = _failures_from_status(ds) if failures is None else failures
    failed = failed_keys(failures)
    n = ens.n_seeds(ds)
    parts = {1: _claim_1(ds, h0, failures), 2: _claim_2(ds), 3: _claim_3(ds, sensitivity),
             4: _claim_4(ds)}
    figure = {2: "a_v_max", 3: "a_v_max", 4: "a_mid_max_departure"}
    out = []
    for k, (conds, evidence) in parts.items():
        if k not in figure:
            missing = failed
        else:            # an ensemble leaves a failed run's seed out instead
            missing = {} if n >= 2 else {**_not_reached(ds, figure[k]), **failed}
        v = dict(claim=k, text=CLAIMS[k], **judge(conds, missing, step_errors),
                 criterion=_CRITERIA[k], evidence=evidence, seeds=n,
                 statistical_criterion=statistical_criterion(n),
                 intervals=[dict(c.interval, condition=c.text) for c in conds if c.interval])
        if k == 3:
            v["note"] = ("The paper's coefficient table (its Fig. 3) is not available; the "
                         "verdict is for the shipped illustrative table and the variants shown.")
        out.append(v)
    return out
