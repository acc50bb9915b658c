"""The paper study's ensemble statistics: per-seed paired ratios, band means and their
confidence intervals, and the interval-against-threshold rule the verdicts use.

The study runs N irregularity seeds per speed and aero setting (``sweep.nc`` has a ``seed``
dimension). Everything here is deterministic (no resampling):

* :func:`paired_ratio`: aero-on / aero-off of one response *per seed* (the same profile with
  and without aero), dims (speed_kmh, seed); a failed run is NaN;
* :func:`band_samples`: per seed, the mean of its paired ratios over the speeds of a band;
  a seed with a failed run in the band is left out of that band (NaN), so every sample is a
  complete, paired band mean;
* :func:`interval`: the mean of the finite samples and its two-sided Student-t confidence
  interval (:data:`CONFIDENCE`, ``mean +- t_{(1+c)/2, n-1} s / sqrt(n)``, ``s`` with n - 1);
  one sample gives a degenerate interval [x, x] (``method`` says no interval can be formed);
* :func:`compare`: an interval against a threshold: "pass" when the whole interval is on the
  condition's side, "fail" when the whole interval is on the other side, "straddle" when it
  contains the threshold; and the interval end nearest the threshold (the verdict's margin
  is measured from it);
* :func:`spread`: the ensemble mean and the 5-95 % percentiles over the seeds (Figs. 6-7).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import xarray as xr

__all__ = ["CONFIDENCE", "METHOD", "seeds_of", "n_seeds", "per_seed", "paired_ratio",
           "band_samples", "interval", "compare", "spread", "mean_over_seeds"]

#: two-sided confidence level of the intervals
CONFIDENCE = 0.95
#: how the intervals are formed (stated in report.md and verdicts.json)
METHOD = (f"two-sided {CONFIDENCE:.0%} Student-t interval of the mean of the per-seed values "
          "(paired: aero on and off on the same irregularity seed)")
#: what a single seed gives
ONE_SEED = "one seed: no interval can be formed; the verdict rests on the single sample"


def seeds_of(ds: xr.Dataset) -> list[int]:
    """The irregularity seeds of ``ds`` ([] when it has no seed dimension)."""
    return [int(s) for s in ds["seed"].values] if "seed" in ds.dims else []


def n_seeds(ds: xr.Dataset) -> int:
    """How many seeds ``ds`` holds (1 without a seed dimension)."""
    return int(ds.sizes.get("seed", 1))


def per_seed(da: xr.DataArray) -> xr.DataArray:
    """``da`` with a seed dimension last (length 1 added when it has none)."""
    if "seed" not in da.dims:
        da = da.expand_dims(seed=[0], axis=-1)
    return da.transpose(..., "seed")


def mean_over_seeds(a: np.ndarray) -> np.ndarray:
    """Mean over the last axis of the finite values (NaN where none is)."""
    a = np.asarray(a, float)
    ok = np.isfinite(a)
    n = ok.sum(axis=-1)
    s = np.where(ok, a, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def paired_ratio(ds: xr.Dataset, var: str) -> xr.DataArray:
    """aero-on / aero-off of ``var`` per seed (-), dims (speed_kmh, seed); NaN where
    either run failed or did not reach a value."""
    on = per_seed(ds[var].sel(aero="on"))
    off = per_seed(ds[var].sel(aero="off"))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = on / off
    return r.where(np.isfinite(r))


def band_samples(ratio: xr.DataArray, lo: float, hi: float) -> np.ndarray:
    """Per seed, the mean of ``ratio`` (dims speed_kmh, seed) over the speeds in
    ``[lo, hi)`` km/h; NaN for a seed with a non-finite value in the band."""
    v = ratio.speed_kmh.values
    r = ratio.values[(v >= lo) & (v < hi)]
    if r.shape[0] == 0:
        return np.full(ratio.sizes["seed"], np.nan)
    return np.where(np.isfinite(r).all(axis=0), np.where(np.isfinite(r), r, 0).mean(axis=0),
                    np.nan)


def interval(samples, confidence: float = CONFIDENCE) -> dict:
    """Mean of the finite ``samples`` and its Student-t confidence interval.

    Returns ``mean``, ``lo``, ``hi`` (NaN when no sample is finite; ``lo == hi == mean``
    for one sample), ``n`` (finite samples), ``sd`` (sample standard deviation, n - 1;
    NaN below two samples) and ``method``."""
    x = np.asarray(samples, float).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return dict(mean=math.nan, lo=math.nan, hi=math.nan, n=0, sd=math.nan,
                    method="no completed sample")
    m = float(x.mean())
    if n == 1:
        return dict(mean=m, lo=m, hi=m, n=1, sd=math.nan, method=ONE_SEED)
    from scipy.stats import t

    sd = float(x.std(ddof=1))
    half = float(t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return dict(mean=m, lo=m - half, hi=m + half, n=n, sd=sd, method=METHOD)


def compare(iv: dict, threshold: float, op: str) -> tuple[str | None, float]:
    """The interval ``iv`` (:func:`interval`) against ``threshold`` for the condition
    ``value op threshold`` (``op`` one of ">", ">=", "<").

    Returns ``(outcome, bound)``: outcome "pass" (the whole interval satisfies it), "fail"
    (the whole interval violates it), "straddle" (it contains the threshold) or None (no
    sample); ``bound`` is the interval end nearest the threshold (NaN with no sample)."""
    lo, hi = iv["lo"], iv["hi"]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None, math.nan
    if op == ">=":
        ok, bad = lo >= threshold, hi < threshold
    elif op == ">":
        ok, bad = lo > threshold, hi <= threshold
    elif op == "<":
        ok, bad = hi < threshold, lo >= threshold
    else:
        raise ValueError(f"op {op!r}")
    nearer = lo if abs(lo - threshold) <= abs(hi - threshold) else hi
    if ok:
        return "pass", (lo if op != "<" else hi)
    if bad:
        return "fail", (hi if op != "<" else lo)
    return "straddle", nearer


def spread(da: xr.DataArray) -> dict:
    """Fig. 6-7's curve of one response (dims speed_kmh [, seed]): ``speeds`` km/h,
    ``mean``, ``p5``, ``p95`` (5th and 95th percentiles over the seeds, linear
    interpolation) and ``n`` (completed seeds per speed); failed runs (NaN) are left out."""
    a = per_seed(da).values
    n = np.isfinite(a).sum(axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # all-NaN speeds stay NaN
        p5, p95 = np.nanpercentile(a, [5.0, 95.0], axis=-1)
    return dict(speeds=da.speed_kmh.values, mean=mean_over_seeds(a), p5=p5, p95=p95,
                n=n.astype(int))
