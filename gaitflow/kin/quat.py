"""Quaternion helpers in the gaitflow convention (see ``docs/conventions.md``).

Quaternions are ``[w, x, y, z]`` (scalar first), Hamilton product, unit norm, and *active*:
``q`` rotates a vector from the sensor (or segment) frame into the world frame,
``v_world = q * v_sensor * conj(q)``.  Composition: ``q_a_to_c = q_b_to_c * q_a_to_b``.

Three layers:

* the numpy-API functions (:func:`mul`, :func:`rotate`, :func:`to_matrix`, ...) broadcast over
  leading axes (``(..., 4)``).  When every operand is a stack of rows with the result's
  leading shape or a single row (``(4,)``, ``(1, 4)``, or one row broadcast with stride 0 as
  ``np.broadcast_to`` makes it), they run one compiled pass over the data (the ``*_array``
  kernels) instead of the ~10 numpy passes and temporaries of the formulas; any other
  broadcast falls back to the numpy formulas (``_mul_np``, ``_rotate_np`` ...), which are the
  definition.  The kernels evaluate the same expressions in the same order and leave
  ``arccos``/``arctan2`` to numpy's vectorised functions, so the results are bit-identical
  (``tests/test_quat_anatomy.py``; speed: ``benchmarks/bench_quat.py``);
* the ``*_array`` kernels: numba-compiled loops over ``(n, 4)`` / ``(n, 3)`` float64
  C-contiguous arrays, an operand of one row broadcast against ``n`` rows;
* the ``*_nb`` functions: numba-compiled scalar versions for use inside compiled loops.

Every kernel compiles on first use and is cached on disk (``cache=True``); importing this
module compiles nothing.
"""
from __future__ import annotations

import math

import numpy as np

from gaitflow.kin.jit import kernel

__all__ = ["mul", "conj", "rotate", "from_axis_angle", "to_matrix", "from_matrix", "normalize",
           "angle", "identity", "mul_nb", "rotate_nb", "from_two_vectors", "yaw_of",
           "from_rotvec", "to_rotvec", "tilt_angle",
           "mul_array", "conj_array", "rotate_array", "normalize_array", "to_matrix_array",
           "angle_array", "tilt_angle_array", "yaw_array", "from_axis_angle_array",
           "from_rotvec_array", "to_rotvec_array"]


_SIGN = np.array([1.0, -1.0, -1.0, -1.0])
_X = np.array([1.0, 0.0, 0.0])


# --------------------------------------------------------------------------------------------
# scalar kernels (for compiled loops)
# --------------------------------------------------------------------------------------------
@kernel(inline="always")
def mul_nb(pw, px, py, pz, qw, qx, qy, qz):  # pragma: no cover - compiled
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


@kernel(inline="always")
def rotate_nb(qw, qx, qy, qz, vx, vy, vz):  # pragma: no cover - compiled
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty),
            vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


@kernel(inline="always")
def _normalize4_nb(w, x, y, z):  # pragma: no cover - compiled
    """``q / |q|`` with ``|q|`` summed in numpy's order (``np.linalg.norm`` over the last axis)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


# --------------------------------------------------------------------------------------------
# array kernels: (n, 4) / (n, 3) float64 C-contiguous; an operand of 1 row is broadcast
# --------------------------------------------------------------------------------------------
@kernel("(f8[:, ::1], f8[:, ::1], f8[:, ::1])", cost=0.25, error_model="numpy")
def mul_array(p, q, out):  # pragma: no cover - compiled
    """``out[i] = p[i] * q[i]`` (Hamilton product) for (m, 4) arrays, m = n or 1."""
    sp = 1 if p.shape[0] > 1 else 0
    sq = 1 if q.shape[0] > 1 else 0
    for i in range(out.shape[0]):
        a = i * sp
        b = i * sq
        w, x, y, z = mul_nb(p[a, 0], p[a, 1], p[a, 2], p[a, 3], q[b, 0], q[b, 1], q[b, 2], q[b, 3])
        out[i, 0] = w
        out[i, 1] = x
        out[i, 2] = y
        out[i, 3] = z


@kernel("(f8[:, ::1], f8[:, ::1])", cost=0.15, error_model="numpy")
def conj_array(q, out):  # pragma: no cover - compiled
    """``out[i] = conj(q[i])`` (the products ``q * [1, -1, -1, -1]`` of :func:`conj`)."""
    for i in range(q.shape[0]):
        out[i, 0] = q[i, 0] * 1.0
        out[i, 1] = q[i, 1] * -1.0
        out[i, 2] = q[i, 2] * -1.0
        out[i, 3] = q[i, 3] * -1.0


@kernel("(f8[:, ::1], f8[:, ::1], f8[:, ::1])", cost=0.25, error_model="numpy")
def rotate_array(q, v, out):  # pragma: no cover - compiled
    """``out[i] = q[i] v[i] q[i]*`` for q (m, 4), v (k, 3), m and k = n or 1."""
    sq = 1 if q.shape[0] > 1 else 0
    sv = 1 if v.shape[0] > 1 else 0
    for i in range(out.shape[0]):
        a = i * sq
        b = i * sv
        x, y, z = rotate_nb(q[a, 0], q[a, 1], q[a, 2], q[a, 3], v[b, 0], v[b, 1], v[b, 2])
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = z


@kernel(error_model="numpy")
def normalize_array(q, out):  # pragma: no cover - compiled
    """``out[i] = q[i] / |q[i]|`` for (n, 4) (a zero row gives NaN, as numpy)."""
    for i in range(q.shape[0]):
        w, x, y, z = _normalize4_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        out[i, 0] = w
        out[i, 1] = x
        out[i, 2] = y
        out[i, 3] = z


@kernel("(f8[:, ::1], f8[:, :, ::1])", cost=0.4, error_model="numpy")
def to_matrix_array(q, out):  # pragma: no cover - compiled
    """Rotation matrices ``out`` (n, 3, 3) of the (normalised) quaternions ``q`` (n, 4)."""
    for i in range(q.shape[0]):
        w, x, y, z = _normalize4_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        out[i, 0, 0] = 1 - 2 * (y * y + z * z)
        out[i, 0, 1] = 2 * (x * y - w * z)
        out[i, 0, 2] = 2 * (x * z + w * y)
        out[i, 1, 0] = 2 * (x * y + w * z)
        out[i, 1, 1] = 1 - 2 * (x * x + z * z)
        out[i, 1, 2] = 2 * (y * z - w * x)
        out[i, 2, 0] = 2 * (x * z - w * y)
        out[i, 2, 1] = 2 * (y * z + w * x)
        out[i, 2, 2] = 1 - 2 * (x * x + y * y)


@kernel(error_model="numpy")
def angle_array(p, q, out):  # pragma: no cover - compiled
    """``out[i] = clip(|p[i] . q[i]|, 0, 1)`` for (m, 4) arrays, m = n or 1: the cosine of half
    the rotation angle between ``p`` and ``q`` (:func:`angle` takes ``2 arccos`` of it)."""
    sp = 1 if p.shape[0] > 1 else 0
    sq = 1 if q.shape[0] > 1 else 0
    for i in range(out.shape[0]):
        a = i * sp
        b = i * sq
        d = abs(p[a, 0] * q[b, 0] + p[a, 1] * q[b, 1] + p[a, 2] * q[b, 2] + p[a, 3] * q[b, 3])
        if d > 1.0:
            d = 1.0
        elif d < 0.0:
            d = 0.0
        out[i] = d


@kernel(error_model="numpy")
def tilt_angle_array(p, q, out):  # pragma: no cover - compiled
    """``out[i]`` = the clipped cosine of the angle between the world up axes seen from
    ``p[i]`` and ``q[i]`` (:func:`tilt_angle` takes ``arccos`` of it)."""
    sp = 1 if p.shape[0] > 1 else 0
    sq = 1 if q.shape[0] > 1 else 0
    for i in range(out.shape[0]):
        a = i * sp
        b = i * sq
        ax, ay, az = rotate_nb(p[a, 0] * 1.0, p[a, 1] * -1.0, p[a, 2] * -1.0, p[a, 3] * -1.0,
                               0.0, 0.0, 1.0)
        bx, by, bz = rotate_nb(q[b, 0] * 1.0, q[b, 1] * -1.0, q[b, 2] * -1.0, q[b, 3] * -1.0,
                               0.0, 0.0, 1.0)
        d = ax * bx + ay * by + az * bz
        if d > 1.0:
            d = 1.0
        elif d < -1.0:
            d = -1.0
        out[i] = d


@kernel(error_model="numpy")
def yaw_array(q, axis, out):  # pragma: no cover - compiled
    """``out[0, i], out[1, i]`` = world y and x of the sensor-frame ``axis`` (1, 3) or (n, 3)
    rotated by ``q[i]`` (n, 4): :func:`yaw_of` takes ``arctan2`` of them."""
    sa = 1 if axis.shape[0] > 1 else 0
    for i in range(q.shape[0]):
        b = i * sa
        x, y, z = rotate_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3], axis[b, 0], axis[b, 1], axis[b, 2])
        out[0, i] = y
        out[1, i] = x


@kernel(error_model="numpy")
def from_axis_angle_array(axis, ang, out):  # pragma: no cover - compiled
    """Quaternions ``out`` (n, 4) of rotations by ``ang`` (m,) [rad] about ``axis`` (k, 3),
    m and k = n or 1 (:func:`from_axis_angle`)."""
    sx = 1 if axis.shape[0] > 1 else 0
    sa = 1 if ang.shape[0] > 1 else 0
    for i in range(out.shape[0]):
        b = i * sx
        ux, uy, uz = axis[b, 0], axis[b, 1], axis[b, 2]
        n = math.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux / n, uy / n, uz / n
        half = 0.5 * ang[i * sa]
        s = math.sin(half)
        out[i, 0] = math.cos(half)
        out[i, 1] = s * ux
        out[i, 2] = s * uy
        out[i, 3] = s * uz


@kernel(error_model="numpy")
def from_rotvec_array(rv, out):  # pragma: no cover - compiled
    """Quaternions ``out`` (n, 4) of rotation vectors ``rv`` (n, 3) [rad] (:func:`from_rotvec`)."""
    for i in range(rv.shape[0]):
        x, y, z = rv[i, 0], rv[i, 1], rv[i, 2]
        ang = math.sqrt(x * x + y * y + z * z)
        half = 0.5 * ang
        k = math.sin(half) / ang if ang > 1e-12 else 0.5
        out[i, 0] = math.cos(half)
        out[i, 1] = k * x
        out[i, 2] = k * y
        out[i, 3] = k * z


@kernel("(f8[:, ::1], f8[:, ::1], f8[::1])", cost=0.2, error_model="numpy")
def to_rotvec_array(q, qn, s):  # pragma: no cover - compiled
    """First pass of :func:`to_rotvec`: ``qn`` (n, 4) the normalised ``q`` in the hemisphere
    ``w >= 0`` and ``s`` (n,) the norm of its vector part."""
    for i in range(q.shape[0]):
        w, x, y, z = _normalize4_nb(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        if w < 0:
            w, x, y, z = -w, -x, -y, -z
        qn[i, 0] = w
        qn[i, 1] = x
        qn[i, 2] = y
        qn[i, 3] = z
        s[i] = math.sqrt(x * x + y * y + z * z)


@kernel("(f8[:, ::1], f8[::1], f8[::1], f8[:, ::1])", cost=0.15, error_model="numpy")
def _rotvec_finish(qn, s, ang, out):  # pragma: no cover - compiled
    """Second pass of :func:`to_rotvec`: ``out = k * qn[:, 1:]`` with ``k = ang / s`` (2 for
    ``s <= 1e-12``), ``ang = 2 arctan2(s, w)``."""
    for i in range(qn.shape[0]):
        k = ang[i] / s[i] if s[i] > 1e-12 else 2.0
        out[i, 0] = k * qn[i, 1]
        out[i, 1] = k * qn[i, 2]
        out[i, 2] = k * qn[i, 3]


# --------------------------------------------------------------------------------------------
# dispatch: which operands the kernels take
# --------------------------------------------------------------------------------------------
def _rows(a: np.ndarray, k: int) -> tuple[np.ndarray, tuple[int, ...]] | None:
    """``a`` (..., k) float64 as kernel rows: ``(rows, lead)`` with ``rows`` an (m, k)
    C-contiguous array and ``lead = a.shape[:-1]``; ``m = prod(lead)``, or ``m = 1`` for a
    single row (``(k,)``) or one row broadcast over ``lead`` with stride 0
    (``np.broadcast_to``).  None when the kernels cannot take it (another width, or a
    non-contiguous array of more than 2 dimensions)."""
    if a.dtype != np.float64 or a.ndim == 0 or a.shape[-1] != k:
        return None
    if a.ndim == 1:
        return (a if a.flags.c_contiguous else np.ascontiguousarray(a)).reshape(1, k), ()
    lead = a.shape[:-1]
    if a.ndim == 2:
        if a.shape[0] > 1 and a.strides[0] == 0:  # a copy: a broadcast view is read-only,
            return np.array(a[:1]), lead            # and numba compiles read-only arrays apart
        return (a if a.flags.c_contiguous else np.ascontiguousarray(a)), lead
    if a.flags.c_contiguous:
        return a.reshape(-1, k), lead
    return None


def _full_rows(a: np.ndarray, k: int) -> np.ndarray | None:
    """``a`` (..., k) float64 as (prod(lead), k) C-contiguous rows for a one-operand kernel,
    or None (see :func:`_rows`)."""
    r = _rows(a, k)
    if r is None:
        return None
    rows, lead = r
    n = math.prod(lead)
    if rows.shape[0] != n and lead:
        rows = np.ascontiguousarray(np.broadcast_to(rows, (n, k)))
    return rows


def _pair(a: np.ndarray, ka: int, b: np.ndarray, kb: int
          ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], int] | None:
    """Kernel rows of two operands, the broadcast leading shape of the result and its row
    count, or None when numpy has to do it (each operand must be full rows of the result's
    leading shape or a single row)."""
    ra = _rows(a, ka)
    if ra is None:
        return None
    rb = _rows(b, kb)
    if rb is None:
        return None
    (xa, la), (xb, lb) = ra, rb
    if la == lb:
        lead = la
    else:
        try:
            lead = np.broadcast_shapes(la, lb)
        except ValueError:
            return None
        if (xa.shape[0] != 1 and la != lead) or (xb.shape[0] != 1 and lb != lead):
            return None
    return xa, xb, lead, math.prod(lead)


# --------------------------------------------------------------------------------------------
# the numpy formulas (the definition; any broadcast)
# --------------------------------------------------------------------------------------------
def _normalize_np(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _conj_np(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) * _SIGN


def _mul_np(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def _rotate_np(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _from_axis_angle_np(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def _from_rotvec_np(rv: np.ndarray) -> np.ndarray:
    rv = np.asarray(rv, float)
    ang = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * ang
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(ang > 1e-12, np.sin(half) / np.where(ang > 0, ang, 1.0), 0.5)
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def _to_rotvec_np(q: np.ndarray) -> np.ndarray:
    q = _normalize_np(q)
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, q[..., :1])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, ang / np.where(s > 0, s, 1.0), 2.0)
    return k * q[..., 1:]


def _angle_np(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    d = np.abs(np.sum(np.asarray(p, float) * np.asarray(q, float), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def _tilt_angle_np(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    a = _rotate_np(_conj_np(p), z)
    b = _rotate_np(_conj_np(q), z)
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def _yaw_of_np(q: np.ndarray, axis: np.ndarray = _X) -> np.ndarray:
    v = _rotate_np(q, np.broadcast_to(axis, np.shape(q)[:-1] + (3,)))
    return np.arctan2(v[..., 1], v[..., 0])


def _to_matrix_np(q: np.ndarray) -> np.ndarray:
    q = _normalize_np(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


# --------------------------------------------------------------------------------------------
# the public numpy API
# --------------------------------------------------------------------------------------------
def identity(n: int | None = None) -> np.ndarray:
    """The identity quaternion ``[1, 0, 0, 0]``, or ``n`` of them (n, 4)."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    return q if n is None else np.tile(q, (n, 1))


def normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` over the last axis (any width; a zero row gives NaN)."""
    q = np.asarray(q, float)
    rows = _full_rows(q, 4)
    if rows is None:
        return _normalize_np(q)
    out = np.empty(rows.shape)
    normalize_array(rows, out)
    return out.reshape(q.shape)


def conj(q: np.ndarray) -> np.ndarray:
    """Conjugate ``[w, -x, -y, -z]`` (the inverse rotation of a unit quaternion)."""
    q = np.asarray(q, float)
    rows = _full_rows(q, 4) if q.size >= 64 else None  # one numpy pass beats a call for few
    if rows is None:
        return _conj_np(q)
    out = np.empty(rows.shape)
    conj_array(rows, out)
    return out.reshape(q.shape)


def mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` (apply q first, then p), broadcast over leading axes."""
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    k = _pair(p, 4, q, 4)
    if k is None:
        return _mul_np(p, q)
    a, b, lead, n = k
    out = np.empty((n, 4))
    mul_array(a, b, out)
    return out.reshape(lead + (4,))


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4): ``q v q*``."""
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    k = _pair(q, 4, v, 3)
    if k is None:
        return _rotate_np(q, v)
    a, b, lead, n = k
    out = np.empty((n, 3))
    rotate_array(a, b, out)
    return out.reshape(lead + (3,))


def from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation by ``angle_rad`` [rad] about ``axis`` (normalised here), (..., 4); the axes
    broadcast against the angles."""
    axis = np.asarray(axis, float)
    ang = np.asarray(angle_rad, float)
    ra = _rows(axis, 3)
    if ra is not None:
        ax, la = ra
        lead = ang.shape
        try:
            fits = la == lead or np.broadcast_shapes(la, lead) == lead
        except ValueError:
            fits = False
        if fits and (ax.shape[0] == 1 or la == lead):
            out = np.empty((math.prod(lead), 4))
            from_axis_angle_array(ax, np.ascontiguousarray(ang).reshape(-1), out)
            return out.reshape(lead + (4,))
    return _from_axis_angle_np(axis, ang)


def from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Quaternions of rotation vectors ``rv`` (..., 3) [rad] (axis times angle)."""
    rv = np.asarray(rv, float)
    rows = _full_rows(rv, 3)
    if rows is None:
        return _from_rotvec_np(rv)
    out = np.empty((rows.shape[0], 4))
    from_rotvec_array(rows, out)
    return out.reshape(rv.shape[:-1] + (4,))


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) [rad] of quaternions (..., 4), angle in [0, pi]."""
    q = np.asarray(q, float)
    rows = _full_rows(q, 4)
    if rows is None:
        return _to_rotvec_np(q)
    n = rows.shape[0]
    qn = np.empty((n, 4))
    s = np.empty(n)
    to_rotvec_array(rows, qn, s)
    ang = np.arctan2(s, qn[:, 0])
    ang *= 2.0
    out = np.empty((n, 3))
    _rotvec_finish(qn, s, ang, out)
    return out.reshape(q.shape[:-1] + (3,))


def angle(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle [rad] between orientations ``p`` and ``q``."""
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    k = _pair(p, 4, q, 4)
    if k is None:
        return _angle_np(p, q)
    a, b, lead, n = k
    out = np.empty(n)
    angle_array(a, b, out)
    np.arccos(out, out=out)
    out *= 2.0
    return out.reshape(lead) if lead else out[0]


def tilt_angle(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle [rad] between the world-frame *up* axes seen from the sensor: the inclination
    error, insensitive to heading."""
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    k = _pair(p, 4, q, 4)
    if k is None:
        return _tilt_angle_np(p, q)
    a, b, lead, n = k
    out = np.empty(n)
    tilt_angle_array(a, b, out)
    np.arccos(out, out=out)
    return out.reshape(lead) if lead else out[0]


def yaw_of(q: np.ndarray, axis: np.ndarray = _X) -> np.ndarray:
    """Heading [rad] of the sensor-frame ``axis`` projected on the world horizontal plane."""
    q = np.asarray(q, float)
    ax = np.asarray(axis, float)
    k = _pair(q, 4, ax, 3)
    if k is None or k[2] != q.shape[:-1]:
        return _yaw_of_np(q, ax)
    a, b, lead, n = k
    if a.shape[0] != n:
        a = np.ascontiguousarray(np.broadcast_to(a, (n, 4)))
    yx = np.empty((2, n))
    yaw_array(a, b, yx)
    out = np.arctan2(yx[0], yx[1])
    return out.reshape(lead) if lead else out[0]


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of the normalised quaternions (..., 4)."""
    q = np.asarray(q, float)
    rows = _full_rows(q, 4)
    if rows is None:
        return _to_matrix_np(q)
    out = np.empty((rows.shape[0], 3, 3))
    to_matrix_array(rows, out)
    return out.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> unit quaternion [w, x, y, z], w >= 0.

    Shepperd's method (the one ``scipy.spatial.transform.Rotation.from_matrix`` uses for a
    rotation matrix): per matrix, the largest of ``m00, m11, m22, trace`` picks the component
    computed from the diagonal, the others come from the off-diagonal sums or differences, and
    the result is normalised — numerically safe for every rotation, including half turns.
    Plain numpy, so a run does not import ``scipy.spatial`` (~0.15 s) for its few calls.
    """
    m = np.asarray(m, float)
    a = m.reshape(-1, 3, 3)
    n = a.shape[0]
    d = np.stack([a[:, 0, 0], a[:, 1, 1], a[:, 2, 2], a[:, 0, 0] + a[:, 1, 1] + a[:, 2, 2]],
                 axis=1)
    choice = np.argmax(d, axis=1)
    xyzw = np.empty((n, 4))
    for i in range(3):
        sel = choice == i
        if not sel.any():
            continue
        j, k = (i + 1) % 3, (i + 2) % 3
        b = a[sel]
        xyzw[sel, i] = 1.0 - d[sel, 3] + 2.0 * b[:, i, i]
        xyzw[sel, j] = b[:, j, i] + b[:, i, j]
        xyzw[sel, k] = b[:, k, i] + b[:, i, k]
        xyzw[sel, 3] = b[:, k, j] - b[:, j, k]
    sel = choice == 3
    if sel.any():
        b = a[sel]
        xyzw[sel, 0] = b[:, 2, 1] - b[:, 1, 2]
        xyzw[sel, 1] = b[:, 0, 2] - b[:, 2, 0]
        xyzw[sel, 2] = b[:, 1, 0] - b[:, 0, 1]
        xyzw[sel, 3] = 1.0 + d[sel, 3]
    xyzw /= np.linalg.norm(xyzw, axis=1, keepdims=True)
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1).reshape(m.shape[:-2] + (4,))
    return np.where(q[..., :1] < 0, -q, q)


def from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking direction ``a`` onto direction ``b`` (both (3,))."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:
        ortho = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(ortho) < 1e-6:
            ortho = np.cross(a, [0.0, 1.0, 0.0])
        return from_axis_angle(ortho, np.pi)
    q = np.concatenate([[1.0 + c], np.cross(a, b)])
    return q / np.linalg.norm(q)
