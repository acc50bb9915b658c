"""maglev_ctrl: control design around the plant of an EMS maglev vehicle on flexible girders.

The public API (python-control style: ``import maglev_ctrl as mc``)::

    params = mc.paper()                                   # Tables 1-3, errata applied
    model = mc.Model(params)                              # the one CasADi model
    run = mc.simulate(model, 500.0)                       # one crossing at 500 km/h
    plant = mc.linearize(model, 0.0, "approach")          # python-control StateSpace inside
    t = mc.tune(params, rule="zn-pi")                     # Ziegler-Nichols done right

Layers (folders; imports only go downward, see ``docs/architecture.md``):
``physics`` (parameters, aero, irregularity, model, trim, run inputs) -> ``solvers`` (Newmark,
IDAS reference, simulate, closed-form checks) -> ``design`` (linearisation, loop, crossings,
margins, tuning) -> ``studies`` (sweeps, the paper study, the stability study) -> ``cli``.
``errors``, ``files`` (atomic output) and ``render`` (report rendering) sit below them all.

Names are imported on first use, so ``import maglev_ctrl`` (and the CLI's fast commands)
load neither CasADi nor python-control nor matplotlib.
"""

from __future__ import annotations

import importlib

from ._version import __version__  # noqa: F401  (public; __all__ is built below)
from .errors import (ContactError, ConvergenceError, EquilibriumError, MaglevError,  # noqa: F401
                     ParameterError)

#: public name -> (module, attribute)
_API = {
    # physics
    "Parameters": ("physics.parameters", "Parameters"),
    "paper": ("physics.parameters", "paper"),
    "load_params": ("physics.parameters", "load"),
    "loads_params": ("physics.parameters", "loads"),
    "dump_params": ("physics.parameters", "dumps"),
    "PRESETS": ("physics.parameters", "PRESETS"),
    "Model": ("physics.model", "Model"),
    "RunInputs": ("physics.inputs", "RunInputs"),
    "Trim": ("physics.trim", "Trim"),
    # solvers
    "simulate": ("solvers.simulate", "simulate"),
    "RunResult": ("solvers.simulate", "RunResult"),
    "RunSummary": ("solvers.simulate", "RunSummary"),
    "moving_force": ("solvers.moving_force", "moving_force"),
    # design
    "linearize": ("design.linearise", "linearize"),
    "LinearPlant": ("design.linearise", "LinearPlant"),
    "Loop": ("design.loop", "Loop"),
    "close_loop": ("design.loop", "close_loop"),
    "closed_loop_eigenvalues": ("design.loop", "closed_loop_eigenvalues"),
    "RULES": ("design.crossings", "RULES"),
    "gain_sweep": ("design.crossings", "gain_sweep"),
    "ultimate_point": ("design.crossings", "ultimate_point"),
    "apply_rule": ("design.crossings", "apply_rule"),
    "margins": ("design.margins", "margins"),
    "Margins": ("design.margins", "Margins"),
    "tune": ("design.tuning", "tune"),
    "Tuning": ("design.tuning", "Tuning"),
    "NonlinearCheck": ("design.tuning", "NonlinearCheck"),
    "write_tuning_sheet": ("design.tuning_report", "write"),
    # studies
    "run_sweep": ("studies.sweep", "run_sweep"),
    "run_sweeps": ("studies.sweep", "run_sweeps"),
    "Sweep": ("studies.sweep", "Sweep"),
    "SweepError": ("studies.sweep", "SweepError"),
    "paper_study": ("studies.paper", "paper_study"),
    "StudyResult": ("studies.paper", "StudyResult"),
    "stability_study": ("studies.stability", "run_study"),
    "write_stability_study": ("studies.stability", "write_study"),
    "margins_vs_speed": ("studies.stability", "margins_vs_speed"),
    "critical_speeds": ("studies.stability", "critical_speeds"),
    "margin_study": ("studies.stability", "margin_study"),
    "modal_convergence_study": ("studies.convergence", "modal_convergence_study"),
    "over_girder": ("design.over_girder", "over_girder"),
    "robust_design": ("design.robust_design", "robust_design"),
    "RobustDesign": ("design.robust_design", "RobustDesign"),
    "nonlinear_comparison": ("design.robust_design", "nonlinear_comparison"),
    "write_design": ("design.robust_report", "write"),
}

__all__ = sorted([*_API, "__version__", "MaglevError", "ParameterError", "EquilibriumError",
                  "ContactError", "ConvergenceError"])


def __getattr__(name: str):
    try:
        module, attr = _API[name]
    except KeyError:
        raise AttributeError(f"module 'maglev_ctrl' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f".{module}", __name__), attr)
    globals()[name] = value
    return value


def __dir__():
    return __all__
