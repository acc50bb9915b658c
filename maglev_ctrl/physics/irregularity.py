"""Vertical rail irregularity from the PSD of eq 14, by spectral representation.

    S(Omega) = A_v Omega_c^2 / ((Omega^2 + Omega_r^2)(Omega^2 + Omega_c^2))      (eq 14)

S is read as a one-sided PSD in m^2/(rad/m). The band 2 pi / lambda_max <= Omega <=
2 pi / lambda_min is cut into ``n_components`` equal bands; each carries one cosine with a
frequency drawn uniformly inside its band (so the profile does not repeat) and a uniform
random phase, of amplitude sqrt(2 S(Omega_i) dOmega):

    r(x) = w(x) sum_i a_i cos(Omega_i x + phi_i)

r is the rail elevation, upward positive, in m. w(x) is a C1 ramp from 0 at ``x_start``
to 1 at ``x_start + taper_m`` (a trimmed start sees no irregularity and no step).
Everything is drawn from ``numpy.random.default_rng(seed)``: same seed, same profile.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .parameters import Irregularity

__all__ = ["psd", "Components", "sample", "profile_function", "on_grid", "evaluate",
           "HermiteProfile", "tabulated", "rail_table", "is_tabulated"]


def psd(omega, ir: Irregularity):
    """Eq 14: one-sided PSD of the rail elevation, m^2/(rad/m), at ``omega`` (rad/m)."""
    omega = np.asarray(omega, dtype=float)
    return (ir.psd_amplitude * ir.omega_c_rad_m ** 2
            / ((omega ** 2 + ir.omega_r_rad_m ** 2) * (omega ** 2 + ir.omega_c_rad_m ** 2)))


@dataclass(frozen=True)
class Components:
    """Harmonic components: spatial frequency (rad/m), amplitude (m), phase (rad)."""

    omega: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    band_width: float


def sample(ir: Irregularity) -> Components:
    """Draw the components of one profile (seeded by ``ir.seed``)."""
    rng = np.random.default_rng(ir.seed)
    lo = 2.0 * np.pi / ir.wavelength_max_m
    hi = 2.0 * np.pi / ir.wavelength_min_m
    n = ir.n_components
    d_omega = (hi - lo) / n
    omega = lo + (np.arange(n) + rng.uniform(size=n)) * d_omega
    phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
    amplitude = np.sqrt(2.0 * psd(omega, ir) * d_omega)
    return Components(omega, amplitude, phase, d_omega)


def profile_function(ir: Irregularity, x_start: float) -> ca.Function:
    """CasADi Function ``rail_irregularity(x) -> (r, dr/dx)`` in m and m/m.

    Built once per profile; integrators evaluate it numerically (mapped over the magnet
    positions of every step) or symbolically (the reference integrator).
    """
    x = ca.SX.sym("x")
    if not ir.enabled:
        return ca.Function("rail_irregularity", [x], [ca.SX(0), ca.SX(0)], ["x"], ["r", "drdx"])
    c = sample(ir)
    om = ca.DM(c.omega)
    raw = ca.dot(ca.DM(c.amplitude), ca.cos(om * x + ca.DM(c.phase)))
    r = _taper(x, ir.taper_m, x_start) * raw
    return ca.Function("rail_irregularity", [x], [r, ca.jacobian(r, x)], ["x"], ["r", "drdx"])


def _taper(x, taper_m: float, x_start: float):
    """The ramp w(x) of the module docstring (SX): a C1 smoothstep over ``taper_m`` from
    ``x_start``, or a step there for ``taper_m = 0``."""
    if taper_m > 0:
        s = ca.fmin(ca.fmax((x - x_start) / taper_m, 0.0), 1.0)
        return s * s * (3.0 - 2.0 * s)  # C1 smoothstep
    return ca.if_else(x >= x_start, 1.0, 0.0)


#: points per block of :func:`on_grid` (one complex exponential table of this many rows)
GRID_BLOCK = 256


def on_grid(ir: Irregularity, x_start: float, x0: float, h: float, n: int,
            slope: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`profile_function`'s ``(r, dr/dx)`` at the uniform grid ``x0 + h * arange(n)``
    (m), ``dr/dx`` None without ``slope``: the same sum of cosines, in a tenth of the time.

    On a uniform grid each component's phase at point ``b B + m`` of block ``b`` is its
    phase at the block's first point plus ``omega m h``: ``exp(i(omega x + phi))`` is the
    product of a per-block and a per-offset factor, each a direct complex exponential
    (nothing accumulates along the grid), and the profile is the real part of their sum
    weighted by the amplitudes (``-omega`` times the imaginary part for the slope), summed
    component after component in a fixed order (no BLAS, the same numbers in every process).
    Equal to :func:`evaluate` of the Function to round-off (a few 1e-15 of the amplitudes'
    sum; ``tests/test_irregularity.py``); the ramp is the Function's own (:func:`_taper`).
    """
    x = x0 + h * np.arange(n)
    if not ir.enabled:
        return np.zeros(n), (np.zeros(n) if slope else None)
    c = sample(ir)
    B = min(GRID_BLOCK, n)
    nb = -(-n // B)
    starts = x[::B]                                                  # (nb,) block starts
    offset = np.exp(1j * np.outer(np.arange(B) * h, c.omega))        # (B, components)
    block = np.exp(1j * (np.outer(c.omega, starts) + c.phase[:, None]))   # (components, nb)
    raw, draw = np.zeros((B, nb)), (np.zeros((B, nb)) if slope else None)
    for k in range(len(c.omega)):
        t = offset[:, k, None] * block[k]
        raw += c.amplitude[k] * t.real
        if slope:
            draw -= (c.amplitude[k] * c.omega[k]) * t.imag
    raw = raw.T.ravel()[:n]
    w, dw = (np.asarray(a).ravel() for a in
             _taper_function(float(ir.taper_m), float(x_start))(x[None, :]))
    if not slope:
        return w * raw, None
    draw = draw.T.ravel()[:n]
    return w * raw, dw * raw + w * draw


@functools.lru_cache(maxsize=64)
def _taper_function(taper_m: float, x_start: float) -> ca.Function:
    """``taper(x) -> (w, dw/dx)`` of :func:`_taper`, built once per ramp (``on_grid`` is
    called once per seed's table and for each of Fig. 5's profiles)."""
    xs = ca.SX.sym("x")
    w = _taper(xs, taper_m, x_start)
    return ca.Function("taper", [xs], [w, ca.jacobian(w, xs)])


def evaluate(fun: ca.Function, x, slope: bool = True):
    """Evaluate a profile Function at an array of positions (any shape), m: ``(r, dr/dx)``;
    with ``slope`` False ``(r, None)``, from ``fun``'s first output alone (half the work)."""
    x = np.asarray(x, dtype=float)
    flat = x.reshape(1, -1)
    if not slope:
        xs = ca.SX.sym("x")
        r = ca.Function("rail_irregularity_r", [xs], [fun(xs)[0]])(flat)
        return np.asarray(r).reshape(x.shape), None
    r, drdx = fun(flat)                 # a Function called on many columns maps over them
    return np.asarray(r).reshape(x.shape), np.asarray(drdx).reshape(x.shape)


#: tabulated profiles of this process (:func:`tabulated`), least recently used out
_tables: "OrderedDict[tuple, HermiteProfile]" = OrderedDict()
TABLES_KEPT = 64


def tabulated(ir: Irregularity, x_start: float, x_lo: float, x_hi: float, spacing: float,
              table: "HermiteProfile | None" = None, grid=None) -> "HermiteProfile":
    """:func:`rail_table` of the profile of ``ir`` ramping in at ``x_start`` (m), computed
    once per process for the same profile and grid (keyed by the irregularity's parameters,
    which alone define the profile, :func:`profile_function`: a run that finds its table
    builds no Function and hashes none). Models that differ in anything but the rail
    (aerodynamic tables, modes, gains, speed, the re-checks of a study) share their seed's
    table, and worker processes forked after a table was made inherit it: a new seed costs
    0.06-0.1 s of tabulation for the preset, two crossings at 700 km/h. ``table``: the same
    :func:`rail_table` made elsewhere (another process: the same numbers), kept as this
    profile's table; ``grid``: :func:`rail_table`'s (needed when ``table`` is None)."""
    key = _table_key(ir, x_start, x_lo, x_hi, spacing)
    if key in _tables:
        _tables.move_to_end(key)
        return _tables[key]
    table = _tables[key] = (table if table is not None
                            else rail_table(ir, x_start, x_lo, x_hi, spacing, grid))
    while len(_tables) > TABLES_KEPT:
        _tables.popitem(last=False)
    return table


def rail_table(ir: Irregularity, x_start: float, x_lo: float, x_hi: float,
               spacing: float, grid) -> "HermiteProfile":
    """The :class:`HermiteProfile` of the profile ``(ir, x_start)`` on ``[x_lo, x_hi]`` (m)
    at ``spacing``, its grid values by ``grid(x0, h, n)``: the model's,
    :attr:`~maglev_ctrl.physics.model.Model.rail_irregularity_grid` (:func:`on_grid` of
    that profile). Not cached: :func:`tabulated` keeps it."""
    return HermiteProfile(None, x_lo, x_hi, spacing, grid)


def _table_key(ir: Irregularity, x_start: float, x_lo: float, x_hi: float,
               spacing: float) -> tuple:
    """:func:`tabulated`'s key: the profile's parameters and the grid."""
    return ir, float(x_start), float(x_lo), float(x_hi), float(spacing)


def is_tabulated(ir: Irregularity, x_start: float, x_lo: float, x_hi: float,
                 spacing: float) -> bool:
    """Whether this process holds :func:`tabulated`'s table of that profile and grid."""
    return _table_key(ir, x_start, x_lo, x_hi, spacing) in _tables


class HermiteProfile:
    """Fast numerical evaluation of a profile Function: cubic Hermite on a fine grid.

    The profile and its slope are evaluated once, by ``fun``, on a grid of spacing
    ``spacing`` (the model uses 1/50 of the shortest wavelength) over ``[x_lo, x_hi]``; between
    grid points the cubic Hermite interpolant is exact to about (k h)^4 / 384 of the
    amplitude (6.5e-7 for 50 points per wavelength), its slope to about (k h)^3 / 72.
    Outside the grid the end values are held. ``grid``: the profile on the grid,
    ``grid(x0, h, n) -> (r, dr/dx)`` (:func:`on_grid` of the same profile, the model's),
    instead of evaluating ``fun`` point by point (``fun`` may then be None).
    """

    def __init__(self, fun: ca.Function | None, x_lo: float, x_hi: float, spacing: float,
                 grid=None):
        n = int(math.ceil((x_hi - x_lo) / spacing)) + 1
        self.x0, self.h = x_lo, (x_hi - x_lo) / (n - 1)
        self.x = x_lo + self.h * np.arange(n)
        self.r, self.drdx = (evaluate(fun, self.x) if grid is None
                             else grid(self.x0, self.h, n))

    def __call__(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(r, dr/dx) at ``x`` (any shape), m and m/m."""
        x = np.asarray(x, dtype=float)
        s = np.clip((x - self.x0) / self.h, 0.0, len(self.x) - 1.0)
        i = np.minimum(np.floor(s).astype(int), len(self.x) - 2)
        t = s - i
        r0, r1 = self.r[i], self.r[i + 1]
        m0, m1 = self.drdx[i] * self.h, self.drdx[i + 1] * self.h
        t2, t3 = t * t, t * t * t
        r = (2 * t3 - 3 * t2 + 1) * r0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * r1 + (t3 - t2) * m1
        dr = ((6 * t2 - 6 * t) * r0 + (3 * t2 - 4 * t + 1) * m0 + (-6 * t2 + 6 * t) * r1
              + (3 * t2 - 2 * t) * m1) / self.h
        return r, dr
