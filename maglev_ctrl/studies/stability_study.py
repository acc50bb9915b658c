"""The stability study's entry points: :func:`critical_speeds` (the search and the
verification runs together), :func:`run_study` and its result :class:`StabilityStudy`.

Everything else they use lives below them (:mod:`.stability_scan`, :mod:`.stability_critical`,
:mod:`.stability_verify`); the report and the examples build on them, and
:mod:`.stability` re-exports all of it as the study's public API.

Units: speeds km/h; gains Kp V m/A, Ki V m/(A s), Kd V m s/A.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from ..design.over_girder import GirderPoint, with_more_modes
from ..design.verdict import girder_failures
from ..physics import parameters as prm
from ..physics.model import Model
from .stability_critical import CriticalSpeed, critical_speed_map, find_critical_speeds
from .stability_scan import Scan, margins_vs_speed, progress_bar, study_loop
from .stability_verify import verify_critical_speed

__all__ = ["StabilityStudy", "critical_speeds", "run_study", "with_controller",
           "GIRDER_SPEEDS_KMH"]

#: speeds of the over-girder check, km/h: standstill and crawling (where EMS lines meet the
#: self-excited vibration) and one cruising speed
GIRDER_SPEEDS_KMH = (0.0, 20.0, 100.0)


def with_controller(params: prm.Parameters, gains) -> tuple[prm.Parameters, dict | None]:
    """``(params, gains)`` for :func:`study_loop`: a ``gains`` that is a
    :class:`~maglev_ctrl.physics.parameters.Parameters` (e.g. a designed parameter file) or a
    ``Controller`` replaces the whole ``[controller]`` section (Kp, Ki, Kd, g_h, g_d, the
    loop delay, ...: nothing of it is silently dropped); a dict (kp, ki, kd, gap_gain,
    gap_rate_gain) or None is passed on."""
    if isinstance(gains, prm.Parameters):
        gains = gains.controller
    if isinstance(gains, prm.Controller):
        return params.replace(controller=gains), None
    return params, gains


def critical_speeds(params: prm.Parameters, speeds_kmh, *, gains: dict | None = None,
                    aero: bool = True, at: str = "approach", verify: bool = True,
                    scan_step_kmh: float = 5.0, tol_kmh: float = 1e-3,
                    progress: bool | None = None) -> list[CriticalSpeed]:
    """Every critical speed in ``[min(speeds), max(speeds)]`` (km/h), in increasing speed.

    Eigenvalue crossings: the closed-loop eigenvalues on the speeds asked for, refined to
    steps of at most ``scan_step_kmh``; every change in the number of unstable eigenvalues is
    bisected on speed to ``tol_kmh`` (well inside 1 km/h) and classified (real crossing:
    divergence / static; complex pair: flutter / dynamic). Lock-up from the trim (see
    :func:`~maglev_ctrl.studies.stability_critical.lock_up`), located the same way.
    ``verify``: nonlinear runs just below and above each (:func:`verify_critical_speed`,
    tqdm bar if ``progress``; None: on a terminal only).
    """
    params, g, tf = study_loop(*with_controller(params, gains))
    speeds = np.unique(np.asarray(speeds_kmh, dtype=float))
    scan = Scan(params, aero, at)
    found = find_critical_speeds(scan, speeds, g=g, tf=tf, scan_step_kmh=scan_step_kmh,
                                 tol_kmh=tol_kmh)
    if verify:
        for cs in progress_bar(found, desc="verification runs", unit="speed", progress=progress):
            cs.verification = verify_critical_speed(params, cs, aero=aero, at=at, scan=scan)
    return found


@dataclass
class StabilityStudy:
    """A stability study: its inputs, ``margins`` (:func:`margins_vs_speed`), ``critical``
    (:func:`critical_speeds`), the optional ``map`` (:func:`critical_speed_map`) and the
    speed range searched (km/h)."""

    params: prm.Parameters
    gains: dict
    aero: bool
    at: str
    margins: xr.Dataset
    critical: list[CriticalSpeed]
    map: xr.Dataset | None = None
    search_kmh: tuple[float, float] = (0.0, 0.0)
    over_girder: list[GirderPoint] = field(default_factory=list)  #: n and n + 1 modes

    def critical_json(self) -> list[dict]:
        return [c.to_json() for c in self.critical]

    @property
    def self_excited(self) -> list[str]:
        """The fourth failure mode beside Wu et al.'s three: the vehicle-guideway self-excited
        vibration over a girder at standstill or low speed, one sentence per (modes per span,
        speed) where it occurs (empty: none found)."""
        return girder_failures(self.over_girder)


def run_study(params: prm.Parameters, speeds_kmh, gains: dict | None = None, *, aero: bool = True,
              at: str = "approach", verify: bool = True, map_scales=None, map_factors=None,
              map_speeds_kmh=None, girder_speeds_kmh=GIRDER_SPEEDS_KMH,
              girder_positions: int = 17, progress: bool | None = None) -> StabilityStudy:
    """Margins over ``speeds_kmh`` (km/h), every critical speed in their range (verified by
    nonlinear runs unless ``verify`` is False), and optionally the critical-speed map over
    ``map_scales`` x ``map_factors`` on ``map_speeds_kmh`` (default the same speeds).
    ``gains`` override ``params.controller`` (a dict: see :func:`loop_gains`; a Parameters
    or Controller: its whole section, :func:`with_controller`). The vehicle over a
    girder: ``girder_positions`` frozen positions at each of ``girder_speeds_kmh`` (standstill
    and crawling speeds: the self-excited case), with the model's modes and one more (0 or an
    empty tuple: not checked)."""
    params, g, _ = study_loop(*with_controller(params, gains))
    ds = margins_vs_speed(params, speeds_kmh, aero=aero, at=at, progress=progress)
    sp = ds.speed_kmh.values
    crit = critical_speeds(params, sp, aero=aero, at=at, verify=verify, progress=progress)
    mp = None
    if map_scales is not None and map_factors is not None:
        mp = critical_speed_map(params, map_scales, map_factors,
                                sp if map_speeds_kmh is None else map_speeds_kmh, aero=aero,
                                at=at, progress=progress)
    girder = []
    if girder_positions and len(girder_speeds_kmh):
        bar = progress_bar(total=2 * len(girder_speeds_kmh), desc="over the girder",
                           unit="speed", progress=progress)
        with bar:
            girder = with_more_modes(Model(params), g, speeds_kmh=girder_speeds_kmh,
                                     positions=girder_positions, aero=aero,
                                     progress=lambda msg: bar.update())
    return StabilityStudy(params, g, aero, at, ds, crit, mp, (float(sp.min()), float(sp.max())),
                          girder)
