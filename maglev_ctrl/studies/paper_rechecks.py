"""The paper study's re-checks: every claim again with one more girder mode per span (the
modal check) and with the amplifier of ``verdict.check_voltage_limit_V`` (the actuator
check), on the study's first seed, every 50 km/h (100 with ``quick``), aero on and off.

:func:`recheck_sweeps` gives their sweeps (run in one batch with the study's main sweep,
:func:`~maglev_ctrl.studies.sweep.run_sweeps`); :func:`rechecks` compares each with the main
sweep at the same speeds and seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..physics import parameters as prm
from . import paper_checks as chk
from .paper_verdicts import claim_verdicts
from .prebuild import actuator_variant, modal_variant

__all__ = ["recheck_sweeps", "rechecks", "modal_check", "actuator_check", "figure_changes"]


def recheck_sweeps(params: prm.Parameters, out: Path, quick: bool) -> dict:
    """The re-checks' sweeps (:class:`~maglev_ctrl.studies.sweep.Sweep`) by folder under
    ``out``: ``modal_check`` and, when the check amplifier is tighter than the study's own,
    ``actuator_check``."""
    from .sweep import Sweep

    speeds = np.arange(100.0, 700.01, 100.0 if quick else 50.0)
    grid = dict(speeds_kmh=speeds, aero=("on", "off"), seeds=[int(params.irregularity.seed)])
    found = {"modal_check": modal_variant(params), "actuator_check": actuator_variant(params)}
    return {k: Sweep(p, out=out / k, **grid) for k, p in found.items() if p is not None}


def rechecks(params: prm.Parameters, ds: xr.Dataset, datasets: dict, out: Path,
             **kw) -> list[dict]:
    """The re-checks whose sweeps are in ``datasets`` (folder -> Dataset of
    :func:`recheck_sweeps`), each compared with the main sweep ``ds``; ``kw`` as
    :func:`_recheck`'s (``dt``, ``failures``, ``step_errors``)."""
    checks = {"modal_check": modal_check, "actuator_check": actuator_check}
    return [checks[k](params, ds, datasets[k], out, **kw) for k in checks if k in datasets]


def _recheck(variant: prm.Parameters, ds: xr.Dataset, ds_var: xr.Dataset, out: Path, *,
             dt: float, failures=(), step_errors=None,
             part: str = "re-check") -> tuple[list, list[dict], list[dict], list[dict]]:
    """Each claim's verdict on the speeds and seed of the variant's sweep ``ds_var``
    (:func:`recheck_sweeps`, its folder ``out``) from ``ds`` (its ``failures``) and from
    ``ds_var`` (its own failed runs), both against the study's ``step_errors``, and whether
    it changed. Returns the speeds (km/h), the rows, the variant's failed runs and the
    figures' changes (:func:`figure_changes`)."""
    speeds = ds_var.speed_kmh.values
    seed = int(variant.irregularity.seed)
    var_failed = chk.sweep_failures(ds_var, out, part, dt)
    h0 = variant.magnet.nominal_gap_m
    base_failed = [f for f in failures if f["speed_kmh"] in set(speeds.tolist())
                   and f.get("seed") in (None, seed)]
    base_ds = ds.sel(speed_kmh=speeds)
    base_ds = base_ds.sel(seed=[seed]) if "seed" in ds.dims else base_ds
    base = {v["claim"]: v for v in claim_verdicts(base_ds, h0,
                                                   failures=base_failed, step_errors=step_errors)}
    rows = []
    changes = figure_changes(base_ds, ds_var)
    for v in claim_verdicts(ds_var, h0, failures=var_failed, step_errors=step_errors):
        b = base[v["claim"]]
        rows.append(dict(claim=v["claim"], holds_base=b["holds"], holds_variant=v["holds"],
                         state_base=b["state"], state_variant=v["state"],
                         changed=b["state"] != v["state"], evidence_variant=v["evidence"],
                         reason_variant=v["reason"]))
    return speeds.tolist(), rows, var_failed, changes


def figure_changes(base: xr.Dataset, variant: xr.Dataset) -> list[dict]:
    """How much a re-check moves each figure: per figure (a_v,max, girder a_max) and aero
    setting, the relative change ``variant / base - 1`` at the common speeds and seeds
    (runs that failed in either left out): the largest in magnitude, its speed (km/h), and
    the mean."""
    out = []
    for var in ("a_v_max", "a_mid_max_departure"):
        for aero in ("off", "on"):
            b = base[var].sel(aero=aero)
            r = (variant[var].sel(aero=aero).sel(speed_kmh=b.speed_kmh) / b - 1.0)
            r = r.mean("seed") if "seed" in r.dims else r
            vals = r.values.astype(float)
            ok = np.isfinite(vals)
            if not ok.any():
                out.append(dict(quantity=var, aero=aero, largest=None, at_kmh=None, mean=None))
                continue
            k = int(np.nanargmax(np.where(ok, np.abs(vals), -1.0)))
            out.append(dict(quantity=var, aero=aero, largest=float(vals[k]),
                            at_kmh=float(r.speed_kmh.values[k]), mean=float(np.mean(vals[ok]))))
    return out


def modal_check(params: prm.Parameters, ds: xr.Dataset, ds_var: xr.Dataset, out: Path,
                **kw) -> dict:
    """The claims re-checked with one more girder mode per span (its sweep ``ds_var`` in
    ``out/modal_check``); ``kw`` as :func:`_recheck`'s."""
    n = params.guideway.modes_per_span
    speeds, rows, failed, changes = _recheck(modal_variant(params), ds, ds_var,
                                             out / "modal_check", part="modal check", **kw)
    return dict(label=f"{n + 1} instead of {n} girder modes per span", folder="modal_check",
                seed=int(params.irregularity.seed),
                base=f"{n} modes", variant=f"{n + 1} modes", speeds_kmh=speeds, claims=rows,
                failed=failed, figure_changes=changes,
                note=(f"mode {n + 1} has a node at midspan (sin({n + 1} pi/2) = 0): the "
                      "girder a_max sees it only through the coupling; its modal convergence "
                      "needs the next odd mode (docs/model.md s.9)") if (n + 1) % 2 == 0 else "")


def actuator_check(params: prm.Parameters, ds: xr.Dataset, ds_var: xr.Dataset, out: Path,
                   **kw) -> dict:
    """The claims re-checked with the amplifier of ``verdict.check_voltage_limit_V`` (its
    sweep ``ds_var`` in ``out/actuator_check``); ``kw`` as :func:`_recheck`'s."""
    limit, variant = params.verdict.check_voltage_limit_V, actuator_variant(params)
    speeds, rows, failed, changes = _recheck(variant, ds, ds_var, out / "actuator_check",
                                             part="actuator check", **kw)
    return dict(label=f"a {limit:g} V amplifier (coil voltage saturation, current >= 0, "
                      "anti-windup)", folder="actuator_check", base="ideal amplifier",
                seed=int(params.irregularity.seed),
                variant=f"{limit:g} V", speeds_kmh=speeds, claims=rows, failed=failed,
                figure_changes=changes)
