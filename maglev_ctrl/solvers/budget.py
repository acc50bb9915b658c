"""Resource guards: what a run, a moving-force check or a sweep will need, estimated from its
inputs before any work, and refused (:class:`~maglev_ctrl.errors.ResourceError`, exit 2)
when it exceeds the limits.

A run takes ``steps = route length / (v dt)`` steps (the rear magnet from its start to the
end of the route, as :class:`~maglev_ctrl.solvers.route.Route`), and keeps per step

* the integrator's history: the state ``[q, v, a, y, y']`` (twice: the segments and the
  assembled record), the magnet outputs G, h, V, i (twice), Newton's diagnostics;
* every span's modal q, v, a (``3 N n`` values: with ``steps`` growing with ``N`` this is
  what grows with ``n_spans^2``) and the midspan deflection and acceleration of every span
  (``2 N``, the output's share of ``N^2``);
* the car-body accelerations and the actuator figures;

plus, for the segment the vehicle is on one span, the per-step forcing (mode shapes at the
magnets), and once the tabulated rail profile (points every ``wavelength_min / 50`` along
the route). The IDAS reference keeps its whole solution (every span) several times and a
dense Jacobian. Each process also holds the toolkit itself (:data:`PROCESS_BYTES`) and the
build of the compiled step (:data:`BUILD_BYTES_PER_STATE2`).

Calibration (docs/architecture.md, "Limits"): the peak resident memory above the warmed-up
process was measured on nine Newmark runs (2-60 spans, 3-6 modes, 8-16 magnets, 10-100 km/h,
dt 0.25-1 ms, with and without delay states, 25 000-116 000 steps): the estimate is 1.01-1.24
times the measurement (``1.0 x`` the counted history + ``2.5 x`` the counted segment
arrays, plus :data:`RUN_OVERHEAD_BYTES`); IDAS on two runs (2 and 6 spans): ``2 x`` its
counted arrays. ``tests/test_budget.py`` checks the arrays against the peak numpy allocates
in a run (tracemalloc). ``timeseries.nc`` is exactly ``(6 K + 2 N + 11) x 8`` bytes per
step plus its header.

The limits are :data:`DEFAULT_MAX_MEMORY` (8 GB: safe on a 24 GB machine with other work)
and :data:`DEFAULT_MAX_OUTPUT` (2 GB), or the environment variables
``MAGLEV_CTRL_MAX_MEMORY`` / ``MAGLEV_CTRL_MAX_OUTPUT`` (sizes such as ``16GB``), which
:func:`use_limits` sets (so worker processes inherit them) and the CLI's ``--max-memory`` /
``--max-output`` set for one command; every check also takes ``max_memory`` /
``max_output`` keywords (bytes).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from dataclasses import dataclass

from ..errors import ParameterError, ResourceError

__all__ = ["Estimate", "estimate_run", "check_run", "estimate_moving_force",
           "check_moving_force", "estimate_sweep", "check_sweep", "estimate_study",
           "check_study", "route_steps", "limits",
           "use_limits", "parse_size", "format_size", "DEFAULT_MAX_MEMORY",
           "DEFAULT_MAX_OUTPUT", "PROCESS_BYTES", "WARN_FRACTION"]

DEFAULT_MAX_MEMORY = 8e9        #: bytes
DEFAULT_MAX_OUTPUT = 2e9        #: bytes
ENV_MEMORY, ENV_OUTPUT = "MAGLEV_CTRL_MAX_MEMORY", "MAGLEV_CTRL_MAX_OUTPUT"
#: resident memory of one process with the toolkit loaded and a model compiled, bytes
PROCESS_BYTES = 3e8
#: building and compiling the Newmark step, bytes per (model states)^2: measured 0.58 GB at
#: 164 states and 1.4 GB at 274 (peak of the build, gcc included)
BUILD_BYTES_PER_STATE2 = 1.7e4
#: a run's one-time memory besides its arrays, bytes: the chunked step functions it builds
#: and the allocator's slack (40-60 MB measured on the first run of a process)
RUN_OVERHEAD_BYTES = 6.4e7
#: the CLI warns (with the estimate) above this fraction of a limit
WARN_FRACTION = 0.25
#: bytes of one saved sweep run (its JSON record) and of a run's summary.json
RECORD_BYTES = 4096
#: calibrated factors on the counted arrays (module docstring)
HISTORY_FACTOR, SEGMENT_FACTOR, IDAS_FACTOR = 1.0, 2.5, 2.0
#: the study's reports and figures, bytes (generous)
REPORT_BYTES = 5e7
_SIZE_MAX = 1e15

_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "m": 1e6, "mb": 1e6, "g": 1e9, "gb": 1e9,
          "t": 1e12, "tb": 1e12, "kib": 2 ** 10, "mib": 2 ** 20, "gib": 2 ** 30, "tib": 2 ** 40}


@dataclass(frozen=True)
class Estimate:
    """What a piece of work will need: ``steps`` (of the longest run), peak ``memory``
    and written ``output``, bytes."""

    what: str
    steps: int
    memory: float
    output: float

    def describe(self) -> str:
        """``"12,345 steps, about 1.2 GB of memory and 80 MB of output"``."""
        return (f"{self.steps:,} steps, about {format_size(self.memory)} of memory and "
                f"{format_size(self.output)} of output")

    def large(self, max_memory: float | None = None, max_output: float | None = None) -> bool:
        """Whether it takes more than :data:`WARN_FRACTION` of a limit (worth a warning)."""
        mem, out = limits(max_memory, max_output)
        return self.memory > WARN_FRACTION * mem or self.output > WARN_FRACTION * out


# ---- limits -------------------------------------------------------------------------------------

def format_size(n: float) -> str:
    """Bytes as ``"830 MB"``, ``"4.3 GB"`` (decimal units)."""
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.2g} {unit}" if n < 10 * f else f"{n / f:.0f} {unit}"
    return f"{n:.0f} B"


def parse_size(text, name: str = "size", argument: str | None = None) -> float:
    """``"8GB"``, ``"500 MB"``, ``"2GiB"``, ``"2e9"`` -> bytes; ParameterError naming
    ``name`` unless a number > 0 and <= 1 PB with an optional unit (B, kB, MB, GB, TB; KiB,
    MiB, GiB, TiB)."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        m = re.fullmatch(r"\s*([0-9.]+(?:[eE][-+]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(text))
        unit = m.group(2).lower() if m else None
        if not m or unit not in _UNITS:
            raise ParameterError(f"{name} = {text!r}: expected a size such as 8GB, 500MB or "
                                 "2e9 (bytes)", argument=argument)
        try:
            value = float(m.group(1)) * _UNITS[unit]
        except ValueError:
            raise ParameterError(f"{name} = {text!r}: expected a size such as 8GB, 500MB or "
                                 "2e9 (bytes)", argument=argument) from None
    if not (math.isfinite(value) and 0 < value <= _SIZE_MAX):
        raise ParameterError(f"{name} = {text!r} is out of range: allowed > 0 and <= 1 PB",
                             argument=argument)
    return value


def limits(max_memory=None, max_output=None) -> tuple[float, float]:
    """``(memory, output)`` limits in bytes: the arguments where given, else the
    environment's ``MAGLEV_CTRL_MAX_MEMORY`` / ``MAGLEV_CTRL_MAX_OUTPUT``, else the
    defaults."""
    out = []
    for given, env, default, arg in ((max_memory, ENV_MEMORY, DEFAULT_MAX_MEMORY, "max_memory"),
                                     (max_output, ENV_OUTPUT, DEFAULT_MAX_OUTPUT, "max_output")):
        if given is not None:
            out.append(parse_size(given, arg, argument=arg))
        elif os.environ.get(env):
            out.append(parse_size(os.environ[env], env))
        else:
            out.append(default)
    return out[0], out[1]


@contextlib.contextmanager
def use_limits(max_memory=None, max_output=None):
    """``with use_limits(max_memory="16GB"):`` every check inside (and in worker processes
    started inside) uses these limits; None keeps the current one."""
    saved = {k: os.environ.get(k) for k in (ENV_MEMORY, ENV_OUTPUT)}
    try:
        for env, value, arg in ((ENV_MEMORY, max_memory, "max_memory"),
                                (ENV_OUTPUT, max_output, "max_output")):
            if value is not None:
                os.environ[env] = repr(parse_size(value, arg, argument=arg))
        yield limits()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _refuse(est: Estimate, max_memory, max_output, output: bool) -> Estimate:
    mem, out = limits(max_memory, max_output)
    if est.memory > mem:
        raise ResourceError(f"{est.what} would need about {format_size(est.memory)} of memory "
                            f"({est.steps:,} steps): the limit is {format_size(mem)} "
                            "(--max-memory; fewer spans, a larger dt or a higher speed)",
                            argument="max_memory")
    if output and est.output > out:
        raise ResourceError(f"{est.what} would write about {format_size(est.output)} "
                            f"({est.steps:,} steps): the limit is {format_size(out)} "
                            "(--max-output)", argument="max_output")
    return est


# ---- one run ----------------------------------------------------------------------------------

def _params(model_or_params):
    return getattr(model_or_params, "params", model_or_params)


def _speed_dt(params, speed_kmh, dt):
    """The run's speed (km/h) and step (s), checked against the fields' ranges."""
    from ..physics.parameters import check_value

    s = params.simulation
    speed = s.speed_kmh if speed_kmh is None else speed_kmh
    dt = s.dt_s if dt is None else dt
    check_value("simulation.speed_kmh", speed, argument="speed_kmh")
    check_value("simulation.dt_s", dt, argument="dt")
    return float(speed), float(dt)


def route_steps(params, speed_kmh: float, dt: float) -> int:
    """Steps of a complete run: the rear magnet from its start (``approach_m`` and the
    magnet array before span 1) to ``departure_m`` past the last span, at ``speed_kmh`` km/h
    with step ``dt`` s (:attr:`Route.n_steps <maglev_ctrl.solvers.route.Route.n_steps>`)."""
    g, s = params.guideway, params.simulation
    offsets = params.magnet_offsets_m
    dist = (g.n_spans * g.span_length_m + s.departure_m + s.approach_m
            + (max(offsets) - min(offsets)))
    return math.ceil(dist / (speed_kmh / 3.6 * dt) - 1e-9)


def _profile_points(params) -> float:
    """Points of the tabulated rail profile (spacing wavelength_min / 50 along the route)."""
    g, s, ir = params.guideway, params.simulation, params.irregularity
    offsets = params.magnet_offsets_m
    extent = max(offsets) - min(offsets)
    length = g.n_spans * g.span_length_m + s.departure_m + s.approach_m + 2 * extent + 2.0
    return length / (ir.wavelength_min_m / 50.0) + 1


def _output_bytes(params, steps: int) -> float:
    """``timeseries.nc`` (6 K + 2 N + 11 variables of doubles per step, plus the header)
    and ``summary.json``."""
    K, N = params.vehicle.n_magnets, params.guideway.n_spans
    return 8.0 * (6 * K + 2 * N + 11) * (steps + 1) + 65536


def estimate_run(model_or_params, speed_kmh: float | None = None, *, dt: float | None = None,
                 integrator: str = "newmark") -> Estimate:
    """Steps, peak memory (bytes, this process) and ``simulate`` output size of one run of
    ``model_or_params`` (a Model or Parameters) at ``speed_kmh`` (default
    ``simulation.speed_kmh``) with step ``dt`` s (default ``simulation.dt_s``)."""
    from ..physics.validation import state_count, window_spans

    params = _params(model_or_params)
    speed, dt = _speed_dt(params, speed_kmh, dt)
    g, K = params.guideway, params.vehicle.n_magnets
    N, nm = g.n_spans, g.modes_per_span
    n2, n1 = state_count(params)
    T = route_steps(params, speed, dt) + 1
    dataset = 3 * N * nm + 2 * N + 4 * K + 3          # every span's modes, midspans, actuator
    if integrator == "idas":
        n2 = 4 + N * nm
        nx = 2 * n2 + n1
        per_step = IDAS_FACTOR * (4 * nx + 2 * (n2 + 4 * K) + 4 * K + dataset)
        fixed = 4.0 * nx * nx                         # the dense Jacobian and its factors
        segment = 0.0
    else:
        nX, ng = 3 * n2 + 2 * n1, window_spans(params) * nm
        per_step = HISTORY_FACTOR * (2 * nX + 8 * K + 4 + dataset)
        seg_steps = math.ceil(g.span_length_m / (speed / 3.6 * dt))
        segment = SEGMENT_FACTOR * min(seg_steps, T) * (nX + 4 * K + 2 + 6 * K * ng + 14 * K)
        fixed = 0.0
    memory = (PROCESS_BYTES + RUN_OVERHEAD_BYTES + BUILD_BYTES_PER_STATE2 * (n2 + n1) ** 2
              + 8.0 * (T * per_step + segment + fixed + 6 * _profile_points(params)))
    what = f"a run at {speed:g} km/h with dt {dt:g} s ({integrator})"
    return Estimate(what, T - 1, memory, _output_bytes(params, T - 1))


def check_run(model_or_params, speed_kmh: float | None = None, *, dt: float | None = None,
              integrator: str = "newmark", output: bool = False, max_memory=None,
              max_output=None) -> Estimate:
    """:func:`estimate_run`, refused with ResourceError (one line: the estimate and the limit)
    above the memory limit and, with ``output`` (the caller writes ``timeseries.nc``), above
    the output limit. Speed and step are checked against their fields' ranges first
    (ParameterError about ``speed_kmh`` / ``dt``). Returns the estimate."""
    est = estimate_run(model_or_params, speed_kmh, dt=dt, integrator=integrator)
    return _refuse(est, max_memory, max_output, output)


# ---- the moving-force check -------------------------------------------------------------------

def estimate_moving_force(params, speed_kmh: float, *, dt: float | None = None) -> Estimate:
    """The closed-form check of span 1 (:func:`~maglev_ctrl.solvers.moving_force.
    moving_force`): ``(L / v + 2 periods of mode 1) / dt`` steps of the span's modes; about
    ``126 n`` doubles per step for ``n`` modes (measured on 183 000 steps with 3 and 6 modes:
    the integrator's history and the closed form's complex temporaries)."""
    speed, dt = _speed_dt(params, speed_kmh, dt)
    g = params.guideway
    nm = g.modes_per_span
    w1 = (math.pi / g.span_length_m) ** 2 * math.sqrt(g.flexural_rigidity_Nm2
                                                      / g.mass_per_length_kg_m)
    steps = math.ceil((g.span_length_m / (speed / 3.6) + 4 * math.pi / w1) / dt)
    memory = PROCESS_BYTES + 8.0 * (steps + 1) * (140 * nm + 16)    # measured: 126 nm
    return Estimate(f"the moving-force check at {speed:g} km/h with dt {dt:g} s", steps, memory,
                    8.0 * 3 * (steps + 1) + 65536)


def check_moving_force(params, speed_kmh: float, *, dt: float | None = None, max_memory=None,
                       max_output=None) -> Estimate:
    """:func:`estimate_moving_force`, refused above the limits (ResourceError)."""
    return _refuse(estimate_moving_force(params, speed_kmh, dt=dt), max_memory, max_output,
                   True)


# ---- sweeps -----------------------------------------------------------------------------------

def estimate_sweep(params, speeds_kmh, *, runs_per_speed: int = 1, workers: int | None = 1,
                   dt: float | None = None) -> Estimate:
    """A sweep of ``len(speeds_kmh) x runs_per_speed`` runs (aero settings x seeds) on
    ``workers`` processes: peak memory = the collecting process plus the ``workers`` largest
    runs at once (each in its own process); output = one record per run plus ``sweep.nc``
    and ``summary.json``; ``steps`` of the longest run."""
    speeds = sorted(float(v) for v in speeds_kmh)
    n_runs = len(speeds) * int(runs_per_speed)
    if not speeds:
        return Estimate("an empty sweep", 0, PROCESS_BYTES, 65536)
    w = max(1, min(int(workers or 1), n_runs))
    per_speed = [estimate_run(params, v, dt=dt) for v in speeds]
    # the w largest runs at once: each speed's estimate repeated runs_per_speed times, taken
    # largest first (counted, not listed: a count of 1e23 must not become a list)
    memory, left = 0.0, w
    for m in sorted((e.memory for e in per_speed), reverse=True):
        take = min(left, int(runs_per_speed))
        memory, left = memory + take * m, left - take
        if not left:
            break
    memory += PROCESS_BYTES if w > 1 else 0.0
    what = f"the sweep of {n_runs:,} runs on {w} worker{'s' if w > 1 else ''}"
    return Estimate(what, per_speed[0].steps, memory,
                    n_runs * RECORD_BYTES * 1.5 + 65536)


def check_sweep(params, speeds_kmh, *, runs_per_speed: int = 1, workers: int | None = 1,
                dt: float | None = None, max_memory=None, max_output=None) -> Estimate:
    """:func:`estimate_sweep`, refused above the limits (ResourceError); each speed is
    checked against ``simulation.speed_kmh``'s range first."""
    est = estimate_sweep(params, speeds_kmh, runs_per_speed=runs_per_speed, workers=workers,
                         dt=dt)
    return _refuse(est, max_memory, max_output, True)


# ---- the paper study --------------------------------------------------------------------------

#: the paper study's lowest speed, km/h, and its sweeps' runs (main grid, aero-table variants,
#: the two re-checks; aero on and off), full and quick (docs/paper_study.md)
STUDY_SPEED_MIN_KMH = 100.0
STUDY_RUNS = {False: (121, 7, 13), True: (7, 3, 7)}
#: the aerodynamic-table variants of the sensitivity and the seeds they use (at most)
STUDY_VARIANTS, STUDY_SENSITIVITY_SEEDS = 4, 3


def study_runs(quick: bool = False, seeds: int = 1) -> int:
    """Runs of the paper study: its main sweep on ``seeds`` seeds, the sensitivity's variants
    on up to 3 of them and the two re-checks on one (aero on and off each)."""
    main, sens, recheck = STUDY_RUNS[bool(quick)]
    return 2 * (main * seeds + STUDY_VARIANTS * sens * min(seeds, STUDY_SENSITIVITY_SEEDS)
                + 2 * recheck)


def estimate_study(params, *, quick: bool = False, dt: float | None = None,
                   workers: int | None = None, seeds: int = 1) -> Estimate:
    """The paper study (:func:`~maglev_ctrl.studies.paper.paper_study`) at its heaviest:
    its sweeps from 100 km/h (the modal re-check with one more girder mode) on ``workers``
    processes (default: the CPUs), or its step-size check (one run at dt/4, at any speed
    from 100 km/h); output: every sweep's run records and the reports and figures."""
    g = params.guideway
    try:
        more = params.replace(**{"guideway.modes_per_span": min(g.modes_per_span + 1, 20)})
    except ParameterError:
        more = params
    w = max(1, int(workers or os.cpu_count() or 1))
    sweep = estimate_sweep(more, [STUDY_SPEED_MIN_KMH], runs_per_speed=w, workers=w, dt=dt)
    dt0 = params.simulation.dt_s if dt is None else dt
    fine = estimate_run(params, STUDY_SPEED_MIN_KMH, dt=max(dt0 / 4, 1e-6))
    memory = max(sweep.memory, fine.memory)
    n_runs = study_runs(quick, seeds)
    return Estimate(f"the paper study ({'quick' if quick else 'full grid'}, {w} "
                    f"worker{'s' if w > 1 else ''})", fine.steps, memory,
                    n_runs * RECORD_BYTES * 1.5 + REPORT_BYTES)


def check_study(params, *, quick: bool = False, dt: float | None = None,
                workers: int | None = None, seeds: int = 1, max_memory=None,
                max_output=None, designs: int = 1) -> Estimate:
    """:func:`estimate_study`, refused above the limits (ResourceError). ``designs``: the
    designs the study runs one after the other (a second one adds its main sweep on
    ``seeds`` seeds and its two re-checks, aero on and off, to the output; the memory is a
    design's)."""
    est = estimate_study(params, quick=quick, dt=dt, workers=workers, seeds=seeds)
    if designs > 1:
        main, _, recheck = STUDY_RUNS[bool(quick)]
        extra = (designs - 1) * 2 * (main * seeds + 2 * recheck) * RECORD_BYTES * 1.5
        est = Estimate(est.what.replace("the paper study (", f"the paper study ({designs} "
                                        "designs, ", 1), est.steps, est.memory,
                       est.output + extra)
    return _refuse(est, max_memory, max_output, True)
