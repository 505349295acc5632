"""Compiled per-block kernels of ``gaitflow.align`` and ``gaitflow.stickleg``.

* :func:`calibrate_block`, :func:`rotate_path_block` (align): ``h * q * conj(m)`` in the
  hemisphere ``w >= 0`` (:func:`gaitflow_leg.align.apply_calibration`) and the foot path turned
  by ``h``.  The same expressions in the same order as the numpy formulas
  (:func:`gaitflow.kin.quat.mul_nb`, :func:`gaitflow.kin.quat.rotate_nb`): bit for bit their results.
* :func:`stickleg_block` (stickleg): Eq. 1, the heading of the last stance and the joint
  angles of a whole block in one call.  The joint positions are those of
  :func:`gaitflow_leg.stickleg.stick_leg` bit for bit; the joint angles agree with
  :func:`gaitflow.kin.anatomy.joint_angles` (on the pelvis of
  :func:`gaitflow_leg.stickleg.stance_heading` and :func:`gaitflow.kin.anatomy.heading_frame`) to
  a few units in the last place (< 1e-14 rad on gait data, ``tests/test_leg_kernels.py``):
  the inverse trigonometric functions are computed here (:func:`atan2_nb`, :func:`asin_nb`)
  so that the loops vectorise, the rotation matrices are not normalised
  (:func:`euler_yxz_nb`), the pelvis frame comes from the foot's direction without
  angles (:func:`heading_half_nb`), and the angle loops use fused multiply-adds.

Arrays are float64 and C-contiguous; quaternions ``[w, x, y, z]``, lengths in m, angles in
rad.  Everything compiles on first use and is cached on disk (``cache=True``).
"""
from __future__ import annotations

__all__ = ["calibrate_block", "rotate_path_block", "same_times", "stickleg_block", "atan2_nb",
           "asin_nb", "euler_yxz_nb", "euler_y_nb", "heading_half_nb", "TILE", "N_WORK"]

import math


from gaitflow.kin.jit import kernel
from gaitflow.kin.quat import mul_nb, rotate_nb


@kernel("(f8[:, ::1], f8[::1], f8[::1], f8[:, ::1])", cost=0.45, error_model="numpy")
def calibrate_block(q, h, m, out):  # pragma: no cover - compiled
    """``out[i] = h * q[i] * conj(m)``, negated where its ``w < 0``: q and out (n, 4), h and m
    (4,).  The conjugate is formed as :func:`gaitflow.kin.quat.conj` forms it
    (``m * [1, -1, -1, -1]``)."""
    qv = q.reshape(-1)  # flat rows: the constant stride lets the compiler vectorise the loop
    ov = out.reshape(-1)
    hw, hx, hy, hz = h[0], h[1], h[2], h[3]
    mw, mx, my, mz = m[0] * 1.0, m[1] * -1.0, m[2] * -1.0, m[3] * -1.0
    for i in range(q.shape[0]):
        k = 4 * i
        aw, ax, ay, az = mul_nb(hw, hx, hy, hz, qv[k], qv[k + 1], qv[k + 2], qv[k + 3])
        w, x, y, z = mul_nb(aw, ax, ay, az, mw, mx, my, mz)
        if w < 0:
            w, x, y, z = -w, -x, -y, -z
        ov[k] = w
        ov[k + 1] = x
        ov[k + 2] = y
        ov[k + 3] = z


@kernel("(f8[:, ::1], f8[::1], f8[:, ::1])", cost=0.3, error_model="numpy")
def rotate_path_block(v, h, out):  # pragma: no cover - compiled
    """``out[i] = [h p_i h*, h v_i h*]`` for the position and velocity halves of v (n, 6)."""
    vv = v.reshape(-1)
    ov = out.reshape(-1)
    hw, hx, hy, hz = h[0], h[1], h[2], h[3]
    for i in range(v.shape[0]):
        k = 6 * i
        x, y, z = rotate_nb(hw, hx, hy, hz, vv[k], vv[k + 1], vv[k + 2])
        ov[k] = x
        ov[k + 1] = y
        ov[k + 2] = z
        x, y, z = rotate_nb(hw, hx, hy, hz, vv[k + 3], vv[k + 4], vv[k + 5])
        ov[k + 3] = x
        ov[k + 4] = y
        ov[k + 5] = z


@kernel("(i8[::1], i8[::1], i8[::1], i8[::1])", cost=0.25)
def same_times(a, b, c, d):  # pragma: no cover - compiled
    """Whether the int64 time arrays a, b, c, d (equal lengths) are equal element by element."""
    for i in range(a.shape[0]):
        t = a[i]
        if b[i] != t or c[i] != t or d[i] != t:
            return False
    return True


# --------------------------------------------------------------------------------------------
# inverse tangent and sine for vectorised loops
# --------------------------------------------------------------------------------------------
# Cephes atan: atan(t) = t + t^3 P(t^2) / Q(t^2) for |t| <= 0.66 (relative error 2.6e-18)
_P0, _P1, _P2, _P3, _P4 = (-8.750608600031904122785e-1, -1.615753718733365076637e1,
                           -7.500855792314704667340e1, -1.228866684490136173410e2,
                           -6.485021904942025371773e1)
_Q0, _Q1, _Q2, _Q3, _Q4 = (2.485846490142306297962e1, 1.650270098316988542046e2,
                           4.328810604912902668951e2, 4.853903996359136964868e2,
                           1.945506571482613964425e2)
_PIO4 = 7.85398163397448309616e-1      # pi/4 rounded to double
_PIO4_LO = 3.061616997868382943065e-17  # pi/4 - _PIO4
_INV066 = 1.0 / 0.66


@kernel(inline="always", error_model="numpy")
def atan2_nb(y, x):  # pragma: no cover - compiled
    """``arctan2(y, x)`` [rad] without a library call, so that loops calling it vectorise;
    within 2 units in the last place of numpy's (``tests/test_leg_kernels.py``; with or
    without fused multiply-adds), the same signed zeros and multiples of pi/2 on the axes, NaN
    for NaN.  For finite arguments (an infinite one gives NaN, unlike numpy).  Call it from
    functions compiled with ``error_model="numpy"`` (0/0 is part of the computation).

    ``|y|`` and ``|x|`` are ordered, ``t = min/max`` (or ``(min - max)/(min + max)`` above
    0.66, which adds pi/4) goes through the Cephes rational, and the octant is restored as
    ``k pi/4 +- atan(t)`` with pi/4 in two parts."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    mn = ax if swap else ay
    mx = ay if swap else ax
    big = mn * _INV066 > mx
    num = mn - mx if big else mn
    den = mn + mx if big else mx
    q = num / den
    t = q if den != 0.0 else num  # atan2(+-0, +-0): t = 0, the signs decide below
    z = t * t
    p = (((_P0 * z + _P1) * z + _P2) * z + _P3) * z + _P4
    r = ((((z + _Q0) * z + _Q1) * z + _Q2) * z + _Q3) * z + _Q4
    at = t * (z * p / r) + t
    k = 1.0 if big else 0.0
    sg = 1.0
    if swap:  # pi/2 - angle
        k = 2.0 - k
        sg = -1.0
    if math.copysign(1.0, x) < 0.0:  # pi - angle
        k = 4.0 - k
        sg = -sg
    return math.copysign(k * _PIO4 + (sg * at + k * _PIO4_LO), y)


@kernel(inline="always", error_model="numpy")
def asin_nb(s):  # pragma: no cover - compiled
    """``arcsin(s)`` [rad] for ``s`` in [-1, 1] as ``atan2(s, sqrt((1 - s)(1 + s)))``
    (:func:`atan2_nb`; the product keeps the cosine accurate near +-1)."""
    return atan2_nb(s, math.sqrt((1.0 - s) * (1.0 + s)))


@kernel(inline="always", error_model="numpy")
def euler_yxz_nb(w, x, y, z):  # pragma: no cover - compiled
    """Intrinsic Y-X-Z angles ``(a, b, c)`` [rad] of the rotation of ``q = (w, x, y, z)``, any
    non-zero norm: :func:`gaitflow.kin.anatomy.euler_yxz` with the rotation matrix of ``q / |q|``
    written as ``m_jk = M_jk / |q|^2``.  Every angle is an ``arctan2`` of two elements of
    ``M`` (``b = arcsin(-m12) = atan2(-M12, sqrt(|q|^4 - M12^2))``, with ``-M12`` clipped to
    ``+-|q|^2`` as ``-m12`` is to +-1), which does not care about the common factor, so
    nothing is divided by the norm.  NaN for a zero or non-finite ``q`` (as the normalisation
    gives)."""
    ya, xa, yb, xb, yc, xc, ok = _yxz_args(w, x, y, z)
    a = atan2_nb(ya, xa)
    b = atan2_nb(yb, xb)
    c = atan2_nb(yc, xc)
    if not ok:
        a = b = c = math.nan
    return a, b, c


@kernel(inline="always", error_model="numpy")
def euler_y_nb(w, x, y, z):  # pragma: no cover - compiled
    """The Y angle ``a`` [rad] of :func:`euler_yxz_nb` alone (the knee)."""
    ww = w * w
    xx = x * x
    yy = y * y
    zz = z * z
    n2 = (ww + zz) + (xx + yy)
    a = atan2_nb(2.0 * (x * z + w * y), (ww + zz) - (xx + yy))
    return a if n2 > 0.0 and n2 < math.inf else math.nan


@kernel(inline="always", error_model="numpy")
def heading_half_nb(fx, fy):  # pragma: no cover - compiled
    """``(cos(h/2), sin(h/2))`` of the heading ``h = arctan2(fy, fx)`` of the horizontal
    direction ``(fx, fy)``, without trigonometric functions: the half-angle direction is
    ``(r + fx, fy)`` (``r = |(fx, fy)|``), or ``(|fy|, +-(r - fx))`` for ``fx < 0`` where the
    first form cancels.  The signed zeros of ``arctan2`` (``h = +-pi`` on the negative x axis,
    ``+-0`` at the origin) are kept; cos(pi/2) is 0 here, 6e-17 in double trigonometry."""
    r = math.sqrt(fx * fx + fy * fy)
    if fx >= 0.0:
        u = r + fx
        v = fy
    else:
        u = abs(fy)
        v = math.copysign(r - fx, fy)
    d = math.sqrt(u * u + v * v)
    inv = 1.0 / d
    c = u * inv
    s = v * inv
    if d == 0.0:  # fx = fy = 0: arctan2 gives +-0, or +-pi for fx = -0
        if math.copysign(1.0, fx) > 0.0:
            c = 1.0
            s = fy
        else:
            c = 0.0
            s = math.copysign(1.0, fy)
    return c, s


# --------------------------------------------------------------------------------------------
# gaitflow.stickleg: one call per block
# --------------------------------------------------------------------------------------------
@kernel(error_model="numpy")
def _rotate(qw, qx, qy, qz, vx, vy, vz):  # pragma: no cover - compiled
    """:func:`gaitflow.kin.quat.rotate_nb` (``q v q*``, the same operations) compiled once:
    LLVM inlines it into the loops of :func:`stickleg_block` (they still vectorise), where
    numba's ``inline="always"`` would copy and type its IR at each of the five calls."""
    return rotate_nb(qw, qx, qy, qz, vx, vy, vz)


TILE = 256
"""Rows per tile of :func:`stickleg_block`: its scratch stays in the first-level cache."""
_ST = TILE + 8  # scratch row stride (not a multiple of the cache's set stride)
_J, _PC, _PS, _SPEED, _PW, _PZ, _A = 0, 12, 13, 14, 15, 16, 17
_XR = 24  # rows _XR .. _XR + 6: the atan2 denominators of the angles in rows _A .. _A + 6
_OK = 31  # rows _OK .. _OK + 2: 1 where the hip, knee, ankle rotation has a finite norm > 0
N_WORK = 34 * _ST
"""Length of the scratch array of :func:`stickleg_block`."""


@kernel(inline="always", error_model="numpy")
def _yxz_args(w, x, y, z):  # pragma: no cover - compiled
    """The arctan2 arguments of :func:`euler_yxz_nb`'s three angles ``(ya, xa, yb, xb, yc,
    xc)`` and whether ``q`` has a finite non-zero norm (the same operations)."""
    ww = w * w
    xx = x * x
    yy = y * y
    zz = z * z
    n2 = (ww + zz) + (xx + yy)
    u = -(2.0 * (y * z - w * x))
    if u > n2:
        u = n2
    elif u < -n2:
        u = -n2
    return (2.0 * (x * z + w * y), (ww + zz) - (xx + yy), u, math.sqrt((n2 - u) * (n2 + u)),
            2.0 * (x * y + w * z), (ww + yy) - (xx + zz), n2 > 0.0 and n2 < math.inf)


@kernel(inline="always", error_model="numpy")
def _y_args(w, x, y, z):  # pragma: no cover - compiled
    """The arctan2 arguments of :func:`euler_y_nb` and whether ``q`` has a finite non-zero
    norm (the same operations)."""
    ww = w * w
    xx = x * x
    yy = y * y
    zz = z * z
    n2 = (ww + zz) + (xx + yy)
    return 2.0 * (x * z + w * y), (ww + zz) - (xx + yy), n2 > 0.0 and n2 < math.inf


# The joint angles go in three short loops per tile: the arctan2 arguments of the knee and the
# ankle (:func:`_knee_ankle_tile`), of the hip (:func:`_hip_tile`), then every arctan2 of the
# tile in one loop (:func:`_angles_tile`): one inlined copy of atan2_nb instead of seven
# (compile time), and all three vectorise.  The angle loops may contract a * b + c into fused
# multiply-adds (one rounding instead of two, ~6 % faster): their results are not
# bit-identical to numpy's anyway.  Eq. 1 is not contracted (bit-identical to stick_leg).
@kernel(error_model="numpy", fastmath={"contract"})
def _knee_ankle_tile(th, sh, f, m, work):  # pragma: no cover - compiled
    """The arctan2 arguments of the knee flexion and the three ankle angles of the tile's
    ``m`` rows (flat thigh, shank, foot quaternions ``th, sh, f``): numerators in rows
    ``_A + 3 .. _A + 6`` of ``work``, denominators in ``_XR + 3 ..``, validity in
    ``_OK + 1`` (knee) and ``_OK + 2`` (ankle)."""
    for i in range(m):
        k = 4 * i
        tw, tx, ty, tz = th[k], th[k + 1], th[k + 2], th[k + 3]
        sw, sx, sy, sz = sh[k], sh[k + 1], sh[k + 2], sh[k + 3]
        w, x, y, z = mul_nb(tw, -tx, -ty, -tz, sw, sx, sy, sz)
        ya, xa, ok = _y_args(w, x, y, z)
        work[(_A + 3) * _ST + i] = ya
        work[(_XR + 3) * _ST + i] = xa
        work[(_OK + 1) * _ST + i] = 1.0 if ok else 0.0
        w, x, y, z = mul_nb(sw, -sx, -sy, -sz, f[k], f[k + 1], f[k + 2], f[k + 3])
        ya, xa, yb, xb, yc, xc, ok = _yxz_args(w, x, y, z)
        work[(_A + 4) * _ST + i] = ya
        work[(_XR + 4) * _ST + i] = xa
        work[(_A + 5) * _ST + i] = yb
        work[(_XR + 5) * _ST + i] = xb
        work[(_A + 6) * _ST + i] = yc
        work[(_XR + 6) * _ST + i] = xc
        work[(_OK + 2) * _ST + i] = 1.0 if ok else 0.0


@kernel(error_model="numpy", fastmath={"contract"})
def _hip_tile(th, m, work):  # pragma: no cover - compiled
    """The arctan2 arguments of the three hip angles of the tile's ``m`` rows (pelvis frame in
    rows ``_PW``, ``_PZ`` of ``work``, flat thigh quaternions ``th``) into rows
    ``_A .. _A + 2`` and ``_XR .. _XR + 2``, validity in ``_OK``."""
    for i in range(m):
        k = 4 * i
        pw = work[_PW * _ST + i]
        pz = work[_PZ * _ST + i]
        tw, tx, ty, tz = th[k], th[k + 1], th[k + 2], th[k + 3]
        # conj(p) * t for the upright p = (pw, 0, 0, pz): mul_nb without its products with
        # the zero components (they add +-0 to the sums)
        w = pw * tw + pz * tz
        x = pw * tx + pz * ty
        y = pw * ty - pz * tx
        z = pw * tz - pz * tw
        ya, xa, yb, xb, yc, xc, ok = _yxz_args(w, x, y, z)
        work[_A * _ST + i] = ya
        work[_XR * _ST + i] = xa
        work[(_A + 1) * _ST + i] = yb
        work[(_XR + 1) * _ST + i] = xb
        work[(_A + 2) * _ST + i] = yc
        work[(_XR + 2) * _ST + i] = xc
        work[_OK * _ST + i] = 1.0 if ok else 0.0


@kernel(error_model="numpy", fastmath={"contract"})
def _angles_tile(m, sgn, msgn, work):  # pragma: no cover - compiled
    """The seven joint angles of the tile's ``m`` rows, in place of their arctan2 numerators
    (rows ``_A .. _A + 6``): hip ``-a, sgn b, msgn c``, knee ``a``, ankle ``-a, msgn b,
    msgn c`` of :func:`euler_yxz_nb` / :func:`euler_y_nb`, NaN for a rotation without a
    finite non-zero norm."""
    scale = (-1.0, sgn, msgn, 1.0, -1.0, msgn, msgn)
    for j in range(7):
        s = scale[j]
        yo = (_A + j) * _ST
        xo = (_XR + j) * _ST
        oo = (_OK + (0 if j < 3 else (1 if j == 3 else 2))) * _ST
        for i in range(m):
            a = s * atan2_nb(work[yo + i], work[xo + i])
            work[yo + i] = a if work[oo + i] != 0.0 else math.nan


@kernel("(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], "
        "f8, b1, f8, f8[::1], f8[:, ::1], f8[:, ::1], f8[::1])",
        cost=2.6, error_model="numpy")
def stickleg_block(qf, qs, qt, pos, lengths, offset, origin, stance_speed, fixed, side_sign,
                   state, skel, ang, work):  # pragma: no cover - compiled
    """What ``gaitflow.stickleg`` computes for a block of n samples.

    Inputs: the foot, shank and thigh segment orientations ``qf, qs, qt`` (n, 4), the foot
    sensor path ``pos`` (n, 6: position [m], velocity [m/s]); ``lengths`` (3,) foot, shank
    and thigh [m]; ``offset`` (3,) the foot sensor relative to the ankle [m, foot frame];
    ``origin`` (3,) [m] subtracted from every position; ``stance_speed`` [m/s]; ``fixed``
    (pelvis facing +X) or the heading of the last stance; ``side_sign`` +1 left, -1 right;
    ``state`` (2,) the held pelvis frame ``(cos(h/2), sin(h/2))``, carried to the next block.

    Outputs: ``skel`` (n, 24) SKELETON rows (ankle, toe, knee, hip [m] by Eq. 1, then the
    three quaternions), ``ang`` (n, 7) the joint angles [rad] of
    :func:`gaitflow.kin.anatomy.joint_angles`.  ``work`` (:data:`N_WORK`,) is scratch.

    The block goes in tiles of :data:`TILE` rows through short loops: Eq. 1 and the foot's
    heading (as its half-angle frame, :func:`heading_half_nb`); the foot sensor's speed; knee
    and ankle angles; the heading held from the last stance; hip angles; the copy into the
    output rows.  All but the last two (a select per row, and stores) vectorise: scratch rows
    at constant offsets, flat input rows, no library calls.
    """
    f4, s4, t4, p6 = qf.reshape(-1), qs.reshape(-1), qt.reshape(-1), pos.reshape(-1)
    o24, o7 = skel.reshape(-1), ang.reshape(-1)
    lf, ls, lt = lengths[0], lengths[1], lengths[2]
    ox, oy, oz = offset[0], offset[1], offset[2]
    gx, gy, gz = origin[0], origin[1], origin[2]
    sgn = side_sign
    msgn = -side_sign
    hc, hs = state[0], state[1]
    n = qf.shape[0]
    for t0 in range(0, n, TILE):
        m = min(TILE, n - t0)
        # the tile's rows (indices from 0: the compiler then sees them non-negative)
        f, sh, th, p = f4[4 * t0:], s4[4 * t0:], t4[4 * t0:], p6[6 * t0:]
        osk, oan = o24[24 * t0:], o7[7 * t0:]
        # -- 1: Eq. 1, stance, the foot's heading
        for i in range(m):
            k = 4 * i
            j = 6 * i
            fw, fx, fy, fz = f[k], f[k + 1], f[k + 2], f[k + 3]
            rx, ry, rz = _rotate(fw, fx, fy, fz, ox, oy, oz)
            ax = (p[j] - rx) - gx
            ay = (p[j + 1] - ry) - gy
            az = (p[j + 2] - rz) - gz
            work[0 * _ST + i] = ax
            work[1 * _ST + i] = ay
            work[2 * _ST + i] = az
            rx, ry, rz = _rotate(fw, fx, fy, fz, lf, 0.0, 0.0)
            work[3 * _ST + i] = ax + rx
            work[4 * _ST + i] = ay + ry
            work[5 * _ST + i] = az + rz
            rx, ry, rz = _rotate(sh[k], sh[k + 1], sh[k + 2], sh[k + 3], 0.0, 0.0, ls)
            kx = ax + rx
            ky = ay + ry
            kz = az + rz
            work[6 * _ST + i] = kx
            work[7 * _ST + i] = ky
            work[8 * _ST + i] = kz
            rx, ry, rz = _rotate(th[k], th[k + 1], th[k + 2], th[k + 3], 0.0, 0.0, lt)
            work[9 * _ST + i] = kx + rx
            work[10 * _ST + i] = ky + ry
            work[11 * _ST + i] = kz + rz
            rx, ry, rz = _rotate(fw, fx, fy, fz, 1.0, 0.0, 0.0)
            c, s = heading_half_nb(rx, ry)
            work[_PC * _ST + i] = c
            work[_PS * _ST + i] = s
        # the foot sensor's speed (a loop of its own: with all six columns of pos read in
        # one loop the compiler does not vectorise it)
        for i in range(m):
            j = 6 * i
            vx, vy, vz = p[j + 3], p[j + 4], p[j + 5]
            work[_SPEED * _ST + i] = math.sqrt(vx * vx + vy * vy + vz * vz)
        # -- 2: knee (thigh -> shank) and ankle (shank -> foot)
        _knee_ankle_tile(th, sh, f, m, work)
        # -- 3: the pelvis: heading of the last stance, held
        if fixed:
            for i in range(m):
                work[_PW * _ST + i] = 1.0
                work[_PZ * _ST + i] = 0.0
        else:
            for i in range(m):
                if work[_SPEED * _ST + i] < stance_speed:
                    hc = work[_PC * _ST + i]
                    hs = work[_PS * _ST + i]
                work[_PW * _ST + i] = hc
                work[_PZ * _ST + i] = hs
        # -- 4: hip (pelvis -> thigh)
        _hip_tile(th, m, work)
        _angles_tile(m, sgn, msgn, work)
        # -- 5: the output rows
        for i in range(m):
            o = 24 * i
            k = 4 * i
            for jj in range(12):
                osk[o + jj] = work[jj * _ST + i]
            for jj in range(4):
                osk[o + 12 + jj] = f[k + jj]
                osk[o + 16 + jj] = sh[k + jj]
                osk[o + 20 + jj] = th[k + jj]
            o = 7 * i
            for jj in range(7):
                oan[o + jj] = work[(_A + jj) * _ST + i]
    if not fixed:
        state[0] = hc
        state[1] = hs
