"""Parameters as validated data: SI units, paper symbols, TOML load and dump.

Every quantity the model uses lives here, in one of eight frozen sections
(:class:`Guideway`, :class:`Vehicle`, :class:`Magnet`, :class:`Controller`, :class:`Aero`,
:class:`Irregularity`, :class:`Simulation`, :class:`Verdict`: the tuning sheet's thresholds)
collected in :class:`Parameters`. Each field
carries its unit, the paper's symbol and its allowed range in ``dataclasses.field``
metadata; :meth:`Parameters.validate` checks them all and raises
:class:`~maglev_ctrl.errors.ParameterError` with one line naming the field, the value and the
range.

The ``paper`` preset (:func:`paper`) holds Tables 1-3 of the source paper with the unit
errata of ``physics-notes`` section 1 applied (listed in :data:`PAPER_ERRATA`), plus
documented defaults for every quantity the paper does not give (:data:`NOT_IN_PAPER`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from .validation import check_cross_fields, check_field, check_number, check_table_path, range_text

__all__ = [
    "Guideway", "Vehicle", "Magnet", "Controller", "Aero", "Irregularity", "Simulation", "Verdict",
    "Parameters", "paper", "load", "loads", "dumps", "PRESETS", "PAPER_ERRATA", "NOT_IN_PAPER",
    "RUN_INPUT_FIELDS", "structural_text", "save", "check_value", "field_metadata",
]


def _f(default, unit: str, symbol: str, doc: str, lo=None, hi=None, lo_open=False, hi_open=False,
       choices=None, allow_inf=False, length=None, also=None):
    """A documented field: unit, paper symbol, meaning and allowed range (docs/model.md,
    "Parameter ranges": what the model represents with physically sensible values).
    ``allow_inf``: +inf is a valid value (``inf`` in TOML: "no limit"); ``also``: values
    allowed outside the range (0 for "none"); ``length``: the field is a list of floats of
    that many entries (``(1, None)``: one or more), each in the range."""
    return field(default=default, metadata=dict(unit=unit, symbol=symbol, doc=doc, lo=lo, hi=hi,
                                                lo_open=lo_open, hi_open=hi_open, choices=choices,
                                                allow_inf=allow_inf, length=length, also=also))


@dataclass(frozen=True)
class Guideway:
    """Series of identical simply supported girders (paper Table 1, eqs 1-2, 10-12)."""

    model: str = _f("modal", "-", "-", "'modal': N simple spans in modal coordinates; "
                    "'rigid': no girder deflection", choices=("modal", "rigid"))
    n_spans: int = _f(12, "-", "N", "number of spans (the paper runs 12 spans, 300 m; memory and output grow with "
                   "the route length and the spans: see --max-memory)", 1, 1000)
    span_length_m: float = _f(25.0, "m", "L", "span length (Table 1)", 1.0, 200.0)
    flexural_rigidity_Nm2: float = _f(2.5e10, "N m^2", "EI", "flexural rigidity (Table 1 prints "
                                      "2.5e7 kN m^2)", 1e6, 1e13)
    mass_per_length_kg_m: float = _f(3760.0, "kg/m", "m", "girder mass per unit length (Table 1: "
                                     "3.76 t/m)", 50.0, 1e5)
    damping_Ns_m2: float = _f(15.4e3, "N s/m^2", "c", "girder damping per unit length (Table 1: "
                              "15.4 kN s/m/m)", 0.0, 1e8)
    modes_per_span: int = _f(3, "-", "n", "assumed modes sin(n pi x/L) per span, eq 10 (not "
                             "in the paper; what 3 modes miss, and why every stability verdict "
                             "is re-checked with one more: docs/model.md s.9)", 1, 20)
    damping_model: str = _f("mass", "-", "-", "'mass': the paper's c per unit length (modal "
                            "damping ratio c / (2 m omega_n), falling as 1/n^2); 'modal': "
                            "modal_damping_ratio per mode; 'rayleigh': ratios "
                            "rayleigh_damping_ratios at rayleigh_frequencies_hz",
                            choices=("mass", "modal", "rayleigh"))
    modal_damping_ratio: tuple = _f((0.02,), "-", "zeta_n", "damping ratio of every mode (one "
                                    "value) or of each mode (a list, mode 1 first), with "
                                    "damping_model = 'modal'", 0.0, 1.0, lo_open=False,
                                    hi_open=True, length=(1, None))
    rayleigh_damping_ratios: tuple = _f((0.02, 0.02), "-", "zeta_a, zeta_b", "damping ratios at "
                                        "the two rayleigh_frequencies_hz, with damping_model = "
                                        "'rayleigh'", 0.0, 1.0, hi_open=True, length=(2, 2))
    rayleigh_frequencies_hz: tuple = _f((6.0, 100.0), "Hz", "f_a, f_b", "the two frequencies "
                                        "of the Rayleigh fit (mass- and stiffness-proportional "
                                        "damping), with damping_model = 'rayleigh'", 0.01, 1e4,
                                        length=(2, 2))

    def rayleigh_coefficients(self) -> tuple[float, float]:
        """(a, b) of C = a M + b K (1/s, s): zeta(w) = a/(2w) + b w/2 is zeta_a, zeta_b at
        w_a, w_b = 2 pi f_a, 2 pi f_b (``rayleigh_damping_ratios``, ``rayleigh_frequencies_hz``)."""
        (za, zb), (fa, fb) = self.rayleigh_damping_ratios, self.rayleigh_frequencies_hz
        wa, wb = 2 * math.pi * fa, 2 * math.pi * fb
        den = wb ** 2 - wa ** 2
        return 2 * wa * wb * (za * wb - zb * wa) / den, 2 * (zb * wb - za * wa) / den


@dataclass(frozen=True)
class Vehicle:
    """Rigid levitation frame + rigid car body, both in heave and pitch (Table 2, eqs 3-4)."""

    length_m: float = _f(25.0, "m", "l", "car (and levitation frame) length (Table 2)", 1.0,
                         200.0)
    n_magnets: int = _f(8, "-", "K", "number of magnets (magnetic wheels) (Table 2)", 1, 64)
    frame_mass_per_length_kg_m: float = _f(1200.0, "kg/m", "m_b", "levitation-frame mass per "
                                           "unit length (Table 2)", 10.0, 1e5)
    body_mass_per_length_kg_m: float = _f(600.0, "kg/m", "m_v", "car-body mass per unit length "
                                          "(Table 2)", 10.0, 1e5)
    magnet_mass_kg: float = _f(200.0, "kg", "m_w", "lumped mass of one magnet (Table 2)", 0.0,
                               1e5)
    suspension_damping_Ns_m2: float = _f(4.1e3, "N s/m^2", "c_v", "secondary damping per metre "
                                         "of car length (Table 2 prints N s/m; eq 3 multiplies "
                                         "by l)", 0.0, 1e8)
    suspension_stiffness_N_m2: float = _f(7.5e3, "N/m^2", "k_v", "secondary stiffness per metre "
                                          "of car length (Table 2 prints N/m)", 1.0, 1e9)
    magnet_spacing_m: float = _f(3.125, "m", "d", "distance between neighbouring magnets "
                                 "(not in the paper; default l/K)", 0.05, 200.0)
    gravity_m_s2: float = _f(9.81, "m/s^2", "g", "gravitational acceleration (1-30: the Moon "
                             "to Jupiter)", 1.0, 30.0)


@dataclass(frozen=True)
class Magnet:
    """Magnet flux circuit (eqs 5-6, Table 2 with units corrected, Table 3 gap)."""

    nominal_current_A: float = _f(25.0, "A", "i0", "nominal coil current (Table 2 prints "
                                  "'i0 (Ohm) = 25': units swapped)", 0.1, 1e5)
    coil_resistance_ohm: float = _f(1.0, "Ohm", "R0", "coil resistance (Table 2 prints "
                                    "'R0 (A) = 1.0': units swapped)", 1e-4, 1e4)
    nominal_gap_m: float = _f(0.030, "m", "h0", "nominal (static) levitation gap (Table 3)", 1e-3,
                              1.0)
    contact_gap_m: float = _f(0.001, "m", "h_min", "a gap at or below this is magnet-rail "
                              "contact and stops a run (not in the paper; must "
                              "be below nominal_gap_m)", 0.0, 1.0)
    voltage_limit_V: float = _f(float("inf"), "V", "V_max", "coil voltage saturation |V| <= "
                                "V_max of the magnet's power amplifier, after the loop delay "
                                "(not in the paper, which has none: inf, the paper's ideal "
                                "amplifier; every verdict is re-checked with "
                                "verdict.check_voltage_limit_V, docs/model.md s.10). With this or "
                                "current_limit_A finite the amplifier is a two-quadrant chopper "
                                "(V of either sign, current never negative: an attractive magnet "
                                "cannot push) and the integral has anti-windup; must exceed "
                                "V0 = R0 i0", 1e-3, 1e12, allow_inf=True)
    current_limit_A: float = _f(float("inf"), "A", "i_max", "coil current limit of the power "
                                "amplifier, held while the voltage limit allows (inf: no "
                                "limit; must exceed i0)", 1e-3, 1e12, allow_inf=True)


@dataclass(frozen=True)
class Controller:
    """On-board controller, eq 7 with the gap-dependent flux reference of physics-notes s.3.

    V_k = V0 + Kp e_k + Ki int(e_k) dt,   e_k = gamma_ref,k - gamma_k,
    gamma_ref,k = gamma0 + g_h (h_k - h0) + g_d dh_k/dt,   V0 = R0 i0.
    g_h = g_d = 0 is the paper's law. The command passes through a loop delay modelled as a
    Pade approximant of order ``pade_order`` (0 s delay: no delay states).

    The default Kp, Ki are the Ziegler-Nichols PI gains that ``maglev-ctrl tune`` derives for
    this preset (standstill on the approach, all magnets with a common gain: K_cr = 125.0 V m/A,
    T_cr = 8.27 ms; Kp = 0.45 K_cr, Ki = 0.54 K_cr/T_cr), rounded to 4 digits; g_h, g_d place
    a rigid-heave levitation mode at 3 Hz, damping 0.7 (physics-notes s.3).
    """

    kp: float = _f(56.25, "V m/A", "K_p", "proportional gain on the flux error (Table 3: 0.043 "
                   "for the paper's law)", 0.0, 1e9)
    ki: float = _f(8165.0, "V m/(A s)", "K_i", "integral gain on the flux error (Table 3: 0.34)",
                   0.0, 1e12)
    gap_gain: float = _f(1.51e4, "A/m per m", "g_h", "flux reference per metre of gap error "
                         "(0: the paper's law)", 0.0, 1e12)
    gap_rate_gain: float = _f(1.12e3, "A s/m per m", "g_d", "flux reference per m/s of gap "
                              "rate (0: the paper's law)", 0.0, 1e12)
    kd: float = _f(0.0, "V m s/A", "K_d", "derivative gain on the flux error, filtered by "
                   "1/(1 + s T_f) (0: no derivative states in the model; Z-N PID rules set it)",
                   0.0, 1e9)
    derivative_filter_s: float = _f(1e-3, "s", "T_f", "time constant of the derivative filter",
                                    1e-6, 1.0)
    loop_delay_s: float = _f(0.002, "s", "tau", "sensor-to-actuator loop delay (the paper "
                             "neglects it, assumption 4; 0: no delay states)",
                             1e-5, 0.1, also=(0.0,))
    pade_order: int = _f(3, "-", "-", "order of the Pade approximant of the loop delay (3: "
                         "K_cr within 0.01 % of order 6; order 1 misplaces it by 26 %)", 1, 8)
    antiwindup_tracking_s: float = _f(0.005, "s", "T_t", "tracking time constant of the "
                                      "back-calculation anti-windup of the flux-error integral "
                                      "(z' = e + (V - V_cmd)/(K_i T_t) while the amplifier "
                                      "limits V; between the loop delay and K_p/K_i; inf: no "
                                      "anti-windup; used only with a finite magnet.voltage_"
                                      "limit_V or current_limit_A)", 1e-6, 1e3,
                                      allow_inf=True)
    # gain schedule (docs/model.md s.3): a run at v km/h uses band i = number of switch
    # speeds <= v (a switch speed opens the upper band); empty: the scalar gains above
    schedule_speeds_kmh: tuple = _f((), "km/h", "v_s", "gain schedule: switch speeds, strictly "
                                    "ascending (empty: no schedule)", 0.0, 2000.0,
                                    lo_open=True, length=(0, None))
    schedule_kp: tuple = _f((), "V m/A", "K_p", "Kp per speed band (len(schedule_speeds_kmh) "
                            "+ 1 values with a schedule)", 0.0, 1e9, length=(0, None))
    schedule_ki: tuple = _f((), "V m/(A s)", "K_i", "Ki per speed band", 0.0, 1e12,
                            length=(0, None))
    schedule_gap_gain: tuple = _f((), "A/m per m", "g_h", "g_h per speed band", 0.0, 1e12,
                                  length=(0, None))
    schedule_gap_rate_gain: tuple = _f((), "A s/m per m", "g_d", "g_d per speed band", 0.0,
                                       1e12, length=(0, None))


@dataclass(frozen=True)
class Aero:
    """Quasi-steady aerodynamic lift and pitching moment, eq 13."""

    enabled: bool = _f(True, "-", "-", "apply aerodynamic lift and pitching moment")
    scale: float = _f(1.0, "-", "-", "factor on both coefficient tables", 0.0, 1.0e3)
    table: str = _f("", "-", "C_y(alpha), C_M(alpha)", "CSV file with columns alpha_deg, C_y, "
                    "C_M (alpha strictly increasing); empty: the shipped illustrative table")
    air_density_kg_m3: float = _f(1.225, "kg/m^3", "rho", "air density (not in the paper)", 0.01,
                                  10.0)
    frontal_area_m2: float = _f(12.0, "m^2", "S", "frontal (reference) area (not in the paper)",
                                0.1, 1000.0)
    reference_height_m: float = _f(4.0, "m", "h_v", "reference length of the pitching moment "
                                   "(not in the paper)", 0.1, 100.0)
    applied_to: str = _f("car_body", "-", "-", "body the loads act on: 'car_body' (physical) or "
                         "'frame' (eq 3 as printed)", choices=("car_body", "frame"))
    heave_induced_angle: bool = _f(False, "-", "-", "add -du/dt / v of the loaded body to the "
                                   "angle of attack")


@dataclass(frozen=True)
class Irregularity:
    """Vertical rail irregularity sampled from the PSD of eq 14 (spectral representation)."""

    enabled: bool = _f(True, "-", "-", "apply the rail irregularity")
    seed: int = _f(1, "-", "-", "random seed of the phases and frequencies", 0, 2**32 - 1)
    psd_amplitude: float = _f(1.5e-7, "m^2 rad/m (printed m)", "A_v", "PSD level, eq 14 (1e4 x the paper's "
                              "makes the magnets hit the rail at 300 km/h)", 0.0, 1.0)
    omega_r_rad_m: float = _f(2.06e-6, "rad/m", "Omega_r", "PSD corner, eq 14", 1e-12,
                              100.0)
    omega_c_rad_m: float = _f(0.825, "rad/m", "Omega_c", "PSD corner, eq 14", 1e-6,
                              100.0)
    wavelength_min_m: float = _f(1.0, "m", "-", "shortest sampled wavelength (not in the paper; "
                                 "the profile is tabulated at 1/50 of it along the route)", 0.05,
                                 1e4)
    wavelength_max_m: float = _f(80.0, "m", "-", "longest sampled wavelength (not in the paper)",
                                 0.05, 1e4)
    n_components: int = _f(400, "-", "-", "number of harmonic components (the profile "
                           "is tabulated along the route at every model build: 4000 take 0.3 s "
                           "on two spans)", 1, 20000)
    taper_m: float = _f(10.0, "m", "-", "length over which the profile ramps in from zero at "
                        "the front magnet's start position (trimmed start)", 0.0, 1e4)


@dataclass(frozen=True)
class Simulation:
    """Run set-up and the Newmark-consistent collocation (paper: dt = 1 ms, tol 1e-3)."""

    speed_kmh: float = _f(300.0, "km/h", "v", "constant vehicle speed (below 1 km/h a "
                          "crossing is hours of model time; standstill: linearize)", 1.0, 2000.0)
    dt_s: float = _f(1e-3, "s", "Delta t", "time step (the paper uses 1 ms; Newmark's average "
                     "acceleration is stable at any step, accuracy: docs/model.md)", 1e-6, 0.1)
    newmark_beta: float = _f(0.25, "-", "beta", "Newmark beta (1/4: average acceleration)", 0.0,
                             0.5, lo_open=True)
    newmark_gamma: float = _f(0.5, "-", "gamma", "Newmark gamma; the first-order states use "
                              "the same weight (trapezoidal rule for 1/2)", 0.5, 1.0)
    unbalanced_tol: float = _f(1e-6, "-", "-", "Newton stops when the RMS of the scaled "
                               "residual (unbalanced forces / G0, see docs/model.md) is below "
                               "this (the paper: 1e-3; one the step cannot meet, "
                               "e.g. below round-off, stops the run: exit 4)", 0.0, 1.0,
                               lo_open=True)
    max_newton_iter: int = _f(8, "-", "-", "Newton iterations per step at most", 1, 50)
    approach_m: float = _f(25.0, "m", "-", "rigid approach ahead of span 1: distance from the "
                           "front magnet to span 1 at t = 0", 0.0, 1e4)
    departure_m: float = _f(0.0, "m", "-", "rigid run-out after the rear magnet leaves the "
                            "last span", 0.0, 1e4)
    paper_literal: bool = _f(False, "-", "-", "reproduce the printed equations (eq 8 gap sign, "
                             "no girder deflection in the gap); for comparison only")
    girder_period_match: bool = _f(True, "-", "-", "Newmark runs pre-warp each girder mode's "
                                   "stiffness and damping so that the discrete oscillation has "
                                   "the mode's own frequency (no period error; docs/model.md "
                                   "s.4); false: the paper's plain Newmark")


@dataclass(frozen=True)
class Verdict:
    """Engineering thresholds of the tuning sheet's verdict (not in the paper).

    A design stable everywhere is PASSED only when every margin meets these at every
    operating point checked; otherwise "PASSED with warnings" names each shortfall.
    """

    ms_max: float = _f(2.0, "-", "M_s", "largest peak sensitivity max |S(jw)| accepted (6 dB)",
                       1.0, 100.0)
    pm_min_deg: float = _f(30.0, "deg", "PM", "smallest phase margin accepted", 0.0, 180.0)
    gm_upper_min: float = _f(2.0, "-", "GM", "smallest upper gain margin accepted (a factor "
                             "on the controller)", 1.0, 100.0)
    gm_lower_max: float = _f(0.5, "-", "GM_l", "largest lower gain margin accepted (the "
                             "controller may drop to this factor)", 0.0, 1.0)
    delay_margin_min_fraction: float = _f(0.5, "-", "-", "smallest delay margin accepted, as a "
                                          "fraction of controller.loop_delay_s", 0.0,
                                          100.0)
    check_voltage_limit_V: float = _f(440.0, "V", "V_max", "the amplifier every verdict is "
                                      "re-checked with (440 V: a chopper on a 440 V DC link, a "
                                      "common EMS figure; inf: no re-check)", 1e-3, 1e12,
                                      allow_inf=True)
    saturation_max_fraction: float = _f(0.01, "-", "-", "largest fraction of the time an "
                                        "amplifier may spend saturated", 0.0, 1.0)


SECTIONS = {"guideway": Guideway, "vehicle": Vehicle, "magnet": Magnet, "controller": Controller,
            "aero": Aero, "irregularity": Irregularity, "simulation": Simulation,
            "verdict": Verdict}


@dataclass(frozen=True)
class Parameters:
    """All parameters of one model, in SI units (speed in km/h as the paper states it)."""

    guideway: Guideway = field(default_factory=Guideway)
    vehicle: Vehicle = field(default_factory=Vehicle)
    magnet: Magnet = field(default_factory=Magnet)
    controller: Controller = field(default_factory=Controller)
    aero: Aero = field(default_factory=Aero)
    irregularity: Irregularity = field(default_factory=Irregularity)
    simulation: Simulation = field(default_factory=Simulation)
    verdict: Verdict = field(default_factory=Verdict)

    def __post_init__(self):
        self.validate()

    # ---- derived quantities (physics-notes s.1) -------------------------------------------
    @property
    def weight_per_length_N_m(self) -> float:
        """f0 = (m_v + m_b + K m_w / l) g, N/m (eq 3)."""
        v = self.vehicle
        return (v.body_mass_per_length_kg_m + v.frame_mass_per_length_kg_m
                + v.n_magnets * v.magnet_mass_kg / v.length_m) * v.gravity_m_s2

    @property
    def magnet_force0_N(self) -> float:
        """G0 = f0 l / K, the static force of one magnet, N (eq 5)."""
        return self.weight_per_length_N_m * self.vehicle.length_m / self.vehicle.n_magnets

    @property
    def kappa0(self) -> float:
        """kappa0 = f0 l (h0/i0)^2 / K, N m^2/A^2 (eq 5)."""
        return self.magnet_force0_N * (self.magnet.nominal_gap_m / self.magnet.nominal_current_A) ** 2

    @property
    def gamma0(self) -> float:
        """gamma0 = i0 / h0, A/m (eq 7)."""
        return self.magnet.nominal_current_A / self.magnet.nominal_gap_m

    @property
    def magnet_offsets_m(self) -> tuple[float, ...]:
        """d_k, distance of magnet k ahead of the frame midpoint (front first), m."""
        v = self.vehicle
        return tuple(((v.n_magnets - 1) / 2.0 - k) * v.magnet_spacing_m for k in range(v.n_magnets))

    def replace(self, **sections) -> "Parameters":
        """Copy with whole sections or dotted fields replaced: ``p.replace(**{'aero.scale': 2})``."""
        new = {name: getattr(self, name) for name in SECTIONS}
        for key, value in sections.items():
            if "." in key:
                sec, fld = key.split(".", 1)
                if sec not in SECTIONS or fld not in {f.name for f in dataclasses.fields(SECTIONS[sec])}:
                    raise ParameterError(f"unknown parameter '{key}'")
                new[sec] = dataclasses.replace(new[sec], **{fld: value})
            elif key in SECTIONS:
                new[key] = value
            else:
                raise ParameterError(f"unknown parameter section {key!r}: allowed "
                                     + ", ".join(SECTIONS))
        return Parameters(**new)

    # ---- validation ----------------------------------------------------------------------
    def validate(self) -> None:
        """Check every field's type and range and the cross-field constraints
        (:func:`~maglev_ctrl.physics.validation.check_cross_fields`)."""
        for sec_name, cls in SECTIONS.items():
            sec = getattr(self, sec_name)
            if not isinstance(sec, cls):
                raise ParameterError(f"section '{sec_name}' must be a {cls.__name__}")
            for f in dataclasses.fields(cls):
                check_field(f"{sec_name}.{f.name}", f, getattr(sec, f.name))
        check_table_path(self.aero.table)
        check_cross_fields(self)


def field_metadata(name: str):
    """The metadata (unit, range, ...) of the field ``section.field``."""
    sec, _, fld = name.partition(".")
    cls = SECTIONS.get(sec)
    for f in dataclasses.fields(cls) if cls else ():
        if f.name == fld:
            return f.metadata
    raise ParameterError(f"unknown parameter '{name}'")


def check_value(name: str, value, argument: str | None = None) -> float:
    """A value meant for the field ``section.field`` (a command-line flag, a function
    argument) checked against that field's range before any work; ParameterError naming
    ``name`` and ``argument``. Returns the value."""
    check_number(name, field_metadata(name), value, argument=argument)
    return value


PAPER_ERRATA = (
    "Table 1 EI '2.5e7 kN m^2' read as 2.5e10 N m^2; m '3.76 t/m' as 3760 kg/m; "
    "c '15.4 kN s/m/m' as 15.4e3 N s/m^2 (check: f1 = (pi/2L^2) sqrt(EI/m) = 6.48 Hz, Table 1 "
    "says 6.5 Hz).",
    "Table 2 'i0 (Ohm) = 25, R0 (A) = 1.0': units swapped; i0 = 25 A, R0 = 1.0 Ohm.",
    "Table 2 c_v, k_v are per metre of car length (eq 3 multiplies them by l).",
    "Eq 8 gap sign: the gap closes when the frame rises, h_k = h0 - (u_b + d_k theta_b) + rail "
    "elevation (paper_literal restores the printed sign).",
    "Eq 8 omits the girder deflection from the gap; it is included (rail elevation = "
    "irregularity - deflection).",
    "Eqs 3-4/9 swap theta_v and theta_b and eq 9 drops M_z; the frame equation uses theta_b'' "
    "and M_z is kept.",
    "Pitch inertias use total quantities: I_b = m_b l^3/12 + sum m_w d_k^2, I_v = m_v l^3/12, "
    "pitch stiffness and damping k_v l^3/12, c_v l^3/12.",
    "Aerodynamic loads act on the car body (eq 3 applies them to the frame; aero.applied_to).",
    "Eq 12 mode shapes are written in each span's local coordinate, sin(n pi (x_k - (j-1)L)/L).",
    "Eq 7 carries the nominal voltage V0 = R0 i0 as a feed-forward; the paper's form without "
    "V0 is the same law with the integrator started at V0/Ki.",
)

NOT_IN_PAPER = (
    "air density 1.225 kg/m^3, frontal area 12 m^2, reference height 4 m",
    "aerodynamic coefficient tables: an illustrative table ships (the paper's Fig. 3 data is "
    "not available)",
    "3 modes per span, magnet spacing l/K = 3.125 m",
    "irregularity wavelengths 1-80 m, 400 components, 10 m taper-in",
    "loop delay 2 ms (third-order Pade), controller gap feedback g_h, g_d (physics-notes s.3)",
    "contact gap 1 mm, 25 m rigid approach",
)


def paper() -> Parameters:
    """Tables 1-3 of the paper with the errata in :data:`PAPER_ERRATA`; defaults elsewhere."""
    return Parameters()


PRESETS = {"paper": paper}


# ---- TOML ------------------------------------------------------------------------------------

def loads(text: str, base_dir: Path | None = None, source: str = "<string>") -> Parameters:
    """Parameters from TOML text; missing keys take the ``paper`` preset's values.

    Unknown sections or keys are rejected. A relative ``aero.table`` path is taken relative
    to ``base_dir``. A leading UTF-8 byte-order mark (as some Windows editors write) is
    accepted.
    """
    try:
        data = tomllib.loads(text[1:] if text.startswith("\ufeff") else text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{source}: not valid TOML: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - e.g. a NUL byte: still the user's file
        raise ParameterError(f"{source}: cannot parse: {exc}") from None
    return from_dict(data, base_dir=base_dir)


def from_dict(data: dict, base_dir: Path | None = None) -> Parameters:
    """Parameters from nested ``{section: {key: value}}`` data (see :func:`loads`)."""
    sections = {}
    for sec_name, content in data.items():
        if sec_name not in SECTIONS:
            raise ParameterError(f"unknown section {sec_name!r}: allowed "
                                 + ", ".join(SECTIONS))
        if not isinstance(content, dict):
            raise ParameterError(f"{sec_name!r} must be a table ([{sec_name}])")
        cls = SECTIONS[sec_name]
        names = {f.name for f in dataclasses.fields(cls)}
        for key in content:
            if key not in names:
                raise ParameterError(f"unknown key {sec_name + '.' + key!r}: allowed "
                                     + ", ".join(sorted(names)))
        values = dict(content)
        if sec_name == "aero" and isinstance(values.get("table"), str) and values["table"]:
            check_table_path(values["table"])
            path = Path(values["table"])
            if not path.is_absolute() and base_dir is not None:
                values["table"] = str((base_dir / path).resolve())
        # type errors are reported by validate() with the field name
        obj = object.__new__(cls)
        defaults = cls()
        for f in dataclasses.fields(cls):
            value = values.get(f.name, getattr(defaults, f.name))
            if f.metadata.get("length"):      # a number or a list of numbers -> a tuple
                value = tuple(value) if isinstance(value, list) else (
                    (value,) if isinstance(value, (int, float)) and not isinstance(value, bool)
                    else value)
            object.__setattr__(obj, f.name, value)
        sections[sec_name] = obj
    return Parameters(**sections)


def load(path: str | Path) -> Parameters:
    """Parameters from a TOML file (see :func:`loads`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")          # a byte-order mark is accepted
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"cannot read parameter file '{path}': "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
    return loads(text, base_dir=path.parent, source=str(path))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "inf" if value == math.inf else repr(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(float(v)) for v in value) + "]"
    out = []
    for ch in str(value):
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _table_for(table: str, base_dir: Path | None) -> str:
    """``aero.table`` as written into a file in ``base_dir``: relative to that folder when
    the table lies inside it (the folder can be moved with its table), else absolute."""
    if not table or base_dir is None:
        return table
    path = Path(os.path.abspath(table))
    base = Path(os.path.abspath(base_dir))
    try:
        return path.relative_to(base).as_posix()
    except ValueError:
        return str(path)


def dumps(params: Parameters, base_dir: str | Path | None = None, comments: bool = True) -> str:
    """The complete TOML of ``params``, every key with its unit, symbol, meaning and range.

    ``base_dir``: the folder of the file the text is written to; a relative ``aero.table``
    is then written so that it resolves from that file (see :func:`save`). Without it the
    path is written as held (relative paths relative to the current folder). ``comments``
    False: the values alone (what a hash of the parameters should see)."""
    lines = ["# maglev_ctrl parameters (SI units; speed in km/h). Load with --params FILE.", ""]
    for sec_name, cls in SECTIONS.items():
        sec = getattr(params, sec_name)
        lines.append(f"[{sec_name}]" + (f"  # {cls.__doc__.strip().splitlines()[0]}"
                                         if comments else ""))
        for f in dataclasses.fields(cls):
            md = f.metadata
            sym = f" {md['symbol']}," if md["symbol"] not in ("-", "") else ""
            value = getattr(sec, f.name)
            if sec_name == "aero" and f.name == "table":
                value = _table_for(value, base_dir)
            allowed = f" (allowed {range_text(md)})" if md["lo"] is not None else ""
            lines.append(f"{f.name} = {_toml_value(value)}" + (
                f"  #{sym} [{md['unit']}] {md['doc']}{allowed}" if comments else ""))
        lines.append("")
    return "\n".join(lines)


def save(params: Parameters, path: str | Path) -> Path:
    """Write ``params`` as a TOML file (atomically) that loads back from wherever it is read:
    its ``aero.table`` relative to the file's folder when the table is inside it, else
    absolute. Returns the path."""
    from ..files import write_text

    path = Path(path)
    write_text(path, dumps(params, base_dir=path.parent))
    return path


#: fields that reach the compiled model functions as run-time inputs (``RunInputs``), not as
#: constants, each with the neutral value :func:`structural_text` gives it
RUN_INPUT_FIELDS = {"simulation.speed_kmh": 300.0, "simulation.dt_s": 1e-3,
                    "simulation.unbalanced_tol": 1e-6, "controller.kp": 1.0,
                    "controller.ki": 1.0, "controller.gap_gain": 1.0,
                    "controller.gap_rate_gain": 1.0, "aero.enabled": True,
                    "simulation.girder_period_match": False,
                    **{f"controller.schedule_{k}": () for k in (
                        "speeds_kmh", "kp", "ki", "gap_gain", "gap_rate_gain")}}


def structural_text(params: Parameters) -> str:
    """The part of a parameter set that shapes the compiled functions, as TOML text: the
    run-time inputs (:data:`RUN_INPUT_FIELDS`) and the irregularity (it reaches the step as
    forcing) set to neutral values; a derivative gain only by whether it is there (it adds
    the filter states)."""
    neutral = dict(RUN_INPUT_FIELDS)
    if params.simulation.paper_literal:     # the printed law has no gap feedback: gains 0
        neutral.update({"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0})
    neutral = params.replace(irregularity=Irregularity(), verdict=Verdict(), **neutral,
                             **{"controller.kd": 1.0 if params.controller.kd > 0 else 0.0})
    return dumps(neutral)
