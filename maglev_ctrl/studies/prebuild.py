"""The paper study's model variants, and their Newmark steps compiled ahead in a forked child.

Every structure of the model (magnets, modes per span, amplifier, aerodynamic table) has its
own Newmark step, compiled once per machine into the compile cache
(:mod:`~maglev_ctrl.solvers.codegen`, 3-4 s of gcc each on a 2-core machine). A sweep
compiles its step in this process before it forks its workers, with the second core idle;
the study has seven structures (its runs, one more girder mode, the check amplifier, four
aerodynamic tables). :func:`compile_ahead` compiles them in a forked child started before
the tuning, so that on a fresh machine (cold cache) the compilation runs beside the study's
other work and each sweep finds its step in the cache. With a warm cache (every variant's
step record there, :mod:`~maglev_ctrl.solvers.step_cache`) no child is started. The child
computes nothing the study reads but the cache's files (each written atomically, identical
whoever compiles it): no number changes.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..physics import parameters as prm

__all__ = ["modal_variant", "actuator_variant", "study_variants", "compile_ahead"]


def modal_variant(params: prm.Parameters) -> prm.Parameters:
    """``params`` with one more girder mode per span (the modal check)."""
    return params.replace(**{"guideway.modes_per_span": params.guideway.modes_per_span + 1})


def actuator_variant(params: prm.Parameters) -> prm.Parameters | None:
    """``params`` with the amplifier of ``verdict.check_voltage_limit_V`` (the actuator
    check), or None when that is no tighter than the parameters' own amplifier."""
    limit = params.verdict.check_voltage_limit_V
    if not math.isfinite(limit) or limit >= params.magnet.voltage_limit_V:
        return None
    return params.replace(**{"magnet.voltage_limit_V": limit})


def study_variants(params: prm.Parameters, out) -> list[prm.Parameters]:
    """The model structures of the paper study of ``params`` (output folder ``out``: the
    sensitivity's table variants are written there, as the sensitivity writes them). Known
    before the tuning: the tuned gains are run inputs, not structure (a derivative gain
    would be, and the Z-N rules set none)."""
    from .paper_sensitivity import VARIANTS, variant_params

    found = [params, modal_variant(params), actuator_variant(params)]
    found += [variant_params(params, out, key) for key in VARIANTS]
    return [p for p in found if p is not None]


def _marker(params: prm.Parameters) -> Path:
    """The cache's marker that ``params``' structure has been compiled: its step record
    (:func:`~maglev_ctrl.solvers.step_cache.record_path`, written when the step is)."""
    from ..solvers.step_cache import record_path

    return record_path(params)


def _build(params: prm.Parameters) -> None:
    """Build ``params``' model and compile its Newmark step (mode shapes included, into the
    compile cache, with its record)."""
    from ..physics.model import Model
    from ..solvers.newmark import newmark_for

    newmark_for(Model(params)).step_fast


def compile_ahead(variants: list[prm.Parameters]):
    """Start a forked child compiling the steps of ``variants`` (module docstring); returns
    its :class:`~maglev_ctrl.design.jobs.Running` (``cancel()`` it when the study ends), or
    None where a child cannot be forked, compilation is off (each sweep then builds its
    own, as before) or every variant has its marker."""
    from ..design.jobs import Job, start_jobs
    from ..solvers.codegen import enabled

    todo = [p for p in variants if not _marker(p).exists()] if enabled() else []
    if not todo:
        return None
    jobs = [Job(tasks=[(i, lambda p=p: _build(p))]) for i, p in enumerate(todo)]
    running = start_jobs(jobs, background=True)
    return running if running.child is not None else None
