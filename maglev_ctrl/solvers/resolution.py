"""The largest time step that resolves what a run's figures need: :func:`step_advice`.

The figures of a run are the departure girder's midspan a_max (Fig. 7) and the car body's
a_v,max (eq 15, Fig. 6). Newmark's average-acceleration rule (beta = 1/4, gamma = 1/2)
neither damps nor amplifies, but it lengthens the period of an oscillation of angular
frequency w by the relative error ``(w dt)^2 / 12`` (for gamma = 1/2 and any beta:
``(beta/2 - 1/24) (w dt)^2``). A small frequency error matters where a mode is driven
near resonance: the girder's highest mode is excited by the magnets passing at k v / d, and
its detuned response is what makes a_max wrong. So the rule is: the largest ``dt`` whose
period error on the fastest oscillation a figure depends on stays below what that figure
tolerates,

    dt_max = sqrt(eps / c(beta)) / w,

* girder (``guideway.model = "modal"``): w = the highest girder mode of the model,
  eps = :data:`GIRDER_PERIOD_ERROR` = 0.2 %: measured (paper preset, 12 spans, aero on,
  irregularity, against dt = 0.0625 ms) the a_max error was at most 26 times the period
  error of mode 3 over 100-700 km/h (300 km/h, near the resonance 2 v/d = f3: 29.7 %,
  6.0 %, 1.4 %, 0.3 % at 1, 0.5, 0.25, 0.125 ms), so 0.2 % keeps it within
  :data:`ACCURACY` = 5 %. For the preset (mode 3 at 58.3 Hz) dt_max = 0.42 ms;
* car body: w = 2 pi times the fastest forcing it sees, v / d (magnets passing the girder
  supports, modal spans) or v / lambda_min (the shortest rail wavelength), eps =
  :data:`BODY_PERIOD_ERROR` = 20 % (the body rides behind the suspension: measured a_v,max
  errors 1.7 % at 16 ms and 10 % at 32 ms at 50 km/h on a rigid guideway, where
  v / lambda_min = 13.9 Hz sets dt_max = 17.7 ms; at 700 km/h the bound, 1.27 ms from
  194 Hz, is on the safe side: 0.9 % at 4 ms, 5.3 % at 8 ms). With modal spans the girder
  always binds first.

For IDAS the step is only the output interval (IDAS controls its own error): the rule is
then the sampling of the girder's peak, whose relative error is at most
``1 - cos(w dt / 2) ~ (w dt)^2 / 8``, kept below 5 % (the car body's acceleration has no
content at its fastest forcing worth sampling). docs/model.md, "Time step", has the
measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ACCURACY", "BODY_PERIOD_ERROR", "GIRDER_PERIOD_ERROR", "StepAdvice",
           "period_error_coefficient", "step_advice"]

#: what the rule keeps the figures within (relative error of a_max and a_v,max)
ACCURACY = 0.05
#: relative period error of the highest girder mode accepted (ACCURACY / 25, measured)
GIRDER_PERIOD_ERROR = 0.002
#: relative period error of the car body's fastest forcing accepted (measured, see above)
BODY_PERIOD_ERROR = 0.2


@dataclass(frozen=True)
class StepAdvice:
    """The largest step that resolves the run's figures within ``accuracy``, s (``inf``:
    nothing to resolve), and what sets it (one clause, e.g. "the girder midspan a_max (mode
    3 at 58.3 Hz)")."""

    dt_max_s: float
    reason: str
    accuracy: float = ACCURACY

    def warning(self, dt: float) -> str | None:
        """The warning for a run at ``dt`` s, or None when ``dt`` is fine."""
        if not dt > self.dt_max_s:
            return None
        return (f"dt = {dt:g} s is above the {self.dt_max_s:.2g} s needed for {self.reason}; "
                f"expect errors above {self.accuracy:.0%} (docs/model.md, 'Time step')")


def period_error_coefficient(beta: float) -> float:
    """c in the relative period error ``c (w dt)^2`` of Newmark with gamma = 1/2:
    ``|beta/2 - 1/24|`` (1/12 for average acceleration), at least 1/48 (near Fox-Goodwin's
    beta = 1/12 the leading term vanishes; the rule is calibrated for beta = 1/4)."""
    return max(abs(beta / 2.0 - 1.0 / 24.0), 1.0 / 48.0)


def step_advice(model, speed_kmh: float, *, integrator: str = "newmark",
                accuracy: float = ACCURACY) -> StepAdvice:
    """The largest time step (s) that resolves the girder a_max and the car body's a_v,max of
    a run of ``model`` at ``speed_kmh`` (km/h) within ``accuracy`` (a fraction, default
    :data:`ACCURACY`), and the reason.

    ``integrator``: "newmark" (period error, module docstring; with
    ``simulation.girder_period_match`` the girder modes have none left and the bound is the
    sampling of the girder's peak, as for IDAS) or "idas" (the step is only the output
    interval: peak sampling). The period-error bounds scale with ``accuracy`` as calibrated
    at 5 % (:data:`GIRDER_PERIOD_ERROR`, :data:`BODY_PERIOD_ERROR` times accuracy / 5 %)."""
    P = model.params
    v = abs(float(speed_kmh)) / 3.6
    idas = integrator == "idas"
    matched = (not idas and bool(P.simulation.girder_period_match)
               and P.simulation.newmark_gamma == 0.5)       # plant.period_match_factors
    scale = accuracy / ACCURACY
    coef = 1.0 if idas else period_error_coefficient(P.simulation.newmark_beta)
    eps_g, eps_b = GIRDER_PERIOD_ERROR * scale, BODY_PERIOD_ERROR * scale
    girder = ("sampling the girder midspan a_max" if idas or matched
              else "the girder midspan a_max")
    limits = []
    modal = P.guideway.model == "modal"
    if modal and len(model.omega_modes):
        n = int(max(range(len(model.omega_modes)), key=lambda i: model.omega_modes[i]))
        w = float(model.omega_modes[n])
        # sampling a peak of frequency w every dt misses at most 1 - cos(w dt / 2) of it
        dt_g = (2.0 * math.acos(1.0 - min(accuracy, 1.0)) / w if idas or matched
                else math.sqrt(eps_g / coef) / w)
        limits.append((dt_g, f"{girder} (mode {n + 1} at {w / (2 * math.pi):.3g} Hz)"))
    forcing = []
    if modal:
        forcing.append((v / P.vehicle.magnet_spacing_m, "magnets passing at v/d"))
    if P.irregularity.enabled:
        forcing.append((v / P.irregularity.wavelength_min_m, "the shortest rail wavelength"))
    if not idas and forcing and max(f for f, _ in forcing) > 0:
        f, name = max(forcing)
        limits.append((math.sqrt(eps_b / coef) / (2 * math.pi * f),
                       f"the car body's a_v,max ({name}, {f:.3g} Hz at {speed_kmh:g} km/h)"))
    if not limits:
        return StepAdvice(math.inf, "nothing (rigid guideway, smooth rail or standstill)",
                          accuracy)
    return StepAdvice(*min(limits), accuracy)
