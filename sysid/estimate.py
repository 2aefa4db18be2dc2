"""Frequency responses from measured signals: Welch cross-spectra, and the peak.

:func:`frf` is the H1 estimator H = S_xy / S_xx (scipy's ``csd`` and
``welch``, Hann windows, 50 % overlap, mean removed per segment) with the
magnitude-squared coherence S_xy^2 / (S_xx S_yy). H1 is unbiased by noise on
the output; noise on the input (the handle position, here quantised at
1 µrad) biases it down, far below anything visible.

:func:`peak` finds the frequency of the largest magnitude in a band and
refines it between the frequency bins with a parabola through the log
magnitude of the peak bin and its two neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class FrequencyResponse:
    f: np.ndarray  #: Hz
    h: np.ndarray  #: complex response
    coherence: np.ndarray  #: 0..1

    @property
    def magnitude(self) -> np.ndarray:
        return np.abs(self.h)

    def phase_deg(self, sel: np.ndarray | None = None) -> np.ndarray:
        """Phase in degrees over the bins ``sel`` (all by default), unwrapped from the first,
        which is kept within +-180 deg."""
        h = self.h if sel is None else self.h[sel]
        ph = np.degrees(np.unwrap(np.angle(h)))
        return ph - 360.0 * np.round(ph[0] / 360.0) if len(ph) else ph


def frf(x: np.ndarray, y: np.ndarray, fs: float, resolution: float) -> FrequencyResponse:
    """H1 estimate of y over x (sampled at ``fs`` Hz), bins ``resolution`` Hz apart at most.

    The segment length is 1/resolution seconds, or the whole record when
    shorter (then one segment: a windowed ratio of spectra).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError("x and y must be 1-D and of one length")
    nper = min(len(x), int(round(fs / resolution)))
    if nper < 16:
        raise ValueError("record too short for a frequency response")
    kw = dict(fs=fs, window="hann", nperseg=nper, noverlap=nper // 2, detrend="constant")
    f, sxy = signal.csd(x, y, **kw)
    _, sxx = signal.welch(x, **kw)
    _, syy = signal.welch(y, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = sxy / sxx
        coh = np.abs(sxy) ** 2 / (sxx * syy)
    return FrequencyResponse(f, h, np.nan_to_num(coh))


def peak(f: np.ndarray, magnitude: np.ndarray, band: tuple[float, float]) -> float:
    """Frequency (Hz) of the resonance peak of ``magnitude`` within ``band``.

    The resonance is the most prominent local maximum of log|H| strictly
    inside the band (:func:`scipy.signal.find_peaks`, prominence in log
    magnitude), so a response still rising at the band's edge does not count
    as a peak; without any local maximum, the largest value. The peak bin is
    refined with a parabola through log|H| at it and its two neighbours.
    """
    f = np.asarray(f, dtype=float)
    mag = np.asarray(magnitude, dtype=float)
    idx = np.nonzero((f >= band[0]) & (f <= band[1]) & np.isfinite(mag) & (mag > 0))[0]
    if len(idx) == 0:
        raise ValueError(f"no frequency response between {band[0]:g} and {band[1]:g} Hz")
    logm = np.log(mag[idx])
    found, props = signal.find_peaks(logm, prominence=0.0)
    if len(found):
        i = idx[found[np.argmax(props["prominences"])]]
    else:
        i = idx[np.argmax(mag[idx])]
    if i - 1 in idx and i + 1 in idx:
        a, b, c = np.log(mag[i - 1 : i + 2])
        denom = a - 2.0 * b + c
        if denom < 0:
            shift = 0.5 * (a - c) / denom
            return float(f[i] + shift * (f[i + 1] - f[i]))
    return float(f[i])
