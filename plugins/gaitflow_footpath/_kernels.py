"""Compiled kernels of the ZUPT foot path (``gaitflow.zupt``).

:func:`world_acceleration` rotates the specific force into the world frame and removes
gravity; :func:`zupt_run` walks through the buffered samples, labels stance samples at once
and integrates each swing, with linear velocity de-drift (and optionally the level-floor
height correction), as soon as the stance after it begins.
"""
from __future__ import annotations

import numpy as np

from gaitflow.kin.jit import kernel
from gaitflow.kin.quat import rotate_nb

__all__ = ["world_acceleration", "zupt_run", "LEVEL_OFF", "LEVEL_ON", "LEVEL_AUTO", "BEFORE", "STANCE", "SWING", "LOST",
           "F_PX", "F_PY", "F_PZ", "F_FLOOR", "F_AX", "F_AY", "F_AZ", "F_SIZE"]

# level-floor modes
LEVEL_OFF, LEVEL_ON, LEVEL_AUTO = 0, 1, 2

# modes
BEFORE = 0   # no stance seen yet
STANCE = 1   # in a stance
SWING = 2    # in a swing (its samples are buffered)
LOST = 3     # the swing was longer than max_swing: NaN until the next stance

# float state layout
F_PX, F_PY, F_PZ = 0, 1, 2     # position of the current / last stance [m]
F_FLOOR = 3                    # floor height [m] (level_floor)
F_AX, F_AY, F_AZ = 4, 5, 6     # world acceleration at the last stance sample [m/s^2]
F_SIZE = 7


@kernel("(f8[:, ::1], f8[:, ::1], f8, f8[:, ::1])", cost=0.3)
def world_acceleration(q, acc, g, out):  # pragma: no cover - compiled
    """``out[i] = q_i acc_i q_i* - (0, 0, g)``: the sensor's acceleration in the world frame
    (Z up).  ``q`` (n, 4) sensor -> world, scalar first (normalised here); ``acc`` (n, 3)
    specific force [m/s^2]."""
    for i in range(q.shape[0]):
        w, x, y, z = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        nq = np.sqrt(w * w + x * x + y * y + z * z)
        w /= nq
        x /= nq
        y /= nq
        z /= nq
        ax, ay, az = rotate_nb(w, x, y, z, acc[i, 0], acc[i, 1], acc[i, 2])
        out[i, 0] = ax
        out[i, 1] = ay
        out[i, 2] = az - g


@kernel("(f8[:, ::1], i8, i8)", strict=True, cost=0.1)
def _nan_rows(out, k0, k1):  # pragma: no cover - compiled
    for k in range(k0, k1):
        for c in range(6):
            out[k, c] = np.nan


@kernel("(f8[:, ::1], i8, i8, f8, f8, f8, f8, b1, f8[:, ::1])", strict=True, cost=0.3)
def _integrate(aw, k0, m, a0x, a0y, a0z, dt, trap, vel):  # pragma: no cover - compiled
    """``vel[i]`` (i = 0..m) = velocity after i steps from 0 at the anchor sample, whose
    acceleration is ``a0``; step i uses rows ``k0 + i - 1`` (and the one before it)."""
    vel[0, 0] = 0.0
    vel[0, 1] = 0.0
    vel[0, 2] = 0.0
    px, py, pz = a0x, a0y, a0z
    for i in range(1, m + 1):
        cx = aw[k0 + i - 1, 0]
        cy = aw[k0 + i - 1, 1]
        cz = aw[k0 + i - 1, 2]
        if trap:
            vel[i, 0] = vel[i - 1, 0] + 0.5 * dt * (px + cx)
            vel[i, 1] = vel[i - 1, 1] + 0.5 * dt * (py + cy)
            vel[i, 2] = vel[i - 1, 2] + 0.5 * dt * (pz + cz)
        else:
            vel[i, 0] = vel[i - 1, 0] + dt * cx
            vel[i, 1] = vel[i - 1, 1] + dt * cy
            vel[i, 2] = vel[i - 1, 2] + dt * cz
        px, py, pz = cx, cy, cz


@kernel()
def _positions(vel, m, p0x, p0y, p0z, dt, trap, pos):  # pragma: no cover - compiled
    pos[0, 0] = p0x
    pos[0, 1] = p0y
    pos[0, 2] = p0z
    for i in range(1, m + 1):
        for c in range(3):
            if trap:
                pos[i, c] = pos[i - 1, c] + 0.5 * dt * (vel[i - 1, c] + vel[i, c])
            else:
                pos[i, c] = pos[i - 1, c] + dt * vel[i, c]


@kernel("(f8[:, ::1], u1[::1], b1, f8[::1], i8[::1], f8, b1, i8, b1, i8, f8, f8, f8, "
        "f8[:, ::1])", cost=2.5)
def zupt_run(aw, st, final, fs, ist, dt, trap, level, open_integrate, max_swing,
             floor_height, auto_tol, auto_slope, out):  # pragma: no cover - compiled
    """Emit what is final among the buffered samples.

    ``aw`` (n, 3) world accelerations and ``st`` (n,) stance flags of the samples not
    emitted yet (the first row follows the last emitted one); ``fs``/``ist`` the float state
    and ``[mode, any row emitted yet]`` (updated in place); ``out`` (n, 6) receives
    ``pos_xyz, vel_xyz`` of the emitted rows.  A swing (or the part before the first stance)
    longer than ``max_swing`` samples is NaN whatever the block sizes.  Returns the number
    of rows emitted (always a prefix of the buffer); the caller keeps the rest (the current
    swing, or the samples before the first stance).  ``floor_height`` is NaN for "the height
    of the first stance".  ``level``: ``LEVEL_OFF``, ``LEVEL_ON`` (every stance on the floor)
    or ``LEVEL_AUTO`` (a swing whose de-drifted height change is within ``auto_tol + auto_slope
    x`` its horizontal displacement ends at the height of the stance before it; a larger one
    keeps its rise: stairs, ramps).
    """
    n = aw.shape[0]
    mode = ist[0]
    k = 0
    while k < n:
        if mode == BEFORE:
            f = -1
            for j in range(k, n):
                if st[j] != 0:
                    f = j
                    break
            if f < 0 or f - k > max_swing:
                # no stance yet to anchor the velocity (or too long before it): unknown, and
                # the origin becomes the first stance
                if f >= 0 or final or (n - k) > max_swing:
                    e = n if f < 0 else f
                    _nan_rows(out, k, e)
                    k = e
                    fs[F_PX] = 0.0
                    fs[F_PY] = 0.0
                    fs[F_PZ] = 0.0
                    if level != LEVEL_OFF:
                        fs[F_FLOOR] = 0.0 if np.isnan(floor_height) else floor_height
                        fs[F_PZ] = fs[F_FLOOR]
                    mode = LOST
                    continue
                break
            sx, sy, sz = 0.0, 0.0, 0.0  # position of the first stance
            if f > k:
                if open_integrate:
                    # integrate backwards from the first stance (velocity 0 there)
                    m = f - k
                    vel = np.zeros((m + 1, 3))
                    pos = np.zeros((m + 1, 3))
                    # reversed time: row f - i is reached after i steps
                    for i in range(1, m + 1):
                        j = f - i
                        for c in range(3):
                            if trap:
                                vel[i, c] = vel[i - 1, c] - 0.5 * dt * (aw[j, c] + aw[j + 1, c])
                            else:
                                vel[i, c] = vel[i - 1, c] - dt * aw[j + 1, c]
                            if trap:
                                pos[i, c] = pos[i - 1, c] - 0.5 * dt * (vel[i - 1, c] + vel[i, c])
                            else:
                                pos[i, c] = pos[i - 1, c] - dt * vel[i - 1, c]
                    if ist[1] == 0 and k == 0:
                        # origin = the sensor at the first sample of the recording
                        sx, sy, sz = -pos[m, 0], -pos[m, 1], -pos[m, 2]
                    for i in range(1, m + 1):
                        j = f - i
                        out[j, 0] = pos[i, 0] + sx
                        out[j, 1] = pos[i, 1] + sy
                        out[j, 2] = pos[i, 2] + sz
                        out[j, 3] = vel[i, 0]
                        out[j, 4] = vel[i, 1]
                        out[j, 5] = vel[i, 2]
                else:
                    _nan_rows(out, k, f)
            fs[F_PX] = sx
            fs[F_PY] = sy
            fs[F_PZ] = sz
            if level != LEVEL_OFF:
                fs[F_FLOOR] = sz if np.isnan(floor_height) else floor_height
                fs[F_PZ] = fs[F_FLOOR]
            k = f
            mode = STANCE
        elif mode == STANCE:
            if st[k] != 0:
                out[k, 0] = fs[F_PX]
                out[k, 1] = fs[F_PY]
                out[k, 2] = fs[F_PZ]
                out[k, 3] = 0.0
                out[k, 4] = 0.0
                out[k, 5] = 0.0
                fs[F_AX] = aw[k, 0]
                fs[F_AY] = aw[k, 1]
                fs[F_AZ] = aw[k, 2]
                k += 1
            else:
                mode = SWING
        elif mode == SWING:
            e = -1
            for j in range(k, n):
                if st[j] != 0:
                    e = j
                    break
            if (e < 0 and (n - k) > max_swing) or (e >= 0 and e - k > max_swing):
                # a swing longer than max_swing: unknown; the track resumes at the next stance
                # from the position of the last one
                e = n if e < 0 else e
                _nan_rows(out, k, e)
                k = e
                mode = LOST
                continue
            if e < 0:
                if final:
                    if open_integrate:
                        # after the last stance: plain integration, no de-drift possible
                        m = n - k
                        vel = np.zeros((m + 1, 3))
                        pos = np.zeros((m + 1, 3))
                        _integrate(aw, k, m, fs[F_AX], fs[F_AY], fs[F_AZ], dt, trap, vel)
                        _positions(vel, m, fs[F_PX], fs[F_PY], fs[F_PZ], dt, trap, pos)
                        for i in range(1, m + 1):
                            for c in range(3):
                                out[k + i - 1, c] = pos[i, c]
                                out[k + i - 1, 3 + c] = vel[i, c]
                    else:
                        _nan_rows(out, k, n)
                    k = n
                break
            m = e - k + 1  # steps from the anchor (last stance sample) to the next stance
            vel = np.zeros((m + 1, 3))
            pos = np.zeros((m + 1, 3))
            _integrate(aw, k, m, fs[F_AX], fs[F_AY], fs[F_AZ], dt, trap, vel)
            # linear de-drift: the velocity must be 0 again at the next stance
            for i in range(1, m + 1):
                r = i / m
                for c in range(3):
                    vel[i, c] -= r * vel[m, c]
            for c in range(3):
                vel[m, c] = 0.0
            _positions(vel, m, fs[F_PX], fs[F_PY], fs[F_PZ], dt, trap, pos)
            target = np.nan
            if level == LEVEL_ON:
                target = fs[F_FLOOR]
            elif level == LEVEL_AUTO:
                # the height change the swing's tilt and integration errors can make: a
                # constant plus a slope times the horizontal distance; within it, level
                rise = pos[m, 2] - fs[F_PZ]
                dh = np.sqrt((pos[m, 0] - fs[F_PX]) ** 2 + (pos[m, 1] - fs[F_PY]) ** 2)
                if abs(rise) <= auto_tol + auto_slope * dh:
                    target = fs[F_PZ]
            if not np.isnan(target):
                dz = pos[m, 2] - target
                for i in range(1, m + 1):
                    pos[i, 2] -= dz * (i / m)
                for i in range(1, m):
                    vel[i, 2] -= dz / (m * dt)
                pos[m, 2] = target
            for i in range(1, m):
                for c in range(3):
                    out[k + i - 1, c] = pos[i, c]
                    out[k + i - 1, 3 + c] = vel[i, c]
            fs[F_PX] = pos[m, 0]
            fs[F_PY] = pos[m, 1]
            fs[F_PZ] = pos[m, 2]
            k = e
            mode = STANCE
        else:  # LOST
            if st[k] != 0:
                mode = STANCE
            else:
                _nan_rows(out, k, k + 1)
                k += 1
    ist[0] = mode
    if k > 0:
        ist[1] = 1
    return k
