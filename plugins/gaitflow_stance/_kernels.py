"""Compiled kernels of the stance detectors.

Two parts, both written so that the result does not depend on how the stream is cut into
blocks (each window sum is computed from the same samples in the same order, whatever the
block boundaries):

* the *test statistics* over a centred window of ``2 h + 1`` samples, clipped to the rows
  that exist (at the start and the end of the recording), and the raw per-sample decision
  "foot still";
* the *run-length post-processing* (merge short gaps, drop short stances) as a state machine
  that labels each sample exactly once, as soon as its label is final.
"""
from __future__ import annotations

import numpy as np

from gaitflow.kin.jit import kernel

__all__ = ["decide_threshold", "decide_shoe", "decide_shoe_adaptive", "decide_ared", "label_runs", "new_machine",
           "finish_machine", "M_MODE", "M_PEND", "M_GAP", "M_CSTART", "M_LAST", "M_CSTART_T",
           "M_LAST_T", "M_GLOBAL"]

# -- state machine layout (int64 array) ------------------------------------------------------
M_MODE = 0      # 0: no stance candidate, 1: candidate not yet long enough, 2: confirmed stance
M_PEND = 1      # samples received but not labelled yet
M_GAP = 2       # trailing non-still samples of the candidate / confirmed stance
M_CSTART = 3    # global index of the first sample of the candidate
M_LAST = 4      # global index of the last still sample of the candidate
M_CSTART_T = 5  # its time [ns]
M_LAST_T = 6    # time of the last still sample [ns]
M_GLOBAL = 7    # global index of the next raw decision to be fed
M_SIZE = 8


def new_machine() -> np.ndarray:
    """A fresh state of :func:`label_runs`."""
    return np.zeros(M_SIZE, np.int64)


@kernel()
def _mean_norm_window(x, c0, lo, hi):  # pragma: no cover - compiled
    """Mean over rows [lo, hi) of the norm of columns c0..c0+2."""
    s = 0.0
    for k in range(lo, hi):
        a = x[k, c0]
        b = x[k, c0 + 1]
        c = x[k, c0 + 2]
        s += np.sqrt(a * a + b * b + c * c)
    return s / (hi - lo)


@kernel(inline="always")
def _window_sum(a, lo, hi):  # pragma: no cover - compiled
    """Sum of ``a[lo:hi]`` in a fixed order that depends only on the window's contents (four
    interleaved partial sums, then the remainder), so it is the same for a given window
    wherever the block boundaries fall, and four times shorter a dependency chain than a
    plain running sum."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    k = lo
    while k + 4 <= hi:
        s0 += a[k]
        s1 += a[k + 1]
        s2 += a[k + 2]
        s3 += a[k + 3]
        k += 4
    r = 0.0
    while k < hi:
        r += a[k]
        k += 1
    return ((s0 + s1) + (s2 + s3)) + r


@kernel("(f8[:, ::1], i8, i8, i8, f8, f8, f8, b1, u1[::1])", cost=0.7)
def decide_threshold(x, i0, i1, h, g, acc_thr, gyr_thr, use_max, out):  # pragma: no cover
    """The acceleration-magnitude rule of the seed paper, windowed.

    ``x``: rows of ``gyr_x..z, acc_x..z`` (rad/s, m/s^2).  For each row ``i`` in
    ``[i0, i1)`` the window is rows ``[max(0, i-h), min(n, i+h+1))``.  Per sample,
    ``e_a = | |acc| - g |`` and ``e_g = |gyr|``; the window combines them by their mean
    (``use_max`` false) or their maximum (``use_max`` true: every sample of the window must
    pass).  Still if ``E_a < acc_thr`` and ``E_g < gyr_thr``.

    The per-sample values are computed once per call (two square roots per row, not per row
    and window position) and each window is then summed directly in row order, so a window's
    value does not depend on where the block boundaries fall.
    """
    n = x.shape[0]
    if i1 <= i0:
        return
    r0 = max(0, i0 - h)
    r1 = min(n, i1 + h)
    ea_k = np.empty(r1 - r0)
    eg_k = np.empty(r1 - r0)
    for k in range(r0, r1):
        ax = x[k, 3]
        ay = x[k, 4]
        az = x[k, 5]
        gx = x[k, 0]
        gy = x[k, 1]
        gz = x[k, 2]
        ea_k[k - r0] = abs(np.sqrt(ax * ax + ay * ay + az * az) - g)
        eg_k[k - r0] = np.sqrt(gx * gx + gy * gy + gz * gz)
    for i in range(i0, i1):
        lo = max(0, i - h) - r0
        hi = min(n, i + h + 1) - r0
        ea = 0.0
        eg = 0.0
        if use_max:
            for k in range(lo, hi):
                da = ea_k[k]
                dg = eg_k[k]
                # NaN must fail the test: keep it (max with NaN would drop it)
                if not (da <= ea):
                    ea = da
                if not (dg <= eg):
                    eg = dg
        else:
            ea = _window_sum(ea_k, lo, hi) / (hi - lo)
            eg = _window_sum(eg_k, lo, hi) / (hi - lo)
        out[i - i0] = 1 if (ea < acc_thr and eg < gyr_thr) else 0


@kernel(inline="always")
def _shoe_statistic(x, lo, hi, g, inv_var_a, inv_var_g):  # pragma: no cover - compiled
    """The SHOE statistic over the rows ``lo:hi`` of ``x`` (gyr 0:3, acc 3:6)."""
    w = hi - lo
    mx = 0.0
    my = 0.0
    mz = 0.0
    for k in range(lo, hi):
        mx += x[k, 3]
        my += x[k, 4]
        mz += x[k, 5]
    mx /= w
    my /= w
    mz /= w
    nm = np.sqrt(mx * mx + my * my + mz * mz)
    if nm > 0.0:
        ux = g * mx / nm
        uy = g * my / nm
        uz = g * mz / nm
    else:
        ux = 0.0
        uy = 0.0
        uz = g
    t = 0.0
    for k in range(lo, hi):
        dx = x[k, 3] - ux
        dy = x[k, 4] - uy
        dz = x[k, 5] - uz
        t += (dx * dx + dy * dy + dz * dz) * inv_var_a
        t += (x[k, 0] * x[k, 0] + x[k, 1] * x[k, 1] + x[k, 2] * x[k, 2]) * inv_var_g
    return t / w


@kernel("(f8[:, ::1], i8, i8, i8, f8, f8, f8, f8, u1[::1])", cost=0.7)
def decide_shoe(x, i0, i1, h, g, inv_var_a, inv_var_g, gamma, out):  # pragma: no cover
    """SHOE / GLRT of Skog et al. (2010), eq. (11):

    ``T = 1/W sum_k ( |a_k - g a_bar/|a_bar| |^2 / sigma_a^2 + |w_k|^2 / sigma_g^2 )``,
    ``a_bar`` the window mean of the specific force; still if ``T < gamma``.
    """
    n = x.shape[0]
    for i in range(i0, i1):
        t = _shoe_statistic(x, max(0, i - h), min(n, i + h + 1), g, inv_var_a, inv_var_g)
        out[i - i0] = 1 if t < gamma else 0


@kernel("(f8[:, ::1], i8, i8, i8, f8, u1[::1])", cost=0.5)
def decide_ared(x, i0, i1, h, gamma, out):  # pragma: no cover - compiled
    """Angular rate energy detector (Skog et al. 2010, eq. (13) with sigma_g = 1):
    ``T = 1/W sum_k |w_k|^2`` [rad^2/s^2]; still if ``T < gamma``.  ``|w_k|^2`` is computed
    once per row, each window summed in row order (block-boundary independent)."""
    n = x.shape[0]
    if i1 <= i0:
        return
    r0 = max(0, i0 - h)
    r1 = min(n, i1 + h)
    w2 = np.empty(r1 - r0)
    for k in range(r0, r1):
        w2[k - r0] = x[k, 0] * x[k, 0] + x[k, 1] * x[k, 1] + x[k, 2] * x[k, 2]
    for i in range(i0, i1):
        lo = max(0, i - h) - r0
        hi = min(n, i + h + 1) - r0
        t = _window_sum(w2, lo, hi) / (hi - lo)
        out[i - i0] = 1 if t < gamma else 0


@kernel("(u1[::1], i8[::1], i8[::1], i8, i8, u1[::1], i8[:, ::1])", cost=0.45)
def label_runs(raw, t_ns, st, min_stance, min_gap, labels, iv):  # pragma: no cover
    """Feed raw decisions to the run-length state machine.

    ``raw[k]`` (1 = still) is the decision of global sample ``st[M_GLOBAL] + k`` at time
    ``t_ns[k]``.  Rules: a run of non-still samples shorter than ``min_gap`` between two still
    samples is filled (stance); after that, a stance run shorter than ``min_stance`` samples
    is dropped (swing).  Labels are written to ``labels`` in sample order, each sample once,
    as soon as it is final; finished stance intervals ``(start_ns, end_ns)`` (end = the last
    still sample) go to ``iv``.  Returns ``(n_labels, n_intervals)``.

    Latency: a candidate stance is labelled when it reaches ``min_stance`` samples (or is
    dropped when a gap of ``min_gap`` follows it); gap samples after a stance are labelled
    when the gap is filled or reaches ``min_gap`` samples.
    """
    mode = st[M_MODE]
    pend = st[M_PEND]
    gap = st[M_GAP]
    cstart = st[M_CSTART]
    last = st[M_LAST]
    cstart_t = st[M_CSTART_T]
    last_t = st[M_LAST_T]
    g = st[M_GLOBAL]
    nl = 0
    ni = 0
    for k in range(raw.shape[0]):
        r = raw[k]
        if mode == 0:
            if r:
                cstart = g
                cstart_t = t_ns[k]
                last = g
                last_t = t_ns[k]
                gap = 0
                if min_stance <= 1:
                    labels[nl] = 1
                    nl += 1
                    mode = 2
                    pend = 0
                else:
                    mode = 1
                    pend = 1
            else:
                labels[nl] = 0
                nl += 1
        elif mode == 1:
            pend += 1
            if r:
                last = g
                last_t = t_ns[k]
                gap = 0
                if last - cstart + 1 >= min_stance:
                    for _ in range(pend):
                        labels[nl] = 1
                        nl += 1
                    pend = 0
                    mode = 2
            else:
                gap += 1
                if gap >= min_gap:
                    for _ in range(pend):
                        labels[nl] = 0
                        nl += 1
                    pend = 0
                    gap = 0
                    mode = 0
        else:
            if r:
                for _ in range(pend + 1):
                    labels[nl] = 1
                    nl += 1
                pend = 0
                gap = 0
                last = g
                last_t = t_ns[k]
            else:
                pend += 1
                gap = pend
                if pend >= min_gap:
                    for _ in range(pend):
                        labels[nl] = 0
                        nl += 1
                    iv[ni, 0] = cstart_t
                    iv[ni, 1] = last_t
                    ni += 1
                    pend = 0
                    gap = 0
                    mode = 0
        g += 1
    st[M_MODE] = mode
    st[M_PEND] = pend
    st[M_GAP] = gap
    st[M_CSTART] = cstart
    st[M_LAST] = last
    st[M_CSTART_T] = cstart_t
    st[M_LAST_T] = last_t
    st[M_GLOBAL] = g
    return nl, ni


@kernel("(i8[::1], u1[::1], i8[:, ::1])", cost=0.2)
def finish_machine(st, labels, iv):  # pragma: no cover - compiled
    """End of stream: label what is pending.  A candidate shorter than ``min_stance`` is
    swing; trailing gap samples after a stance are swing (no stance follows them); a stance
    that lasts to the end is closed at its last still sample."""
    mode = st[M_MODE]
    pend = st[M_PEND]
    nl = 0
    ni = 0
    for _ in range(pend):
        labels[nl] = 0
        nl += 1
    if mode == 2:
        iv[0, 0] = st[M_CSTART_T]
        iv[0, 1] = st[M_LAST_T]
        ni = 1
    st[M_MODE] = 0
    st[M_PEND] = 0
    st[M_GAP] = 0
    return nl, ni


@kernel("(f8[:, ::1], i8, i8, i8, f8, f8, f8, f8, f8, i8, i8, f8, f8, f8, f8, i8[::1], "
        "i8[::1], i8[::1], f8[::1], u1[::1])", cost=1.0)
def decide_shoe_adaptive(x, i0, i1, h, g, inv_var_a, inv_var_g, gamma_min, gamma_max,
                         window_n, every_n, q, margin, lo, hi, hist, ring, ist, fst,
                         out):  # pragma: no cover - compiled
    """SHOE with a threshold adapted to the recording: the SHOE statistic ``T`` of
    :func:`decide_shoe`, compared with ``gamma``, which every ``every_n`` samples is set from the
    statistics of the last ``window_n`` samples (causal, so no added look-ahead): ``margin``
    decades above the ``q`` quantile of their ``log10 T`` (histogram ``hist``, bins of
    ``[lo, hi]``; the upper edge of the quantile's bin), clipped to ``[gamma_min,
    gamma_max]``; ``gamma_min`` until a quarter of the window has been seen.  State: ``hist``, ``ring`` (bin of each of the last ``window_n`` samples),
    ``ist[0]`` = global index of the next sample, ``fst[0]`` = current ``gamma``; updated in
    sample order, so any split into blocks gives the same decisions."""
    n = x.shape[0]
    nb = hist.shape[0]
    for i in range(i0, i1):
        gi = ist[0]
        if gi % every_n == 0:
            tot = 0
            for b in range(nb):
                tot += hist[b]
            gam = gamma_min
            if tot >= window_n // 4:
                # the quantile q of log10 T (the stillest part of the recent strides) plus
                # a margin of `margin` decades
                need = q * tot
                acc = 0.0
                qb = nb - 1
                for bb in range(nb):
                    acc += hist[bb]
                    if acc >= need:
                        qb = bb
                        break
                gam = 10.0 ** (lo + (qb + 1.0) * (hi - lo) / nb + margin)
                if gam < gamma_min:
                    gam = gamma_min
                if gam > gamma_max:
                    gam = gamma_max
            fst[0] = gam
        t = _shoe_statistic(x, max(0, i - h), min(n, i + h + 1), g, inv_var_a, inv_var_g)
        out[i - i0] = 1 if t < fst[0] else 0
        # the sample enters the window of later thresholds (NaN: not counted)
        if gi >= window_n:
            ob = ring[gi % window_n]
            if ob >= 0:
                hist[ob] -= 1
        if t > 0.0 and np.isfinite(t):
            b = int((np.log10(t) - lo) / (hi - lo) * nb)
            b = min(max(b, 0), nb - 1)
        else:
            b = -1 if not np.isfinite(t) else 0
        ring[gi % window_n] = b
        if b >= 0:
            hist[b] += 1
        ist[0] = gi + 1
