"""Reference pose and mounting: sensor orientations -> segment orientations in one world frame.

Each orientation filter gives ``q_sensor(t)`` (sensor -> its own world frame, heading
arbitrary and different per sensor).  :class:`Align` turns them into segment orientations in
one common world frame (Z up, X = the foot's forward direction in the standing pose)::

    q_segment(t) = H_s * q_sensor(t) * M_s^-1

``M_s`` is the sensor -> segment mounting (declared, then refined: tilt from the standing pose,
rotation about the long axis from the walking), ``H_s`` a heading-only rotation.  Both are
constant, computed once from

1. the **standing reference pose**: the mean over the last ``still_s`` seconds of the first
   period in which all three sensors are still (angular rate below ``still_rate``) for at
   least ``still_s``, ending ``onset_guard_s`` before the detected start of movement.  By
   definition of the reference pose (leg vertical, foot flat, facing +X) every segment frame
   equals the world frame there.  With ``remove_tilt`` (default) the residual tilt is removed
   *per sensor*, by tilting its mounting so that the measured vertical is the segment's Z;
   then ``H_s * q_ref * M_s^-1`` is the identity exactly;
2. the **strap rotation** of the shank and thigh sensors about the segment's long axis (Z),
   from the first ``strap_window_s`` seconds of movement after the standing pose.  Knee
   flexion dominates gait, and the knee axis is the segments' Y (left) axis.  By default
   (``strap_method: hinge``) the two rotations are fitted together so that the thigh's and
   the shank's Y axes coincide in the world at every instant (the knee as a hinge; a closed
   form in the two angles) and the knee flexes positively.  ``hinge_rate`` uses the rates
   instead (Seel et al. 2014: equal rate norms perpendicular to the axis); ``pca`` the
   principal axis of each segment's rate in the plane perpendicular to its long axis, with
   the sign from the swing (the largest sagittal rates are the forward swing, negative about
   +Y).  With ``estimate_foot_yaw`` (the default) the foot sensor's yaw on the foot is found
   from the foot's dominant rotation axis (its Y: the foot pitches about it in every stride;
   forward is the side the foot moves to in the foot path, else the declared forward side),
   so a few degrees of foot-sensor misalignment no longer turn the whole path; where the
   window shows no walking (too little rotation, no dominant axis) the declared foot mounting
   defines "forward", and the calibration report says which was used.

The shank and thigh inputs are optional: with the foot alone (a foot-only pipeline) the
reference pose, the foot yaw and the heading of the foot path are found the same way, and
only ``foot`` and ``position`` are output.  A recording without a standing reference pose
is an error by default (the stick leg needs the pose); ``without_reference: keep`` (the
foot-only ``pipelines/foot_path.yaml``) keeps the declared mountings and each filter's heading
instead and passes the path unchanged, saying so in the meta.

The maths and the measured accuracy are in ``docs/reconstruction.md``.
"""
from __future__ import annotations

__all__ = ["Align", "Calibration", "calibrate_leg", "body_rates", "apply_calibration",
           "strap_rotation", "hinge_axes", "knee_hinge_fit", "level_mounting",
           "finish_calibration", "STRAP_METHODS"]

from dataclasses import dataclass
from typing import Any

import numpy as np

from gaitflow import Block, Param, Port, Stage
from gaitflow.kin import quat
from gaitflow.errors import RunError
from gaitflow.kin.jit import kernel
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import ORIENTATION, POSITION, SEGMENT_ORIENTATION

from . import _kernels as K
from ._buffer import Rows
from .mounting import mean_quat, mounting_quat, parse_mounting, rot_z, twist_z

SEGS = ("foot", "shank", "thigh")
_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class Calibration:
    """The constant correction of one sensor: ``q_segment = h * q_sensor * conj(m)``.

    ``m`` is the refined sensor -> segment quaternion (``R_segment_from_sensor``), ``h`` the
    heading rotation (about world Z) from the sensor's filter world to the common world.
    """

    h: np.ndarray
    m: np.ndarray
    tilt_deg: float = 0.0
    strap_deg: float = 0.0
    axis_ratio: float = float("nan")
    swing_skew: float = float("nan")
    hinge_residual: float = float("nan")
    foot_yaw: str = ""  # foot sensor: "estimated from the walking" or "declared: <why>"

    def report(self) -> dict[str, Any]:
        mat = quat.to_matrix(self.m)
        out = {"heading_deg": float(np.degrees(2 * np.arctan2(self.h[3], self.h[0]))),
               "tilt_deg": self.tilt_deg, "strap_rotation_deg": self.strap_deg,
               "axis_ratio": self.axis_ratio, "swing_skew": self.swing_skew,
               "hinge_residual_rad_s": self.hinge_residual,
               "mounting": [[float(x) for x in row] for row in mat]}
        if self.foot_yaw:
            out["foot_yaw"] = self.foot_yaw
        return out


def body_rates(q: np.ndarray, t_ns: np.ndarray, rate_hz: float = 0.0) -> np.ndarray:
    """Angular rate [rad/s] in the sensor frame from consecutive orientations (n, 3); the
    first row is 0.  ``dt`` from the timestamps, or ``1/rate_hz`` where they repeat."""
    out = np.zeros((len(q), 3))
    if len(q) < 2:
        return out
    dq = quat.mul(quat.conj(q[:-1]), q[1:])
    dt = np.diff(t_ns) * 1e-9
    nominal = 1.0 / rate_hz if rate_hz > 0 else (float(np.median(dt)) if np.any(dt > 0) else 1.0)
    dt = np.where(dt > 0, dt, nominal)
    out[1:] = quat.to_rotvec(dq) / dt[:, None]
    return out


def level_mounting(q_ref: np.ndarray, mounting: np.ndarray) -> tuple[np.ndarray, float]:
    """Tilt the declared mounting (3x3 ``R_segment_from_sensor``) by the smallest rotation that
    makes the vertical measured in the standing pose (``q_ref``: sensor -> world) the
    segment's Z; returns the new matrix and the tilt removed [deg]."""
    m = np.asarray(mounting, float)
    up_s = quat.rotate(quat.conj(q_ref), _Z)  # measured vertical, sensor frame
    axis_s = m.T @ _Z                           # declared segment Z, sensor frame
    tilt = float(np.degrees(np.arccos(np.clip(up_s @ axis_s, -1.0, 1.0))))
    return m @ quat.to_matrix(quat.from_two_vectors(up_s, axis_s)), tilt


def _rotation_to_y(beta: np.ndarray, xy: np.ndarray) -> tuple[float, float]:
    """Rotation about Z taking the horizontal axis at angle ``beta`` (or its opposite) to +Y,
    the sign chosen so that the third moment of the rate about +Y is negative (the fast
    forward swing of forward walking); also that normalised third moment."""
    e = np.array([np.cos(beta), np.sin(beta)])
    s = xy @ e
    m2 = float(np.mean(s * s)) if len(s) else 0.0
    m3 = float(np.mean(s ** 3)) if len(s) else 0.0
    if m3 > 0:
        beta, m3 = beta + np.pi, -m3
    alpha = (np.pi / 2 - beta + np.pi) % (2 * np.pi) - np.pi
    return float(alpha), (m3 / m2 ** 1.5 if m2 > 0 else 0.0)


def strap_rotation(w_seg: np.ndarray) -> tuple[float, float, float]:
    """Principal-axis estimate for one segment: the rotation [rad] about the long axis (Z) that
    makes the dominant axis of the angular rates ``w_seg`` (n, 3; coordinates of the levelled
    mounting) the segment's +Y; the eigenvalue ratio of the 2x2 rate covariance (how dominant
    that axis is) and the normalised third moment about +Y (negative in forward walking)."""
    xy = w_seg[:, :2]
    evals, evecs = np.linalg.eigh(xy.T @ xy / max(len(xy), 1))
    beta = float(np.arctan2(evecs[1, 1], evecs[0, 1]))
    alpha, skew = _rotation_to_y(beta, xy)
    ratio = float(evals[1] / evals[0]) if evals[0] > 0 else float("inf")
    return alpha, ratio, skew


def _perp_norm(w: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """|w x j| for horizontal axes j = (cos b, sin b, 0), (n, len(beta))."""
    along = w[:, :1] * np.cos(beta)[None, :] + w[:, 1:2] * np.sin(beta)[None, :]
    return np.sqrt(np.maximum(np.sum(w * w, axis=1)[:, None] - along * along, 0.0))


def hinge_axes(w_thigh: np.ndarray, w_shank: np.ndarray) -> tuple[float, float, float]:
    """Knee axis in the thigh and shank frames, as horizontal angles ``(beta_t, beta_s)``
    [rad, mod pi] of the axis in the levelled mounting coordinates, and the RMS residual
    [rad/s].

    A hinge gives ``w_shank = w_thigh + dtheta/dt * j`` in the world frame, so the rate
    components perpendicular to the axis have equal norms in the two sensors:
    ``|w_t x j_t| = |w_s x j_s|`` (Seel et al. 2014).  With both axes horizontal in the
    standing pose (perpendicular to the long axes), that is a 2-parameter least-squares
    problem, solved on a 1 deg grid (matrix products) and refined on a 0.02 deg grid.  Unlike
    the principal axis of one segment, it is not biased by hip ab/adduction and rotation that
    move thigh and shank together."""
    n = max(len(w_thigh), 1)
    lo_t, lo_s, span, steps = 0.0, 0.0, np.pi, 180
    for _ in range(2):
        bt = lo_t + span * np.arange(steps) / steps
        bs = lo_s + span * np.arange(steps) / steps
        ft = _perp_norm(w_thigh, bt)
        fs = _perp_norm(w_shank, bs)
        cost = (np.sum(ft * ft, 0)[:, None] + np.sum(fs * fs, 0)[None, :]
                - 2.0 * ft.T @ fs) / n
        i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
        best_t, best_s, res = bt[i], bs[j], float(np.sqrt(max(cost[i, j], 0.0)))
        step = span / steps
        lo_t, lo_s, span, steps = best_t - 1.5 * step, best_s - 1.5 * step, 3.0 * step, 150
    return float(best_t), float(best_s), res


def knee_hinge_fit(q_shank0: np.ndarray, q_thigh0: np.ndarray) -> tuple[float, float, float]:
    """Strap rotations ``(alpha_shank, alpha_thigh)`` [rad] that make the knee a hinge about
    the segments' common Y axis, and the RMS residual (|shank Y - thigh Y| in the world, ~rad
    of off-axis knee motion).

    ``q_*0`` (n, 4) are the segment orientations obtained with the levelled mountings and no
    strap rotation.  Rotating a levelled mounting by ``alpha`` about Z turns the segment
    orientation into ``Rz(alpha) q0 Rz(-alpha)`` (the heading correction follows), so the
    segment's Y axis in the world is ``v = Rz(alpha) (cos(alpha) q0 Y + sin(alpha) q0 X)``.  The
    cost ``mean |v_shank - v_thigh|^2 = 2 - 2 mean(v_shank . v_thigh)`` is a closed form in
    the two angles from twelve averages, minimised on a 2 deg grid and then a 0.05 deg grid.
    It fixes the relative sign of the two axes; the common sign (both + pi) is chosen so that
    the knee flexes positively on average.  Heading drift between the two filters over the
    window enters the residual, gyro offsets do not."""
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    n = len(q_shank0)
    pa = [quat.rotate(q_shank0, np.broadcast_to(ey, (n, 3))),
          quat.rotate(q_shank0, np.broadcast_to(ex, (n, 3)))]
    qa = [quat.rotate(q_thigh0, np.broadcast_to(ey, (n, 3))),
          quat.rotate(q_thigh0, np.broadcast_to(ex, (n, 3)))]
    g0, g1, g2 = np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))
    for i, a in enumerate(pa):
        for j, b in enumerate(qa):
            zb = np.stack([-b[:, 1], b[:, 0], np.zeros(n)], axis=1)  # z x b
            g0[i, j] = np.mean(np.sum(a * b, axis=1))
            g1[i, j] = np.mean(np.sum(a * zb, axis=1))
            g2[i, j] = np.mean(a[:, 2] * b[:, 2])

    def cost(a_s: np.ndarray, a_t: np.ndarray) -> np.ndarray:
        ws = np.stack([np.cos(a_s), np.sin(a_s)], axis=1)
        wt = np.stack([np.cos(a_t), np.sin(a_t)], axis=1)
        d = a_t[None, :] - a_s[:, None]
        dot = (np.cos(d) * (ws @ g0 @ wt.T) + np.sin(d) * (ws @ g1 @ wt.T)
               + (1.0 - np.cos(d)) * (ws @ g2 @ wt.T))
        return 2.0 - 2.0 * dot

    a_s = a_t = -np.pi + np.radians(2.0) * np.arange(180)
    for width, step in ((None, 2.0), (3.0, 0.05)):
        if width is not None:
            a_s = best_s + np.radians(np.arange(-width, width + 1e-9, step))
            a_t = best_t + np.radians(np.arange(-width, width + 1e-9, step))
        c = cost(a_s, a_t)
        i, j = np.unravel_index(int(np.argmin(c)), c.shape)
        best_s, best_t, best_c = float(a_s[i]), float(a_t[j]), float(c[i, j])
    q_s = quat.mul(rot_z(best_s), quat.mul(q_shank0, rot_z(-best_s)))
    q_t = quat.mul(rot_z(best_t), quat.mul(q_thigh0, rot_z(-best_t)))
    m = quat.to_matrix(quat.mul(quat.conj(q_t), q_s))
    if np.mean(np.arctan2(m[:, 0, 2], m[:, 2, 2])) < 0:  # knee flexion is positive
        best_s, best_t = best_s + np.pi, best_t + np.pi
    wrap = lambda a: float((a + np.pi) % (2 * np.pi) - np.pi)  # noqa: E731
    return wrap(best_s), wrap(best_t), float(np.sqrt(max(best_c, 0.0)))


def _forward_motion(q: np.ndarray, m: np.ndarray, v: np.ndarray | None) -> float | None:
    """Mean of the horizontal velocity ``v`` (n, 3) [m/s, filter world] along the foot's
    forward (segment +X of the mounting ``m``, 3x3 ``R_segment_from_sensor``, turned into the
    world by the sensor orientations ``q`` (n, 4)), over the moving samples; None without a
    velocity or without movement (under 0.1 m/s throughout)."""
    if v is None or len(v) != len(q) or not len(v):
        return None
    ok = np.isfinite(v).all(axis=1) & (np.hypot(v[:, 0], v[:, 1]) > 0.1)
    if not ok.any():
        return None
    f = quat.rotate(np.ascontiguousarray(q[ok]), np.broadcast_to(m[0], (int(ok.sum()), 3)))
    return float(np.mean(np.sum(f[:, :2] * v[ok, :2], axis=1)))


def finish_calibration(q_ref: np.ndarray, m: np.ndarray, **report: float) -> Calibration:
    """The calibration for a final mounting ``m`` (3x3): ``h`` is the inverse heading of
    ``q_ref * m^-1``, so that ``h * q_ref * m^-1`` is the identity when ``m`` is levelled."""
    mq = mounting_quat(m)
    h = quat.conj(twist_z(quat.mul(q_ref, quat.conj(mq))))
    return Calibration(h=h, m=mq, **report)


STRAP_METHODS = ("hinge", "hinge_rate", "pca")


def calibrate_leg(q_ref: dict[str, np.ndarray], mounting: dict[str, np.ndarray], *,
                  remove_tilt: bool = True, q_gait: dict[str, np.ndarray] | None = None,
                  t_gait_ns: np.ndarray | None = None, rate_hz: float = 0.0,
                  strap_method: str = "hinge", min_axis_ratio: float = 3.0,
                  min_rms: float = 0.3, v_gait: np.ndarray | None = None
                  ) -> dict[str, Calibration]:
    """Calibrations of the foot, shank and thigh sensors.

    ``q_ref``: mean standing orientation of each sensor (sensor -> its own filter world);
    ``mounting``: declared 3x3 ``R_segment_from_sensor``; ``q_gait`` / ``t_gait_ns``: the
    shank and thigh sensor orientations over the estimation window after the standing pose
    (same samples), to estimate the strap rotations with ``strap_method`` (see
    :data:`STRAP_METHODS`); with ``"foot"`` in ``q_gait`` too, the foot sensor's yaw on the
    foot (the principal axis of the foot's rate about its levelled vertical is the foot's Y;
    of the two opposite solutions the one within 90 deg of the declared forward).  The
    estimate always works on the levelled mountings; without ``remove_tilt`` the rotation
    found is applied to the declared mounting.  ``v_gait`` (n, 3): the foot's velocity [m/s]
    in the foot filter's world over the same samples (the foot path); with it, the foot's
    forward is the one of the two opposite solutions along which the foot moves (people walk
    forward; a sensor worn back to front no longer turns the path by 180 deg), else the one
    nearer the declared forward."""
    if strap_method not in STRAP_METHODS:
        raise ValueError(f"strap_method {strap_method!r} is not one of {STRAP_METHODS}")
    m: dict[str, np.ndarray] = {}
    lev: dict[str, np.ndarray] = {}
    tilt: dict[str, float] = {}
    for seg, q in q_ref.items():
        lev[seg], tilt[seg] = level_mounting(q, mounting[seg])
        m[seg] = lev[seg] if remove_tilt else np.asarray(mounting[seg], float)
        if not remove_tilt:
            tilt[seg] = 0.0
    extra: dict[str, dict[str, float]] = {seg: {} for seg in q_ref}
    t = np.asarray(t_gait_ns) if t_gait_ns is not None else None
    if q_gait is not None and "foot" in q_gait:
        qf = q_gait["foot"]
        w = body_rates(qf, t, rate_hz)[1:]
        # the turning of the walk (rotation about the world vertical) is removed first: in a
        # pitched foot it would tilt the principal axis (2.7 deg on a walk turning 20 deg per
        # stride); what remains is the foot's pitch and roll
        up = quat.rotate(quat.conj(qf[1:]), np.broadcast_to(_Z, (len(w), 3)))
        w = (w - np.sum(w * up, axis=1)[:, None] * up) @ lev["foot"].T
        rms = float(np.sqrt(np.mean(np.sum(w[:, :2] ** 2, axis=1)))) if len(w) else 0.0
        a, ratio, _ = strap_rotation(w) if len(w) > 2 else (0.0, 0.0, 0.0)
        if rms < min_rms or ratio < min_axis_ratio:
            # not a walk (too little rotation, or no dominant pitch axis): the declared
            # mounting stays, and the calibration says so
            why = (f"the foot rotates too little (RMS {rms:.2f} rad/s < {min_rms})"
                   if rms < min_rms else f"no dominant rotation axis (eigenvalue ratio "
                                         f"{ratio:.1f} < {min_axis_ratio})")
            extra["foot"] = {"axis_ratio": ratio, "foot_yaw": f"declared: {why}"}
        else:
            a = (a + np.pi / 2) % np.pi - np.pi / 2  # the side nearer the declared forward
            note = "estimated from the walking"
            along = _forward_motion(qf, quat.to_matrix(rot_z(a)) @ m["foot"], v_gait)
            if along is not None and along < 0.0:
                # the foot moves against the declared side: the sensor is worn the other
                # way round (forward walking is assumed)
                a = float((a + 2 * np.pi) % (2 * np.pi) - np.pi)
                note += " (forward: the walking direction, opposite to the declared one)"
            m["foot"] = quat.to_matrix(rot_z(a)) @ m["foot"]
            extra["foot"] = {"strap_deg": float(np.degrees(a)), "axis_ratio": ratio,
                             "foot_yaw": note}
    if q_gait is not None and "shank" in q_gait and "thigh" in q_gait:
        legs = ("shank", "thigh")
        w_seg = {seg: body_rates(q_gait[seg], t, rate_hz)[1:] @ lev[seg].T for seg in legs}
        alpha: dict[str, float] = {}
        for seg, w in w_seg.items():
            rms = float(np.sqrt(np.mean(np.sum(w[:, :2] ** 2, axis=1)))) if len(w) else 0.0
            if rms < min_rms:
                raise RunError(
                    f"align ({seg} sensor): the sensor rotates too little after the standing "
                    f"pose to estimate its rotation about the leg (RMS {rms:.2f} rad/s < "
                    f"{min_rms} rad/s over {len(w)} samples)",
                    fix="record walking after the standing pose, lengthen align.strap_window_s,"
                        " or set align.estimate_strap_rotation=false and declare the mounting")
            a, ratio, skew = strap_rotation(w)
            if ratio < min_axis_ratio:
                raise RunError(
                    f"align ({seg} sensor): the angular rate has no dominant medio-lateral axis "
                    f"(eigenvalue ratio {ratio:.1f} < {min_axis_ratio}): not a walk; the strap "
                    "rotation cannot be estimated",
                    fix="use a window of walking (align.strap_window_s), or set "
                        "align.estimate_strap_rotation=false and declare the mounting")
            alpha[seg] = a
            extra[seg] = {"axis_ratio": ratio, "swing_skew": skew}
        if strap_method == "hinge_rate":
            bt, bs, res = hinge_axes(w_seg["thigh"], w_seg["shank"])
            for seg, beta in (("thigh", bt), ("shank", bs)):
                alpha[seg], extra[seg]["swing_skew"] = _rotation_to_y(beta, w_seg[seg][:, :2])
                extra[seg]["hinge_residual"] = res
        elif strap_method == "hinge":
            q0 = {seg: apply_calibration(finish_calibration(q_ref[seg], lev[seg]), q_gait[seg])
                  for seg in legs}
            alpha["shank"], alpha["thigh"], res = knee_hinge_fit(q0["shank"], q0["thigh"])
            for seg in legs:
                xy = (quat.to_matrix(rot_z(alpha[seg])) @ w_seg[seg].T).T[:, :2]
                e = np.array([0.0, 1.0])
                s3 = xy @ e
                m2 = float(np.mean(s3 * s3))
                extra[seg]["swing_skew"] = float(np.mean(s3 ** 3)) / m2 ** 1.5 if m2 > 0 else 0.0
                extra[seg]["hinge_residual"] = res
        for seg in legs:
            m[seg] = quat.to_matrix(rot_z(alpha[seg])) @ m[seg]
            extra[seg]["strap_deg"] = float(np.degrees(alpha[seg]))
    return {seg: finish_calibration(q_ref[seg], m[seg], tilt_deg=tilt[seg], **extra[seg])
            for seg in q_ref}


def apply_calibration(cal: Calibration, q: np.ndarray) -> np.ndarray:
    """``h * q * conj(m)`` for orientations ``q`` (n, 4), with w >= 0."""
    out = quat.mul(quat.mul(cal.h, q), quat.conj(cal.m))
    return np.where(out[:, :1] < 0, -out, out)


@kernel("(b1[::1], i8[::1], i8, i8, i8, i8)", cost=0.15)
def _scan_still(still, t_ns, i0, run_start, n_min, t_limit):  # pragma: no cover - compiled
    """Continue the search for the first still run of at least ``n_min`` samples.
    Returns (run_start, end, next_i): end = index after the run's last sample used, -1 if not
    decided yet, -2 if the search limit passed without a run."""
    for i in range(i0, len(still)):
        if t_ns[i] > t_limit:
            if run_start >= 0 and i - run_start >= n_min:
                return run_start, i, i
            return run_start, -2, i
        if still[i]:
            if run_start < 0:
                run_start = i
        elif run_start >= 0:
            if i - run_start >= n_min:
                return run_start, i, i
            run_start = -1
    return run_start, -1, len(still)


class Align(Stage):
    """Reference pose and mounting: sensor orientations (per-sensor heading) -> segment
    orientations in one world frame (identity in the standing pose), plus the foot path
    rotated into that frame.

    Holds everything back until the standing pose has ended and (with
    ``estimate_strap_rotation``) ``strap_window_s`` more seconds have arrived, then emits the
    whole buffer and afterwards every block at once.  The corrections found are in the output
    meta ``"align"`` (filled when known) and in ``calibration_``.
    """

    name = "gaitflow.align"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    # the quaternion kernels behind quat.mul/conj/rotate/to_matrix/to_rotvec (not all of
    # gaitflow.kin.quat: ~2.5 s more CPU in a first run)
    kernels = (K.calibrate_block, K.rotate_path_block, _scan_still, quat.mul_array,
               quat.conj_array, quat.rotate_array, quat.to_matrix_array, quat.to_rotvec_array,
               quat._rotvec_finish)
    version = "1"
    latency = "the initial standing period plus strap_window_s (default 10 s) of movement"

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: counted from the start of the standing period."""
        return float(self.still_s) + float(self.strap_window_s)
    same_grid = True
    inputs = {
        "foot": Port(ORIENTATION, "foot sensor orientation (sensor -> its filter's world)"),
        "shank": Port(ORIENTATION, "shank sensor orientation (optional: with the foot alone "
                                   "only the foot and its path are aligned)", optional=True),
        "thigh": Port(ORIENTATION, "thigh sensor orientation (optional, with the shank)",
                      optional=True),
        "position": Port(POSITION, "foot sensor path in the foot filter's world frame",
                         optional=True),
    }
    outputs = {
        "foot": Port(SEGMENT_ORIENTATION, "foot segment -> common world"),
        "shank": Port(SEGMENT_ORIENTATION, "shank segment -> common world"),
        "thigh": Port(SEGMENT_ORIENTATION, "thigh segment -> common world"),
        "position": Port(POSITION, "foot sensor path in the common world frame"),
    }
    params = {
        "still_s": Param("float", 1.0, "length of the standing window averaged for the "
                         "reference pose (the last still_s s of the first still period)",
                         unit="s", bounds=(0.02, 60.0)),
        "onset_guard_s": Param("float", 0.3, "time left out between the reference window and "
                               "the detected start of movement (movement starts before the "
                               "rate threshold is crossed)", unit="s", bounds=(0.0, 10.0)),
        "still_rate": Param("float", 0.3, "a sample is still when every sensor turns slower "
                            "than this", unit="rad/s", bounds=(1e-4, 10.0)),
        "search_s": Param("float", 30.0, "the standing pose must end within this time from "
                          "the start (bounds the buffer)", unit="s", bounds=(0.1, 3600.0)),
        "remove_tilt": Param("bool", True, "remove each sensor's residual tilt in the "
                             "standing pose (leg vertical, foot flat by definition)"),
        "estimate_strap_rotation": Param("bool", True, "estimate the shank and thigh sensors' "
                                         "rotation about the leg from the walking"),
        "estimate_foot_yaw": Param("bool", True, "estimate the foot sensor's yaw on the foot "
                                   "from the walking (the foot's dominant rotation axis is its "
                                   "Y) instead of trusting the declared foot mounting; where the "
                                   "window shows no walking the declared mounting stays (meta "
                                   "align.segments.foot.foot_yaw says which)"),
        "strap_window_s": Param("float", 10.0, "movement after the standing pose used for "
                                "the strap-rotation estimate", unit="s", bounds=(0.5, 600.0)),
        "strap_method": Param("str", "hinge", "hinge: the knee axis that makes thigh and shank "
                              "Y coincide (orientations); hinge_rate: equal rate norms "
                              "perpendicular to the axis (Seel); pca: principal rate axis of "
                              "each segment", choices=STRAP_METHODS),
        "min_axis_ratio": Param("float", 3.0, "minimum dominance (eigenvalue ratio) of the "
                                "medio-lateral rotation axis", bounds=(1.0, None)),
        "without_reference": Param("str", "error", "when the recording has no standing "
                                   "reference pose within search_s: error (the stick leg needs "
                                   "it), or keep: the declared mountings and each filter's "
                                   "heading stay, the path passes unchanged (a foot-only "
                                   "chain; meta align.without_reference says why)",
                                   choices=("error", "keep")),
        "foot_mounting": Param("any", None, "foot sensor mounting: 'default', 3x3 "
                               "R_segment_from_sensor or axis names like 'x:forward,z:up'; "
                               "None = stream meta 'mounting' or the default"),
        "shank_mounting": Param("any", None, "shank sensor mounting (as foot_mounting)"),
        "thigh_mounting": Param("any", None, "thigh sensor mounting (as foot_mounting)"),
    }

    # -- set-up ----------------------------------------------------------------------------
    def reset(self, inputs: dict[str, StreamInfo], ctx) -> None:
        self.mount_ = {}
        # the foot alone (a foot-only pipeline: reference pose, foot yaw, the path's heading)
        # or the foot with the shank and thigh
        self.segs_ = tuple(s for s in SEGS if s in inputs)
        for seg in self.segs_:
            info = inputs[seg]
            declared = getattr(self, f"{seg}_mounting")
            where = f"{ctx.stage_id or 'align'}.{seg}_mounting"
            if declared is None:
                declared = info.meta.get("mounting")
                where = f"stream meta 'mounting' of input {seg!r}"
            self.mount_[seg] = parse_mounting(declared, seg, info.side, where)
        self.rate_hz_ = float(inputs["foot"].rate_hz)
        self.has_pos_ = "position" in inputs
        self.buf_ = {p: Rows(4) for p in self.segs_}
        if self.has_pos_:
            self.buf_["position"] = Rows(6)
        self.rated_ = 0
        self.still_ = np.zeros(0, bool)
        self.run_start_ = -1
        self.ref_end_ = -1
        self.scan_i_ = 0
        self.cal_: dict[str, Calibration] | None = None
        self.calibration_: dict[str, Any] = {}
        self.meta_report_: dict[str, Any] = {}

    def output_infos(self, inputs: dict[str, StreamInfo]) -> dict[str, StreamInfo]:
        self.meta_report_ = {}
        out = {}
        for seg in (s for s in SEGS if s in inputs):
            out[seg] = inputs[seg].derive(type=SEGMENT_ORIENTATION, segment=seg,
                                          meta={"align": self.meta_report_})
        if "position" in inputs:
            out["position"] = inputs["position"].derive(meta={"align": self.meta_report_})
        return out

    # -- data ------------------------------------------------------------------------------
    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        if self.cal_ is not None:
            return self._transform(blocks)
        for p, b in blocks.items():
            self.buf_[p].append(b)
        self._advance()
        if self.cal_ is not None:
            return self._flush()
        return {}

    def finish(self) -> dict[str, Block]:
        if self.cal_ is not None:
            return {}
        n = self._common()
        if n == 0:
            return {}
        if self.ref_end_ < 0:
            n_min = self._n_still()
            if self.run_start_ >= 0 and n - self.run_start_ >= n_min:
                self.ref_end_ = n
            else:
                self._no_reference(
                    f"no standing reference pose found: the sensors are never all still "
                    f"(rate < {self.still_rate} rad/s) for {self.still_s} s within the first "
                    f"{self.search_s} s")
                return self._flush()
        self._calibrate(n)
        return self._flush()

    def _no_reference(self, why: str) -> None:
        """No standing reference pose: an error (``without_reference: error``), or the
        declared mountings and each filter's own heading kept (``keep``: a foot-only chain
        goes on as without this stage; the meta says so)."""
        if self.without_reference != "keep":
            raise RunError(
                f"align: {why}",
                fix="start the recording with the subject standing still (leg vertical, "
                    "foot flat), or adjust align.still_s / align.still_rate / "
                    "align.search_s (a foot-only chain can set align.without_reference=keep "
                    "to keep the declared mounting and the filter's heading)")
        cal = {seg: Calibration(h=quat.identity(), m=mounting_quat(self.mount_[seg]),
                                foot_yaw=f"declared: {why}" if seg == "foot" else "")
               for seg in self.segs_}
        self.cal_ = cal
        self.hm_ = {s: (np.ascontiguousarray(c.h, np.float64).reshape(4),
                        np.ascontiguousarray(c.m, np.float64).reshape(4)) for s, c in cal.items()}
        self.calibration_ = {s: c.report() for s, c in cal.items()}
        self.meta_report_.update({"reference_s": None, "strap_window_s": None,
                                  "remove_tilt": False, "without_reference": why,
                                  "segments": self.calibration_})

    # -- internals -------------------------------------------------------------------------
    def _legs(self) -> bool:
        """The strap rotations are estimated (shank and thigh are connected)."""
        return bool(self.estimate_strap_rotation) and "shank" in self.segs_ and \
            "thigh" in self.segs_

    def _needs_window(self) -> bool:
        return bool(self._legs() or self.estimate_foot_yaw)

    def _n_still(self) -> int:
        return max(2, int(round(self.still_s * self._rate())))

    def _rate(self) -> float:
        if self.rate_hz_ > 0:
            return self.rate_hz_
        t = self.buf_["foot"].view().t_ns
        dt = np.diff(t)
        return 1e9 / float(np.median(dt[dt > 0])) if np.any(dt > 0) else 100.0

    def _common(self) -> int:
        return min(len(self.buf_[s]) for s in self.segs_)  # one grid: the engine checks it

    def _advance(self) -> None:
        n = self._common()
        if n > self.rated_:
            lo = max(self.rated_ - 1, 0)
            t = self.buf_["foot"].t[lo:n]
            rate = np.zeros(n - lo)
            for s in self.segs_:
                w = body_rates(self.buf_[s].v[lo:n], t, self.rate_hz_)
                rate = np.maximum(rate, np.linalg.norm(w, axis=1))
            new = rate[self.rated_ - lo:] < self.still_rate
            self.still_ = np.concatenate([self.still_, new])
            self.rated_ = n
        if self.ref_end_ < 0 and n:
            t_all = self.buf_["foot"].t[:n]
            limit = int(t_all[0] + round(self.search_s * 1e9))
            rs, end, nxt = _scan_still(self.still_, t_all, self.scan_i_, self.run_start_,
                                       self._n_still(), limit)
            self.run_start_, self.scan_i_ = int(rs), int(nxt)
            if end == -2:
                self._no_reference(
                    f"no standing reference pose in the first {self.search_s} s: the "
                    f"sensors are never all still (rate < {self.still_rate} rad/s) for "
                    f"{self.still_s} s")
                return
            if end >= 0:
                self.ref_end_ = int(end)
        if self.ref_end_ >= 0:
            need = self.ref_end_ + (int(round(self.strap_window_s * self._rate()))
                                    if self._needs_window() else 0)
            if n >= need:
                self._calibrate(need)

    def _calibrate(self, stop: int) -> None:
        e = self.ref_end_
        guard = int(round(self.onset_guard_s * self._rate()))
        r1 = max(e - guard, self.run_start_ + 1, 1)
        r0 = max(r1 - self._n_still(), self.run_start_, 0)
        t = self.buf_["foot"].t
        q_ref = {seg: mean_quat(self.buf_[seg].v[r0:r1]) for seg in self.segs_}
        q_gait = t_gait = v_gait = None
        if self._needs_window():
            lo = max(e - 1, 0)
            segs = (("shank", "thigh") if self._legs() else ()) + \
                (("foot",) if self.estimate_foot_yaw else ())
            q_gait = {seg: self.buf_[seg].v[lo:stop] for seg in segs}
            t_gait = t[lo:stop]
            if self.has_pos_ and len(self.buf_["position"]) >= stop:
                v_gait = self.buf_["position"].v[lo:stop, 3:6]
        cal = calibrate_leg(q_ref, self.mount_, remove_tilt=self.remove_tilt, q_gait=q_gait,
                            t_gait_ns=t_gait, rate_hz=self.rate_hz_,
                            strap_method=self.strap_method, min_axis_ratio=self.min_axis_ratio,
                            v_gait=v_gait)
        if not self.estimate_foot_yaw:
            cal["foot"].foot_yaw = "declared: align.estimate_foot_yaw is false"
        self.cal_ = cal
        self.hm_ = {s: (np.ascontiguousarray(c.h, np.float64).reshape(4),
                        np.ascontiguousarray(c.m, np.float64).reshape(4)) for s, c in cal.items()}
        self.calibration_ = {s: c.report() for s, c in cal.items()}
        self.meta_report_.update({
            "reference_s": [float(t[r0] * 1e-9), float(t[r1 - 1] * 1e-9)],
            "strap_window_s": [float(t[min(e, stop - 1)] * 1e-9), float(t[stop - 1] * 1e-9)]
            if self._needs_window() and stop > e else None,
            "remove_tilt": self.remove_tilt, "segments": self.calibration_})

    def _transform(self, blocks: dict[str, Block]) -> dict[str, Block]:
        """Every row through the constant corrections: :func:`apply_calibration` for the
        segments, ``h_foot`` for the foot path (one compiled pass per block and port)."""
        assert self.cal_ is not None
        out = {}
        for seg in self.segs_:
            b = blocks.get(seg)
            if b is not None and len(b):
                v = np.empty((len(b), 4))
                K.calibrate_block(np.ascontiguousarray(b.values, np.float64), *self.hm_[seg], v)
                out[seg] = Block(b.t_ns, v)
        b = blocks.get("position")
        if b is not None and len(b):
            v = np.empty((len(b), 6))
            K.rotate_path_block(np.ascontiguousarray(b.values, np.float64), self.hm_["foot"][0],
                                v)
            out["position"] = Block(b.t_ns, v)
        return out

    def _flush(self) -> dict[str, Block]:
        held = {p: r.view() for p, r in self.buf_.items()}
        self.buf_ = {p: Rows(r.v.shape[1]) for p, r in self.buf_.items()}
        self.still_ = np.zeros(0, bool)
        return self._transform(held)
