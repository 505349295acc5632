"""Compiled kernels of the kinematic model adjustment (Ahmadi et al., step 4: CCD inverse
kinematics with swing-twist joint limits).

Everything that runs per frame lives here, compiled with numba (``cache=True``):

* :func:`swing_twist_nb` - swing-twist decomposition of a rotation about a given axis;
* :func:`spline_eval_nb` - evaluation of a periodic cubic spline (coefficients precomputed in
  Python by :func:`gaitflow_ik.limits.periodic_spline`);
* :func:`clamp_ball_nb`, :func:`ball_violation_nb` - the swing-twist limit region of a ball joint
  (hip, ankle): project the swing angle psi onto psi_max(theta) keeping the circumduction theta,
  clamp the twist;
* :func:`ccd_solve_nb` - Cyclic Coordinate Descent for one frame (hip ball joint, knee hinge,
  end effector = ankle), then the foot orientation clamped to the ankle limits;
* :func:`ccd_block_nb` - the whole-block driver (loop over frames, warm start from the measured
  orientations or from the previous solution);
* :func:`stance_heading_nb`, :func:`pelvis_heading_nb` - the heading of the pelvis frame (the
  foot's heading in the last stance, or the direction of hip travel);
* :func:`ccd_stage_nb` - everything the ``gaitflow.ccd`` stage does to a block: pelvis
  heading, CCD, the output skeleton, the arguments of the joint angles and the diagnostics,
  in chunks of :data:`CHUNK` frames, the common case of the CCD in the branch-free
  vectorised loop :func:`_fast_rows`.

The CCD of one frame is written once, as the helpers :func:`_ccd_start`,
:func:`_ccd_iterate` and :func:`_ccd_finish` on tuples of scalars; :func:`ccd_solve_nb`,
:func:`ccd_block_nb` and :func:`ccd_stage_nb` all run those same operations, so they agree
bit for bit.  How it is kept fast (figures in ``docs/ik.md`` section 5): a ball-joint limit
check costs no trigonometric function when the rotation is well inside (:func:`surely_inside_nb`);
the loops take their arrays through :func:`_borrow` (no reference counting per frame); and
the stage computes the C library's trigonometric functions in a light first pass, because
each call inside the long main loop makes the compiler save and reload dozens of live values,
and the joint-angle arithmetic in short loops over rows, which the compiler vectorises.

Quaternions are scalar first ``(w, x, y, z)``, Hamilton product, active segment -> world (see
``docs/conventions.md``); angles in rad, lengths in m.

Packed ball-joint limits (a float64 vector, built by
:meth:`gaitflow_ik.limits.BallLimits.packed`):

====== ===============================================================================
index  content
====== ===============================================================================
0..2   twist (long) axis ``a`` of the distal segment, in the distal segment frame
3..5   ``e1``: circumduction reference, theta_geom = atan2(u.e2, u.e1), u = R a
6..8   ``e2``
9      side sign ``s``: anatomical circumduction theta = s * theta_geom (+1 left, -1 right)
10, 11 twist range in the geometric sense (rad), low and high
12     ``n``: number of spline intervals
13..   ``n + 1`` breakpoints (rad, increasing, last = first + 2 pi), then the ``4 n``
       coefficients ``c[k, i]`` stored as ``c[k * n + i]`` (scipy PPoly order: the
       polynomial on interval i is sum_k c[k, i] (x - x_i)^(3 - k)), values in rad
F..    ``F = 14 + 5 n`` (optional, 10 values): the *fast-path bounds* of
       :func:`clamp_ball_nb`: ``tan^2`` of a lower bound of ``psi_max`` on each octant of
       the anatomical circumduction (``[k pi/4, (k+1) pi/4]`` for k = 0..3 and
       ``[-pi + (k-4) pi/4, ...]`` for k = 4..7; -1 = no bound), then ``tan(tau_lo / 2)``
       and ``tan(tau_hi / 2)`` of a twist range 1e-9 rad inside the geometric one
====== ===============================================================================

The fast-path bounds only decide, without any trigonometric function, that a rotation lies
at least 1e-9 rad inside its region; everything else takes the exact path, so the results
are those of the exact path bit for bit (see :func:`clamp_ball_nb`).
"""
from __future__ import annotations

import math

import numpy as np

from gaitflow.kin.anatomy import JOINT_ANGLE_ARGS, _euler_args_nb, _rel_nb, joint_angle_args_nb
from gaitflow.kin.jit import intrinsic, kernel
from gaitflow.kin.quat import _normalize4_nb
from gaitflow.kin.quat import mul_nb, rotate_nb

__all__ = ["swing_twist_nb", "spline_eval_nb", "spline_eval_array", "ball_angles_nb",
           "clamp_ball_nb", "surely_inside_nb", "ball_violation_nb", "clamp_ball_array",
           "ball_angles_array", "from_two_vectors_nb", "ccd_solve_nb", "ccd_block_nb",
           "pelvis_heading_nb", "stance_heading_nb", "ccd_stage_nb", "fast_offset",
           "hinge_angle_nb", "TWO_PI", "STALL_M", "P_AXIS", "P_E1", "P_E2", "P_SIDE",
           "P_TW_LO", "P_TW_HI", "P_N", "P_BREAKS", "N_FAST", "FAST_MARGIN", "HEADINGS",
           "DIAG", "N_WORK", "CHUNK"]

TWO_PI = 2.0 * math.pi
P_AXIS, P_E1, P_E2, P_SIDE, P_TW_LO, P_TW_HI, P_N, P_BREAKS = 0, 3, 6, 9, 10, 11, 12, 13
_EPS = 1e-12
STALL_M = 1e-12
"""CCD stops early when a whole iteration improved the ankle error by less than this [m]."""
N_FAST = 10
"""Number of fast-path bounds at the end of a packed ball joint (module docstring)."""
FAST_MARGIN = 1e-9
"""The fast path of :func:`clamp_ball_nb` decides "inside" only this far [rad] inside."""
HEADINGS = ("last_stance", "hip_travel", "fixed")
"""Pelvis heading methods, by the code :func:`ccd_stage_nb` takes (0, 1, 2)."""
DIAG = ("frames", "solved", "clamped_or_missed", "missed", "max_error_m", "iterations")
"""The counters :func:`ccd_stage_nb` accumulates, in this order."""


def fast_offset(n_intervals: int) -> int:
    """Index of the fast-path bounds in a packed ball joint with ``n_intervals`` spline
    intervals (module docstring)."""
    return P_BREAKS + 1 + 5 * int(n_intervals)


@intrinsic
def _borrow(typingctx, arr):  # pragma: no cover - compiled
    """The same array without a reference count (no meminfo): for use inside one kernel call
    while the argument keeps the data alive.  Numba reference-counts every array variable,
    and helpers inlined into a loop re-bind their array arguments on every iteration; with
    the count gone each of those atomic increments and decrements becomes a null test."""
    from numba.core import types

    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        dst = context.make_array(sig.return_type)(context, builder)
        context.populate_array(dst, data=src.data, shape=src.shape, strides=src.strides,
                               itemsize=src.itemsize, meminfo=None, parent=None)
        return dst._getvalue()

    return arr(arr), codegen


@intrinsic
def _sel(typingctx, cond, a, b):  # pragma: no cover - compiled
    """``a if cond else b`` for floats as one ``select`` instruction, without a branch: the
    loop of :func:`_fast_rows` stays free of control flow, so the compiler vectorises it."""
    from numba.core import types

    if not (isinstance(cond, types.Boolean) and isinstance(a, types.Float) and
            isinstance(b, types.Float)):
        return None

    def codegen(context, builder, sig, args):
        return builder.select(args[0], args[1], args[2])

    return types.float64(cond, types.float64, types.float64), codegen


# --------------------------------------------------------------------------------------------
# swing-twist
# --------------------------------------------------------------------------------------------
@kernel()
def swing_twist_nb(qw, qx, qy, qz, ax, ay, az):  # pragma: no cover - compiled
    """Decompose ``q = swing * twist`` about the unit axis ``a`` (in the rotated frame).

    ``twist`` is a rotation about ``a`` with angle in [-pi, pi]; ``swing`` rotates about an
    axis perpendicular to ``a``, with ``swing_w >= 0``.  Returns
    ``(sw, sx, sy, sz, tw, tx, ty, tz, twist_angle)``.  When ``q`` swings by exactly pi (the
    twist is undefined) the twist is the identity.
    """
    if qw < 0.0:  # choose the hemisphere giving a twist angle in [-pi, pi]
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    d = qx * ax + qy * ay + qz * az
    n = math.sqrt(qw * qw + d * d)
    if n < _EPS:
        tw, tx, ty, tz = 1.0, 0.0, 0.0, 0.0
        tau = 0.0
    else:
        tw = qw / n
        tx = d * ax / n
        ty = d * ay / n
        tz = d * az / n
        tau = 2.0 * math.atan2(d, qw)
    sw, sx, sy, sz = mul_nb(qw, qx, qy, qz, tw, -tx, -ty, -tz)
    return sw, sx, sy, sz, tw, tx, ty, tz, tau


@kernel()
def hinge_angle_nb(qw, qx, qy, qz, ax, ay, az):  # pragma: no cover - compiled
    """Angle [rad] in [-pi, pi] of the twist of ``q`` about the axis ``a``: the hinge
    rotation closest to ``q`` in the swing-twist sense."""
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    d = qx * ax + qy * ay + qz * az
    return 2.0 * math.atan2(d, qw)


# --------------------------------------------------------------------------------------------
# periodic cubic spline
# --------------------------------------------------------------------------------------------
@kernel("(f8, f8[::1], i8, i8, i8)", strict=True, cost=0.5)
def _spline_eval(x, p, base, n, order):  # pragma: no cover - compiled
    x0 = p[base]
    t = x - x0
    t = t - TWO_PI * math.floor(t / TWO_PI)
    xx = x0 + t
    # the first interval i with xx < breaks[i + 1] (the last if none): start from the
    # interval of evenly spaced breaks and step to it (the same i as a search from 0)
    i = int(t * (n / TWO_PI)) if t > 0.0 else 0
    if i > n - 1:
        i = n - 1
    while i > 0 and not xx >= p[base + i]:
        i -= 1
    while i < n - 1 and xx >= p[base + i + 1]:
        i += 1
    dx = xx - p[base + i]
    cb = base + n + 1
    c0 = p[cb + i]
    c1 = p[cb + n + i]
    c2 = p[cb + 2 * n + i]
    c3 = p[cb + 3 * n + i]
    if order == 0:
        return ((c0 * dx + c1) * dx + c2) * dx + c3
    if order == 1:
        return (3.0 * c0 * dx + 2.0 * c1) * dx + c2
    if order == 2:
        return 6.0 * c0 * dx + 2.0 * c1
    return 6.0 * c0


@kernel()
def spline_eval_nb(x, p, order=0):  # pragma: no cover - compiled
    """Periodic spline of a packed ball joint ``p`` (or of a bare ``[n, breaks, coefs]``
    vector with ``n`` at index 12) at ``x`` [rad]; ``order`` 0..3 gives the derivative."""
    n = int(p[P_N])
    return _spline_eval(x, p, P_BREAKS, n, order)


@kernel("(f8[::1], f8[::1], i8)", cost=0.3)
def spline_eval_array(x, p, order=0):  # pragma: no cover - compiled
    """:func:`spline_eval_nb` over an array of ``x`` [rad]."""
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        out[i] = spline_eval_nb(x[i], p, order)
    return out


# --------------------------------------------------------------------------------------------
# ball-joint limits (swing-twist region)
# --------------------------------------------------------------------------------------------
@kernel()
def swing_angles_nb(qw, qx, qy, qz, p):  # pragma: no cover - compiled
    """The swing part of :func:`ball_angles_nb`: ``(theta_geom, psi, ux, uy, uz)`` with
    ``u = q a q*`` the swung long axis, ``psi`` in [0, pi] the swing angle and
    ``theta_geom = atan2(u.e2, u.e1)`` the circumduction."""
    ax, ay, az = p[0], p[1], p[2]
    ux, uy, uz = rotate_nb(qw, qx, qy, qz, ax, ay, az)
    c = ux * ax + uy * ay + uz * az
    cx = ay * uz - az * uy
    cy = az * ux - ax * uz
    cz = ax * uy - ay * ux
    psi = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), c)
    theta = math.atan2(ux * p[6] + uy * p[7] + uz * p[8], ux * p[3] + uy * p[4] + uz * p[5])
    return theta, psi, ux, uy, uz


@kernel()
def ball_angles_nb(qw, qx, qy, qz, p):  # pragma: no cover - compiled
    """Geometric swing-twist angles of the relative rotation ``q`` of a ball joint:
    ``(theta_geom, psi, tau_geom, ux, uy, uz)`` (:func:`swing_angles_nb`) with ``tau_geom``
    the twist angle about ``a`` in [-pi, pi]."""
    theta, psi, ux, uy, uz = swing_angles_nb(qw, qx, qy, qz, p)
    tau = hinge_angle_nb(qw, qx, qy, qz, p[0], p[1], p[2])
    return theta, psi, tau, ux, uy, uz


@kernel()
def ball_violation_nb(qw, qx, qy, qz, p):  # pragma: no cover - compiled
    """How far [rad] ``q`` lies outside the region: ``max(psi - psi_max(theta),
    tau_lo - tau, tau - tau_hi, 0)``."""
    theta, psi, tau, ux, uy, uz = ball_angles_nb(qw, qx, qy, qz, p)
    psimax = _spline_eval(p[P_SIDE] * theta, p, P_BREAKS, int(p[P_N]), 0)
    v = max(psi - psimax, p[P_TW_LO] - tau, tau - p[P_TW_HI])
    return max(v, 0.0)


@kernel()
def surely_inside_nb(qw, qx, qy, qz, p):  # pragma: no cover - compiled
    """True when the relative rotation ``q`` lies at least :data:`FAST_MARGIN` inside the
    swing-twist region of the packed ball joint ``p``, decided without trigonometric
    functions from its fast-path bounds (module docstring); False when it does not, or may
    not, or ``p`` has no bounds.

    Twist: ``tau = 2 atan2(d, w)`` with ``(w, d)`` in the hemisphere ``w >= 0``, so for
    ``w > 0`` ``tau`` is inside ``[lo, hi]`` when ``tan(lo/2) w < d < tan(hi/2) w``.  Swing:
    ``psi = atan2(|a x u|, a.u)``; for ``a.u > 0``, ``psi <= atan(T)`` when
    ``|a x u|^2 <= T^2 (a.u)^2``, with ``atan(T)`` a lower bound of ``psi_max`` on the octant
    of the circumduction, which the signs and sizes of ``u.e1`` and ``u.e2`` give.  ``d``,
    ``w`` and ``u`` are computed exactly as the exact path computes them, so the decision
    holds for the exact path's angles of the same ``q``.
    """
    n = int(p[P_N])
    f = P_BREAKS + 1 + 5 * n
    if p.shape[0] < f + N_FAST:
        return False
    ax, ay, az = p[0], p[1], p[2]
    d = qx * ax + qy * ay + qz * az
    w = qw
    if w < 0.0:
        w = -w
        d = -d
    if not (w > 1e-6 and d > p[f + 8] * w and d < p[f + 9] * w):
        return False
    ux, uy, uz = rotate_nb(qw, qx, qy, qz, ax, ay, az)
    c = ux * ax + uy * ay + uz * az
    if not c > 0.0:
        return False
    cx = ay * uz - az * uy
    cy = az * ux - ax * uz
    cz = ax * uy - ay * ux
    s2 = cx * cx + cy * cy + cz * cz
    xe = ux * p[3] + uy * p[4] + uz * p[5]
    ye = (ux * p[6] + uy * p[7] + uz * p[8]) * p[P_SIDE]
    # octant of theta = atan2(ye, xe): quadrant q (0: ye, xe >= 0; 1: ye >= 0 > xe;
    # 2: both < 0; 3: xe >= 0 > ye), then which half of it (branch-free: gait moves a joint
    # through several octants, and a mispredicted branch costs more than the arithmetic)
    neg_y = ye < 0.0
    neg_x = xe < 0.0
    quad = 2 * int(neg_y) + int(neg_y != neg_x)
    ay_ = abs(ye)
    ax_ = abs(xe)
    half = int(ay_ > ax_) if quad % 2 == 0 else int(ay_ < ax_)
    return s2 <= p[f + 2 * quad + half] * (c * c)


@kernel()
def clamp_ball_nb(qw, qx, qy, qz, p):  # pragma: no cover - compiled
    """Clamp the relative rotation ``q`` of a ball joint to its swing-twist region.

    The swing angle psi is projected onto psi_max(theta) keeping the circumduction theta,
    and the twist is clamped to its range.  A rotation inside the region is returned
    unchanged (bit for bit).  Returns ``(w, x, y, z, changed)``.

    Rotations well inside (:func:`surely_inside_nb`) return at once; the others take the
    exact path, whose decision is the same for every rotation the fast path accepts.
    """
    if surely_inside_nb(qw, qx, qy, qz, p):
        return qw, qx, qy, qz, False
    ax, ay, az = p[0], p[1], p[2]
    sw, sx, sy, sz, tw, tx, ty, tz, tau = swing_twist_nb(qw, qx, qy, qz, ax, ay, az)
    # the twist angle is swing_twist_nb's tau (the same operations as ball_angles_nb's)
    theta, psi, ux, uy, uz = swing_angles_nb(qw, qx, qy, qz, p)
    # spline_eval_nb's work, calling the strict spline directly (no literal-0 specialisation)
    psimax = _spline_eval(p[P_SIDE] * theta, p, P_BREAKS, int(p[P_N]), 0)
    lo = p[P_TW_LO]
    hi = p[P_TW_HI]
    swing_bad = psi > psimax
    twist_bad = tau < lo or tau > hi
    if not swing_bad and not twist_bad:
        return qw, qx, qy, qz, False
    if twist_bad:
        tau = min(max(tau, lo), hi)
        h = 0.5 * tau
        sh = math.sin(h)
        tw, tx, ty, tz = math.cos(h), sh * ax, sh * ay, sh * az
    if swing_bad:
        # swing axis w = a x u / |a x u|: rotating a about w by psi gives u
        wx = ay * uz - az * uy
        wy = az * ux - ax * uz
        wz = ax * uy - ay * ux
        nw = math.sqrt(wx * wx + wy * wy + wz * wz)
        if nw < _EPS:  # u = -a exactly: bend towards e1 (theta = 0)
            wx = ay * p[5] - az * p[4]
            wy = az * p[3] - ax * p[5]
            wz = ax * p[4] - ay * p[3]
            nw = math.sqrt(wx * wx + wy * wy + wz * wz)
        h = 0.5 * psimax
        sh = math.sin(h) / nw
        sw, sx, sy, sz = math.cos(h), sh * wx, sh * wy, sh * wz
    rw, rx, ry, rz = mul_nb(sw, sx, sy, sz, tw, tx, ty, tz)
    return rw, rx, ry, rz, True


@kernel()
def clamp_ball_array(q, p):  # pragma: no cover - compiled
    """:func:`clamp_ball_nb` over an (n, 4) array; rows with NaN stay NaN."""
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        r = clamp_ball_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3], p)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = r[0], r[1], r[2], r[3]
    return out


@kernel()
def ball_angles_array(q, p):  # pragma: no cover - compiled
    """(n, 4) geometric ``theta, psi, tau, violation`` for an (n, 4) array of rotations."""
    out = np.empty((q.shape[0], 4))
    for i in range(q.shape[0]):
        theta, psi, tau, ux, uy, uz = ball_angles_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3], p)
        out[i, 0] = theta
        out[i, 1] = psi
        out[i, 2] = tau
        out[i, 3] = ball_violation_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3], p)
    return out


# --------------------------------------------------------------------------------------------
# CCD
# --------------------------------------------------------------------------------------------
@kernel()
def from_two_vectors_nb(ux, uy, uz, vx, vy, vz):  # pragma: no cover - compiled
    """Shortest rotation (unit quaternion) taking the direction of ``u`` onto that of ``v``."""
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    nv = math.sqrt(vx * vx + vy * vy + vz * vz)
    if nu < _EPS or nv < _EPS:
        return 1.0, 0.0, 0.0, 0.0
    w = nu * nv + ux * vx + uy * vy + uz * vz
    x = uy * vz - uz * vy
    y = uz * vx - ux * vz
    z = ux * vy - uy * vx
    if w < 1e-9 * nu * nv:  # opposite directions: half turn about any perpendicular
        if abs(ux) < 0.9 * nu:
            x, y, z = 0.0, -uz, uy  # u x X
        else:
            x, y, z = uz, 0.0, -ux  # u x Y
        w = 0.0
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@kernel()
def _knee_pos(hx, hy, hz, tw, tx, ty, tz, lt):  # pragma: no cover - compiled
    """The knee of the thigh ``t`` hanging from the hip: ``hip - t (lt Z)``."""
    kx, ky, kz = rotate_nb(tw, tx, ty, tz, 0.0, 0.0, lt)
    return hx - kx, hy - ky, hz - kz


@kernel()
def _shank_ankle(tw, tx, ty, tz, ch, sh, kx, ky, kz, ls):  # pragma: no cover - compiled
    """Shank ``t * Ry(phi)`` (``ch, sh = cos, sin of phi / 2``) and the ankle below the knee,
    ``knee - shank (ls Z)``."""
    sw, sx, sy, sz = mul_nb(tw, tx, ty, tz, ch, 0.0, sh, 0.0)
    ax_, ay_, az_ = rotate_nb(sw, sx, sy, sz, 0.0, 0.0, ls)
    return sw, sx, sy, sz, kx - ax_, ky - ay_, kz - az_


@kernel()
def _knee_for_distance(dx, dy, dz, lt, ls, lo, hi):  # pragma: no cover - compiled
    """Knee angle in [lo, hi] whose hip-ankle distance is closest to ``|d|``.

    ``|hip - ankle|^2 = lt^2 + ls^2 + 2 lt ls cos(phi)`` has the roots ``+-acos``: the
    flexion root is taken when it is inside the range, else the hyperextension root, else the
    clamped root that comes closer to the distance.  (Near a straight knee both roots are
    admissible; preferring flexion keeps sensor noise from flipping a slightly flexed knee
    into hyperextension.)  Too far: the straightest knee; too close: the most flexed."""
    d2 = dx * dx + dy * dy + dz * dz
    c = (d2 - lt * lt - ls * ls) / (2.0 * lt * ls)
    if c >= 1.0:
        return min(max(0.0, lo), hi)
    if c <= -1.0:
        return min(max(math.pi, lo), hi)
    a = math.acos(c)
    if lo <= a <= hi:
        return a
    if lo <= -a <= hi:
        return -a
    p1 = min(max(a, lo), hi)
    p2 = min(max(-a, lo), hi)
    return p1 if abs(math.cos(p1) - c) <= abs(math.cos(p2) - c) else p2


@kernel()
def _clamp_thigh(pw, px, py, pz, tw, tx, ty, tz, hipp):  # pragma: no cover - compiled
    """Clamp the thigh orientation to the hip limits relative to the pelvis frame."""
    rw, rx, ry, rz = mul_nb(pw, -px, -py, -pz, tw, tx, ty, tz)
    if surely_inside_nb(rw, rx, ry, rz, hipp):
        return tw, tx, ty, tz
    cw, cx, cy, cz, changed = clamp_ball_nb(rw, rx, ry, rz, hipp)
    if changed:
        tw, tx, ty, tz = mul_nb(pw, px, py, pz, cw, cx, cy, cz)
    return tw, tx, ty, tz


@kernel()
def _align(qw, qx, qy, qz, rw, rx, ry, rz):  # pragma: no cover - compiled
    """``q`` with the sign that puts it in the hemisphere of the reference ``r``."""
    if qw * rw + qx * rx + qy * ry + qz * rz < 0.0:
        return -qw, -qx, -qy, -qz
    return qw, qx, qy, qz


# The CCD of one frame in three parts, on tuples of scalars, numba-inlined (inline="always")
# into their one caller in each kernel (_general_frame, _ccd_frame): typed once there either
# way, they then cost no compilation of their own (which would optimise and emit their code,
# and that of everything they call, once more).  The "state" tuple between the parts is (thigh wxyz, knee angle phi, cos
# and sin of phi / 2, knee xyz, shank wxyz, ankle xyz, error, initial error, clamped (0/1),
# iterations): 21 floats.
_NO_KNEE0 = (np.nan, 0.0, 0.0, 0.0)
_NO_KNEE1 = (np.nan, 0.0, 0.0)


@kernel()
def _hinge0(qt0, qs0, knee_lo, knee_hi):  # pragma: no cover - compiled
    """The warm-start knee angle: the hinge angle of the measured knee rotation (thigh ->
    shank, about Y) clamped to its range; returns ``(phi, clamped (0/1), cos(phi/2),
    sin(phi/2))``.  Inside the range, the half angle is ``atan2(d, w)`` with ``w >= 0``,
    whose cosine and sine are ``(w, d) / |(w, d)|``: no trigonometric call but the
    arctangent (within a unit in the last place of ``cos``/``sin``)."""
    t0w, t0x, t0y, t0z = qt0
    s0w, s0x, s0y, s0z = qs0
    rw, rx, ry, rz = mul_nb(t0w, -t0x, -t0y, -t0z, s0w, s0x, s0y, s0z)
    if rw < 0.0:  # as hinge_angle_nb(r, Y)
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    d = rx * 0.0 + ry * 1.0 + rz * 0.0
    phi = 2.0 * math.atan2(d, rw)
    if phi < knee_lo or phi > knee_hi:
        return _knee_clamped(phi, knee_lo, knee_hi)
    n = math.sqrt(rw * rw + d * d)
    if n > 0.0:
        return phi, 0.0, rw / n, d / n
    return phi, 0.0, 1.0, 0.0


@kernel()
def _knee_clamped(phi, knee_lo, knee_hi):  # pragma: no cover - compiled
    """``(phi clamped to [lo, hi], 1 if it was outside else 0, cos, sin of half of it)``."""
    c = 0.0
    if phi < knee_lo or phi > knee_hi:
        phi = min(max(phi, knee_lo), knee_hi)
        c = 1.0
    h = 0.5 * phi
    return phi, c, math.cos(h), math.sin(h)


@kernel()
def _knee_analytic(hip, target, lengths, knee_lo, knee_hi):  # pragma: no cover - compiled
    """The closed-form first knee step (:func:`_knee_for_distance`, the same decisions) with
    the cosine and sine of half of it: ``(phi, cos(phi/2), sin(phi/2))``.  For the roots
    ``+-acos(c)`` they are ``sqrt((1 + c) / 2)`` and ``+-sqrt((1 - c) / 2)`` (within a unit
    in the last place of ``cos``/``sin`` of the half angle); clamped angles use ``cos``/``sin``."""
    hx, hy, hz = hip
    gx, gy, gz = target
    lt, ls = lengths[2], lengths[1]
    lo, hi = knee_lo, knee_hi
    dx, dy, dz = hx - gx, hy - gy, hz - gz
    d2 = dx * dx + dy * dy + dz * dz
    c = (d2 - lt * lt - ls * ls) / (2.0 * lt * ls)
    if c >= 1.0:
        phi = min(max(0.0, lo), hi)
    elif c <= -1.0:
        phi = min(max(math.pi, lo), hi)
    else:
        a = math.acos(c)
        if lo <= a <= hi:
            return a, math.sqrt(0.5 + 0.5 * c), math.sqrt(0.5 - 0.5 * c)
        if lo <= -a <= hi:
            return -a, math.sqrt(0.5 + 0.5 * c), -math.sqrt(0.5 - 0.5 * c)
        p1 = min(max(a, lo), hi)
        p2 = min(max(-a, lo), hi)
        phi = p1 if abs(math.cos(p1) - c) <= abs(math.cos(p2) - c) else p2
    h = 0.5 * phi
    return phi, math.cos(h), math.sin(h)


@kernel(inline="always")
def _ccd_start(hip, qp, qt0, qs0, target, lengths, hipp, knee_lo, knee_hi, init,
               knee0):  # pragma: no cover - compiled
    """Warm start: the thigh clamped to the hip limits, the knee angle clamped to its range
    (``init`` if finite; else ``knee0`` = :func:`_hinge0` if its angle is finite, else
    computed here), the leg."""
    hx, hy, hz = hip
    pw, px, py, pz = qp
    t0w, t0x, t0y, t0z = qt0
    gx, gy, gz = target
    lf, ls, lt = lengths
    tw, tx, ty, tz = _clamp_thigh(pw, px, py, pz, t0w, t0x, t0y, t0z, hipp)
    clamped = (tw != t0w) or (tx != t0x) or (ty != t0y) or (tz != t0z)
    if math.isfinite(init):
        phi, pc, ch, sh = _knee_clamped(init, knee_lo, knee_hi)
    elif math.isfinite(knee0[0]):
        phi, pc, ch, sh = knee0
    else:
        phi, pc, ch, sh = _hinge0(qt0, qs0, knee_lo, knee_hi)
    if pc > 0.5:
        clamped = True
    kx, ky, kz = _knee_pos(hx, hy, hz, tw, tx, ty, tz, lt)
    sw, sx, sy, sz, ex, ey, ez = _shank_ankle(tw, tx, ty, tz, ch, sh, kx, ky, kz, ls)
    err = math.sqrt((ex - gx) ** 2 + (ey - gy) ** 2 + (ez - gz) ** 2)
    return (tw, tx, ty, tz, phi, ch, sh, kx, ky, kz, sw, sx, sy, sz, ex, ey, ez, err, err,
            1.0 if clamped else 0.0, 0.0)


@kernel(inline="always")
def _ccd_iterate(st, hip, qp, target, lengths, hipp, knee_lo, knee_hi, tol, max_iter,
                 analytic, knee1):  # pragma: no cover - compiled
    """The iterations (knee step, hip step) from the warm-start state ``st``; returns the
    final state.  ``knee1``: the closed-form first knee step (:func:`_knee_analytic`) if its
    angle is finite, else computed here when needed.  Computes the half-angle cosine and sine
    of the knee angle only when the knee step changes it and the knee only when the hip step
    moves the thigh."""
    tw, tx, ty, tz, phi, ch, sh, kx, ky, kz, sw, sx, sy, sz, ex, ey, ez, err, err0, cl, itf = st
    hx, hy, hz = hip
    pw, px, py, pz = qp
    gx, gy, gz = target
    lf, ls, lt = lengths
    err_it = err
    it = int(itf)
    while err >= tol and it < max_iter:
        it += 1
        if analytic and it == 1:
            # -- knee step, closed form: the hinge angle at which the hip-ankle distance equals
            # the hip-target distance (after it, the hip step alone can reach the target)
            if math.isfinite(knee1[0]):
                phi, ch, sh = knee1
            else:
                phi, ch, sh = _knee_analytic(hip, target, lengths, knee_lo, knee_hi)
        else:
            # -- knee step, classic CCD: rotate about the knee hinge (the thigh's Y axis) so
            # that the ankle points at the target as seen from the knee
            yx, yy, yz = rotate_nb(tw, tx, ty, tz, 0.0, 1.0, 0.0)
            ux, uy, uz = ex - kx, ey - ky, ez - kz
            vx, vy, vz = gx - kx, gy - ky, gz - kz
            du = ux * yx + uy * yy + uz * yz
            dv = vx * yx + vy * yy + vz * yz
            ux, uy, uz = ux - du * yx, uy - du * yy, uz - du * yz
            vx, vy, vz = vx - dv * yx, vy - dv * yy, vz - dv * yz
            cx = uy * vz - uz * vy
            cy = uz * vx - ux * vz
            cz = ux * vy - uy * vx
            delta = math.atan2(cx * yx + cy * yy + cz * yz, ux * vx + uy * vy + uz * vz)
            phi = min(max(phi + delta, knee_lo), knee_hi)
            h = 0.5 * phi
            ch = math.cos(h)
            sh = math.sin(h)
        sw, sx, sy, sz, ex, ey, ez = _shank_ankle(tw, tx, ty, tz, ch, sh, kx, ky, kz, ls)
        err = math.sqrt((ex - gx) ** 2 + (ey - gy) ** 2 + (ez - gz) ** 2)
        if err < tol:
            break
        # -- hip step: ball joint at the hip centre
        rw, rx, ry, rz = from_two_vectors_nb(ex - hx, ey - hy, ez - hz, gx - hx, gy - hy, gz - hz)
        tw, tx, ty, tz = mul_nb(rw, rx, ry, rz, tw, tx, ty, tz)
        nq = math.sqrt(tw * tw + tx * tx + ty * ty + tz * tz)
        tw, tx, ty, tz = tw / nq, tx / nq, ty / nq, tz / nq
        tw, tx, ty, tz = _clamp_thigh(pw, px, py, pz, tw, tx, ty, tz, hipp)
        kx, ky, kz = _knee_pos(hx, hy, hz, tw, tx, ty, tz, lt)
        sw, sx, sy, sz, ex, ey, ez = _shank_ankle(tw, tx, ty, tz, ch, sh, kx, ky, kz, ls)
        prev = err_it
        err = math.sqrt((ex - gx) ** 2 + (ey - gy) ** 2 + (ez - gz) ** 2)
        err_it = err
        if prev - err < STALL_M:  # no progress: unreachable or blocked by the limits
            break
    return (tw, tx, ty, tz, phi, ch, sh, kx, ky, kz, sw, sx, sy, sz, ex, ey, ez, err, err0,
            cl, float(it))


@kernel(inline="always")
def _ccd_finish(st, qt0, qs0, qf0, lf, ankp, tol):  # pragma: no cover - compiled
    """The foot (measured orientation clamped to the ankle limits relative to the adjusted
    shank), the toe, the signs of the measured quaternions; returns ``(ankle xyz, toe xyz,
    knee xyz, foot wxyz, shank wxyz, thigh wxyz, knee angle, iterations, error, initial
    error, flag)``."""
    tw, tx, ty, tz, phi, ch, sh, kx, ky, kz, sw, sx, sy, sz, ex, ey, ez, err, err0, cl, itf = st
    t0w, t0x, t0y, t0z = qt0
    s0w, s0x, s0y, s0z = qs0
    f0w, f0x, f0y, f0z = qf0
    clamped = cl > 0.5
    rw, rx, ry, rz = mul_nb(sw, -sx, -sy, -sz, f0w, f0x, f0y, f0z)
    if surely_inside_nb(rw, rx, ry, rz, ankp):
        fchanged = False
        cw, cx, cy, cz = rw, rx, ry, rz
    else:
        cw, cx, cy, cz, fchanged = clamp_ball_nb(rw, rx, ry, rz, ankp)
    if fchanged:
        fw, fx, fy, fz = mul_nb(sw, sx, sy, sz, cw, cx, cy, cz)
        clamped = True
    else:
        fw, fx, fy, fz = f0w, f0x, f0y, f0z
    ox, oy, oz = rotate_nb(fw, fx, fy, fz, lf, 0.0, 0.0)
    tw, tx, ty, tz = _align(tw, tx, ty, tz, t0w, t0x, t0y, t0z)
    sw, sx, sy, sz = _align(sw, sx, sy, sz, s0w, s0x, s0y, s0z)
    flag = 1.0 if (clamped or err >= tol) else 0.0
    return (ex, ey, ez, ex + ox, ey + oy, ez + oz, kx, ky, kz, fw, fx, fy, fz,
            sw, sx, sy, sz, tw, tx, ty, tz, phi, itf, err, err0, flag)


@kernel()
def _ccd_frame(hip, qp, qt0, qs0, qf0, target, lengths, hipp, knee_lo, knee_hi, ankp,
               tol, max_iter, init, analytic):  # pragma: no cover - compiled
    """The CCD of :func:`ccd_solve_nb` for one frame: :func:`_ccd_start`,
    :func:`_ccd_iterate`, :func:`_ccd_finish`.  The same operations in the same order as the
    step-by-step description, with two things computed once instead of again (the half-angle
    cosine and sine of the knee angle, the knee position); the results are bit-identical."""
    st = _ccd_start(hip, qp, qt0, qs0, target, lengths, hipp, knee_lo, knee_hi, init,
                    _NO_KNEE0)
    st = _ccd_iterate(st, hip, qp, target, lengths, hipp, knee_lo, knee_hi, tol, max_iter,
                      analytic, _NO_KNEE1)
    return _ccd_finish(st, qt0, qs0, qf0, lengths[0], ankp, tol)


@kernel()
def ccd_solve_nb(hip, qp, qt0, qs0, qf0, target, lengths, hipp, knee_lo, knee_hi, ankp,
                 tol, max_iter, init, analytic, out):  # pragma: no cover - compiled
    """CCD for one frame (Ahmadi et al., Eq. 3).

    Parameters (arrays are 1-D float64 views)
    ----------
    hip (3,)
        measured hip position [m]: the fixed root of the chain.
    qp (4,)
        pelvis frame (parent of the hip joint), segment -> world.
    qt0, qs0, qf0 (4,)
        warm start for the thigh and shank, and the measured foot orientation.
    target (3,)
        measured ankle position [m] (the end effector's target).
    lengths (3,)
        foot, shank, thigh length [m].
    hipp, ankp
        packed hip and ankle limits (module docstring).
    knee_lo, knee_hi
        knee flexion range [rad] (hinge about the thigh's Y axis, flexion positive).
    tol, max_iter
        stop when ``|ankle - target| < tol`` [m], after ``max_iter`` iterations, or when an
        iteration improved the error by less than :data:`STALL_M` (an unreachable target or
        one blocked by the limits: more iterations would not change the result).
    init
        knee angle warm start: if ``init`` is finite it is used instead of the hinge angle
        extracted from ``qt0, qs0`` (used by the "previous solution" warm start).
    analytic
        True: the first knee step of the frame is closed-form (:func:`_knee_for_distance`),
        later ones classic; False: every knee step is the classic CCD step.
    out (29,)
        filled with the adjusted skeleton in :data:`gaitflow.kin.streams.SKELETON` order (24 values),
        then knee angle [rad], iterations, final ankle error [m], initial error [m] and a
        flag (1 if any joint was clamped at the start or the target was not met).

    Each iteration is a knee step and a hip step (the shortest rotation of the thigh about
    the hip centre taking the ankle direction onto the target direction); every joint is
    clamped to its limits after every step.  The classic knee step rotates the shank about
    the knee hinge so that the ankle points at the target as seen from the knee (minimising
    the ankle error over the knee angle alone); it converges slowly when the knee is nearly
    straight, so by default the first knee step instead sets the angle whose hip-ankle
    distance equals the hip-target distance, after which one hip step meets a reachable
    target unless a hip limit binds.  Finally the foot takes its measured
    orientation, clamped to the ankle limits relative to the adjusted shank.
    (The work is done by :func:`_ccd_frame`.)
    """
    r = _ccd_frame((hip[0], hip[1], hip[2]), (qp[0], qp[1], qp[2], qp[3]),
                   (qt0[0], qt0[1], qt0[2], qt0[3]), (qs0[0], qs0[1], qs0[2], qs0[3]),
                   (qf0[0], qf0[1], qf0[2], qf0[3]), (target[0], target[1], target[2]),
                   (lengths[0], lengths[1], lengths[2]), hipp, knee_lo, knee_hi, ankp,
                   tol, max_iter, init, analytic)
    _store(r, hip[0], hip[1], hip[2], out)


@kernel()
def _store(r, hx, hy, hz, out):  # pragma: no cover - compiled
    """Write a :func:`_ccd_frame` result as a 29-value row (SKELETON order, then the extras)."""
    out[0], out[1], out[2] = r[0], r[1], r[2]
    out[3], out[4], out[5] = r[3], r[4], r[5]
    out[6], out[7], out[8] = r[6], r[7], r[8]
    out[9], out[10], out[11] = hx, hy, hz
    out[12], out[13], out[14], out[15] = r[9], r[10], r[11], r[12]
    out[16], out[17], out[18], out[19] = r[13], r[14], r[15], r[16]
    out[20], out[21], out[22], out[23] = r[17], r[18], r[19], r[20]
    out[24], out[25], out[26], out[27], out[28] = r[21], r[22], r[23], r[24], r[25]


@kernel()
def _store_row(r, hx, hy, hz, out, i):  # pragma: no cover - compiled
    """:func:`_store` into row ``i`` of ``out`` (no view: a view would be reference-counted)."""
    for j in range(9):
        out[i, j] = r[j]
    out[i, 9] = hx
    out[i, 10] = hy
    out[i, 11] = hz
    for j in range(12, 29):
        out[i, j] = r[j - 3]


@kernel()
def _unit(w, x, y, z):  # pragma: no cover - compiled
    """``q / |q|`` unless ``|q|`` is 0 or within 1e-15 of 1 (then ``q`` unchanged)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n > 0.0 and abs(n - 1.0) > 1e-15:
        return w / n, x / n, y / n, z / n
    return w, x, y, z


@kernel()
def _row_valid(skel, i):  # pragma: no cover - compiled
    """Row ``i`` of a SKELETON block can be solved: every value finite and none of the three
    quaternions zero (those rows come out as NaN).  Without a branch per value: ``x * 0`` is
    0 for a finite ``x`` and NaN otherwise, and a sum of magnitudes is 0 only if all are."""
    acc = 0.0
    for j in range(24):
        acc += skel[i, j] * 0.0
    if not acc == 0.0:
        return False
    for c in (12, 16, 20):
        if abs(skel[i, c]) + abs(skel[i, c + 1]) + abs(skel[i, c + 2]) + \
                abs(skel[i, c + 3]) == 0.0:
            return False
    return True


@kernel()
def _solve_row(skel, i, pw, px, py, pz, lf, ls, lt, hipp, knee_lo, knee_hi, ankp, tol,
               max_iter, warm_previous, analytic, state):  # pragma: no cover - compiled
    """CCD of row ``i`` of a finite SKELETON block (the per-frame body of
    :func:`ccd_block_nb`): measured orientations normalised, warm start, solve, state."""
    f0w, f0x, f0y, f0z = _unit(skel[i, 12], skel[i, 13], skel[i, 14], skel[i, 15])
    s0w, s0x, s0y, s0z = _unit(skel[i, 16], skel[i, 17], skel[i, 18], skel[i, 19])
    t0w, t0x, t0y, t0z = _unit(skel[i, 20], skel[i, 21], skel[i, 22], skel[i, 23])
    init = np.nan
    if warm_previous and state[0] > 0.5:
        t0w, t0x, t0y, t0z = state[1], state[2], state[3], state[4]
        init = state[5]
    r = _ccd_frame((skel[i, 9], skel[i, 10], skel[i, 11]), (pw, px, py, pz),
                   (t0w, t0x, t0y, t0z), (s0w, s0x, s0y, s0z), (f0w, f0x, f0y, f0z),
                   (skel[i, 0], skel[i, 1], skel[i, 2]), (lf, ls, lt), hipp, knee_lo,
                   knee_hi, ankp, tol, max_iter, init, analytic)
    state[0] = 1.0
    state[1], state[2], state[3], state[4] = r[17], r[18], r[19], r[20]
    state[5] = r[21]
    return r


@kernel()
def ccd_block_nb(skel, qp, lengths, hipp, knee_lo, knee_hi, ankp, tol, max_iter,
                 warm_previous, analytic, state, out):  # pragma: no cover - compiled
    """Adjust every frame of an (n, 24) SKELETON block.

    ``qp`` (n, 4) is the pelvis frame per frame; ``out`` (n, 29) receives the rows described
    in :func:`ccd_solve_nb` (NaN for frames with a non-finite value or a zero quaternion).  ``warm_previous``: start
    the thigh and the knee angle from the previous frame's solution (kept in ``state``:
    ``[has_previous, thigh w, x, y, z, knee angle]``) instead of the measured orientations.
    Returns the number of frames solved.
    """
    skel, qp, hipp, ankp, state, out = (_borrow(skel), _borrow(qp), _borrow(hipp),
                                        _borrow(ankp), _borrow(state), _borrow(out))
    n = skel.shape[0]
    lf, ls, lt = lengths[0], lengths[1], lengths[2]
    solved = 0
    for i in range(n):
        ok = _row_valid(skel, i)
        for j in range(4):
            if not math.isfinite(qp[i, j]):
                ok = False
        if not ok:
            for j in range(out.shape[1]):
                out[i, j] = np.nan
            continue
        r = _solve_row(skel, i, qp[i, 0], qp[i, 1], qp[i, 2], qp[i, 3], lf, ls, lt, hipp,
                       knee_lo, knee_hi, ankp, tol, max_iter, warm_previous, analytic, state)
        _store_row(r, skel[i, 9], skel[i, 10], skel[i, 11], out, i)
        solved += 1
    return solved


# --------------------------------------------------------------------------------------------
# pelvis heading
# --------------------------------------------------------------------------------------------
@kernel()
def _travel_step(x, y, qw, qx, qy, qz, ring, state, min_travel):  # pragma: no cover
    """One frame of :func:`pelvis_heading_nb` (hip ``x, y``, foot ``q``)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return state[2] if state[3] > 0.5 else np.nan
    if state[3] < 0.5:
        if math.isfinite(qw + qx + qy + qz):
            fx, fy, fz = rotate_nb(qw, qx, qy, qz, 1.0, 0.0, 0.0)
            state[2] = math.atan2(fy, fx)
        else:
            state[2] = 0.0
        state[3] = 1.0
    m = ring.shape[0]
    seen = int(state[0])
    k = int(state[1])
    if seen >= m:
        rx, ry = ring[k, 0], ring[k, 1]  # the oldest entry (m frames ago)
    elif seen > 0:
        rx, ry = ring[0, 0], ring[0, 1]  # the first frame
    else:
        rx, ry = x, y
    dx = x - rx
    dy = y - ry
    if dx * dx + dy * dy >= min_travel * min_travel:
        state[2] = math.atan2(dy, dx)
    ring[k, 0] = x
    ring[k, 1] = y
    state[1] = (k + 1) % m
    state[0] = seen + 1
    return state[2]


@kernel()
def _stance_step(x, y, z, qw, qx, qy, qz, t, state, t_prev, stance_speed):  # pragma: no cover
    """One frame of :func:`stance_heading_nb` (ankle ``x, y, z``, foot ``q``, time ``t``)."""
    if not math.isfinite(x + y + z + qw + qx + qy + qz):
        return state[4] if state[5] > 0.5 else np.nan
    if state[0] < 0.5:
        still = True
    else:
        dt = (t - t_prev[0]) * 1e-9
        d = math.sqrt((x - state[1]) ** 2 + (y - state[2]) ** 2 + (z - state[3]) ** 2)
        still = dt > 0.0 and d < stance_speed * dt
    if still:
        fx, fy, fz = rotate_nb(qw, qx, qy, qz, 1.0, 0.0, 0.0)
        state[4] = math.atan2(fy, fx)
        state[5] = 1.0
    state[0] = 1.0
    state[1], state[2], state[3] = x, y, z
    t_prev[0] = t
    return state[4] if state[5] > 0.5 else np.nan


@kernel()
def pelvis_heading_nb(hip_xy, foot_q, ring, state, min_travel):  # pragma: no cover - compiled
    """Heading [rad] of the pelvis frame per frame, from the direction of hip travel.

    The heading is the direction of the horizontal hip displacement over the last
    ``len(ring)`` frames (the ring buffer holds the last positions), updated only while that
    displacement is at least ``min_travel`` [m]; otherwise (standing, shuffling) the previous
    heading is held.  Before the first such displacement the heading is that of the foot's X
    axis at the first finite frame.  ``state = [frames seen, ring write index, heading,
    heading known]`` carries everything across blocks, so the result does not depend on how
    the stream is cut into blocks.  Frames with a non-finite hip are skipped (heading held,
    NaN if still unknown).
    """
    n = hip_xy.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _travel_step(hip_xy[i, 0], hip_xy[i, 1], foot_q[i, 0], foot_q[i, 1],
                              foot_q[i, 2], foot_q[i, 3], ring, state, min_travel)
    return out


@kernel()
def stance_heading_nb(ankle, foot_q, t_ns, state, t_prev, stance_speed):  # pragma: no cover
    """Heading [rad] of the pelvis frame per frame: the heading of the foot's X axis at the
    most recent frame whose ankle speed was below ``stance_speed`` [m/s] (foot on the ground),
    held through swing - the definition of ``gaitflow.stickleg``, with the speed taken from
    the ankle positions (finite difference with the previous finite frame).

    The first finite frame counts as stance (no speed is known; recordings start standing).
    ``state = [has previous ankle, x, y, z, heading, heading known]`` and ``t_prev`` (1,)
    int64 (time of the previous ankle) carry across blocks.  Non-finite rows hold the heading.
    """
    n = ankle.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _stance_step(ankle[i, 0], ankle[i, 1], ankle[i, 2], foot_q[i, 0],
                              foot_q[i, 1], foot_q[i, 2], foot_q[i, 3], t_ns[i], state,
                              t_prev, stance_speed)
    return out


# --------------------------------------------------------------------------------------------
# the whole stage, three passes per block
# --------------------------------------------------------------------------------------------
CHUNK = 128
"""Frames per chunk of :func:`ccd_stage_nb` (its scratch holds one chunk, columns as rows)."""
_X_ROWS = 28
"""Rows of the input part of the scratch: target xyz, hip xyz, the raw foot, shank and thigh
quaternions, pelvis w and z, the warm-start knee (:func:`_hinge0`: angle, clamped, cos and sin
of its half), the closed-form first knee step (:func:`_knee_analytic`: angle, cos, sin) and
the valid flag."""
_R_ROWS = 41
"""Rows of the result part of the scratch (:func:`_fast_rows`)."""
N_WORK = _X_ROWS + _R_ROWS
"""Rows of the scratch of :func:`ccd_stage_nb`: ``work`` is (N_WORK, :data:`CHUNK`)."""


@kernel()
def _fast_consts(p):  # pragma: no cover - compiled
    """The constants of :func:`surely_inside_nb` for a packed ball joint as a tuple: axis,
    e1, e2, side sign, the 8 octant bounds and the two half-twist tangents (bounds that
    never accept when ``p`` has none).  Compiled once for its two calls (hip, ankle)."""
    n = int(p[P_N])
    f = P_BREAKS + 1 + 5 * n
    if p.shape[0] >= f + N_FAST:
        t = (p[f], p[f + 1], p[f + 2], p[f + 3], p[f + 4], p[f + 5], p[f + 6], p[f + 7],
             p[f + 8], p[f + 9])
    else:
        t = (-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 1.0, -1.0)
    return (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9]) + t


@kernel(error_model="numpy")
def _inside_bf(qw, qx, qy, qz, k):  # pragma: no cover - compiled
    """:func:`surely_inside_nb` without branches (the same operations, so the same decision),
    with the constants ``k`` of :func:`_fast_consts`: for the vectorised loop.

    This and the other ``_bf`` helpers are compiled once each and LLVM inlines them into
    :func:`_fast_rows` (its loop still vectorises: same stage time), instead of numba copying
    and typing their IR at every call site (``inline="always"``: 3 copies of this one);
    ``error_model="numpy"`` keeps a division from adding an exception branch to the loop."""
    ax, ay, az = k[0], k[1], k[2]
    d = qx * ax + qy * ay + qz * az
    neg = qw < 0.0
    w = _sel(neg, -qw, qw)
    d = _sel(neg, -d, d)
    ok = (w > 1e-6) & (d > k[18] * w) & (d < k[19] * w)
    ux, uy, uz = rotate_nb(qw, qx, qy, qz, ax, ay, az)
    c = ux * ax + uy * ay + uz * az
    cx = ay * uz - az * uy
    cy = az * ux - ax * uz
    cz = ax * uy - ay * ux
    s2 = cx * cx + cy * cy + cz * cz
    xe = ux * k[3] + uy * k[4] + uz * k[5]
    ye = (ux * k[6] + uy * k[7] + uz * k[8]) * k[9]
    neg_y = ye < 0.0
    odd = neg_y != (xe < 0.0)
    ay_ = abs(ye)
    ax_ = abs(xe)
    half = ((ay_ < ax_) & odd) | ((ay_ > ax_) & ~odd)
    # the octant's bound k[10 + 2 quad + half], quad = 2 neg_y + odd, as selects
    t_even = _sel(neg_y, _sel(half, k[15], k[14]), _sel(half, k[11], k[10]))
    t_odd = _sel(neg_y, _sel(half, k[17], k[16]), _sel(half, k[13], k[12]))
    t = _sel(odd, t_odd, t_even)
    return ok & (c > 0.0) & (s2 <= t * (c * c))


@kernel(error_model="numpy")
def _unit_bf(w, x, y, z):  # pragma: no cover - compiled
    """:func:`_unit` without branches."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    use = (n > 0.0) & (abs(n - 1.0) > 1e-15)
    return _sel(use, w / n, w), _sel(use, x / n, x), _sel(use, y / n, y), _sel(use, z / n, z)


@kernel(error_model="numpy")
def _align_bf(qw, qx, qy, qz, rw, rx, ry, rz):  # pragma: no cover - compiled
    """:func:`_align` without branches; also returns whether ``q`` was negated."""
    neg = qw * rw + qx * rx + qy * ry + qz * rz < 0.0
    return _sel(neg, -qw, qw), _sel(neg, -qx, qx), _sel(neg, -qy, qy), _sel(neg, -qz, qz), neg


@kernel(error_model="numpy")
def _fast_rows(X, R, m, lf, ls, lt, hk, ak, tol, max_iter):  # pragma: no cover - compiled
    """The common case of the CCD of :func:`ccd_stage_nb` (knee step analytic, warm start
    from the measured orientations) for frames ``0..m-1`` of a chunk, one loop without
    branches or calls that the compiler vectorises: the same operations as
    :func:`_ccd_start`, :func:`_ccd_iterate` and :func:`_ccd_finish`, so the same values.

    ``X`` (flat, rows of :data:`CHUNK`; a constant row length lets the compiler see that
    the rows do not overlap) holds the inputs (:data:`_X_ROWS`), ``R`` receives the
    result rows of :func:`_ccd_finish` (0..25), whether the foot still needs the exact
    ankle clamp (26), whether the frame needs the general code (27: a hip limit binds, the
    hip step is degenerate or a second iteration would run) and whether the shank was
    negated by the sign alignment (28), then the joint-angle arguments of the frame with the
    measured foot (29..40: :func:`gaitflow.kin.anatomy.joint_angle_args_nb`, the same
    operations).  ``hk``, ``ak``: :func:`_fast_consts` of the hip and the ankle."""
    for i in range(m):
        gx, gy, gz = X[i], X[1 * CHUNK + i], X[2 * CHUNK + i]
        hx, hy, hz = X[3 * CHUNK + i], X[4 * CHUNK + i], X[5 * CHUNK + i]
        f0w, f0x, f0y, f0z = _unit_bf(X[6 * CHUNK + i], X[7 * CHUNK + i], X[8 * CHUNK + i], X[9 * CHUNK + i])
        s0w, s0x, s0y, s0z = _unit_bf(X[10 * CHUNK + i], X[11 * CHUNK + i], X[12 * CHUNK + i],
                                   X[13 * CHUNK + i])
        t0w, t0x, t0y, t0z = _unit_bf(X[14 * CHUNK + i], X[15 * CHUNK + i], X[16 * CHUNK + i],
                                   X[17 * CHUNK + i])
        pw = X[18 * CHUNK + i]
        px = 0.0
        py = 0.0
        pz = X[19 * CHUNK + i]
        phi0, pc0, ch0, sh0 = X[20 * CHUNK + i], X[21 * CHUNK + i], X[22 * CHUNK + i], X[23 * CHUNK + i]
        phi1, ch1, sh1 = X[24 * CHUNK + i], X[25 * CHUNK + i], X[26 * CHUNK + i]
        # start (_ccd_start): the thigh inside the hip limits, the leg
        rw, rx, ry, rz = mul_nb(pw, -px, -py, -pz, t0w, t0x, t0y, t0z)
        in0 = _inside_bf(rw, rx, ry, rz, hk)
        kx, ky, kz = _knee_pos(hx, hy, hz, t0w, t0x, t0y, t0z, lt)
        s1w, s1x, s1y, s1z, e0x, e0y, e0z = _shank_ankle(t0w, t0x, t0y, t0z, ch0, sh0, kx,
                                                         ky, kz, ls)
        err0 = math.sqrt((e0x - gx) ** 2 + (e0y - gy) ** 2 + (e0z - gz) ** 2)
        # iteration 1, knee step (closed form)
        s2w, s2x, s2y, s2z, e1x, e1y, e1z = _shank_ankle(t0w, t0x, t0y, t0z, ch1, sh1, kx,
                                                         ky, kz, ls)
        err1 = math.sqrt((e1x - gx) ** 2 + (e1y - gy) ** 2 + (e1z - gz) ** 2)
        # hip step (from_two_vectors_nb, its ordinary case)
        ux, uy, uz = e1x - hx, e1y - hy, e1z - hz
        vx, vy, vz = gx - hx, gy - hy, gz - hz
        nu = math.sqrt(ux * ux + uy * uy + uz * uz)
        nv = math.sqrt(vx * vx + vy * vy + vz * vz)
        w = nu * nv + ux * vx + uy * vy + uz * vz
        x = uy * vz - uz * vy
        y = uz * vx - ux * vz
        z = ux * vy - uy * vx
        degenerate = (nu < _EPS) | (nv < _EPS) | (w < 1e-9 * nu * nv)
        nn = math.sqrt(w * w + x * x + y * y + z * z)
        qw, qx, qy, qz = w / nn, x / nn, y / nn, z / nn
        t2w, t2x, t2y, t2z = mul_nb(qw, qx, qy, qz, t0w, t0x, t0y, t0z)
        nq = math.sqrt(t2w * t2w + t2x * t2x + t2y * t2y + t2z * t2z)
        t2w, t2x, t2y, t2z = t2w / nq, t2x / nq, t2y / nq, t2z / nq
        rw, rx, ry, rz = mul_nb(pw, -px, -py, -pz, t2w, t2x, t2y, t2z)
        in2 = _inside_bf(rw, rx, ry, rz, hk)
        k2x, k2y, k2z = _knee_pos(hx, hy, hz, t2w, t2x, t2y, t2z, lt)
        s3w, s3x, s3y, s3z, e2x, e2y, e2z = _shank_ankle(t2w, t2x, t2y, t2z, ch1, sh1, k2x,
                                                         k2y, k2z, ls)
        err2 = math.sqrt((e2x - gx) ** 2 + (e2y - gy) ** 2 + (e2z - gz) ** 2)
        done2 = (err2 < tol) | (err0 - err2 < STALL_M) | (max_iter == 1)
        case0 = err0 < tol
        case1 = (err0 >= tol) & (err1 < tol)
        case2 = (err0 >= tol) & (err1 >= tol)
        ok = in0 & (case0 | case1 | (case2 & done2 & in2 & ~degenerate))
        # the final state
        tw, tx, ty, tz = (_sel(case2, t2w, t0w), _sel(case2, t2x, t0x), _sel(case2, t2y, t0y),
                          _sel(case2, t2z, t0z))
        kx, ky, kz = _sel(case2, k2x, kx), _sel(case2, k2y, ky), _sel(case2, k2z, kz)
        sw = _sel(case2, s3w, _sel(case1, s2w, s1w))
        sx = _sel(case2, s3x, _sel(case1, s2x, s1x))
        sy = _sel(case2, s3y, _sel(case1, s2y, s1y))
        sz = _sel(case2, s3z, _sel(case1, s2z, s1z))
        ex = _sel(case2, e2x, _sel(case1, e1x, e0x))
        ey = _sel(case2, e2y, _sel(case1, e1y, e0y))
        ez = _sel(case2, e2z, _sel(case1, e1z, e0z))
        err = _sel(case2, err2, _sel(case1, err1, err0))
        phi = _sel(case0, phi0, phi1)
        # finish (_ccd_finish): the foot, the toe, the signs
        rw, rx, ry, rz = mul_nb(sw, -sx, -sy, -sz, f0w, f0x, f0y, f0z)
        ina = _inside_bf(rw, rx, ry, rz, ak)
        ox, oy, oz = rotate_nb(f0w, f0x, f0y, f0z, lf, 0.0, 0.0)
        tw, tx, ty, tz, neg_t = _align_bf(tw, tx, ty, tz, t0w, t0x, t0y, t0z)
        sw, sx, sy, sz, neg_s = _align_bf(sw, sx, sy, sz, s0w, s0x, s0y, s0z)
        R[i] = ex
        R[1 * CHUNK + i] = ey
        R[2 * CHUNK + i] = ez
        R[3 * CHUNK + i] = ex + ox
        R[4 * CHUNK + i] = ey + oy
        R[5 * CHUNK + i] = ez + oz
        R[6 * CHUNK + i] = kx
        R[7 * CHUNK + i] = ky
        R[8 * CHUNK + i] = kz
        R[9 * CHUNK + i] = f0w
        R[10 * CHUNK + i] = f0x
        R[11 * CHUNK + i] = f0y
        R[12 * CHUNK + i] = f0z
        R[13 * CHUNK + i] = sw
        R[14 * CHUNK + i] = sx
        R[15 * CHUNK + i] = sy
        R[16 * CHUNK + i] = sz
        R[17 * CHUNK + i] = tw
        R[18 * CHUNK + i] = tx
        R[19 * CHUNK + i] = ty
        R[20 * CHUNK + i] = tz
        R[21 * CHUNK + i] = phi
        R[22 * CHUNK + i] = _sel(case0, 0.0, 1.0)
        R[23 * CHUNK + i] = err
        R[24 * CHUNK + i] = err0
        R[25 * CHUNK + i] = _sel((pc0 > 0.5) | (err >= tol), 1.0, 0.0)
        R[26 * CHUNK + i] = _sel(ina, 0.0, 1.0)
        R[27 * CHUNK + i] = _sel(ok, 0.0, 1.0)
        R[28 * CHUNK + i] = _sel(neg_s, 1.0, 0.0)
        # the joint-angle arguments (gaitflow.kin.anatomy.joint_angle_args_nb, the same operations)
        hw, hx_, hy_, hz_ = _rel_nb(pw, px, py, pz, tw, tx, ty, tz)
        h0, h1, h2, h3, h4 = _euler_args_nb(hw, hx_, hy_, hz_)
        kw, kx_, ky_, kz_ = _rel_nb(tw, tx, ty, tz, sw, sx, sy, sz)
        kw, kx_, ky_, kz_ = _normalize4_nb(kw, kx_, ky_, kz_)
        aw, ax_, ay_, az_ = _rel_nb(sw, sx, sy, sz, f0w, f0x, f0y, f0z)
        a0, a1, a2, a3, a4 = _euler_args_nb(aw, ax_, ay_, az_)
        R[29 * CHUNK + i] = h0
        R[30 * CHUNK + i] = a0
        R[31 * CHUNK + i] = h1
        R[32 * CHUNK + i] = a1
        R[33 * CHUNK + i] = 2 * (kx_ * kz_ + kw * ky_)
        R[34 * CHUNK + i] = h2
        R[35 * CHUNK + i] = a2
        R[36 * CHUNK + i] = 1 - 2 * (kx_ * kx_ + ky_ * ky_)
        R[37 * CHUNK + i] = h3
        R[38 * CHUNK + i] = a3
        R[39 * CHUNK + i] = h4
        R[40 * CHUNK + i] = a4


@kernel("(f8[:, ::1], i8[::1], i8, f8, f8[::1], i8[::1], f8[:, ::1], f8[::1], f8, "
        "f8[::1], f8[::1], f8, f8, f8[::1], f8, i8, b1, b1, f8[::1], f8[:, ::1], "
        "f8[:, ::1], f8[::1], f8[:, ::1])",
        cost=9.6)
def ccd_stage_nb(skel, t_ns, heading, stance_speed, sstate, t_prev, ring, hstate, min_travel,
                 lengths, hipp, knee_lo, knee_hi, ankp, tol, max_iter, warm_previous,
                 analytic, state, out_skel, ang_args, diag, work):  # pragma: no cover
    """What ``gaitflow.ccd`` does to an (n, 24) SKELETON block ``skel`` at times ``t_ns``: per
    frame the pelvis heading (``heading`` = 0 ``last_stance`` with
    :func:`stance_heading_nb`'s state ``sstate, t_prev``; 1 ``hip_travel`` with
    :func:`pelvis_heading_nb`'s ``ring, hstate``; 2 ``fixed``), the upright pelvis frame
    ``[cos(yaw/2), 0, 0, sin(yaw/2)]``, the CCD of :func:`ccd_block_nb` (``state`` its warm
    start), and the joint angles of the adjusted leg.

    ``out_skel`` (n, 24) receives the adjusted skeleton and ``ang_args`` (12, n) the argument
    table of :func:`gaitflow.kin.anatomy.joint_angles` (:func:`gaitflow.kin.anatomy.joint_angle_args_nb`;
    :func:`gaitflow.kin.anatomy.angles_from_args` turns it into the angles with numpy's vectorised
    ``arcsin``/``arctan2``, 5-10 times faster than the C library's one at a time).
    Frames with a non-finite value, a zero quaternion or no heading give NaN rows.
    ``diag`` (6,) accumulates :data:`DIAG`: frames, frames solved, frames clamped or missed,
    frames whose ankle missed ``tol``, the largest remaining error [m] and the total
    iterations.  ``work`` (:data:`N_WORK`, :data:`CHUNK`) is scratch.

    The block goes in chunks of :data:`CHUNK` frames, each in three passes.  The first
    computes everything that needs a trigonometric function and depends on the frame's input
    only (the heading, the pelvis frame, the warm-start knee angle and the closed-form first
    knee step, with their half-angle cosines and sines) and lays the chunk's inputs out as
    rows.  The second (:func:`_fast_rows`, with the default ``knee_step: analytic`` and
    ``warm_start: measured``) runs the common case of the CCD, a knee step and a hip step
    with no hip limit binding, for all the chunk's frames at once in a vectorised loop.  The
    third takes each frame's result from it, or for the frames it could not do (and always
    with other settings) runs the general code (:func:`_ccd_start`, :func:`_ccd_iterate`,
    :func:`_ccd_finish`), clamps the feet the ankle limits reach (:func:`clamp_ball_nb`),
    writes the outputs and the diagnostics and lays the segment orientations out as rows
    (``seg``).  Finally the joint-angle arguments are formed from those rows in vectorised
    loops (:func:`gaitflow.kin.anatomy.joint_angle_args_rows`).  Every value is computed by the
    same operations as in :func:`ccd_block_nb` and :func:`gaitflow.kin.anatomy.joint_angles`, so
    the results are bit-identical; the split keeps the C library's trigonometric functions
    out of the main loop and lets the compiler vectorise the CCD's common case and the
    joint-angle arithmetic.
    """
    skel, t_ns, sstate, t_prev, ring, hstate = (_borrow(skel), _borrow(t_ns), _borrow(sstate),
                                                _borrow(t_prev), _borrow(ring), _borrow(hstate))
    hipp, ankp, state, out_skel, ang_args, diag = (_borrow(hipp), _borrow(ankp),
                                                   _borrow(state), _borrow(out_skel),
                                                   _borrow(ang_args), _borrow(diag))
    work = _borrow(work)
    n = skel.shape[0]
    C = CHUNK
    if work.shape[0] != N_WORK or work.shape[1] != CHUNK:
        raise ValueError("ccd_stage_nb: work must be (N_WORK, CHUNK)")
    X = _borrow(work[:_X_ROWS])
    R = _borrow(work[_X_ROWS:])
    Xf = _borrow(work[:_X_ROWS].reshape(_X_ROWS * CHUNK))
    Rf = _borrow(work[_X_ROWS:].reshape(_R_ROWS * CHUNK))
    lengths_t = (lengths[0], lengths[1], lengths[2])
    fast = analytic and not warm_previous and max_iter >= 1
    hk = _fast_consts(hipp)
    ak = _fast_consts(ankp)
    last_yaw = np.nan  # the heading is held through swing: its frame is reused, not recomputed
    pw = 1.0
    pz = 0.0
    for c0 in range(0, n, C):
        m = min(C, n - c0)
        # -- pass 1: heading, validity, pelvis frame, knee angles (the trigonometry), rows
        for k in range(m):
            i = c0 + k
            if heading == 0:
                yaw = _stance_step(skel[i, 0], skel[i, 1], skel[i, 2], skel[i, 12],
                                   skel[i, 13], skel[i, 14], skel[i, 15], t_ns[i], sstate,
                                   t_prev, stance_speed)
            elif heading == 1:
                yaw = _travel_step(skel[i, 9], skel[i, 10], skel[i, 12], skel[i, 13],
                                   skel[i, 14], skel[i, 15], ring, hstate, min_travel)
            else:
                yaw = 0.0
            if not (_row_valid(skel, i) and math.isfinite(yaw)):
                X[27, k] = 0.0
                continue
            if yaw != last_yaw or math.copysign(1.0, yaw) != math.copysign(1.0, last_yaw):
                pw = math.cos(0.5 * yaw)
                pz = math.sin(0.5 * yaw)
                last_yaw = yaw
            X[27, k] = 1.0
            for j in range(3):
                X[j, k] = skel[i, j]
                X[3 + j, k] = skel[i, 9 + j]
            for j in range(12):
                X[6 + j, k] = skel[i, 12 + j]
            X[18, k] = pw
            X[19, k] = pz
            if warm_previous:
                X[20, k] = np.nan
            else:
                k0 = _hinge0(_unit(skel[i, 20], skel[i, 21], skel[i, 22], skel[i, 23]),
                             _unit(skel[i, 16], skel[i, 17], skel[i, 18], skel[i, 19]),
                             knee_lo, knee_hi)
                X[20, k], X[21, k], X[22, k], X[23, k] = k0
            if analytic and max_iter > 0:
                k1 = _knee_analytic((skel[i, 9], skel[i, 10], skel[i, 11]),
                                    (skel[i, 0], skel[i, 1], skel[i, 2]), lengths_t, knee_lo,
                                    knee_hi)
                X[24, k], X[25, k], X[26, k] = k1
            else:
                X[24, k] = np.nan
        # -- pass 2: the common case of the CCD, vectorised
        if fast:
            _fast_rows(Xf, Rf, m, lengths_t[0], lengths_t[1], lengths_t[2], hk, ak, tol,
                       max_iter)
        # -- pass 3: the fast results as output rows, then the other frames, the ankle
        # clamps, the diagnostics
        if fast:
            for j in range(JOINT_ANGLE_ARGS):
                for k in range(m):
                    ang_args[j, c0 + k] = R[29 + j, k]
            for k in range(m):
                i = c0 + k
                for j in range(9):
                    out_skel[i, j] = R[j, k]
                for j in range(3):
                    out_skel[i, 9 + j] = X[3 + j, k]
                for j in range(12):
                    out_skel[i, 12 + j] = R[9 + j, k]
        for k in range(m):
            i = c0 + k
            if X[27, k] < 0.5:
                for j in range(24):
                    out_skel[i, j] = np.nan
                for j in range(JOINT_ANGLE_ARGS):
                    ang_args[j, i] = np.nan
                continue
            if fast and R[27, k] < 0.5:
                if R[26, k] > 0.5:
                    _fix_foot(R, k, X[18, k], X[19, k], lengths_t[0], ankp, out_skel, ang_args, i)
                for j in range(5):
                    state[1 + j] = R[17 + j, k]
                flag = R[25, k]
                err = R[23, k]
                its = R[22, k]
            else:
                r = _general_frame(skel, i, X[18, k], X[19, k], lengths_t, hipp, knee_lo,
                                   knee_hi, ankp, tol, max_iter, warm_previous, analytic, state,
                                   (X[20, k], X[21, k], X[22, k], X[23, k]),
                                   (X[24, k], X[25, k], X[26, k]))
                for j in range(9):
                    out_skel[i, j] = r[j]
                out_skel[i, 9] = skel[i, 9]
                out_skel[i, 10] = skel[i, 10]
                out_skel[i, 11] = skel[i, 11]
                for j in range(12, 24):
                    out_skel[i, j] = r[j - 3]
                _angle_args(X[18, k], X[19, k], r[17], r[18], r[19], r[20], r[13], r[14],
                            r[15], r[16], r[9], r[10], r[11], r[12], ang_args, i)
                state[1], state[2], state[3], state[4] = r[17], r[18], r[19], r[20]
                state[5] = r[21]
                flag = r[25]
                err = r[23]
                its = r[22]
            state[0] = 1.0
            diag[1] += 1.0
            if flag > 0.5:
                diag[2] += 1.0
            if err >= tol:
                diag[3] += 1.0
            if err > diag[4]:
                diag[4] = err
            diag[5] += its
    diag[0] += n


@kernel()
def _general_frame(skel, i, pw, pz, lengths_t, hipp, knee_lo, knee_hi, ankp, tol, max_iter,
                   warm_previous, analytic, state, knee0, knee1):  # pragma: no cover
    """The CCD of row ``i`` by the general code (:func:`_ccd_start`, :func:`_ccd_iterate`,
    :func:`_ccd_finish`), as :func:`ccd_block_nb` does it, with the pelvis frame and the knee
    angles of the first pass.  A function of its own: the frames that need it are few, and
    inlined into the main loop it would make the compiler keep its many values alive there."""
    qp = (pw, 0.0, 0.0, pz)
    qf0 = _unit(skel[i, 12], skel[i, 13], skel[i, 14], skel[i, 15])
    qs0 = _unit(skel[i, 16], skel[i, 17], skel[i, 18], skel[i, 19])
    qt0 = _unit(skel[i, 20], skel[i, 21], skel[i, 22], skel[i, 23])
    hip = (skel[i, 9], skel[i, 10], skel[i, 11])
    target = (skel[i, 0], skel[i, 1], skel[i, 2])
    init = np.nan
    if warm_previous and state[0] > 0.5:
        qt0 = (state[1], state[2], state[3], state[4])
        init = state[5]
    st = _ccd_start(hip, qp, qt0, qs0, target, lengths_t, hipp, knee_lo, knee_hi, init, knee0)
    st = _ccd_iterate(st, hip, qp, target, lengths_t, hipp, knee_lo, knee_hi, tol, max_iter,
                      analytic, knee1)
    return _ccd_finish(st, qt0, qs0, qf0, lengths_t[0], ankp, tol)


@kernel()
def _fix_foot(R, k, pw, pz, lf, ankp, out_skel, ang_args, i):  # pragma: no cover - compiled
    """Frame ``k`` of a chunk done by :func:`_fast_rows` whose foot its fast test could not
    accept: the exact ankle clamp of the measured foot relative to the shank before its sign
    alignment, as at the end of :func:`_ccd_finish`; if it moves the foot, the foot, the toe,
    the flag and the joint-angle arguments of output row ``i`` are redone."""
    f0w, f0x, f0y, f0z = R[9, k], R[10, k], R[11, k], R[12, k]
    sw, sx, sy, sz = R[13, k], R[14, k], R[15, k], R[16, k]  # after the sign alignment
    uw, ux, uy, uz = sw, sx, sy, sz
    if R[28, k] > 0.5:
        uw, ux, uy, uz = -sw, -sx, -sy, -sz
    rw, rx, ry, rz = mul_nb(uw, -ux, -uy, -uz, f0w, f0x, f0y, f0z)
    cw, cx, cy, cz, fchanged = clamp_ball_nb(rw, rx, ry, rz, ankp)
    if not fchanged:
        return
    fw, fx, fy, fz = mul_nb(uw, ux, uy, uz, cw, cx, cy, cz)
    ox, oy, oz = rotate_nb(fw, fx, fy, fz, lf, 0.0, 0.0)
    out_skel[i, 3] = R[0, k] + ox
    out_skel[i, 4] = R[1, k] + oy
    out_skel[i, 5] = R[2, k] + oz
    out_skel[i, 12], out_skel[i, 13], out_skel[i, 14], out_skel[i, 15] = fw, fx, fy, fz
    R[25, k] = 1.0
    _angle_args(pw, pz, R[17, k], R[18, k], R[19, k], R[20, k], sw, sx, sy, sz, fw, fx, fy, fz,
                ang_args, i)


@kernel(error_model="numpy")
def _angle_args(pw, pz, tw, tx, ty, tz, sw, sx, sy, sz, fw, fx, fy, fz, args,
                i):  # pragma: no cover - compiled
    """:func:`gaitflow.kin.anatomy.joint_angle_args_nb` of the upright pelvis frame
    ``(pw, 0, 0, pz)``: one compiled function for the two paths of :func:`ccd_stage_nb` that
    need it for a few frames (general frames, moved feet), instead of a copy inlined into
    each."""
    joint_angle_args_nb(pw, 0.0, 0.0, pz, tw, tx, ty, tz, sw, sx, sy, sz, fw, fx, fy, fz, args, i)
