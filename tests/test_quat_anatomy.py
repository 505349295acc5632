"""gaitflow.kin.quat and gaitflow.kin.anatomy: the compiled fast paths agree with the plain numpy
formulas (``_mul_np`` ...) on every shape they take (bit for bit where both evaluate the same
operations, to a few units in the last place where the kernel takes sin/cos from the C library
and the formula from numpy), other shapes still broadcast, the results are right against
plain-Python references and closed forms (identity, half turns, known Euler angles), and
nothing compiles at import time."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from numba import njit

from gaitflow.kin import anatomy, quat

RNG = np.random.default_rng(20260612)


def rand_quats(n: int, unit: bool = True) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True) if unit else q * 1.7


def rand_vecs(n: int) -> np.ndarray:
    return RNG.normal(size=(n, 3))


# plain-Python references (no numpy in the arithmetic)
def py_mul(p, q):
    pw, px, py, pz = (float(v) for v in p)
    qw, qx, qy, qz = (float(v) for v in q)
    return [pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw]


def py_rotate(q, v):
    r = py_mul(py_mul(q, [0.0, *v]), [q[0], -q[1], -q[2], -q[3]])
    return r[1:]


def ry(a):
    return np.array([math.cos(a / 2), 0.0, math.sin(a / 2), 0.0])


def rx(a):
    return np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])


def rz(a):
    return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])


# ------------------------------------------------------------------------------------------
# exact agreement of the fast paths with the numpy formulas
# ------------------------------------------------------------------------------------------
N_CASES = (0, 1, 2, 7, 1000)

BINARY_Q = [  # (fast, numpy formula)
    (quat.mul, quat._mul_np),
    (quat.angle, quat._angle_np),
    (quat.tilt_angle, quat._tilt_angle_np),
]
UNARY_Q = [
    (quat.normalize, quat._normalize_np),
    (quat.conj, quat._conj_np),
    (quat.to_matrix, quat._to_matrix_np),
    (quat.to_rotvec, quat._to_rotvec_np),
    (quat.yaw_of, quat._yaw_of_np),
    (anatomy.euler_yxz, anatomy._euler_yxz_np),
]


EPS = np.finfo(float).eps


def same(a, b):
    """Equal shapes and bits.  Kernel and formula are one computation on any CPU: the same
    correctly rounded operations (+ - * / sqrt) in the same order (numba fuses nothing into
    FMA without fastmath), and numpy's own arccos/arcsin/arctan2 on both sides (the kernels
    leave them to numpy, whose SIMD loops give each element the same value whatever the
    layout)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    np.testing.assert_array_equal(a, b)


def close(a, b):
    """Equal shapes, values within 4 eps relative (at most 4 units in the last place), for
    results through sin/cos: the kernels (from_axis_angle, from_rotvec, heading_frame) call
    the C library's, the numpy formulas numpy's, which on CPUs with AVX-512 are SIMD code
    (SVML) instead of the C library.  Each is within 1 ulp of the true value; the products
    with the axis add a rounding."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    np.testing.assert_allclose(a, b, rtol=4 * EPS, atol=0)


@pytest.mark.parametrize("n", N_CASES)
@pytest.mark.parametrize("unit", [True, False])
def test_unary_functions_are_bit_identical_to_the_numpy_formulas(n, unit):
    q = rand_quats(n, unit)
    for fast, ref in UNARY_Q:
        same(fast(q), ref(q))


@pytest.mark.parametrize("n", N_CASES)
def test_binary_functions_equal_the_numpy_formulas(n):
    """Bit for bit, except the sine/cosine results (from_rotvec, from_axis_angle,
    heading_frame): a few ulp (:func:`close`)."""
    p, q = rand_quats(n), rand_quats(n, unit=False)
    v = rand_vecs(n)
    for fast, ref in BINARY_Q:
        same(fast(p, q), ref(p, q))
    same(quat.rotate(p, v), quat._rotate_np(p, v))
    close(quat.from_rotvec(v), quat._from_rotvec_np(v))
    ang = RNG.uniform(-7, 7, n)
    close(quat.from_axis_angle(v, ang), quat._from_axis_angle_np(v, ang))
    close(anatomy.heading_frame(ang), anatomy._heading_frame_np(ang))


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("n", N_CASES)
def test_joint_angles_are_bit_identical_to_the_numpy_formula(n, side):
    qs = [rand_quats(n) for _ in range(4)]
    same(anatomy.joint_angles(*qs, side=side), anatomy._joint_angles_np(*qs, side=side))
    # gait-sized angles (the range the stages see), and non-unit inputs
    small = [quat.from_rotvec(RNG.normal(0, 0.4, (n, 3))) * s for s in (1.0, 1.1, 0.9, 1.3)]
    same(anatomy.joint_angles(*small, side=side), anatomy._joint_angles_np(*small, side=side))


def test_joint_angle_argument_rows_equal_the_frame_kernel():
    """The vectorised row loops (the IK stage's third pass) give the argument table of the
    frame-by-frame kernel bit for bit, NaN columns included."""
    n = 777
    qs = [rand_quats(n) for _ in range(4)]
    qs[0][5] = np.nan
    a1 = np.empty((anatomy.JOINT_ANGLE_ARGS, n))
    anatomy.joint_angle_args_array(*qs, a1)
    seg = np.ascontiguousarray(np.concatenate([q.T for q in qs]))
    a2 = np.empty_like(a1)
    anatomy.joint_angle_args_rows(seg, a2)
    np.testing.assert_array_equal(a1, a2)
    # a NaN pelvis spoils the hip's five arguments only
    assert np.flatnonzero(np.isnan(a2[:, 5])).tolist() == [0, 2, 5, 8, 10]
    assert np.isfinite(a2[:, 4]).all()
    out = anatomy.angles_from_args(a2, -1.0, np.empty((n, 7)))
    same(out, anatomy._joint_angles_np(*qs, side="right"))


BROADCASTS = [
    # (shape of p, shape of q): single rows against stacks, stacks of stacks
    ((4,), (50, 4)), ((50, 4), (4,)), ((1, 4), (50, 4)), ((50, 4), (1, 4)), ((4,), (4,)),
    ((3, 5, 4), (3, 5, 4)), ((4,), (3, 5, 4)), ((3, 5, 4), (4,)),
    # numpy broadcasting the kernels do not take: the formulas do it
    ((3, 1, 4), (1, 5, 4)), ((5, 4), (3, 5, 4)), ((3, 5, 4), (1, 5, 4)),
]


@pytest.mark.parametrize("sp, sq", BROADCASTS)
def test_broadcasting_shapes(sp, sq):
    p = RNG.normal(size=sp)
    q = RNG.normal(size=sq)
    want = np.broadcast_shapes(sp, sq)
    for fast, ref in BINARY_Q:
        got = fast(p, q)
        same(got, ref(p, q))
        assert np.shape(got) == want[:-1] or np.shape(got) == want
    r = quat.mul(p, q)
    assert r.shape == want
    flat_p = np.broadcast_to(p, want).reshape(-1, 4)
    flat_q = np.broadcast_to(q, want).reshape(-1, 4)
    np.testing.assert_allclose(r.reshape(-1, 4),
                               [py_mul(a, b) for a, b in zip(flat_p, flat_q)], atol=1e-15)
    v = RNG.normal(size=sq[:-1] + (3,))
    same(quat.rotate(p, v), quat._rotate_np(p, v))
    qa = [np.broadcast_to(p, want), q, p, q]
    same(anatomy.joint_angles(*qa), anatomy._joint_angles_np(*qa))


def test_views_and_stride_zero_rows_and_other_dtypes():
    skel = RNG.normal(size=(200, 24))
    qf, qt = skel[:, 12:16], skel[:, 20:24]        # column slices (not C-contiguous)
    same(quat.mul(quat.conj(qt), qf), quat._mul_np(quat._conj_np(qt), qf))
    same(anatomy.joint_angles(skel[:, 0:4], qt, skel[:, 16:20], qf),
         anatomy._joint_angles_np(skel[:, 0:4], qt, skel[:, 16:20], qf))
    same(quat.to_matrix(qt[::3]), quat._to_matrix_np(qt[::3]))
    x = np.broadcast_to([1.0, 0.0, 0.0], (200, 3))   # a stride-0 row, as the stages pass it
    same(quat.rotate(qf, x), quat._rotate_np(qf, x))
    same(quat.yaw_of(qf, np.array([0.0, 1.0, 0.0])), quat._yaw_of_np(qf, np.array([0.0, 1.0, 0.0])))
    a = np.broadcast_to([0.0, 1.0, 0.0], (200, 3))
    ang = RNG.uniform(-3, 3, 200)
    close(quat.from_axis_angle(a, ang), quat._from_axis_angle_np(a, ang))
    close(quat.from_axis_angle([0.0, 0.0, 2.0], 0.7), quat._from_axis_angle_np([0.0, 0.0, 2.0], 0.7))
    same(quat.to_matrix(np.broadcast_to(qt[0], (9, 4))), quat._to_matrix_np(np.broadcast_to(qt[0], (9, 4))))
    # integers and float32 are converted to float64 first, as before
    qi = np.array([[1, 0, 0, 0], [0, 1, 0, 0]])
    same(quat.mul(qi, qi), quat._mul_np(qi, qi))
    q32 = rand_quats(10).astype(np.float32)
    same(quat.to_matrix(q32), quat._to_matrix_np(q32))
    # scalars stay scalars
    assert np.ndim(quat.angle(qt[0], qf[0])) == 0 and np.ndim(quat.yaw_of(qt[0])) == 0


def test_the_fast_paths_are_taken(monkeypatch):
    """The stack shapes the stages use go through the kernels, not the numpy formulas."""
    def boom(*a, **k):
        raise AssertionError("numpy formula called")
    for name in ("_mul_np", "_rotate_np", "_to_matrix_np", "_normalize_np", "_conj_np",
                 "_angle_np", "_tilt_angle_np", "_yaw_of_np", "_to_rotvec_np",
                 "_from_rotvec_np", "_from_axis_angle_np"):
        monkeypatch.setattr(quat, name, boom)
    for name in ("_euler_yxz_np", "_joint_angles_np"):
        monkeypatch.setattr(anatomy, name, boom)
    q, v = rand_quats(20), rand_vecs(20)
    quat.mul(q, q), quat.mul(q[0], q), quat.rotate(q, v), quat.rotate(q, v[0])
    quat.to_matrix(q), quat.normalize(q), quat.conj(q), quat.angle(q, q), quat.tilt_angle(q, q)
    quat.yaw_of(q), quat.to_rotvec(q), quat.from_rotvec(v), quat.from_axis_angle(v, v[:, 0])
    anatomy.euler_yxz(q), anatomy.joint_angles(q, q, q, q), anatomy.heading_frame(v[:, 0])
    anatomy.joint_angles(quat.identity(20), q[:, :], q, q)


# ------------------------------------------------------------------------------------------
# edge cases and closed forms
# ------------------------------------------------------------------------------------------
def test_identity_and_half_turns():
    q = rand_quats(100)
    ident = quat.identity(100)
    same(quat.mul(ident, q), q)
    same(quat.mul(q, quat.identity()), q)
    v = rand_vecs(100)
    same(quat.rotate(ident, v), v)
    np.testing.assert_array_equal(quat.to_matrix(ident), np.broadcast_to(np.eye(3), (100, 3, 3)))
    # half turns (w = 0) about X, Y, Z: exact sign flips of the other two axes
    half = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    m = quat.to_matrix(half)
    np.testing.assert_array_equal(m, [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                                      np.diag([-1.0, -1.0, 1.0])])
    e = np.eye(3)
    np.testing.assert_array_equal(quat.rotate(half, e), [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    np.testing.assert_array_equal(quat.rotate(half[0], [0.0, 1.0, 0.0]), [0.0, -1.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(quat.to_rotvec(half), axis=1), math.pi,
                               rtol=1e-15)
    np.testing.assert_array_equal(quat.angle(half, -half), 0.0)     # q and -q: one rotation
    np.testing.assert_allclose(quat.angle(ident[:3], half), math.pi, rtol=1e-15)
    np.testing.assert_array_equal(quat.to_rotvec(ident), 0.0)
    np.testing.assert_array_equal(quat.from_rotvec(np.zeros((4, 3))), quat.identity(4))
    # a half turn about a diagonal: the product of two half turns is a half turn
    np.testing.assert_allclose(np.abs(quat.mul(half[0:1], half[1:2])), [[0, 0, 0, 1.0]])


def test_against_plain_python_references():
    p, q = rand_quats(300), rand_quats(300)
    v = rand_vecs(300)
    np.testing.assert_allclose(quat.mul(p, q), [py_mul(a, b) for a, b in zip(p, q)],
                               atol=1e-15)
    # rounding errors scale with |v| (a small component of a long vector carries the errors
    # of the long ones): rotate_nb (2 u x v, then v + w t + u x t) and the Hamilton product
    # q v q* are each within ~4 eps |v| of the exact rotation
    nv = np.broadcast_to(np.linalg.norm(v, axis=1, keepdims=True), v.shape)
    r = quat.rotate(p, v)
    np.testing.assert_array_less(np.abs(r - [py_rotate(a, b) for a, b in zip(p, v)]),
                                 8 * EPS * nv)
    # the matrix (entries within a few eps) times v, summed by BLAS (whose kernels differ
    # between CPUs): within ~6 eps |v| of the exact rotation, so 10 eps |v| of rotate
    m = quat.to_matrix(p)
    np.testing.assert_array_less(np.abs((m @ v[..., None])[..., 0] - r), 10 * EPS * nv)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", m, m), np.broadcast_to(np.eye(3), m.shape),
                               atol=2e-15)
    np.testing.assert_allclose(quat.from_rotvec(quat.to_rotvec(p)), p * np.sign(p[:, :1]),
                               atol=1e-14)


def test_euler_yxz_recovers_the_generating_angles():
    n = 500
    a, b, c = RNG.uniform(-3, 3, n), RNG.uniform(-1.5, 1.5, n), RNG.uniform(-3, 3, n)
    q = np.array([quat._mul_np(quat._mul_np(ry(x), rx(y)), rz(z)) for x, y, z in zip(a, b, c)])
    np.testing.assert_allclose(anatomy.euler_yxz(q), np.stack([a, b, c], 1), atol=1e-12)
    np.testing.assert_allclose(anatomy.euler_yxz(-q), np.stack([a, b, c], 1), atol=1e-12)


def test_joint_angles_signs_and_mirror():
    """Knee flexed by 30 deg, hip flexed 20 deg and abducted 10 deg on the left, mirrored on
    the right: the clinical signs of the module docstring."""
    hip = quat._mul_np(ry(-math.radians(20)), rx(math.radians(10)))
    knee = ry(math.radians(30))
    qp = rz(0.4)
    qt = quat.mul(qp, hip)
    qs = quat.mul(qt, knee)
    ja = anatomy.joint_angles(qp, qt, qs, qs, side="left")
    np.testing.assert_allclose(np.degrees(ja), [20, 10, 0, 30, 0, 0, 0], atol=1e-12)
    hip_r = quat._mul_np(ry(-math.radians(20)), rx(-math.radians(10)))
    qt_r = quat.mul(qp, hip_r)
    ja_r = anatomy.joint_angles(qp, qt_r, quat.mul(qt_r, knee), quat.mul(qt_r, knee), "right")
    np.testing.assert_allclose(ja_r, ja, atol=1e-12)


def test_zero_and_nan_rows_follow_numpy():
    q = rand_quats(5)
    q[1] = 0.0
    q[3] = np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        for fast, ref in UNARY_Q:
            same(fast(q), ref(q))
        same(anatomy.joint_angles(q, q, q, q), anatomy._joint_angles_np(q, q, q, q))
    assert np.isnan(quat.normalize(q)[1]).all() and np.isnan(quat.mul(q, q)[3]).all()


def test_scalar_kernels_for_compiled_loops():
    """euler_yxz_nb / joint_angles_nb (the C library's arcsin/arctan2) agree with the array
    API to a few units in the last place."""
    @njit
    def euler_all(q):
        out = np.empty((q.shape[0], 3))
        for i in range(q.shape[0]):
            out[i, 0], out[i, 1], out[i, 2] = anatomy.euler_yxz_nb(q[i, 0], q[i, 1], q[i, 2],
                                                                   q[i, 3])
        return out

    @njit
    def ja_all(p, t, s, f, sg):
        out = np.empty((p.shape[0], 7))
        for i in range(p.shape[0]):
            r = anatomy.joint_angles_nb(p[i, 0], p[i, 1], p[i, 2], p[i, 3], t[i, 0], t[i, 1],
                                        t[i, 2], t[i, 3], s[i, 0], s[i, 1], s[i, 2], s[i, 3],
                                        f[i, 0], f[i, 1], f[i, 2], f[i, 3], sg)
            for j in range(7):
                out[i, j] = r[j]
        return out

    q = rand_quats(2000)
    np.testing.assert_allclose(euler_all(q), anatomy.euler_yxz(q), rtol=0, atol=2e-15)
    qs = [rand_quats(2000) for _ in range(4)]
    np.testing.assert_allclose(ja_all(*qs, -1.0), anatomy.joint_angles(*qs, side="right"),
                               rtol=0, atol=2e-15)


# ------------------------------------------------------------------------------------------
# compilation: cached, and never at import time
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("modname", ["gaitflow.kin.quat", "gaitflow.kin.anatomy", "gaitflow_ik._kernels"])
def test_kernels_are_cached_on_disk(modname):
    from gaitflow.kin.jit import kernels_in
    ks = {k.__qualname__: k for k in kernels_in(modname)}
    assert len(ks) >= 5
    not_cached = [k for k, d in ks.items() if type(d.dispatcher._cache).__name__ == "NullCache"]
    assert not not_cached, f"{modname}: compiled without cache=True: {not_cached}"


def test_importing_compiles_nothing():
    """Importing the kernel modules does not even import numba; the kernels are declared
    (gaitflow.kin.jit) and compile on first use."""
    code = ("import sys, gaitflow_ik, gaitflow.kin.quat as q, gaitflow.kin.anatomy as a, "
            "gaitflow_ik._kernels as k\n"
            "from gaitflow.kin.jit import Kernel\n"
            "ks = [v for m in (q, a, k) for v in vars(m).values() if isinstance(v, Kernel)]\n"
            "print(len(ks), 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert int(out[0]) > 20 and out[1] == "False", out


def test_from_matrix_equals_scipy_for_rotations_including_half_turns():
    from scipy.spatial.transform import Rotation

    r = Rotation.random(5000, random_state=3).as_matrix()
    half = np.array([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
                     [[0.0, 0, 1], [0, -1, 0], [1, 0, 0]], np.eye(3)])
    m = np.concatenate([r, half])
    xyzw = Rotation.from_matrix(m).as_quat()
    want = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    want = np.where(want[:, :1] < 0, -want, want)
    got = quat.from_matrix(m)
    np.testing.assert_allclose(got, want, atol=1e-15)
    np.testing.assert_allclose(quat.to_matrix(got), m, atol=1e-14)
    assert quat.from_matrix(m[:6].reshape(2, 3, 3, 3)).shape == (2, 3, 4)
