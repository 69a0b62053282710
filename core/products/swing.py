"""The dominant frequency of a swing history (paper 000, Sec. IV: FFT of the observed swing
angle, 0.154 Hz, period 6.5 s).

The history is detrended, Hann-windowed and zero-padded before the FFT; the peak bin of the
magnitude spectrum is refined by a parabola through the log magnitudes of it and its two
neighbours (with heavy zero padding the parabola's bias is far below the resolution 1/T),
then by Gauss-Newton on a least-squares tone, which removes the bias the window's leakage
leaves in the peak (about 0.04 % over 14 cycles).
The uncertainty is the Cramér–Rao bound of a single tone in white noise,
σ_f² = 24 σ² / ((2π)² A² N (N² − 1) Δt²) (Kay's 12 / ((2π)² η N (N² − 1)) at η = A²/2σ²),
with the tone's amplitude A and the noise σ taken from the least-squares tone: the residual
holds the model's misfit too, so the bound is on the safe side for a swing that is not a
pure tone.

Short gaps (NaN) are filled by linear interpolation and counted; a history that is mostly gaps,
or shorter than two periods of the lowest frequency searched, gives no frequency and says why.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class DominantFrequency:
    frequency_hz: float
    period_s: float
    sigma_hz: float
    amplitude: float          # of the fitted tone, in the history's unit
    n_samples: int
    n_filled: int             # gaps filled by interpolation
    duration_s: float
    status: str = "ok"

    def as_dict(self) -> dict:
        return asdict(self)


def _failed(why: str, n: int, filled: int, duration: float) -> DominantFrequency:
    nan = math.nan
    return DominantFrequency(nan, nan, nan, nan, n, filled, duration, why)


def dominant_frequency(times_s: np.ndarray, values: np.ndarray, *, f_min_hz: float | None = None,
                       f_max_hz: float | None = None, pad_factor: int = 16,
                       max_gap_fraction: float = 0.3) -> DominantFrequency:
    """The strongest oscillation of `values` (uniformly sampled at `times_s`, NaN = gap) between
    f_min_hz (default: two cycles over the record) and f_max_hz (default: Nyquist)."""
    t = np.asarray(times_s, float)
    y = np.asarray(values, float)
    n = len(y)
    good = np.isfinite(y) & np.isfinite(t)
    duration = float(t[good][-1] - t[good][0]) if good.sum() >= 2 else 0.0
    if good.sum() < 8:
        return _failed("too few samples", n, 0, duration)
    first, last = np.flatnonzero(good)[[0, -1]]
    t, y, good = t[first:last + 1], y[first:last + 1], good[first:last + 1]
    filled = int((~good).sum())
    if filled > max_gap_fraction * len(y):
        return _failed(f"{filled} of {len(y)} samples missing", n, filled, duration)
    dt = float(np.median(np.diff(t)))
    y = np.interp(t, t[good], y[good])
    N = len(y)
    T = N * dt
    f_lo = 2.0 / T if f_min_hz is None else float(f_min_hz)
    f_hi = 0.5 / dt if f_max_hz is None else min(float(f_max_hz), 0.5 / dt)
    if f_lo * T < 1.0 or f_lo >= f_hi:
        return _failed(f"record of {T:.1f} s is too short for {f_lo:.3g} Hz", n, filled, duration)
    x = (t - t.mean()) / T
    detrended = y - np.polyval(np.polyfit(x, y, 1), x)
    n_fft = int(2 ** math.ceil(math.log2(N * pad_factor)))
    spectrum = np.abs(np.fft.rfft(detrended * np.hanning(N), n_fft))
    freqs = np.fft.rfftfreq(n_fft, dt)
    band = np.flatnonzero((freqs >= f_lo) & (freqs <= f_hi))
    if len(band) < 3:
        return _failed("no frequency band to search", n, filled, duration)
    i = int(band[np.argmax(spectrum[band])])
    if i in (band[0], band[-1]):
        return _failed(f"the strongest frequency {freqs[i]:.4g} Hz is at the edge of the band searched", n, filled,
                       duration)
    a, b, c = np.log(spectrum[i - 1:i + 2] + 1e-300)
    offset = 0.5 * (a - c) / (a - 2 * b + c)
    f_fft = float(freqs[i] + offset * (freqs[1] - freqs[0]))
    f, coef, resid = _refine_tone(t - t[0], y, x, f_fft)
    if abs(f - f_fft) > 1.0 / T:  # the refinement left the peak: keep the spectrum's value
        f, coef, resid = _tone(t - t[0], y, x, f_fft)
    amp = float(math.hypot(coef[0], coef[1]))
    sigma = float(np.sqrt(np.sum(resid ** 2) / max(N - 4, 1)))
    sigma_f = math.sqrt(24.0 * sigma ** 2 / ((2 * math.pi) ** 2 * amp ** 2 * N * (N ** 2 - 1) * dt ** 2)) \
        if amp > 0 else math.inf
    return DominantFrequency(f, 1.0 / f, sigma_f, amp, n, filled, duration)


def _tone(t: np.ndarray, y: np.ndarray, x: np.ndarray, f: float):
    """Least-squares tone at f (with an offset and a linear trend): (f, coefficients, residual)."""
    w = 2 * math.pi * f * t
    A = np.column_stack([np.cos(w), np.sin(w), np.ones(len(t)), x])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return f, coef, y - A @ coef


def _refine_tone(t: np.ndarray, y: np.ndarray, x: np.ndarray, f: float, iterations: int = 5):
    """Gauss-Newton on the tone's frequency from the spectrum's peak: removes the bias the
    window's leakage (the negative-frequency image, the trend) leaves in the peak position."""
    for _ in range(iterations):
        f, coef, resid = _tone(t, y, x, f)
        w = 2 * math.pi * f * t
        d = 2 * math.pi * t * (-coef[0] * np.sin(w) + coef[1] * np.cos(w))  # d(model)/df
        step = float(d @ resid / (d @ d)) if d @ d > 0 else 0.0
        f += step
        if abs(step) < 1e-12 * max(f, 1e-12):
            break
    return _tone(t, y, x, f)
