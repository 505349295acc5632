"""Compiled kernels of the shank event detector: the zero-phase low-pass kernel, the mid-swing
peak scan and the contact minima searches.

Every function works on absolute sample indices over a buffer ``f`` whose row 0 is absolute
sample ``off``, and decides each sample from a fixed window of final values only, so the
result does not depend on how the stream was cut into blocks.
"""
from __future__ import annotations

import numpy as np

from gaitflow.kin.jit import kernel

__all__ = ["lowpass_kernel", "swing_peaks", "first_local_min", "last_local_min",
           "parabola_offset"]


def lowpass_kernel(rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Symmetric FIR low-pass (Hann-windowed sinc, unit DC gain) with its -6 dB point at
    ``cutoff_hz``: ``2 h + 1`` taps, ``h = round(2 rate / cutoff)`` (two cutoff periods each
    side, so the transition band is about ``cutoff +- cutoff/2``).  Applied centred it has no
    phase lag: a peak stays where it is.  ``cutoff_hz <= 0`` or at/above Nyquist: ``[1.0]``."""
    if cutoff_hz <= 0.0 or cutoff_hz >= 0.5 * rate_hz:
        return np.ones(1)
    h = max(1, int(round(2.0 * rate_hz / cutoff_hz)))
    n = np.arange(-h, h + 1, dtype=float)
    k = np.sinc(2.0 * cutoff_hz / rate_hz * n) * (0.5 + 0.5 * np.cos(np.pi * n / (h + 1)))
    return k / k.sum()


@kernel("(f8[::1], i8, i8, i8, i8, f8, i8)", cost=0.3)
def swing_peaks(f, off, i0, i1, d, thr, n_valid):  # pragma: no cover - compiled
    """Mid-swing peaks among absolute samples ``[i0, i1)``: ``f[i] >= thr`` and ``f[i]`` is
    the maximum of the window ``[i - d, i + d]`` (clipped to ``[0, n_valid)``), strictly
    above every earlier sample of the window and not below any later one (ties: the first).
    """
    out = np.empty(max(i1 - i0, 0), np.int64)
    m = 0
    for i in range(i0, i1):
        v = f[i - off]
        if not (v >= thr):
            continue
        ok = True
        for j in range(max(0, i - d), i):
            if f[j - off] >= v:
                ok = False
                break
        if ok:
            for j in range(i + 1, min(n_valid, i + d + 1)):
                if f[j - off] > v:
                    ok = False
                    break
        if ok:
            out[m] = i
            m += 1
    return out[:m]


@kernel("(f8[::1], i8, i8, i8, f8)", cost=0.2)
def first_local_min(f, off, a, b, thr):  # pragma: no cover - compiled
    """First absolute index ``j`` in ``[a, b)`` with ``f[j] < thr`` that is a local minimum
    (``f[j-1] >= f[j] < f[j+1]``); -1 if none.  Needs rows ``a-1 .. b``."""
    for j in range(a, b):
        v = f[j - off]
        if v < thr and v <= f[j - 1 - off] and v < f[j + 1 - off]:
            return j
    return -1


@kernel("(f8[::1], i8, i8, i8, f8)", cost=0.2)
def last_local_min(f, off, a, b, thr):  # pragma: no cover - compiled
    """Last absolute index ``j`` in ``[a, b)`` with ``f[j] < thr`` that is a local minimum
    (``f[j-1] > f[j] <= f[j+1]``); -1 if none.  Needs rows ``a-1 .. b``."""
    for j in range(b - 1, a - 1, -1):
        v = f[j - off]
        if v < thr and v < f[j - 1 - off] and v <= f[j + 1 - off]:
            return j
    return -1


def parabola_offset(a: float, b: float, c: float) -> float:
    """Offset in samples (-0.5..0.5) of the extremum of the parabola through three equally
    spaced values ``a, b, c`` from the middle one (0 if they are collinear)."""
    den = a - 2.0 * b + c
    if den == 0.0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
