"""Claim 3 under other aerodynamic tables: what the unknown coefficient table could do.

The paper's Fig. 3 coefficients are not available; the shipped table is illustrative
(positive lift and nose-up moment, both growing with the angle of attack). The study
re-runs its high-speed sweep with four variants of the table in use:

* **coefficients x2**: ``aero.scale`` doubled (the same shape, twice the loads);
* **mirrored**: ``C(alpha) -> C(-alpha)``: the same values at alpha = 0, opposite slopes
  dC/dalpha (a lift that falls as the nose rises);
* **downward mean load**: ``C_y(alpha) -> C_y(alpha) - 2 C_y(0)``: the same slopes, the lift
  at zero incidence reversed (downforce: for the preset C_y(0) = +0.15 becomes -0.15). The
  magnets then carry the weight plus the downforce, so the trim current, and with it the
  magnets' negative stiffness, grows with speed: the case of Wu et al.'s static
  instability;
* **nose-down moment**: ``C_M(alpha) -> C_M(alpha) - 2 C_M(0)``: the same slopes, the
  pitching moment at zero incidence reversed (nose down, positive C_M is nose up).

``C(0)`` is the table's piecewise-linear value at alpha = 0 (eq 13's interpolation). Each
variant's table is written as a CSV beside its sweep (``sensitivity/<name>/``), so the
sweep's ``params.toml`` names it relative to itself and the study folder can be moved.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import write_text
from ..physics import parameters as prm
from . import paper_checks as chk
from . import paper_ensemble as ens
from .paper_verdicts import _aero_ratio

__all__ = ["VARIANTS", "variant_table", "variant_params", "sensitivity_sweeps", "sensitivity"]

#: the table variants: key -> (folder under ``sensitivity/``, label in the report)
VARIANTS = {
    "x2": ("coefficients", "coefficients x2"),
    "mirrored": ("mirrored", "mirrored table (opposite dC/dalpha)"),
    "downward": ("downward", "downward mean load (C_y(0) reversed)"),
    "nose-down": ("nose_down", "nose-down moment (C_M(0) reversed)"),
}


def variant_table(table_path: str, out_csv: Path, kind: str) -> Path:
    """Write the ``kind`` variant (``"mirrored"``, ``"downward"``, ``"nose-down"``; module
    docstring) of the table at ``table_path`` as a CSV the model reads (atomically); returns
    its path."""
    from ..physics.aero import load_table

    t = load_table(table_path)
    a, cy, cm = (np.asarray(x, float) for x in (t.alpha_deg, t.c_y, t.c_m))
    if kind == "mirrored":
        a, cy, cm = -a[::-1], cy[::-1], cm[::-1]
        what = "the table mirrored in alpha (opposite slopes)"
    elif kind == "downward":
        c0 = float(np.interp(0.0, a, cy))
        cy = cy - 2.0 * c0
        what = f"C_y(0) reversed ({c0:+.4g} -> {-c0:+.4g}), slopes kept"
    elif kind == "nose-down":
        c0 = float(np.interp(0.0, a, cm))
        cm = cm - 2.0 * c0
        what = f"C_M(0) reversed ({c0:+.4g} -> {-c0:+.4g}), slopes kept"
    else:
        raise ValueError(f"unknown table variant {kind!r}")
    lines = [f"# maglev_ctrl study variant: {what}", f"# source: {t.source}",
             "alpha_deg,C_y,C_M"]
    lines += [f"{float(x)!r},{float(y)!r},{float(z)!r}" for x, y, z in zip(a, cy, cm)]
    write_text(out_csv, "\n".join(lines) + "\n")
    return out_csv


def variant_params(params: prm.Parameters, out: Path, key: str) -> prm.Parameters:
    if key == "x2":
        return params.replace(**{"aero.scale": 2.0 * params.aero.scale})
    folder = VARIANTS[key][0]
    csv = variant_table(params.aero.table, out / "sensitivity" / folder /
                        f"aero_table_{folder}.csv", key)
    return params.replace(**{"aero.table": str(csv.resolve())})


def sensitivity_sweeps(params: prm.Parameters, speeds, out: Path, seeds: list[int] | None = None,
                       variants=tuple(VARIANTS)) -> list:
    """The sweeps of :func:`sensitivity` (:class:`~maglev_ctrl.studies.sweep.Sweep`, one per
    key of ``variants``, in ``out/sensitivity/<folder>``; each variant's table is written
    there now): ``speeds`` (km/h), aero on and off, ``seeds`` (None: the parameters' own)."""
    from .sweep import Sweep

    seeds = [int(params.irregularity.seed)] if seeds is None else list(seeds)
    return [Sweep(variant_params(params, out, key), speeds, ("on", "off"), seeds,
                  out / "sensitivity" / VARIANTS[key][0]) for key in variants]


def sensitivity(params: prm.Parameters, speeds, out: Path, workers, progress, dt: float,
                seeds: list[int] | None = None, *, scheduler: str | None = None,
                variants=tuple(VARIANTS), datasets=None) -> list[dict]:
    """Claim 3 under the table ``variants`` (keys of :data:`VARIANTS`) at ``speeds`` (km/h),
    on ``seeds`` (None: the parameters' own seed), each sweep in ``out/sensitivity/<folder>``
    (:func:`sensitivity_sweeps`, on ``workers`` processes or the Dask ``scheduler``; or their
    ``datasets`` when already run, in that order). One dict per variant: its name
    (``variant``), ``key``, speeds (km/h), the aero-on / aero-off a_v,max ratios (mean of
    the per-seed paired ratios; NaN where every seed failed), their mean at >= 600 km/h
    (the per-seed band means, failed seeds left out) with its interval (``ci_600_700``),
    ``seeds`` and ``failed`` (its failed runs, see
    :func:`~maglev_ctrl.studies.paper_checks.sweep_failures`)."""
    from .sweep import run_sweeps

    if datasets is None:
        datasets = run_sweeps(sensitivity_sweeps(params, speeds, out, seeds, variants),
                              workers=workers, scheduler=scheduler, progress=progress)
    rows = []
    for key, ds in zip(variants, datasets, strict=True):
        folder, name = VARIANTS[key]
        ratio = _aero_ratio(ds, "a_v_max")
        top = ens.interval(ens.band_samples(ens.paired_ratio(ds, "a_v_max"), 600.0, 700.01))
        rows.append(dict(variant=name, key=key, speeds_kmh=ratio.speed_kmh.values.tolist(),
                         ratios=ratio.values.tolist(), ratio_600_700=top["mean"],
                         ci_600_700=[top["lo"], top["hi"]], seeds=ds.sizes["seed"],
                         failed=chk.sweep_failures(ds, out / "sensitivity" / folder,
                                                   f"sensitivity: {name}", dt)))
    return rows
