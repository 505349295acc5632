"""Compiled per-block kernel of the ``gaitflow.gait_params`` stage.

One call of :func:`gait_block` per input block does all the per-sample and per-stride work of
:mod:`gaitflow_gait.stage`: it appends the block to the sample buffer, finds the stance edges,
and for every stance that ends in the block computes the heel strike, toe off, the stance's
mean ankle position, toe height and heading, and the stride that ends there (length,
clearances, ranges of motion, the 101-point gait cycle).  The definitions are those of
:mod:`gaitflow_gait.events` (plain numpy, ``docs/gait-parameters.md``), and every step follows
the plain implementation's order of operations: numpy's pairwise sum for the mean toe height,
its row-by-row sum for the mean ankle position, ``np.interp``'s search and slope formula,
Python's slicing rules for the sample windows, the same clamping of fractional indices.

The angles agree with the plain implementation to rounding (1e-16 relative), not bit for
bit: arctangents come from the C library (``math.atan2``; numpy's vectorised ``arctan2``
may differ in the last bit), and two quantities use cheaper, mathematically identical
formulas (below).  Through the heel-strike times the outputs then differ by at most about
1e-11 relative (a 1-hour recording):

* the foot pitch ``arctan2(f_z, hypot(f_x, f_y))`` (``f`` the foot's X axis in the world) is
  ranked by its monotone surrogate ``f_z / sqrt(f_x^2 + f_y^2)`` to find the heel-strike
  maximum and toe-off minimum; only the three samples of the parabola refinement evaluate
  the arctangent;
* the heading's unit vector ``(cos, sin)(arctan2(f_y, f_x))`` is ``(f_x, f_y) / |(f_x, f_y)|``.

State lives in arrays owned by the stage (see :data:`NCOL` and the ``I_*`` / ``F_*``
indices): the sample buffer, one row of :data:`NCOL` values per sample since the last
stride's heel strike, with its times (the stage manages its capacity: :func:`gait_block`
never reallocates it), an int64 and a float64 state vector.  Everything compiles on first
use and is cached on disk (``cache=True``).
"""
from __future__ import annotations

import math

import numpy as np

from gaitflow.kin.jit import kernel
from gaitflow.kin.quat import rotate_nb

# sample buffer columns (the buffer is (capacity, NCOL): one row of NCOL values per sample)
B_ANKLE = 0    # ankle x, y, z [m]  (columns 0..2)
B_TOE = 3      # toe x, y, z [m]    (columns 3..5)
B_FOOTX = 6    # foot X (forward) axis in the world (columns 6..8)
B_ANG = 9      # hip flexion, knee flexion, ankle dorsiflexion [rad] (columns 9..11)
NCOL = 12

# integer state
I_BASE = 0        # absolute sample index of buffer row 0 (logical)
I_OFF = 1         # physical row of logical row 0
I_N = 2           # live rows
I_HAS_PREV = 3    # a stance flag has been seen
I_PREV_FLAG = 4   # last stance flag (int8 value)
I_OPEN = 5        # absolute start of the stance in progress, -1 if none
I_HAS_LAST = 6    # a stance has been completed
I_LAST_END = 7    # absolute index of the first sample after the last stance
I_LAST_HAS_HS = 8
NI = 9

# float state: the last completed stance
F_ANKLE = 0       # mean ankle x, y, z (0..2)
F_TOE_Z = 3
F_HEADING = 4
F_HS = 5          # its heel strike (fractional absolute index)
NF = 6

# kernel status
OK = 0
NEED_ROOM = 1         # the buffer cannot take the block (nothing changed: grow it, call again)
GRID_MISMATCH = 2     # the inputs' time stamps differ (nothing changed)
BAD_HEEL_STRIKE = 3   # a heel strike at a non-finite index (NaN in the foot orientation)
BAD_EVENT_TIME = 4    # an event at a non-finite time (NaN in the toe positions)
EMPTY_STRIDE = 5      # a stride with no samples (np.interp: "array of sample points is empty")

_SKEL_ANKLE, _SKEL_TOE, _SKEL_FOOTQ = 0, 3, 12
_ANG_COLS = (0, 3, 4)  # hip flexion, knee flexion, ankle dorsiflexion
_DEG = 180.0 / math.pi  # np.degrees multiplies by this constant
N_STRIDE = 18
TURN_DEG = 20.0  # a stride turning more than this [deg] is flagged ``turn``
N_CYCLE = 101
_UNIT = np.arange(N_CYCLE) / 100.0  # 0, 0.01, ..., 1: the cycle's sample points

EV_HEEL_STRIKE, EV_TOE_OFF, EV_STANCE_START, EV_STANCE_END = 1, 2, 3, 4


# ------------------------------------------------------------------------------------------
# small helpers, each the compiled twin of a numpy / Python operation of the plain version
# ------------------------------------------------------------------------------------------
@kernel("(i8, i8)", strict=True, cost=0.05)
def _norm_index(i, n):  # pragma: no cover - compiled
    """A Python slice bound ``i`` normalised for a sequence of length ``n``."""
    if i < 0:
        i += n
        if i < 0:
            i = 0
    elif i > n:
        i = n
    return i


@kernel("(i8, i8, i8)", strict=True, cost=0.1)
def _py_slice(start, stop, n):  # pragma: no cover - compiled
    """``range(n)[start:stop]`` as ``(lo, hi)``, ``hi >= lo`` (Python slicing rules)."""
    lo = _norm_index(start, n)
    hi = _norm_index(stop, n)
    if hi < lo:
        hi = lo
    return lo, hi


@kernel(error_model="numpy")
def _pairwise_sum(x, lo, n):  # pragma: no cover - compiled
    """``np.add.reduce(x[lo:lo + n])``: numpy's pairwise summation (8-way unrolled blocks of
    at most 128 values), bit-identical."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += x[lo + i]
        return res
    if n <= 128:
        r0 = x[lo]
        r1 = x[lo + 1]
        r2 = x[lo + 2]
        r3 = x[lo + 3]
        r4 = x[lo + 4]
        r5 = x[lo + 5]
        r6 = x[lo + 6]
        r7 = x[lo + 7]
        m = n - n % 8
        i = 8
        while i < m:
            r0 += x[lo + i]
            r1 += x[lo + i + 1]
            r2 += x[lo + i + 2]
            r3 += x[lo + i + 3]
            r4 += x[lo + i + 4]
            r5 += x[lo + i + 5]
            r6 += x[lo + i + 6]
            r7 += x[lo + i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += x[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(x, lo, n2) + _pairwise_sum(x, lo + n2, n - n2)


@kernel(error_model="numpy")
def _row_sum(x, lo, n):  # pragma: no cover - compiled
    """Sum of ``x[lo:lo + n]`` row after row: numpy's order for ``a[:, j].sum(0)`` of a 2-D
    array reduced over its first axis."""
    if n == 0:
        return 0.0
    r = x[lo]
    for i in range(lo + 1, lo + n):
        r += x[i]
    return r


@kernel()
def _pitch(fx, fy, fz):  # pragma: no cover - compiled
    """Foot pitch [rad], ``arctan2(f_z, hypot(f_x, f_y))`` (toe up positive)."""
    return math.atan2(fz, math.hypot(fx, fy))


@kernel()
def _pitch_key(fx, fy, fz):  # pragma: no cover - compiled
    """A monotone surrogate of :func:`_pitch` for ranking: ``f_z / |(f_x, f_y)|``."""
    h = math.sqrt(fx * fx + fy * fy)
    if h == 0.0 and fz == 0.0:
        return fz
    return fz / h


@kernel(error_model="numpy")
def _time_at(bt, off, n, base, idx):  # pragma: no cover - compiled
    """Time [s] at the fractional absolute index ``idx``, linear between samples and clamped
    to the buffer (the plain version's ``_time_at``)."""
    i = idx - base
    if i != i:
        return math.nan
    if i < 0.0:
        i = 0.0
    if i > n - 1.0:
        i = n - 1.0
    if n < 2:
        return float(bt[off]) * 1e-9
    k = int(i)
    if k > n - 2:
        k = n - 2
    t0 = bt[off + k]
    return (float(t0) + (i - k) * float(bt[off + k + 1] - t0)) * 1e-9


@kernel(error_model="numpy")
def _argext_pitch(buf, lo, hi, sign):  # pragma: no cover - compiled
    """``np.argmax`` (sign 1) or ``np.argmin`` (sign -1) of the foot pitch over the buffer
    rows ``lo..hi-1`` (first extremum; a NaN wins, as in numpy); relative index."""
    best = 0.0
    bi = 0
    for k in range(hi - lo):
        j = lo + k
        v = sign * _pitch_key(buf[j, B_FOOTX], buf[j, B_FOOTX + 1], buf[j, B_FOOTX + 2])
        if v != v:
            return k
        if k == 0 or v > best:
            best = v
            bi = k
    return bi


@kernel(error_model="numpy")
def _pitch_at(buf, off, n, base, idx):  # pragma: no cover - compiled
    """Foot pitch [rad] at the fractional absolute index ``idx``, linear between the two
    samples around it (clamped to the buffer)."""
    i = idx - base
    if i != i:
        return math.nan
    if i < 0.0:
        i = 0.0
    if i > n - 1.0:
        i = n - 1.0
    k = int(i)
    if k > n - 2:
        k = max(n - 2, 0)
    j = off + k
    p0 = _pitch(buf[j, B_FOOTX], buf[j, B_FOOTX + 1], buf[j, B_FOOTX + 2])
    if n < 2:
        return p0
    p1 = _pitch(buf[j + 1, B_FOOTX], buf[j + 1, B_FOOTX + 1], buf[j + 1, B_FOOTX + 2])
    return p0 + (i - k) * (p1 - p0)


@kernel(error_model="numpy")
def _pitch_at_time(buf, bt, off, n, t_s):  # pragma: no cover - compiled
    """Foot pitch [rad] at the time ``t_s`` [s], linear between the buffer samples around it
    (clamped to the buffer)."""
    if t_s != t_s or n == 0:
        return math.nan
    k = 0
    while k < n - 2 and float(bt[off + k + 1]) * 1e-9 <= t_s:
        k += 1
    t0 = float(bt[off + k]) * 1e-9
    if n < 2:
        return _pitch(buf[off, B_FOOTX], buf[off, B_FOOTX + 1], buf[off, B_FOOTX + 2])
    t1 = float(bt[off + k + 1]) * 1e-9
    fr = (t_s - t0) / (t1 - t0) if t1 > t0 else 0.0
    if fr < 0.0:
        fr = 0.0
    if fr > 1.0:
        fr = 1.0
    j = off + k
    p0 = _pitch(buf[j, B_FOOTX], buf[j, B_FOOTX + 1], buf[j, B_FOOTX + 2])
    p1 = _pitch(buf[j + 1, B_FOOTX], buf[j + 1, B_FOOTX + 1], buf[j + 1, B_FOOTX + 2])
    return p0 + fr * (p1 - p0)


@kernel(error_model="numpy")
def _subsample(buf, p0, length, i, sign):  # pragma: no cover - compiled
    """``subsample_extremum(sign * pitch, i)`` with ``pitch`` the foot pitch of the buffer
    rows ``p0 .. p0 + length - 1``: the parabola vertex through ``i - 1, i, i + 1``."""
    if i <= 0 or i >= length - 1:
        return float(i)
    j = p0 + i
    a = sign * _pitch(buf[j - 1, B_FOOTX], buf[j - 1, B_FOOTX + 1], buf[j - 1, B_FOOTX + 2])
    b = sign * _pitch(buf[j, B_FOOTX], buf[j, B_FOOTX + 1], buf[j, B_FOOTX + 2])
    c = sign * _pitch(buf[j + 1, B_FOOTX], buf[j + 1, B_FOOTX + 1], buf[j + 1, B_FOOTX + 2])
    den = a - 2 * b + c
    if den == 0:
        return float(i)
    return float(i) + 0.5 * (a - c) / den


@kernel(error_model="numpy")
def _toe_off_time(buf, bt, lo, hi, v_th):  # pragma: no cover - compiled
    """``events.toe_off_time`` over the buffer rows ``lo..hi-1``: ``(found, t [s])``."""
    if hi - lo < 3:
        return False, 0.0
    v_prev = 0.0
    tm_prev = 0.0
    t_a = float(bt[lo]) * 1e-9
    for k in range(hi - lo - 1):
        j = lo + k
        t_b = float(bt[j + 1]) * 1e-9
        dt = t_b - t_a
        dx = buf[j + 1, B_TOE] - buf[j, B_TOE]
        dy = buf[j + 1, B_TOE + 1] - buf[j, B_TOE + 1]
        dz = buf[j + 1, B_TOE + 2] - buf[j, B_TOE + 2]
        v = math.sqrt(dx * dx + dy * dy + dz * dz) / (dt if dt > 0 else math.inf)
        tm = 0.5 * (t_b + t_a)
        if v > v_th:
            if k == 0:
                return True, tm
            frac = (v_th - v_prev) / (v - v_prev)
            tc = tm_prev + frac * (tm - tm_prev)
            slope = (v - v_prev) / (tm - tm_prev)
            if slope > 0:
                r = tc - v_th / slope
                floor = tm_prev - (tm - tm_prev)
                return True, (floor if floor > r else r)
            return True, tc
        v_prev = v
        tm_prev = tm
        t_a = t_b
    return False, 0.0


@kernel("(f8[::1], i8, i8)", strict=True, cost=0.2, error_model="numpy")
def _nanmin(h, lo, hi):  # pragma: no cover - compiled
    """``np.min(h[lo:hi])`` (NaN propagates)."""
    m = h[lo]
    for i in range(lo, hi):
        v = h[i]
        if v != v:
            return v
        if v < m:
            m = v
    return m


@kernel(error_model="numpy")
def _nanmax(h, lo, hi):  # pragma: no cover - compiled
    """``np.max(h[lo:hi])`` (NaN propagates)."""
    m = h[lo]
    for i in range(lo, hi):
        v = h[i]
        if v != v:
            return v
        if v > m:
            m = v
    return m


@kernel(error_model="numpy")
def min_toe_clearance(h, h_max):  # pragma: no cover - compiled
    """``events.min_toe_clearance(h)``: the mid-swing minimum of the toe height ``h`` (above
    its stance height), between the first and last toe-height maxima above 30 % of the
    largest (``h_max = np.max(h)``, NaN if any is NaN); the minimum of the middle half of the
    swing when there are fewer than two."""
    n = h.shape[0]
    if n < 5:
        return _nanmin(h, 0, n) if n else math.nan
    thr = 0.3 * h_max
    first = -1
    last = -1
    for i in range(1, n - 1):
        if h[i] >= h[i - 1] and h[i] > h[i + 1] and h[i] > thr:
            if first < 0:
                first = i
            last = i
    if first >= 0 and last > first:
        return _nanmin(h, first, last + 1)
    q = n // 4
    return _nanmin(h, q, n - q)


@kernel(error_model="numpy")
def _interp3(grid, x, buf, ylo, n, out):  # pragma: no cover - compiled
    """``np.interp(grid, x[:n], degrees(angle))`` for the three sagittal angles of the
    buffer rows ``ylo..ylo+n-1``, into ``out[0:101]``, ``out[101:202]``, ``out[202:303]``:
    numpy's search with guess (run once per grid point: it depends on ``x`` and the grid
    only, so it is the same for the three angles), slope formula and NaN fall-backs;
    bit-identical."""
    ng = grid.shape[0]
    if n == 1:
        for jj in range(3):
            for g in range(ng):
                out[jj * ng + g] = buf[ylo, B_ANG + jj] * _DEG
        return
    j = 0
    for g in range(ng):
        xv = grid[g]
        if xv != xv:
            for jj in range(3):
                out[jj * ng + g] = xv
            continue
        j = _search_with_guess(xv, x, n, j)
        for jj in range(3):
            c = B_ANG + jj
            if j == -1:
                r = buf[ylo, c] * _DEG
            elif j >= n - 1:  # past the end (j == n) or on the last sample
                r = buf[ylo + n - 1, c] * _DEG
            elif x[j] == xv:
                r = buf[ylo + j, c] * _DEG
            else:
                y0 = buf[ylo + j, c] * _DEG
                y1 = buf[ylo + j + 1, c] * _DEG
                slope = (y1 - y0) / (x[j + 1] - x[j])
                r = slope * (xv - x[j]) + y0
                if r != r:
                    r = slope * (xv - x[j + 1]) + y1
                    if r != r and y0 == y1:
                        r = y0
            out[jj * ng + g] = r


@kernel("(f8, f8[::1], i8, i8)", strict=True, cost=0.8, error_model="numpy")
def _search_with_guess(key, arr, n, guess):  # pragma: no cover - compiled
    """numpy's ``binary_search_with_guess`` on ``arr[:n]``."""
    if key > arr[n - 1]:
        return n
    if key < arr[0]:
        return -1
    if n <= 4:
        i = 1
        while i < n and key >= arr[i]:
            i += 1
        return i - 1
    if guess > n - 3:
        guess = n - 3
    if guess < 1:
        guess = 1
    imin = 0
    imax = n
    if key < arr[guess]:
        if key < arr[guess - 1]:
            imax = guess - 1
            if guess > 8 and key >= arr[guess - 8]:
                imin = guess - 8
        else:
            return guess - 1
    else:
        if key < arr[guess + 1]:
            return guess
        if key < arr[guess + 2]:
            return guess + 1
        imin = guess + 2
        if guess < n - 8 - 1 and key < arr[guess + 8]:
            imax = guess + 8
    while imin < imax:
        imid = imin + ((imax - imin) >> 1)
        if key >= arr[imid]:
            imin = imid + 1
        else:
            imax = imid
    return imin - 1


# ------------------------------------------------------------------------------------------
# the per-block state machine
# ------------------------------------------------------------------------------------------
@kernel(error_model="numpy")
def _sort_events(ev_t, ev_c, n):  # pragma: no cover - compiled
    """Sort the first ``n`` events by (time, code), as ``sorted`` sorts the plain version's
    ``(t, code)`` tuples (insertion sort: the events of a block are nearly in order)."""
    for i in range(1, n):
        t = ev_t[i]
        c = ev_c[i]
        j = i - 1
        while j >= 0 and (ev_t[j] > t or (ev_t[j] == t and ev_c[j] > c)):
            ev_t[j + 1] = ev_t[j]
            ev_c[j + 1] = ev_c[j]
            j -= 1
        ev_t[j + 1] = t
        ev_c[j + 1] = c


@kernel("(f8[:, ::1], i8[::1], i8[::1], f8[::1], f8[::1], i8[::1], i8[::1], i8[::1], "
        "f8[:, ::1], f8[:, ::1], i1[::1], b1)",
        cost=6.5, error_model="numpy")
def gait_block(buf, bt, ist, fst, prm, t_sk, t_an, t_st, skel, ang, flags,
               close):  # pragma: no cover - compiled
    """Process one block of ``m`` samples: check that the three inputs share one time grid
    (``t_sk``, ``t_an``, ``t_st``, int64 ns), append the skeleton ``skel`` (m, 24) and joint
    angles ``ang`` (m, 7) to the buffer, find the stance edges in ``flags`` (m,) int8, and
    run every stance that ends in the block (``close``: also end the stance in progress, at
    the end of the stream).  ``prm`` = (min_stride_s, max_stride_s, toe_off_speed).

    Returns ``(status, t_bad, ev_t_ns, ev_values, stride_t_ns, strides, cycles)``: the
    events (sorted, ``ev_values`` = (code, -1)), one stride row (k, 18) and gait-cycle row
    (k, 303) per accepted stride.  ``status`` is :data:`OK` or an error code (``t_bad`` [s]
    is where):  :data:`NEED_ROOM` and :data:`GRID_MISMATCH` are returned before anything
    changed (make room, or reject the block); the others abort the run.
    """
    m = t_sk.shape[0]
    off = ist[I_OFF]
    n0 = ist[I_N]
    none_i = np.empty(0, np.int64)
    none_v = np.empty((0, 2), np.float64)
    none_s = np.empty((0, N_STRIDE), np.float64)
    none_c = np.empty((0, 3 * N_CYCLE), np.float64)
    if off + n0 + m > buf.shape[0]:
        return NEED_ROOM, 0.0, none_i, none_v, none_i, none_s, none_c
    min_s = prm[0]
    max_s = prm[1]
    v_th = prm[2]
    first_new = ist[I_BASE] + n0
    # -- append: positions, foot X axis, sagittal angles (the rows past ist[I_N] are not
    #    live until ist[I_N] is updated, so a time-grid mismatch leaves the state as it was) --
    for i in range(m):
        ti = t_sk[i]
        if ti != t_st[i] or ti != t_an[i]:
            return GRID_MISMATCH, 0.0, none_i, none_v, none_i, none_s, none_c
        c = off + n0 + i
        bt[c] = ti
        for k in range(3):
            buf[c, B_ANKLE + k] = skel[i, _SKEL_ANKLE + k]
            buf[c, B_TOE + k] = skel[i, _SKEL_TOE + k]
        fx, fy, fz = rotate_nb(skel[i, _SKEL_FOOTQ], skel[i, _SKEL_FOOTQ + 1],
                               skel[i, _SKEL_FOOTQ + 2], skel[i, _SKEL_FOOTQ + 3], 1.0, 0.0, 0.0)
        buf[c, B_FOOTX] = fx
        buf[c, B_FOOTX + 1] = fy
        buf[c, B_FOOTX + 2] = fz
        buf[c, B_ANG] = ang[i, _ANG_COLS[0]]
        buf[c, B_ANG + 1] = ang[i, _ANG_COLS[1]]
        buf[c, B_ANG + 2] = ang[i, _ANG_COLS[2]]
    ist[I_N] = n0 + m

    # -- edges: (absolute index, rising) in index order --
    n_change = 0
    for i in range(1, m):
        n_change += flags[i] != flags[i - 1]
    cap = n_change + 3
    edge_idx = np.empty(cap, np.int64)
    edge_up = np.empty(cap, np.bool_)
    ne = 0
    if m > 0:
        first = ist[I_HAS_PREV] == 0
        f0 = np.int64(flags[0])
        if first:
            # the plain version prepends a stance start when the stream starts in a stance
            if f0 == 1:
                edge_idx[ne] = first_new
                edge_up[ne] = True
                ne += 1
        else:
            d = f0 - ist[I_PREV_FLAG]
            if d == 1 or d == -1:
                edge_idx[ne] = first_new
                edge_up[ne] = d == 1
                ne += 1
        if n_change:
            for i in range(1, m):
                if flags[i] != flags[i - 1]:
                    d = np.int64(flags[i]) - np.int64(flags[i - 1])
                    if first:
                        # in the first block the plain version's differences are int8: wrap
                        d = ((d + 128) & 255) - 128
                    if d == 1 or d == -1:
                        edge_idx[ne] = first_new + i
                        edge_up[ne] = d == 1
                        ne += 1
        ist[I_HAS_PREV] = 1
        ist[I_PREV_FLAG] = flags[m - 1]
    if close and ist[I_OPEN] >= 0 and ist[I_N] > 0:
        edge_idx[ne] = ist[I_BASE] + ist[I_N]
        edge_up[ne] = False
        ne += 1

    n_fall = 0
    for k in range(ne):
        if not edge_up[k]:
            n_fall += 1
    if n_fall == 0:
        for k in range(ne):
            ist[I_OPEN] = edge_idx[k]  # only rising edges: the last one opens a stance
        return OK, 0.0, none_i, none_v, none_i, none_s, none_c
    ev_t = np.empty(4 * n_fall, np.float64)
    ev_c = np.empty(4 * n_fall, np.int64)
    strides = np.empty((n_fall, N_STRIDE), np.float64)
    cycles = np.empty((n_fall, 3 * N_CYCLE), np.float64)
    nev = 0
    nst = 0
    grid = np.empty(N_CYCLE, np.float64)
    tsec = np.empty(0, np.float64)
    scratch = np.empty(0, np.float64)
    status = OK
    t_bad = 0.0

    for k in range(ne):
        idx = edge_idx[k]
        if edge_up[k]:
            ist[I_OPEN] = idx
            continue
        if ist[I_OPEN] < 0:
            continue  # the recording started in a stance we did not see begin
        s = ist[I_OPEN]
        e = idx
        ist[I_OPEN] = -1
        base = ist[I_BASE]
        off = ist[I_OFF]
        n = ist[I_N]
        # -- the stance: mean ankle position and toe height, circular mean heading --
        lo, hi = _py_slice(s - base, e - base, n)
        cnt = hi - lo
        ax = _row_sum(buf[:, B_ANKLE], off + lo, cnt) / cnt
        ay = _row_sum(buf[:, B_ANKLE + 1], off + lo, cnt) / cnt
        az = _row_sum(buf[:, B_ANKLE + 2], off + lo, cnt) / cnt
        toe_z = _pairwise_sum(buf[:, B_TOE + 2], off + lo, cnt) / cnt
        ss = 0.0
        sc = 0.0
        for j in range(off + lo, off + hi):
            fx = buf[j, B_FOOTX]
            fy = buf[j, B_FOOTX + 1]
            r = math.sqrt(fx * fx + fy * fy)
            if r > 0.0:
                inv = 1.0 / r
                ss += fy * inv
                sc += fx * inv
            else:  # zero or NaN: the definition itself
                hd = math.atan2(fy, fx)
                ss += math.sin(hd)
                sc += math.cos(hd)
        heading = math.atan2(ss, sc)
        has_hs = False
        hs = 0.0
        if ist[I_HAS_LAST] != 0:
            pe = ist[I_LAST_END]
            gap = s - pe
            # heel strike: pitch maximum in the second half of the swing [pe, s]
            plo, phi = _py_slice(pe - base, s + 1 - base, n)
            plen = phi - plo
            slo, shi = _py_slice(gap // 2, gap + 1, plen)
            if shi > slo:
                i_hs = slo + _argext_pitch(buf, off + plo + slo, off + plo + shi, 1.0)
            else:
                i_hs = gap
            hs = pe + _subsample(buf, off + plo, plen, i_hs, 1.0)
            if not (hs - hs == 0.0):
                status = BAD_HEEL_STRIKE
                t_bad = _time_at(bt, off, n, base, float(s))
                break
            has_hs = True
            t_hs = _time_at(bt, off, n, base, hs)
            # toe off: the toe starts moving after heel off
            hlo, hhi = _py_slice(pe - 1 - base, pe + max(gap // 2, 2) - base, n)
            found, t_to = _toe_off_time(buf, bt, off + hlo, off + hhi, v_th)
            if not found:
                flo, fhi = _py_slice(0, max(gap // 2, 1), plen)
                if fhi > flo:
                    i_to = flo + _argext_pitch(buf, off + plo + flo, off + plo + fhi, -1.0)
                else:
                    i_to = 0
                t_to = _time_at(bt, off, n, base,
                                pe + _subsample(buf, off + plo, plen, i_to, -1.0))
            # toe off cannot precede heel off (the extrapolation may reach back past it)
            t_ho = _time_at(bt, off, n, base, float(pe - 1))
            if t_ho > t_to:
                t_to = t_ho
            if not (t_to - t_to == 0.0):  # NaN toe positions (the plain version fails later)
                status = BAD_EVENT_TIME
                t_bad = t_ho
                break
            ev_t[nev] = t_to
            ev_c[nev] = EV_TOE_OFF
            ev_t[nev + 1] = t_hs
            ev_c[nev + 1] = EV_HEEL_STRIKE
            nev += 2
            if ist[I_LAST_HAS_HS] != 0:
                # -- the stride from the last stance's heel strike to this one --
                hs0 = fst[F_HS]
                t0 = _time_at(bt, off, n, base, hs0)
                t1 = t_hs
                dur = t1 - t0
                if min_s <= dur <= max_s:
                    # rows floor(hs0) .. ceil(hs) (inclusive), clipped to the buffer
                    # (bounds far outside the buffer are clipped before the int conversion)
                    if hs0 < base:
                        a = base
                    elif hs0 > base + n:
                        a = base + n
                    else:
                        a = int(math.floor(hs0))
                    if hs >= base + n:
                        b = base + n
                    elif hs < base - 2 * n - 4:
                        b = base - 2 * n - 4
                    else:
                        b = min(int(math.ceil(hs)) + 1, base + n)
                    rlo, rhi = _py_slice(a - base, b - base, n)
                    nr = rhi - rlo
                    if nr == 0:
                        status = EMPTY_STRIDE
                        t_bad = t0
                        break
                    length = math.hypot(ax - fst[F_ANKLE], ay - fst[F_ANKLE + 1])
                    # swing heights above the floor interpolated between the two stances
                    wlo, whi = _py_slice(pe - base, s - base, n)
                    mw = whi - wlo
                    max_clear = math.nan
                    mtc = math.nan
                    if mw > 0:
                        a_z0 = fst[F_ANKLE + 2]
                        t_z0 = fst[F_TOE_Z]
                        if scratch.shape[0] < mw:
                            scratch = np.empty(2 * mw, np.float64)
                        h = scratch[:mw]
                        nan_clear = False
                        nan_h = False
                        h_max = 0.0
                        for q in range(mw):
                            fr = q / (mw - 1.0) if mw > 1 else 0.0
                            c = off + wlo + q
                            ca = buf[c, B_ANKLE + 2] - (a_z0 + fr * (az - a_z0))
                            hq = buf[c, B_TOE + 2] - (t_z0 + fr * (toe_z - t_z0))
                            h[q] = hq
                            nan_clear |= ca != ca
                            nan_h |= hq != hq
                            if q == 0 or ca > max_clear:
                                max_clear = ca
                            if q == 0 or hq > h_max:
                                h_max = hq
                        if nan_clear:
                            max_clear = math.nan
                        mtc = min_toe_clearance(h, math.nan if nan_h else h_max)
                    stance_pct = 100.0 * (t_to - t0) / dur
                    dh = heading - fst[F_HEADING]
                    row = strides[nst]
                    row[0] = t0
                    row[1] = t1
                    row[2] = dur
                    row[3] = length
                    row[4] = length / dur
                    row[5] = 120.0 / dur
                    row[6] = stance_pct
                    row[7] = 100.0 - stance_pct
                    row[8] = max_clear
                    row[9] = mtc
                    row[10] = math.atan2(math.sin(dh), math.cos(dh)) * _DEG
                    # times of the stride's rows, and the ranges of the three sagittal angles
                    # (np.ptp of the degrees: the degrees of the extremes, NaN if any is NaN)
                    if tsec.shape[0] < nr:
                        tsec = np.empty(2 * nr, np.float64)
                    r0 = off + rlo
                    h0 = buf[r0, B_ANG]
                    k0 = buf[r0, B_ANG + 1]
                    d0 = buf[r0, B_ANG + 2]
                    h_lo, h_hi, k_lo, k_hi, d_lo, d_hi = h0, h0, k0, k0, d0, d0
                    nan_ang = False
                    for q in range(nr):
                        c = r0 + q
                        tsec[q] = float(bt[c]) * 1e-9
                        vh = buf[c, B_ANG]
                        vk = buf[c, B_ANG + 1]
                        vd = buf[c, B_ANG + 2]
                        nan_ang |= (vh != vh) | (vk != vk) | (vd != vd)
                        h_lo = min(h_lo, vh)
                        h_hi = max(h_hi, vh)
                        k_lo = min(k_lo, vk)
                        k_hi = max(k_hi, vk)
                        d_lo = min(d_lo, vd)
                        d_hi = max(d_hi, vd)
                    row[11] = h_hi * _DEG - h_lo * _DEG
                    row[12] = k_hi * _DEG - k_lo * _DEG
                    row[13] = d_hi * _DEG - d_lo * _DEG
                    row[14] = az - fst[F_ANKLE + 2]
                    row[15] = _pitch_at(buf, off, n, base, hs) * _DEG
                    row[16] = -_pitch_at_time(buf, bt, off, n, t_to) * _DEG
                    row[17] = 1.0 if abs(row[10]) > TURN_DEG else 0.0
                    if nan_ang:
                        for jj in range(3):
                            for q in range(nr):
                                v = buf[r0 + q, B_ANG + jj]
                                if v != v:
                                    row[11 + jj] = math.nan
                                    break
                    # the 101-point cycle of each sagittal angle
                    for g in range(N_CYCLE):
                        grid[g] = t0 + (t1 - t0) * _UNIT[g]
                    _interp3(grid, tsec, buf, r0, nr, cycles[nst])
                    nst += 1
        ev_t[nev] = _time_at(bt, off, n, base, float(s))
        ev_c[nev] = EV_STANCE_START
        ev_t[nev + 1] = _time_at(bt, off, n, base, float(e - 1))
        ev_c[nev + 1] = EV_STANCE_END
        nev += 2
        # this stance becomes the last one
        ist[I_HAS_LAST] = 1
        ist[I_LAST_END] = e
        ist[I_LAST_HAS_HS] = 1 if has_hs else 0
        fst[F_ANKLE] = ax
        fst[F_ANKLE + 1] = ay
        fst[F_ANKLE + 2] = az
        fst[F_TOE_Z] = toe_z
        fst[F_HEADING] = heading
        fst[F_HS] = hs
        # keep only what the next stride needs: from this stance's heel strike on
        keep = s
        if has_hs and hs < s + 1:
            keep = int(math.floor(hs)) - 1 if hs >= base else base
        drop = keep - base
        if drop > 0:
            if drop > n:
                drop = n
            ist[I_OFF] = off + drop
            ist[I_N] = n - drop
            ist[I_BASE] = base + drop

    # -- outputs: events sorted and in ns, strides --
    _sort_events(ev_t, ev_c, nev)
    ev_ns = np.empty(nev, np.int64)
    ev_v = np.empty((nev, 2), np.float64)
    for i in range(nev):
        t = ev_t[i] * 1e9
        if not (t - t == 0.0):  # NaN (or infinite): the plain version fails in round()
            if status == OK:
                status = BAD_EVENT_TIME
            ev_ns[i] = 0
        else:
            ev_ns[i] = np.int64(np.rint(t))
        ev_v[i, 0] = ev_c[i]
        ev_v[i, 1] = -1.0
    st_ns = np.empty(nst, np.int64)
    for i in range(nst):
        st_ns[i] = np.int64(np.rint(strides[i, 0] * 1e9))
    return status, t_bad, ev_ns, ev_v, st_ns, strides[:nst], cycles[:nst]
