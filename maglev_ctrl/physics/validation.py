"""Checks of parameter values: single fields against their metadata, and the cross-field
constraints that keep a run meaningful.

:mod:`~maglev_ctrl.physics.parameters` declares each field with its unit, symbol, meaning and
allowed range; the functions here read that metadata and raise
:class:`~maglev_ctrl.errors.ParameterError` with one line naming the field, the value and
the allowed range. The ranges are what the model can represent with physically sensible
values (docs/model.md, "Parameter ranges"); :func:`check_cross_fields` adds the constraints
between fields (contact gap below the nominal gap, the re-check amplifier above the static point,
the guideway at least as long as the magnet array, the model's state count, Newmark's
stability limit when beta < gamma/2).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..errors import ParameterError

__all__ = ["check_field", "check_number", "check_table_path", "range_text",
           "check_cross_fields", "window_spans", "state_count", "MAX_STATES"]

#: most unknowns (second-order DOFs + first-order states) of the model's Newmark step: the
#: step solves a dense Newton system of this size at every step, and building its generated C
#: code grows with the square of it (measured: 84 states 7 s, 164 states 34 s and 0.6 GB,
#: 274 states 64 s and 1.4 GB; docs/model.md, "Parameter ranges")
MAX_STATES = 300


def _check_list(name: str, f: dataclasses.Field, value: Any) -> None:
    md = f.metadata
    lo_n, hi_n = md["length"]
    if not isinstance(value, tuple) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ParameterError(f"{name} = {value!r} has the wrong type: expected a number or a "
                             "list of numbers")
    if len(value) < lo_n or (hi_n is not None and len(value) > hi_n):
        want = f"{lo_n}" if lo_n == hi_n else f"at least {lo_n}"
        raise ParameterError(f"{name} = {list(value)!r} needs {want} value(s)")
    for v in value:
        check_number(name, md, v)


def _shown(value) -> str:
    """A value as the message shows it: floats in full, huge integers abbreviated."""
    if isinstance(value, int) and not isinstance(value, bool) and len(str(value)) > 20:
        return f"{str(value)[:20]}... ({len(str(value))} digits)"
    return repr(value)


def check_number(name: str, md, value, argument: str | None = None) -> None:
    """``value`` against the range in ``md`` (the field metadata keys ``lo, hi, lo_open,
    hi_open, allow_inf, also, unit``); ParameterError naming ``name`` (and ``argument``)."""
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer too large for a float
        finite = False
    except TypeError:
        raise ParameterError(f"{name} = {value!r} has the wrong type: expected a number",
                             argument=argument) from None
    if not finite and not (md.get("allow_inf") and value == math.inf):
        raise ParameterError(f"{name} = {_shown(value)} must be a finite number: allowed "
                             f"{range_text(md)} ({md['unit']})", argument=argument)
    if value in (md.get("also") or ()):
        return
    lo, hi = md.get("lo"), md.get("hi")
    bad = value != math.inf and (
        (lo is not None and (value <= lo if md.get("lo_open") else value < lo))
        or (hi is not None and (value >= hi if md.get("hi_open") else value > hi)))
    if bad:
        raise ParameterError(f"{name} = {_shown(value)} is out of range: allowed "
                             f"{range_text(md)} ({md['unit']})", argument=argument)


def check_field(name: str, f: dataclasses.Field, value: Any) -> None:
    """One field's type, choice and range (``name``: ``section.field``)."""
    md = f.metadata
    if md.get("length"):
        return _check_list(name, f, value)
    want = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str,
                                                      "bool": bool}[f.type]
    if want is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif want is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, want)
    if not ok:
        raise ParameterError(f"{name} = {value!r} has the wrong type: expected {want.__name__}")
    if md.get("choices") and value not in md["choices"]:
        raise ParameterError(f"{name} = {value!r} is not allowed: choose one of "
                             + ", ".join(repr(c) for c in md["choices"]))
    if want in (int, float):
        check_number(name, md, value)


def check_table_path(path: str) -> None:
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in path):
        raise ParameterError(f"aero.table = {path!r} contains control characters: not a file path")


def range_text(md) -> str:
    """The allowed range as the messages and ``params show`` state it: ``>= 1 and <= 200``,
    with ``0 or`` for an extra allowed value and ``or inf`` where inf means no limit."""
    lo, hi = md.get("lo"), md.get("hi")
    parts = []
    if lo is not None:
        parts.append(f"{'>' if md.get('lo_open') else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if md.get('hi_open') else '<='} {hi:g}")
    text = " and ".join(parts) if parts else "any value"
    also = md.get("also") or ()
    if also:
        text = " or ".join(f"{a:g}" for a in also) + " or " + text
    if md.get("allow_inf"):
        text += " or inf (no limit)"
    return text


# ---- cross-field constraints ------------------------------------------------------------------

def window_spans(params) -> int:
    """Spans under the magnets at any time, the Newmark model's window
    (:meth:`~maglev_ctrl.physics.layout.Layout.of`)."""
    from .layout import Layout

    return Layout.of(params).n_window


def state_count(params) -> tuple[int, int]:
    """``(second-order DOFs, first-order states)`` of the Newmark model
    (:class:`~maglev_ctrl.physics.layout.Layout`): vehicle heave and pitch of frame and body
    plus the window's girder modes; per magnet the flux, the flux-error integral, the
    derivative filter (kd > 0) and the Pade states of the delay."""
    from .layout import Layout

    lay = Layout.of(params)
    return lay.n_second, lay.n_first


def check_cross_fields(params) -> None:
    """The constraints between fields; ParameterError (one line) naming both fields."""
    v, mg, ir = params.vehicle, params.magnet, params.irregularity
    extent = (v.n_magnets - 1) * v.magnet_spacing_m
    if extent > v.length_m:
        raise ParameterError(
            f"vehicle.magnet_spacing_m = {v.magnet_spacing_m:g} puts the magnets over "
            f"{extent:g} m: (K-1) d must be <= vehicle.length_m = {v.length_m:g} m")
    g = params.guideway
    if g.n_spans * g.span_length_m < extent:
        raise ParameterError(
            f"guideway.n_spans = {g.n_spans} spans of {g.span_length_m:g} m are shorter than "
            f"the magnet array ((K-1) d = {extent:g} m): the vehicle never stands on the "
            "girders alone; add spans")
    if ir.wavelength_min_m >= ir.wavelength_max_m:
        raise ParameterError(
            f"irregularity.wavelength_min_m = {ir.wavelength_min_m:g} must be < "
            f"irregularity.wavelength_max_m = {ir.wavelength_max_m:g}")
    c = params.controller
    if params.simulation.paper_literal and (c.gap_gain != 0 or c.gap_rate_gain != 0):
        raise ParameterError(
            "simulation.paper_literal = true needs controller.gap_gain = 0 and "
            "controller.gap_rate_gain = 0 (the printed law has no gap feedback)")
    if not mg.contact_gap_m < mg.nominal_gap_m:
        raise ParameterError(
            f"magnet.contact_gap_m = {mg.contact_gap_m:g} m must be < magnet.nominal_gap_m = "
            f"{mg.nominal_gap_m:g} m (the vehicle would start in contact)")
    _check_amplifier(params)
    _check_schedule(c, params.simulation.paper_literal)
    _check_damping(g)
    _check_states(params)
    _check_newmark_stability(params)


def _check_amplifier(params) -> None:
    """The amplifier every verdict is re-checked with holds the static operating point:
    ``verdict.check_voltage_limit_V > V0 = R0 i0`` (the model's own limits are checked when
    its plant is built, ``plant._check_limits``)."""
    mg, vmax = params.magnet, params.verdict.check_voltage_limit_V
    v0 = mg.coil_resistance_ohm * mg.nominal_current_A
    if not vmax > v0:
        raise ParameterError(f"verdict.check_voltage_limit_V = {vmax:g} V must be > V0 = R0 i0 "
                             f"= {v0:g} V (the static coil voltage; inf: no re-check)")


#: the per-band gain lists of the controller's gain schedule
SCHEDULE_GAINS = ("kp", "ki", "gap_gain", "gap_rate_gain")


def _check_schedule(c, paper_literal: bool) -> None:
    """The gain schedule: switch speeds strictly ascending, and each per-band gain list
    ``len(schedule_speeds_kmh) + 1`` long (all empty without switch speeds)."""
    v = list(c.schedule_speeds_kmh)
    if any(b <= a for a, b in zip(v, v[1:])):
        raise ParameterError(f"controller.schedule_speeds_kmh = {v!r} must be strictly "
                             "ascending (km/h)")
    want = len(v) + 1 if v else 0
    for k in SCHEDULE_GAINS:
        got = list(getattr(c, f"schedule_{k}"))
        if len(got) != want:
            raise ParameterError(
                f"controller.schedule_{k} = {got!r} has {len(got)} values: needs {want} ("
                + (f"one per speed band, len(controller.schedule_speeds_kmh) + 1 = {want})"
                   if v else "empty without controller.schedule_speeds_kmh)"))
    if paper_literal and any(c.schedule_gap_gain + c.schedule_gap_rate_gain):
        raise ParameterError("simulation.paper_literal = true needs controller.schedule_gap_gain "
                             "and schedule_gap_rate_gain all 0 (the printed law has no gap "
                             "feedback)")


def _check_states(params) -> None:
    n2, n1 = state_count(params)
    if n2 + n1 > MAX_STATES:
        g = params.guideway
        raise ParameterError(
            f"guideway.modes_per_span = {g.modes_per_span} on {window_spans(params)} spans "
            f"under the vehicle (guideway.span_length_m = {g.span_length_m:g}) and "
            f"{params.vehicle.n_magnets} magnets give {n2 + n1} model states: allowed <= "
            f"{MAX_STATES} (fewer modes, longer spans or fewer magnets)")


def _omega_max(params) -> float:
    """The highest undamped natural frequency the parameters state, rad/s: the top girder
    mode (eq 11) and the car body on its suspension."""
    g, v = params.guideway, params.vehicle
    w_girder = 0.0
    if g.model == "modal":
        w_girder = ((g.modes_per_span * math.pi / g.span_length_m) ** 2
                    * math.sqrt(g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m))
    w_body = math.sqrt(v.suspension_stiffness_N_m2 / v.body_mass_per_length_kg_m)
    return max(w_girder, w_body)


def _check_newmark_stability(params) -> None:
    """Newmark with gamma >= 1/2 and beta >= gamma/2 is unconditionally stable (the default
    average acceleration, 1/4 and 1/2); with beta < gamma/2 it is stable for omega dt <=
    1 / sqrt(gamma/2 - beta) (undamped bound, the safe side), which the highest mode must
    meet. Accuracy is not checked here."""
    s = params.simulation
    if s.newmark_beta >= s.newmark_gamma / 2:
        return
    limit = 1.0 / math.sqrt(s.newmark_gamma / 2 - s.newmark_beta)
    w = _omega_max(params)
    if w * s.dt_s > limit:
        raise ParameterError(
            f"simulation.dt_s = {s.dt_s:g} s is beyond Newmark's stability limit for "
            f"simulation.newmark_beta = {s.newmark_beta:g} < gamma/2: the highest mode "
            f"({w / (2 * math.pi):.4g} Hz) needs dt <= {limit / w:.3g} s (or beta >= "
            f"gamma/2, unconditionally stable)")


def _check_damping(g) -> None:
    """A 'modal' list covers every mode; Rayleigh: distinct frequencies, every mode's ratio in
    [0, 1) (under-critical; omega_n = (n pi/L)^2 sqrt(EI/m), eq 11)."""
    z, (fa, fb) = g.modal_damping_ratio, g.rayleigh_frequencies_hz
    if g.damping_model == "modal" and 1 < len(z) < g.modes_per_span:
        raise ParameterError(f"guideway.modal_damping_ratio = {list(z)!r} has {len(z)} values "
                             f"for guideway.modes_per_span = {g.modes_per_span}: give one or "
                             "one per mode")
    if g.damping_model != "rayleigh":
        return
    if fa == fb:
        raise ParameterError(f"guideway.rayleigh_frequencies_hz = {[fa, fb]!r}: the two "
                             "frequencies must differ")
    a, b = g.rayleigh_coefficients()
    for n in range(1, g.modes_per_span + 1):
        w = (n * math.pi / g.span_length_m) ** 2 * math.sqrt(g.flexural_rigidity_Nm2
                                                             / g.mass_per_length_kg_m)
        zeta = a / (2 * w) + b * w / 2
        if not 0.0 <= zeta < 1.0:
            raise ParameterError(
                f"guideway.rayleigh_damping_ratios = {list(g.rayleigh_damping_ratios)!r} at "
                f"guideway.rayleigh_frequencies_hz = {[fa, fb]!r} give mode {n} "
                f"({w / (2 * math.pi):.4g} Hz) the damping ratio {zeta:.4g}: allowed >= 0 and "
                "< 1 for every mode")
