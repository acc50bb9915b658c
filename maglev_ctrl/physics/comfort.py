"""Ride-comfort metrics of a vertical (z-axis) acceleration record, SI units.

Two metrics of a uniformly sampled acceleration ``acc`` (m/s^2, sample interval ``dt`` s):

**ISO 2631-1:1997 frequency-weighted r.m.s.** ``a_w`` (m/s^2), weighting W_k (vertical,
seated/standing), Annex A, with s = j*2*pi*f and w_i = 2*pi*f_i::

    band limiting  H_h = s^2 / (s^2 + w1 s / Q1 + w1^2)          f1 = 0.4 Hz,  Q1 = 1/sqrt(2)
                   H_l = w2^2 / (s^2 + w2 s / Q1 + w2^2)         f2 = 100 Hz
    a-v transition H_t = (1 + s/w3) / (1 + s/(Q4 w4) + (s/w4)^2)  f3 = f4 = 12.5 Hz, Q4 = 0.63
    upward step    H_s = (1 + s/(Q5 w5) + (s/w5)^2) / (1 + s/(Q6 w6) + (s/w6)^2) * (w5/w6)^2
                       = (s^2 + w5 s/Q5 + w5^2) / (s^2 + w6 s/Q6 + w6^2)
                                                  f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91
    W_k = H_h H_l H_t H_s,      a_w = sqrt( mean( (W_k * acc)(t)^2 ) )  over the whole record.

At the nominal third-octave frequencies |W_k| reproduces ISO 2631-1 Table 3 (e.g. 1 Hz 0.482,
4 Hz 0.967, 8 Hz 1.036, 16 Hz 0.768) to better than 0.3 %.

**Sperling ride index** ``Wz`` (vertical, dimensionless). For one harmonic of peak amplitude
a (cm/s^2) at f (Hz)::

    Wz = 0.896 * (a^3 * F(f) / f) ** 0.1,
    F(f) = 0.325 f^2 (0 < f < 5.9 Hz),  400 / f^2 (5.9 <= f < 20 Hz),  1 (f >= 20 Hz).

Sperling's table starts at 0.5 Hz; below it the 0.325 f^2 branch is continued (so a^3 F / f =
0.325 a^3 f vanishes towards 0 Hz and the mean, e.g. gravity, does not contribute). A record is
decomposed into one-sided DFT harmonics (peak amplitude 2|X_k|/N, |X_k|/N at Nyquist, 0 Hz
excluded) and combined by the usual rule Wz = (sum_k Wz_k^10)^(1/10), i.e.
Wz = 0.896 * (sum_k a_k^3 F(f_k) / f_k)^0.1. Input is m/s^2, converted to cm/s^2 (x100).
The rule is exact for harmonics on DFT bins; for broadband signals the value depends on the
bin width 1/(N dt) (a known property of the summation rule), so compare records of equal length.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.fft

__all__ = ["F1", "F2", "Q1", "F3", "F4", "Q4", "F5", "Q5", "F6", "Q6",
           "wk_polynomials", "wk_transfer", "wk_weighting", "iso2631_weighted_rms",
           "sperling_factor", "sperling_wz", "ride_comfort"]

F1, F2, Q1 = 0.4, 100.0, 1.0 / math.sqrt(2.0)   # band limiting [Hz], [Hz], [-]
F3, F4, Q4 = 12.5, 12.5, 0.63                    # acceleration-velocity transition
F5, Q5, F6, Q6 = 2.37, 0.91, 3.35, 0.91          # upward step

_CM_PER_M = 100.0


def _sections() -> list[tuple[np.ndarray, np.ndarray]]:
    """The four W_k sections H_h, H_l, H_t, H_s as (num, den) in s [rad/s], highest power first."""
    w1, w2, w3, w4, w5, w6 = (2.0 * math.pi * f for f in (F1, F2, F3, F4, F5, F6))
    return [
        (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / Q1, w1 * w1])),
        (np.array([w2 * w2]), np.array([1.0, w2 / Q1, w2 * w2])),
        (np.array([w4 * w4 / w3, w4 * w4]), np.array([1.0, w4 / Q4, w4 * w4])),
        (np.array([1.0, w5 / Q5, w5 * w5]), np.array([1.0, w6 / Q6, w6 * w6])),
    ]


def wk_polynomials() -> tuple[np.ndarray, np.ndarray]:
    """Continuous W_k transfer function (band limiting included) as polynomials in s.

    Returns
    -------
    num, den : ndarray
        Coefficients in s [rad/s], highest power first (the ``numpy.polyval`` /
        ``scipy.signal`` convention); degree 5 over degree 8, ``den[0] == 1``.
        ``scipy.signal.tf2ss(num, den)`` gives a state-space filter.
    """
    num, den = np.array([1.0]), np.array([1.0])
    for n, d in _sections():
        num, den = np.polymul(num, n), np.polymul(den, d)
    return num, den


def wk_transfer(s):
    """W_k(s), complex, evaluated section by section (better conditioned than the polynomials).

    Parameters
    ----------
    s : array_like of complex
        Laplace variable [rad/s]; ``s = 2j*pi*f`` on the frequency axis.

    Returns
    -------
    ndarray of complex, shape of ``s``.
    """
    s = np.asarray(s, dtype=complex)
    out = np.ones_like(s)
    for n, d in _sections():
        out = out * np.polyval(n, s) / np.polyval(d, s)
    return out


def wk_weighting(f_hz):
    """Magnitude |W_k(j 2 pi f)| of the ISO 2631-1 W_k weighting, band limiting included.

    Parameters
    ----------
    f_hz : array_like of float
        Frequency [Hz]; any shape (vectorised). |W_k| is even in f, and 0 at 0 Hz.

    Returns
    -------
    ndarray of float, shape of ``f_hz`` (a 0-d array for a scalar).
    """
    return np.abs(wk_transfer(2j * math.pi * np.asarray(f_hz, dtype=float)))


def _validated(acc, dt) -> tuple[np.ndarray, float]:
    """``acc`` as a finite 1-D float array and ``dt`` as a positive float, else ValueError."""
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    if np.iscomplexobj(acc):
        raise ValueError("acc must be real (m/s^2), got complex values")
    a = np.asarray(acc, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"acc must be a 1-D time series, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ValueError(f"acc contains {bad} NaN or infinite sample(s) of {a.size}")
    return a, dt


def _harmonics(a: np.ndarray, dt: float):
    """One-sided DFT: bin frequencies [Hz], spectrum X_k and one-sided multiplicities c_k.

    ``scipy.fft`` rather than ``numpy.fft``: the same pocketfft, the same numbers (bit for
    bit over 105 lengths tried), but it keeps its plans, and a run's records have lengths
    like 6245 = 5 x 1249 whose Bluestein plan numpy builds again on every call (0.84 vs
    0.26 ms at 6245 samples, 3.1 vs 1.3 ms at 16651; six transforms a run)."""
    n = a.size
    x = scipy.fft.rfft(a)
    f = np.fft.rfftfreq(n, dt)
    c = np.full(f.size, 2.0)
    c[0] = 1.0
    if n % 2 == 0:
        c[-1] = 1.0                              # Nyquist bin appears once
    return f, x, c


def iso2631_weighted_rms(acc, dt) -> float:
    """ISO 2631-1 W_k frequency-weighted r.m.s. a_w [m/s^2] over the whole record.

    The weighting is applied in the frequency domain: a_w^2 = sum_k c_k |W_k(f_k) X_k|^2 / N^2
    (Parseval, X = DFT of ``acc`` with its mean kept, c_k = 2 except at 0 Hz and Nyquist).
    This is the r.m.s. of the record circularly filtered by W_k, i.e. the record is treated
    as one period of a periodic signal. Chosen over a discretised (bilinear) filter because it
    has no start-up transient (the 0.4 Hz high-pass rings for several seconds, biasing short
    records), rejects the mean exactly (|W_k(0)| = 0) and is exact for harmonics on DFT bins.
    No zero padding is used: padding would turn a constant into a pulse and leak it through
    the high-pass. For records shorter than a few periods of 0.4 Hz (about 10 s) the bins are
    1/(N dt) apart, so the low-frequency roll-off is sampled coarsely and any mismatch between
    the record's end and start leaks into the weighted band; the value is then that of the
    periodic extension.

    Parameters
    ----------
    acc : array_like of float, shape (N,)
        Vertical acceleration [m/s^2], uniformly sampled.
    dt : float
        Sample interval [s], > 0.

    Returns
    -------
    float
        a_w [m/s^2]; ``nan`` for an empty record.

    Raises
    ------
    ValueError
        For NaN/infinite samples, a non-1-D ``acc`` or ``dt <= 0``.
    """
    a, dt = _validated(acc, dt)
    if a.size == 0:
        return math.nan
    _, x, c = _harmonics(a, dt)
    power = c * np.abs(_bin_weights(a.size, dt) * x) ** 2
    return float(math.sqrt(power.sum()) / a.size)


@lru_cache(maxsize=16)
def _bin_weights(n: int, dt: float) -> np.ndarray:
    """|W_k| at the one-sided DFT bins of ``n`` samples ``dt`` s apart (read-only): records
    of one run share their length, so the weighting is evaluated once for all of them."""
    w = wk_weighting(np.fft.rfftfreq(n, dt))
    w.setflags(write=False)
    return w


def sperling_factor(f_hz):
    """Sperling's vertical frequency correction F(f) (see the module docstring), vectorised."""
    f = np.asarray(f_hz, dtype=float)
    return np.where(f < 5.9, 0.325 * f * f,
                    np.where(f < 20.0, 400.0 / np.where(f == 0.0, 1.0, f) ** 2, 1.0))


def sperling_wz(acc, dt) -> float:
    """Sperling ride index Wz (vertical) of an acceleration record.

    Wz = 0.896 * (sum_k a_k^3 F(f_k) / f_k)^0.1 over the one-sided DFT harmonics f_k > 0 with
    peak amplitudes a_k in cm/s^2, i.e. the single-harmonic formula combined by the
    10th-power rule (module docstring). Wz scales as amplitude^0.3.

    Parameters
    ----------
    acc : array_like of float, shape (N,)
        Vertical acceleration [m/s^2] (converted to cm/s^2 internally), uniformly sampled.
    dt : float
        Sample interval [s], > 0.

    Returns
    -------
    float
        Wz [-]; ``nan`` for an empty record, 0 for a constant one (the mean is removed
        before the DFT, which only changes the excluded 0 Hz bin).

    Raises
    ------
    ValueError
        For NaN/infinite samples, a non-1-D ``acc`` or ``dt <= 0``.
    """
    a, dt = _validated(acc, dt)
    if a.size == 0:
        return math.nan
    f, x, c = _harmonics(a - a.mean(), dt)     # 0 Hz is excluded; less round-off
    f, amp = f[1:], _CM_PER_M * c[1:] * np.abs(x[1:]) / a.size
    total = float(np.sum(amp ** 3 * sperling_factor(f) / f))
    return 0.896 * total ** 0.1


def ride_comfort(acc, dt) -> dict[str, float]:
    """Both metrics of one record.

    Returns
    -------
    dict
        ``{"iso2631_awz_rms_m_s2": a_w [m/s^2], "sperling_wz": Wz [-]}``, as
        :func:`iso2631_weighted_rms` and :func:`sperling_wz` (same validation).
    """
    a, dt = _validated(acc, dt)
    return {"iso2631_awz_rms_m_s2": iso2631_weighted_rms(a, dt),
            "sperling_wz": sperling_wz(a, dt)}
