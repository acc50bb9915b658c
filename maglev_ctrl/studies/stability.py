"""Stability-margin studies: how the levitation loop's margins and critical speeds move with
speed, steady aerodynamic load and controller gains.

Everything here comes from the model's own functions:
:func:`~maglev_ctrl.design.linearise.linearize` about the trimmed equilibrium at each speed
(which carries the steady aerodynamic lift and moment of that speed and the aerodynamic
stiffness dC/dalpha, both growing with v^2), :func:`~maglev_ctrl.design.margins.margins` and
the closed-loop eigenvalues of the tuned loop, the trim
(:meth:`~maglev_ctrl.physics.model.Model.trim`, through ``linearize``) and nonlinear runs
(:func:`~maglev_ctrl.solvers.simulate.simulate`). Nothing restates the physics.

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
``stability_report.md``), :func:`margin_study` (the numerical examples of
``docs/stability.md``); the ``maglev-ctrl margins`` command is in
:mod:`maglev_ctrl.cli.study_cmds`.

This module is the study's public face: every name of ``__all__`` is re-exported from the
module that owns it (``from maglev_ctrl.studies.stability import X`` is the way in):

* :mod:`.stability_scan`: operating points over speed, the operating branch, eigenvalue
  tracking, mode shapes, steady loads, :func:`margins_vs_speed`, :func:`loop_gains`;
* :mod:`.stability_critical`: crossing and lock-up search, :class:`CriticalSpeed`,
  :data:`FAILURE_MODES`, :func:`critical_speed_map`;
* :mod:`.stability_verify`: nonlinear verification runs and growth rates,
  :func:`verify_critical_speed`;
* :mod:`.stability_study`: the entry points :func:`critical_speeds` (search and
  verification), :func:`run_study` and its result :class:`StabilityStudy`;
* :mod:`.stability_report`: ``stability_report.md``, the figures, :func:`write_study`
  (rendering only);
* :mod:`.stability_examples`: :func:`margin_study`, the examples of ``docs/stability.md``.

Imports go scan <- critical <- verify <- study; the report uses the data types only, the
examples the entry points and the report; this module imports them all and nothing
imports it (so there is no cycle).
"""

from __future__ import annotations

from .stability_critical import FAILURE_MODES, CriticalSpeed, critical_speed_map
from .stability_examples import margin_study
from .stability_report import write_study
from .stability_scan import loop_gains, margins_vs_speed
from .stability_study import StabilityStudy, critical_speeds, run_study
from .stability_verify import verify_critical_speed

__all__ = ["FAILURE_MODES", "CriticalSpeed", "StabilityStudy", "margins_vs_speed",
           "critical_speeds", "verify_critical_speed", "critical_speed_map", "run_study",
           "write_study", "margin_study", "loop_gains"]
