"""Tests of ``maglev_ctrl.physics.comfort``: ISO 2631-1 W_k weighting and a_w, Sperling Wz.

The contract under test (module docstring of ``comfort.py``):

* ``wk_weighting(f)`` = |W_k(j 2 pi f)| of ISO 2631-1:1997 Annex A, band limiting included,
  matching the standard's Table 3 at the third-octave centre frequencies; ``wk_polynomials``
  and ``wk_transfer`` are the same transfer function;
* ``iso2631_weighted_rms``: a sine of amplitude A at f0 gives |W_k(f0)| A / sqrt(2); the mean
  is rejected; a_w is linear in the signal;
* ``sperling_wz``: Wz = 0.896 (a^3 F(f) / f)^0.1 per harmonic (a peak, cm/s^2), combined by
  the 10th-power rule, so Wz scales as amplitude^0.3;
* NaN/inf samples and dt <= 0 raise a one-line ValueError; an empty record gives nan.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from maglev_ctrl.physics import comfort

DT = 1.0 / 512.0                                  # s


def _t(duration_s: float, dt: float = DT) -> np.ndarray:
    return np.arange(int(round(duration_s / dt))) * dt


def _sine(amp: float, f0: float, duration_s: float = 10.0, phase: float = 0.0) -> np.ndarray:
    return amp * np.sin(2.0 * math.pi * f0 * _t(duration_s) + phase)


# ISO 2631-1:1997 Table 3, W_k column (factor x 1000) at the nominal third-octave frequencies.
TABLE3_WK = {
    0.1: 31.2, 0.125: 48.6, 0.16: 79.0, 0.2: 121, 0.25: 182, 0.315: 263, 0.4: 352,
    0.5: 418, 0.63: 459, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531, 2.5: 631,
    3.15: 804, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768,
    20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186, 80.0: 132, 100.0: 88.7,
}


# --- W_k weighting -----------------------------------------------------------------------

@pytest.mark.parametrize("f_hz", [1.0, 4.0, 8.0, 16.0])
def test_wk_acceptance_frequencies_within_2_percent_of_table3(f_hz):
    assert float(comfort.wk_weighting(f_hz)) == pytest.approx(TABLE3_WK[f_hz] / 1000, rel=0.02)


@pytest.mark.parametrize("f_hz", sorted(TABLE3_WK))
def test_wk_matches_table3_at_every_third_octave(f_hz):
    # The Annex A formulas reproduce the table to < 0.3 %; 1 % leaves room for its rounding.
    assert float(comfort.wk_weighting(f_hz)) == pytest.approx(TABLE3_WK[f_hz] / 1000, rel=0.01)


def test_wk_is_vectorised_even_and_zero_at_dc():
    f = np.array([[1.0, 4.0], [8.0, 16.0]])
    w = comfort.wk_weighting(f)
    assert w.shape == (2, 2)
    np.testing.assert_allclose(w, [[0.482, 0.967], [1.036, 0.768]], rtol=0.003)
    np.testing.assert_allclose(comfort.wk_weighting(-f), w, rtol=1e-12)
    assert float(comfort.wk_weighting(0.0)) == 0.0


def test_wk_polynomials_are_the_same_transfer_function():
    num, den = comfort.wk_polynomials()
    assert (len(num) - 1, len(den) - 1) == (5, 8) and den[0] == 1.0
    w = 2 * math.pi * np.logspace(-1.5, 2.5, 80)
    _, h = signal.freqs(num, den, worN=w)
    np.testing.assert_allclose(h, comfort.wk_transfer(1j * w), rtol=1e-9)
    np.testing.assert_allclose(np.abs(h), comfort.wk_weighting(w / (2 * math.pi)), rtol=1e-9)


def test_wk_polynomials_as_state_space_filter_steady_state():
    num, den = comfort.wk_polynomials()
    t = np.arange(0.0, 40.0, DT)
    _, y, _ = signal.lsim(signal.lti(*signal.tf2ss(num, den)), np.sin(2 * math.pi * 4 * t), t)
    rms = math.sqrt(np.mean(y[t >= 20.0] ** 2))            # after the 0.4 Hz transient
    assert rms == pytest.approx(0.967 / math.sqrt(2), rel=0.005)


# --- ISO 2631-1 weighted r.m.s. -----------------------------------------------------------

@pytest.mark.parametrize("f0, table", [(4.0, 0.967), (1.0, 0.482), (8.0, 1.036)])
def test_weighted_rms_of_sine_is_wk_times_rms(f0, table):
    amp = 0.7
    a_w = comfort.iso2631_weighted_rms(_sine(amp, f0, phase=0.3), DT)
    assert a_w == pytest.approx(table * amp / math.sqrt(2), rel=0.005)
    assert a_w == pytest.approx(float(comfort.wk_weighting(f0)) * amp / math.sqrt(2), rel=1e-9)


def test_weighted_rms_non_integer_periods_long_record():
    a_w = comfort.iso2631_weighted_rms(_sine(1.0, 4.0, duration_s=60.13), DT)
    assert a_w == pytest.approx(0.967 / math.sqrt(2), rel=0.01)


def test_weighted_rms_rejects_constant_and_mean():
    assert comfort.iso2631_weighted_rms(np.full(5120, 9.81), DT) < 1e-12
    x = _sine(0.3, 2.0)
    assert comfort.iso2631_weighted_rms(x + 9.81, DT) == pytest.approx(
        comfort.iso2631_weighted_rms(x, DT), rel=1e-9)


def test_weighted_rms_two_sines_add_in_power():
    a_w = comfort.iso2631_weighted_rms(_sine(1.0, 1.0) + _sine(0.5, 8.0), DT)
    expected = math.sqrt((0.482 * 1.0) ** 2 + (1.036 * 0.5) ** 2) / math.sqrt(2)
    assert a_w == pytest.approx(expected, rel=0.005)


@settings(max_examples=25, deadline=None)
@given(st.floats(min_value=1e-3, max_value=1e3), st.integers(min_value=0, max_value=2**31))
def test_weighted_rms_is_linear(k, seed):
    x = np.random.default_rng(seed).normal(size=2048)
    assert comfort.iso2631_weighted_rms(k * x, DT) == pytest.approx(
        k * comfort.iso2631_weighted_rms(x, DT), rel=1e-9)
    assert comfort.iso2631_weighted_rms(2 * x, DT) == pytest.approx(
        2 * comfort.iso2631_weighted_rms(x, DT), rel=1e-12)


# --- Sperling Wz --------------------------------------------------------------------------

@pytest.mark.parametrize("amp_m_s2, f0, expected", [
    (0.1, 2.0, 0.896 * (10.0 ** 3 * (0.325 * 2.0 ** 2) / 2.0) ** 0.1),   # 1.71238
    (0.1, 5.8, 0.896 * (10.0 ** 3 * (0.325 * 5.8 ** 2) / 5.8) ** 0.1),   # 1.90476
    (0.2, 6.0, 0.896 * (20.0 ** 3 * (400 / 6.0 ** 2) / 6.0) ** 0.1),     # 2.34087
    (0.2, 10.0, 0.896 * (20.0 ** 3 * (400 / 10.0 ** 2) / 10.0) ** 0.1),  # 2.00827
    (0.3, 20.5, 0.896 * (30.0 ** 3 * 1.0 / 20.5) ** 0.1),                 # 1.83768
    (0.5, 25.0, 0.896 * (50.0 ** 3 * 1.0 / 25.0) ** 0.1),                 # 2.09993
    (0.1, 0.25, 0.896 * (10.0 ** 3 * (0.325 * 0.25 ** 2) / 0.25) ** 0.1),  # 1.39088, < 0.5 Hz
])
def test_sperling_single_harmonic(amp_m_s2, f0, expected):
    # Exact for a harmonic on a DFT bin. The 0.1 power compresses errors tenfold (1 % in Wz
    # is 10 % in a^3 F / f), so a tolerance of 1e-6 rather than the 1 % acceptance figure.
    assert comfort.sperling_wz(_sine(amp_m_s2, f0, duration_s=20.0), DT) == pytest.approx(
        expected, rel=1e-6)


def test_sperling_single_harmonic_explicit_number():
    # 0.1 m/s^2 = 10 cm/s^2 at 2 Hz: F = 1.3, a^3 F / f = 650, 0.896 * 650^0.1 = 1.712377.
    assert comfort.sperling_wz(_sine(0.1, 2.0), DT) == pytest.approx(1.712377, rel=1e-6)
    assert comfort.sperling_wz(_sine(0.1, 2.0, phase=1.1), DT) == pytest.approx(1.712377,
                                                                                 rel=1e-6)


def test_sperling_two_harmonics_tenth_power_rule():
    wz1 = 0.896 * (10.0 ** 3 * 1.3 / 2.0) ** 0.1                 # 0.1 m/s^2 at 2 Hz
    wz2 = 0.896 * (5.0 ** 3 * (400 / 64) / 8.0) ** 0.1           # 0.05 m/s^2 at 8 Hz
    wz = comfort.sperling_wz(_sine(0.1, 2.0) + _sine(0.05, 8.0), DT)
    assert wz == pytest.approx((wz1 ** 10 + wz2 ** 10) ** 0.1, rel=1e-6)
    assert wz > max(wz1, wz2) * 1.001


def test_nyquist_component_counted_once():
    x = 0.2 * (-1.0) ** np.arange(4096)                 # peak 0.2 m/s^2 at fs/2 = 256 Hz
    assert comfort.iso2631_weighted_rms(x, DT) == pytest.approx(
        0.2 * float(comfort.wk_weighting(256.0)), rel=1e-9)
    assert comfort.sperling_wz(x, DT) == pytest.approx(0.896 * (20.0 ** 3 / 256) ** 0.1,
                                                       rel=1e-6)


def test_sperling_ignores_constant_offset():
    assert comfort.sperling_wz(np.full(5120, 9.81), DT) < 1e-3
    x = _sine(0.1, 2.0)
    assert comfort.sperling_wz(x + 9.81, DT) == pytest.approx(comfort.sperling_wz(x, DT),
                                                              rel=1e-6)


@settings(max_examples=25, deadline=None)
@given(st.floats(min_value=1e-2, max_value=1e2), st.integers(min_value=0, max_value=2**31))
def test_sperling_scales_as_amplitude_to_0_3(k, seed):
    x = np.random.default_rng(seed).normal(size=2048)
    assert comfort.sperling_wz(k * x, DT) == pytest.approx(
        k ** 0.3 * comfort.sperling_wz(x, DT), rel=1e-9)


# --- ride_comfort and input validation ----------------------------------------------------

def test_ride_comfort_returns_both_metrics():
    x = _sine(0.1, 2.0) + _sine(0.05, 8.0)
    out = comfort.ride_comfort(x, DT)
    assert set(out) == {"iso2631_awz_rms_m_s2", "sperling_wz"}
    assert out["iso2631_awz_rms_m_s2"] == comfort.iso2631_weighted_rms(x, DT)
    assert out["sperling_wz"] == comfort.sperling_wz(x, DT)


FUNCS = [comfort.iso2631_weighted_rms, comfort.sperling_wz, comfort.ride_comfort]


@pytest.mark.parametrize("func", FUNCS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_samples_raise_one_line_value_error(func, bad):
    x = _sine(0.1, 2.0)
    x[100] = bad
    with pytest.raises(ValueError) as exc:
        func(x, DT)
    assert "\n" not in str(exc.value) and "NaN" in str(exc.value)


@pytest.mark.parametrize("func", FUNCS)
@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf, "x"])
def test_bad_dt_raises_value_error(func, dt):
    with pytest.raises(ValueError, match="dt"):
        func(_sine(0.1, 2.0), dt)


@pytest.mark.parametrize("func", FUNCS)
def test_two_dimensional_input_raises_value_error(func):
    with pytest.raises(ValueError, match="1-D"):
        func(np.ones((4, 4)), DT)


def test_empty_record_gives_nan():
    assert math.isnan(comfort.iso2631_weighted_rms([], DT))
    assert math.isnan(comfort.sperling_wz(np.array([]), DT))
    assert all(math.isnan(v) for v in comfort.ride_comfort([], DT).values())


@pytest.mark.parametrize("n", [6245, 16651, 3569, 1024, 7])
def test_spectrum_is_numpys_rfft_bit_for_bit(n):
    """``_harmonics`` (scipy.fft, its plans kept) gives numpy.fft.rfft's numbers exactly,
    for run-record lengths with a large prime factor (Bluestein) and plain ones."""
    from maglev_ctrl.physics.comfort import _harmonics

    a = np.random.default_rng(n).standard_normal(n)
    f, x, c = _harmonics(a, 5e-4)
    np.testing.assert_array_equal(x, np.fft.rfft(a))
    np.testing.assert_array_equal(f, np.fft.rfftfreq(n, 5e-4))
    assert c[0] == 1.0 and c.sum() == n
