"""Tests of ``maglev_ctrl.irregularity``: the eq 14 PSD and its spectral-representation sample.

The contract under test (module docstring of ``irregularity.py``):

* ``psd`` is eq 14, S = A_v Oc^2 / ((O^2 + Or^2)(O^2 + Oc^2)), one-sided, m^2/(rad/m);
* ``sample`` cuts [2 pi/lambda_max, 2 pi/lambda_min] into n equal bands, one frequency drawn
  uniformly in each, amplitude sqrt(2 S dO), uniform phase, all from ``default_rng(seed)``:
  so the profile variance sum(a^2)/2 approximates the PSD integral and the profile's
  estimated PSD reproduces eq 14;
* ``profile_function`` ramps the profile in from exactly zero at ``x_start`` over ``taper_m``;
* ``HermiteProfile`` reproduces the profile and its slope to interpolation accuracy;
* a disabled irregularity is identically zero.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import integrate, signal

from maglev_ctrl.physics.irregularity import (GRID_BLOCK, Components, HermiteProfile, evaluate,
                                              on_grid, profile_function, psd, sample)
from maglev_ctrl.physics.parameters import Irregularity, paper

IR = paper().irregularity          # A_v 1.5e-7, Or 2.06e-6, Oc 0.825, 1-80 m, 400 components
BAND = (2 * np.pi / IR.wavelength_max_m, 2 * np.pi / IR.wavelength_min_m)


def _ir(**kw) -> Irregularity:
    return dataclasses.replace(IR, **kw)


def _band_integral(ir: Irregularity) -> float:
    lo, hi = 2 * np.pi / ir.wavelength_max_m, 2 * np.pi / ir.wavelength_min_m
    val, err = integrate.quad(lambda o: float(psd(o, ir)), lo, hi, limit=200, epsabs=0.0,
                              epsrel=1e-10)
    assert err < 1e-8 * val
    # closed form by partial fractions, as a check of the quadrature
    a, r, c = ir.psd_amplitude, ir.omega_r_rad_m, ir.omega_c_rad_m
    prim = lambda o: a * c ** 2 / (c ** 2 - r ** 2) * (np.arctan(o / r) / r - np.arctan(o / c) / c)
    assert val == pytest.approx(prim(hi) - prim(lo), rel=1e-8)
    return val


# ---- eq 14 ---------------------------------------------------------------------------------------

def test_psd_equals_eq14_at_hand_computed_points():
    """psd() is eq 14 at points worked out by hand for the paper's A_v, Omega_r, Omega_c."""
    # S = 1.5e-7 * 0.825^2 / ((O^2 + 2.06e-6^2)(O^2 + 0.825^2)); 0.825^2 = 0.680625
    #   O = 0.825: 1.5e-7 * 0.680625 / ((0.680625 + 4.2436e-12) * 1.36125) = 1.1019283747e-7
    #   O = 1:     1.5e-7 * 0.680625 / ((1 + 4.2436e-12) * 1.680625)        = 6.0747118e-8
    #   O = 0.1:   1.5e-7 * 0.680625 / ((0.01 + 4.2436e-12) * 0.690625)     = 1.4782805e-5
    #   O = 2 pi:  1.5e-7 * 0.680625 / (39.4784176 * 40.1590426)            = 6.43956e-11
    #   O = 0:     1.5e-7 * 0.680625 / (4.2436e-12 * 0.680625) = 1.5e-7 / 4.2436e-12 = 3.53473e4
    expected = {0.825: 1.1019283747e-7, 1.0: 6.0747118e-8, 0.1: 1.4782805e-5,
                2 * np.pi: 6.43956e-11, 0.0: 3.53473e4}
    for om, s in expected.items():
        assert float(psd(om, IR)) == pytest.approx(s, rel=1e-4), om


def test_psd_is_vectorised_and_scales_with_the_amplitude():
    """psd() takes arrays, is linear in A_v and, far above both corners, falls as A_v Oc^2 / O^4."""
    om = np.array([0.3, 1.0, 3.0])
    s = psd(om, IR)
    assert s.shape == om.shape
    np.testing.assert_allclose(psd(om, _ir(psd_amplitude=3e-7)), 2 * s, rtol=1e-14)
    big = 1e3
    assert float(psd(big, IR)) == pytest.approx(IR.psd_amplitude * IR.omega_c_rad_m ** 2 / big ** 4,
                                                rel=1e-6)


# ---- sample ----------------------------------------------------------------------------------------

def test_sample_is_deterministic_for_a_seed_and_differs_between_seeds():
    """Same seed: identical components; another seed: different frequencies and phases."""
    a, b = sample(IR), sample(IR)
    assert isinstance(a, Components)
    np.testing.assert_array_equal(a.omega, b.omega)
    np.testing.assert_array_equal(a.amplitude, b.amplitude)
    np.testing.assert_array_equal(a.phase, b.phase)
    c = sample(_ir(seed=IR.seed + 1))
    assert not np.any(c.omega == a.omega)
    assert not np.any(c.phase == a.phase)


def test_same_seed_gives_the_same_profile():
    """Two profile Functions built from the same parameters give bit-identical r(x)."""
    x = np.linspace(-5.0, 300.0, 777)
    r1, d1 = evaluate(profile_function(IR, 0.0), x)
    r2, d2 = evaluate(profile_function(IR, 0.0), x)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(d1, d2)
    r3, _ = evaluate(profile_function(_ir(seed=7), 0.0), x)
    assert np.max(np.abs(r3 - r1)) > 0.1 * np.std(r1)


def test_frequencies_one_per_equal_sub_band():
    """Each of the n equal sub-bands of [2pi/lambda_max, 2pi/lambda_min] holds one frequency."""
    for ir in (IR, _ir(seed=12345, n_components=37, wavelength_min_m=0.5, wavelength_max_m=120.0)):
        c = sample(ir)
        lo, hi = 2 * np.pi / ir.wavelength_max_m, 2 * np.pi / ir.wavelength_min_m
        n = ir.n_components
        assert c.omega.shape == c.amplitude.shape == c.phase.shape == (n,)
        assert c.band_width == pytest.approx((hi - lo) / n, rel=1e-14)
        assert np.all(c.omega >= lo) and np.all(c.omega <= hi)
        edges = lo + np.arange(n + 1) * (hi - lo) / n
        assert np.all(c.omega >= edges[:-1]) and np.all(c.omega <= edges[1:])
        assert np.all((c.phase >= 0) & (c.phase < 2 * np.pi))
        np.testing.assert_allclose(c.amplitude, np.sqrt(2 * psd(c.omega, ir) * c.band_width),
                                   rtol=1e-14)


def test_profile_variance_equals_psd_integral():
    """sum(a_i^2)/2 equals the band integral of eq 14 within 2% (default seed and 30-seed mean).

    A single draw fluctuates by a few % (the first sub-bands carry much of the 1/O^2 power,
    and the frequency inside each is random); the draw is unbiased, so the mean converges.
    """
    total = _band_integral(IR)
    var1 = np.sum(sample(IR).amplitude ** 2) / 2
    assert var1 == pytest.approx(total, rel=0.02)
    ratios = [np.sum(sample(_ir(seed=s)).amplitude ** 2) / 2 / total for s in range(30)]
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.02)


def test_profile_variance_converges_with_many_components():
    """With 20000 components (narrow sub-bands) one draw's variance is the integral within 0.2%."""
    ir = _ir(n_components=20000, seed=3)
    assert np.sum(sample(ir).amplitude ** 2) / 2 == pytest.approx(_band_integral(ir), rel=2e-3)


@pytest.mark.slow
def test_sampled_profile_psd_matches_eq14():
    """The Welch PSD of sampled profiles (30 seeds) matches eq 14 within 20% in log bins.

    welch with fs = 2 pi / dx has its frequency axis in rad/m and returns a one-sided density
    per rad/m, the same convention as eq 14 (variance = integral over Omega of S).
    """
    dx = 0.25                           # Nyquist 4 pi rad/m, above the 2 pi rad/m band top
    x = np.arange(0.0, 2500.0 + dx / 2, dx)
    fs = 2 * np.pi / dx
    pxx_sum = None
    for seed in range(30):
        ir = _ir(seed=seed, taper_m=0.0)
        r, _ = evaluate(profile_function(ir, x_start=-1e9), x)
        f, pxx = signal.welch(r, fs=fs, nperseg=4096, detrend=False, return_onesided=True,
                              scaling="density")
        pxx_sum = pxx if pxx_sum is None else pxx_sum + pxx
    pxx_mean = pxx_sum / 30
    # variance check of the estimate itself: its integral is the profile variance
    assert np.sum(pxx_mean) * (f[1] - f[0]) == pytest.approx(_band_integral(IR), rel=0.05)
    edges = np.geomspace(2 * np.pi / 60, 2 * np.pi / 1.5, 9)
    s = psd(f, IR)
    for a, b in zip(edges[:-1], edges[1:]):
        m = (f >= a) & (f < b)
        assert m.sum() >= 5
        ratio = pxx_mean[m].mean() / s[m].mean()
        assert ratio == pytest.approx(1.0, abs=0.2), (a, b, ratio)


# ---- taper ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("x_start", [0.0, -25.0, 113.7])
def test_taper_is_zero_before_start_and_untapered_after(x_start):
    """r, dr/dx are exactly 0 for x <= x_start and equal the untapered profile past the taper."""
    taper = IR.taper_m
    fun = profile_function(IR, x_start)
    plain = profile_function(_ir(taper_m=0.0), x_start=-1e9)
    before = np.concatenate([x_start - np.linspace(0.0, 200.0, 2001), [x_start]])
    r, d = evaluate(fun, before)
    assert np.all(r == 0.0) and np.all(d == 0.0)
    after = x_start + taper + np.concatenate([[0.0], np.linspace(1e-9, 300.0, 3001)])
    r, d = evaluate(fun, after)
    r0, d0 = evaluate(plain, after)
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_array_equal(d, d0)
    # inside the ramp the profile is the untapered one times a weight in [0, 1]
    inside = np.linspace(x_start, x_start + taper, 501)[1:-1]
    r, _ = evaluate(fun, inside)
    r0, _ = evaluate(plain, inside)
    w = r / r0
    assert np.all(w >= -1e-12) and np.all(w <= 1 + 1e-12)


def test_taper_slope_is_the_derivative_of_the_profile():
    """dr/dx, tapered ramp included, is the derivative of r (central differences)."""
    fun = profile_function(IR, 0.0)
    x = np.linspace(-2.0, 20.0, 2201)
    h = 1e-5
    r_p, _ = evaluate(fun, x + h)
    r_m, _ = evaluate(fun, x - h)
    _, d = evaluate(fun, x)
    rms_slope = np.sqrt(np.sum((sample(IR).amplitude * sample(IR).omega) ** 2) / 2)
    np.testing.assert_allclose(d, (r_p - r_m) / (2 * h), rtol=0, atol=1e-6 * rms_slope)


def test_zero_taper_steps_in_at_start():
    """With taper_m = 0 the profile is 0 before x_start and the untapered profile from x_start."""
    fun = profile_function(_ir(taper_m=0.0), 50.0)
    plain = profile_function(_ir(taper_m=0.0), x_start=-1e9)
    r, d = evaluate(fun, np.linspace(-100.0, 49.999, 500))
    assert np.all(r == 0.0) and np.all(d == 0.0)
    x = np.linspace(50.0, 200.0, 500)
    np.testing.assert_array_equal(evaluate(fun, x)[0], evaluate(plain, x)[0])


# ---- Hermite tabulation ---------------------------------------------------------------------------

def test_hermite_profile_matches_the_function():
    """HermiteProfile (spacing lambda_min/50) matches evaluate() to 2e-6 rms in r, 1e-4 rms in r'."""
    fun = profile_function(IR, 0.0)
    c = sample(IR)
    rms = np.sqrt(np.sum(c.amplitude ** 2) / 2)
    rms_slope = np.sqrt(np.sum((c.amplitude * c.omega) ** 2) / 2)
    lo, hi = -30.0, 330.0
    hp = HermiteProfile(fun, lo, hi, spacing=IR.wavelength_min_m / 50)
    x = np.random.default_rng(2024).uniform(lo, hi, 2000)
    r, d = hp(x)
    r0, d0 = evaluate(fun, x)
    assert r.shape == d.shape == x.shape
    assert np.max(np.abs(r - r0)) <= 2e-6 * rms
    assert np.max(np.abs(d - d0)) <= 1e-4 * rms_slope
    # grid points are reproduced exactly, and any array shape is accepted
    rg, dg = hp(hp.x[:50].reshape(5, 10))
    assert rg.shape == (5, 10)
    np.testing.assert_array_equal(rg.ravel(), hp.r[:50])
    np.testing.assert_array_equal(dg.ravel(), hp.drdx[:50])


# ---- the profile on a uniform grid ---------------------------------------------------------------

@pytest.mark.parametrize("taper_m, x0, n", [(IR.taper_m, -10.0, 20_001),
                                            (0.0, -10.0, 3 * GRID_BLOCK), (IR.taper_m, 20.0, 17)])
def test_on_grid_equals_the_function_to_round_off(taper_m, x0, n):
    """on_grid (per-block and per-offset complex exponentials) gives the Function's r and
    dr/dx on the grid to a few 1e-15 of the amplitudes' sums, the ramp and the step of a
    zero taper included (the grid starts before x_start), for whole and partial blocks."""
    ir = _ir(taper_m=taper_m)
    x_start, h = 3.3, 0.02
    fun = profile_function(ir, x_start)
    c = sample(ir)
    r, d = on_grid(ir, x_start, x0, h, n)
    x = x0 + h * np.arange(n)
    r0, d0 = evaluate(fun, x)
    assert r.shape == d.shape == (n,)
    assert np.max(np.abs(r - r0)) <= 2e-14 * np.sum(c.amplitude)
    assert np.max(np.abs(d - d0)) <= 5e-14 * np.sum(c.amplitude * c.omega)
    assert np.all(r[x <= x_start] == 0.0) and np.all(d[x <= x_start] == 0.0)
    assert np.max(np.abs(r)) > 0.1 * np.sqrt(np.sum(c.amplitude ** 2))
    r_only, none = on_grid(ir, x_start, x0, h, n, slope=False)
    assert none is None
    np.testing.assert_array_equal(r_only, r)


def test_hermite_table_from_the_grid_equals_the_one_from_the_function():
    fun = profile_function(IR, 0.0)
    c = sample(IR)
    a = HermiteProfile(fun, -30.0, 330.0, IR.wavelength_min_m / 50)
    b = HermiteProfile(fun, -30.0, 330.0, IR.wavelength_min_m / 50,
                       lambda x0, h, n: on_grid(IR, 0.0, x0, h, n))
    np.testing.assert_array_equal(a.x, b.x)
    assert np.max(np.abs(a.r - b.r)) <= 2e-14 * np.sum(c.amplitude)
    assert np.max(np.abs(a.drdx - b.drdx)) <= 5e-14 * np.sum(c.amplitude * c.omega)


# ---- disabled -------------------------------------------------------------------------------------

def test_disabled_irregularity_is_zero():
    """enabled = false: r and dr/dx are identically 0 everywhere, through both evaluators."""
    ir = _ir(enabled=False, psd_amplitude=1e-3)
    fun = profile_function(ir, 0.0)
    x = np.linspace(-100.0, 500.0, 1001)
    r, d = evaluate(fun, x)
    assert np.all(r == 0.0) and np.all(d == 0.0)
    hr, hd = HermiteProfile(fun, -100.0, 500.0, spacing=ir.wavelength_min_m / 50)(x)
    assert np.all(hr == 0.0) and np.all(hd == 0.0)
    gr, gd = on_grid(ir, 0.0, -100.0, 0.6, 1001)
    assert np.all(gr == 0.0) and np.all(gd == 0.0)


def test_a_second_design_finds_the_seeds_tables(monkeypatch):
    """The paper study tabulates its seeds' rail profiles once per process: a second
    design's start_tables (another controller, the same rail) finds them and starts
    nothing; a seed not held yet is tabulated."""
    from maglev_ctrl.physics import irregularity as irr
    from maglev_ctrl.studies.paper import start_tables, tabulate_seeds

    monkeypatch.setattr(irr, "_tables", irr.OrderedDict())
    p = paper().replace(**{"guideway.n_spans": 2})
    tabulate_seeds(p, [3, 4])
    assert len(irr._tables) == 2
    other = p.replace(**{"controller.kp": 2.0 * p.controller.kp})
    args, running = start_tables(other, [3, 4])
    assert args == [] and running.child is None
    args, running = start_tables(other, [3, 5])
    assert len(args) == 1 and args[0][0] is not None
    tabulate_seeds(other, [3, 5], (args, running))
    assert len(irr._tables) == 3
