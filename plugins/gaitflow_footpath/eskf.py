"""``gaitflow.eskf_zupt``: the foot path by an error-state Kalman filter with zero-velocity
updates and a Rauch-Tung-Striebel smoother over each swing (an alternative to
``gaitflow.zupt``'s linear de-drift).

Nominal state per sample: position and velocity in the world frame, integrated from the
world-frame acceleration (``q acc q* - g``, trapezoidal) from zero velocity at the last stance
sample before the swing.  Error state (9): position, velocity and attitude error
``[dp, dv, dtheta]`` (world frame, small angles).  Between two samples

    dp' = dp + dt dv,   dv' = dv + dt [f_w x] dtheta,   dtheta' = dtheta

with ``f_w`` the specific force in the world frame (a tilt error of the orientation stream
turns part of gravity and of the foot's acceleration into a false acceleration), process noise
``acc_noise^2 dt`` on the velocity and ``gyro_noise^2 dt`` on the attitude.  At the first
stance sample after the swing the velocity is zero (the measurement ``v_nominal = dv``,
``zupt_sigma``) and, with a level floor, the height equals the one of the stance before
(``level_sigma``).  The filter's update at that sample is carried back over the swing by the
RTS smoother (``x_k = C_k x_{k+1}``, ``C_k = P_k F_k^T P_{k+1|k}^-1``), so each sample of the
swing gets the error the whole swing implies, shaped by the dynamics (a tilt error grows the
velocity error with the acceleration profile instead of linearly in time).  With its one
measurement at the end of the swing the smoother is computed in its backward (Bryson-Frazier)
form, ``x_k = P_k g_k``, ``g_k = F_k^T g_k+1``: the same estimate without a matrix inverse per
sample.

Stance samples keep the stance position with zero velocity; the samples before the first and
after the last stance have no anchor and are NaN; a swing longer than ``max_swing_s`` is NaN up
to the next stance (as ``gaitflow.zupt``).  Streaming with one stride of latency: a swing is
emitted when the next stance begins, so the memory is bounded by the longest swing.  The
per-swing work is one compiled kernel (:func:`rts_swing`).  Accuracy against the linear
de-drift: ``docs/stance-and-foot-path.md``.
"""
from __future__ import annotations

__all__ = ["EskfZupt", "rts_swing", "runs_block"]

import math
from typing import Any

import numpy as np

from gaitflow import Block, InputError, Param, Port, Stage, empty_block
from gaitflow.kin.jit import kernel
from gaitflow.kin.conventions import GRAVITY
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import IMU_RAW, ORIENTATION, POSITION, STANCE

from . import _kernels as K


@kernel(inline="always")
def _f_times(fx, fy, fz, dt, a, out):  # pragma: no cover - compiled
    """``out = F a`` for a 9x9 ``a``, F = I + dt E (position <- velocity, velocity <-
    [f x] attitude): only the rows of position and velocity change."""
    for c in range(9):
        for r in range(9):
            out[r, c] = a[r, c]
        for i in range(3):
            out[i, c] += dt * a[3 + i, c]
        out[3, c] += dt * (-fz * a[7, c] + fy * a[8, c])
        out[4, c] += dt * (fz * a[6, c] - fx * a[8, c])
        out[5, c] += dt * (-fy * a[6, c] + fx * a[7, c])


@kernel(inline="always")
def _solve_spd(a, b):  # pragma: no cover - compiled
    """``a^-1 b`` for a small symmetric positive definite ``a`` (Cholesky; no LAPACK, which
    would multiply the kernel's compile time)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = np.sqrt(acc) if i == j else acc / low[j, j]
    y = np.zeros(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= low[i, k] * y[k]
        y[i] = acc / low[i, i]
    x = np.zeros(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]
    return x


@kernel("(f8[:, ::1], f8, f8, f8, f8, f8, f8, f8, b1, f8, f8[:, ::1], f8[:, ::1])", cost=2.3)
def rts_swing(aw, dt, g, acc_noise, gyro_noise, sig_v0, sig_tilt0, zupt_sigma, level,
              level_sigma, pos, vel):  # pragma: no cover - compiled
    """One swing: ``aw`` (m + 1, 3) world acceleration [m/s^2] from the last stance sample
    (index 0, velocity 0, position 0) to the first stance sample after it (index m).  Writes
    the smoothed position and velocity relative to sample 0 into ``pos``/``vel`` (m + 1, 3).
    ``level``: also the height of sample m is that of sample 0.

    With one measurement, at the end, the RTS smoothed error is ``x_k = P_k G_k S^-1 z``
    (``G_k = F_k^T ... F_m-1^T H^T``), computed backwards as ``g_k = F_k^T g_k+1`` (the
    Bryson-Frazier form of the same smoother): no matrix inverse per sample."""
    m = aw.shape[0] - 1
    vel[0, 0] = 0.0
    vel[0, 1] = 0.0
    vel[0, 2] = 0.0
    pos[0, 0] = 0.0
    pos[0, 1] = 0.0
    pos[0, 2] = 0.0
    for k in range(m):  # nominal integration (trapezoidal), from rest
        for c in range(3):
            vel[k + 1, c] = vel[k, c] + 0.5 * dt * (aw[k, c] + aw[k + 1, c])
            pos[k + 1, c] = pos[k, c] + 0.5 * dt * (vel[k, c] + vel[k + 1, c])
    if m == 0:
        return
    # forward covariance propagation P_k+1 = F P F^T + Q (no measurement inside the swing)
    ps = np.zeros((m + 1, 9, 9))
    for i in range(3, 6):
        ps[0, i, i] = sig_v0 * sig_v0
    for i in range(6, 9):
        ps[0, i, i] = sig_tilt0 * sig_tilt0
    qv = acc_noise * acc_noise * dt
    qt = gyro_noise * gyro_noise * dt
    t1 = np.empty((9, 9))
    t2 = np.empty((9, 9))
    for k in range(m):
        fx, fy, fz = aw[k, 0], aw[k, 1], aw[k, 2] + g   # specific force, world frame
        _f_times(fx, fy, fz, dt, ps[k], t1)              # F P
        for r in range(9):                               # (F P)^T = P F^T
            for c in range(9):
                t2[r, c] = t1[c, r]
        _f_times(fx, fy, fz, dt, t2, t1)                 # F P F^T
        for r in range(9):
            for c in range(9):
                ps[k + 1, r, c] = 0.5 * (t1[r, c] + t1[c, r])
        for i in range(3):
            ps[k + 1, i, i] += 1e-14
            ps[k + 1, 3 + i, 3 + i] += qv
            ps[k + 1, 6 + i, 6 + i] += qt
    # the measurement at the stance: velocity zero (and the height of the stance before)
    nz = 4 if level else 3
    s = np.zeros((nz, nz))
    z = np.zeros(nz)
    idx = np.zeros(nz, np.int64)
    for i in range(3):
        idx[i] = 3 + i
        z[i] = vel[m, i]
    if level:
        idx[3] = 2
        z[3] = pos[m, 2]
    for a in range(nz):
        for b in range(nz):
            s[a, b] = ps[m, idx[a], idx[b]]
        s[a, a] += (level_sigma * level_sigma if (level and a == 3) else
                    zupt_sigma * zupt_sigma)
    w = _solve_spd(s, z)
    gvec = np.zeros(9)                                   # g_m = H^T S^-1 z
    for a in range(nz):
        gvec[idx[a]] += w[a]
    for k in range(m, -1, -1):
        if k < m:                                        # g_k = F_k^T g_k+1
            fx, fy, fz = aw[k, 0], aw[k, 1], aw[k, 2] + g
            g0 = gvec.copy()
            for i in range(3):
                gvec[3 + i] = g0[3 + i] + dt * g0[i]
            gvec[6] = g0[6] + dt * (fz * g0[4] - fy * g0[5])
            gvec[7] = g0[7] + dt * (-fz * g0[3] + fx * g0[5])
            gvec[8] = g0[8] + dt * (fy * g0[3] - fx * g0[4])
        for c in range(3):                               # x_k = P_k g_k
            dp = 0.0
            dv = 0.0
            for j in range(9):
                dp += ps[k, c, j] * gvec[j]
                dv += ps[k, 3 + c, j] * gvec[j]
            pos[k, c] -= dp
            vel[k, c] -= dv


@kernel("(b1[::1], f8[:, ::1], i8[::1], i8, b1, i8, b1, f8, f8, f8, f8, f8, f8, f8, b1, f8, "
        "f8[::1], f8[:, ::1], i8[::1])", cost=2.5)
def runs_block(st, aw, ends, i, final, max_n, lost, dt, g, acc_noise, gyro_noise, sig_v0,
               sig_tilt0, zupt_sigma, level, level_sigma, p, out, state):  # pragma: no cover
    """The stance and swing runs of a buffer from sample ``i`` (what
    :meth:`EskfZupt._run` does run by run, in one call): stance runs get the position ``p``
    (3,) and zero velocity, each swing between two stance samples is smoothed by
    :func:`rts_swing` and moves ``p`` (with ``level``: not its height), a swing longer than
    ``max_n`` samples is NaN up to the next stance (``lost``: already in one).  ``ends``: the
    end of every run (the last is ``n``).  ``state`` gets ``[keep, lost]``: the first sample
    kept for the next call (``n``: none; the anchor of an open swing otherwise)."""
    n = st.shape[0]
    keep = n
    r = 0
    while i < n:
        while ends[r] <= i:
            r += 1
        e = ends[r]  # the run i..e-1
        if st[i]:
            lost = False
            for k in range(i, e):
                for c in range(3):
                    out[k, c] = p[c]
                    out[k, 3 + c] = 0.0
            i = e
            continue
        if lost:
            i = e
            continue
        if e - i > max_n:
            lost = True
            i = e
            continue
        if e >= n:
            if not final:
                keep = i - 1
            break
        a = i - 1
        m1 = e - a + 1
        seg = np.empty((m1, 3))
        for k in range(m1):
            for c in range(3):
                seg[k, c] = aw[a + k, c]
        pos = np.empty((m1, 3))
        vel = np.empty((m1, 3))
        rts_swing(seg, dt, g, acc_noise, gyro_noise, sig_v0, sig_tilt0, zupt_sigma, level,
                  level_sigma, pos, vel)
        for k in range(1, m1 - 1):
            for c in range(3):
                out[a + k, c] = p[c] + pos[k, c]
                out[a + k, 3 + c] = vel[k, c]
        e0 = p[0] + pos[m1 - 1, 0]
        e1 = p[1] + pos[m1 - 1, 1]
        e2 = p[2] if level else p[2] + pos[m1 - 1, 2]
        p[0] = e0
        p[1] = e1
        p[2] = e2
        i = e
    state[0] = keep
    state[1] = 1 if lost else 0


class EskfZupt(Stage):
    """Foot path by an error-state Kalman filter (position, velocity, attitude error) with
    zero-velocity updates at each stance and an RTS smoother over each swing; optional level
    floor.  Output in the world frame (Z up), origin = the sensor at the first stance."""

    name = "gaitflow.eskf_zupt"
    kernels = (K.world_acceleration, rts_swing, runs_block)
    version = "1"
    same_grid = True
    inputs = {
        "imu": Port(IMU_RAW, "raw IMU of the foot: acc [m/s^2] specific force"),
        "orientation": Port(ORIENTATION, "sensor -> world quaternion of the same sensor"),
        "stance": Port(STANCE, "1 while the foot is still (from a stance detector)"),
    }
    outputs = {"position": Port(POSITION, "sensor position [m] and velocity [m/s], world "
                                          "frame, origin = the sensor at the first stance")}
    latency = "one stride"
    params = {
        "acc_noise": Param("float", 0.05, "accelerometer white noise density",
                           unit="m/s^2/sqrt(Hz)", bounds=(1e-6, 10.0)),
        "gyro_noise": Param("float", 0.005, "attitude random walk of the orientation stream "
                                            "(gyro noise density)", unit="rad/s/sqrt(Hz)",
                            bounds=(1e-7, 1.0)),
        "tilt_sigma_deg": Param("float", 1.0, "attitude error of the orientation stream at "
                                              "the start of a swing (1 sigma)", unit="deg",
                                bounds=(1e-4, 30.0)),
        "velocity_sigma": Param("float", 0.01, "velocity at the stance before a swing "
                                               "(1 sigma)", unit="m/s", bounds=(1e-6, 1.0)),
        "zupt_sigma": Param("float", 0.01, "zero-velocity measurement noise at the stance "
                                           "after a swing", unit="m/s", bounds=(1e-6, 1.0)),
        "level_floor": Param("any", False, "false: heights as estimated; true: the height of "
                                           "every stance is the one of the stance before (a "
                                           "measurement); 'auto': so when the swing's height "
                                           "change is within auto_tol_m + tan(auto_slope_deg) "
                                           "x its horizontal displacement",
                             choices=(False, True, "auto")),
        "level_sigma": Param("float", 0.005, "level-floor height measurement noise", unit="m",
                             bounds=(1e-6, 1.0)),
        "auto_tol_m": Param("float", 0.04, "level_floor auto: height change always taken as "
                                           "drift", unit="m", bounds=(0.0, 1.0)),
        "auto_slope_deg": Param("float", 2.5, "level_floor auto: slope below which a swing's "
                                              "height change is taken as drift", unit="deg",
                                bounds=(0.0, 45.0)),
        "gravity": Param("float", GRAVITY, "gravity removed from the world-frame specific "
                                           "force", unit="m/s^2", bounds=(0.1, 100.0)),
        "max_swing_s": Param("float", 10.0, "longest swing integrated; a longer one is NaN up "
                                            "to the next stance (bounds the memory)", unit="s",
                             bounds=(0.01, 3600.0)),
    }

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: a swing is emitted when the next stance
        begins."""
        return float(self.max_swing_s)

    def reset(self, inputs: dict[str, StreamInfo], ctx: Any) -> None:
        self.where_ = f"stage {getattr(ctx, 'stage_id', '') or self.name!r}"
        rate = float(inputs["imu"].rate_hz or 0.0)
        if not (rate > 0.0 and math.isfinite(rate)):
            raise InputError(f"{self.where_}, input 'imu': the stream has no sample rate "
                             f"(rate_hz={rate!r}); the integration uses dt = 1/rate_hz",
                             field="rate_hz", fix="import the recording onto a regular time "
                                                  "grid (the importer sets rate_hz)")
        self.dt_ = 1.0 / rate
        self.max_n_ = max(1, int(round(self.max_swing_s * rate)))
        self.slope_ = math.tan(math.radians(self.auto_slope_deg))
        self.t_ = np.zeros(0, np.int64)
        self.aw_ = np.zeros((0, 3))
        self.st_ = np.zeros(0, bool)
        self.started_ = False          # a stance has been seen
        self.lost_ = False             # in a swing longer than max_swing_s
        self.anchor_ = False           # the buffer starts with an emitted stance sample
        self.p_ = np.zeros(3)          # position of the current / last stance

    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        imu, q, st = blocks["imu"], blocks["orientation"], blocks["stance"]
        n = len(imu)
        if n:
            acc = np.ascontiguousarray(imu.values[:, 3:6], dtype=np.float64)
            qv = np.ascontiguousarray(q.values, dtype=np.float64)
            if not (np.isfinite(acc).all() and np.isfinite(qv).all()):
                row = int(np.flatnonzero(~(np.isfinite(acc).all(1) & np.isfinite(qv).all(1)))[0])
                raise InputError(f"{self.where_}: the acceleration or orientation is not "
                                 f"finite at t = {imu.t_ns[row] * 1e-9:.6f} s; the foot path "
                                 "cannot integrate through it", field="imu",
                                 fix="fill or cut the gap in the recording (importer)")
            aw = np.empty((n, 3))
            K.world_acceleration(qv, acc, self.gravity, aw)
            self.t_ = np.concatenate([self.t_, imu.t_ns.astype(np.int64)])
            self.aw_ = np.concatenate([self.aw_, aw])
            self.st_ = np.concatenate([self.st_, st.values[:, 0] > 0])
        return {"position": self._run(False)}

    def finish(self) -> dict[str, Block]:
        return {"position": self._run(True)}

    def _run(self, final: bool) -> Block:
        """Emit every sample that is final; keep a swing in progress, with the stance sample
        before it (its anchor, already emitted: ``anchor_``), until the next stance begins.
        Works run by run (stance runs filled at once, one kernel call per swing), not sample
        by sample."""
        t, aw, st = self.t_, self.aw_, self.st_
        n = len(st)
        out = np.full((n, 6), np.nan)
        first = 1 if self.anchor_ else 0
        i, keep = first, n
        if not self.started_:  # before the first stance: no anchor, NaN
            hits = np.flatnonzero(st[i:])
            self.started_ = bool(len(hits))
            i = i + int(hits[0]) if len(hits) else n
        ends = np.append(np.flatnonzero(st[1:] != st[:-1]) + 1, n)  # end of each run
        if self.level_floor is not True and self.level_floor is not False or i >= n:
            pass  # level_floor "auto" (two passes per swing): run by run below
        else:  # every run in one kernel call: the same arithmetic, the same order
            state = np.zeros(2, np.int64)
            p = np.array(self.p_, np.float64)
            runs_block(np.ascontiguousarray(st), np.ascontiguousarray(aw), ends, i, final,
                       self.max_n_, self.lost_, self.dt_, self.gravity, self.acc_noise,
                       self.gyro_noise, self.velocity_sigma,
                       math.radians(self.tilt_sigma_deg), self.zupt_sigma,
                       self.level_floor is True, self.level_sigma, p, out, state)
            self.p_, self.lost_ = p, bool(state[1])
            keep = int(state[0])
            i = n
        while i < n:
            e = int(ends[np.searchsorted(ends, i, side="right")])  # the run i..e-1
            if st[i]:
                self.lost_ = False
                out[i:e, :3] = self.p_
                out[i:e, 3:] = 0.0
                i = e
                continue
            if self.lost_:
                i = e  # a swing longer than max_swing_s: NaN up to the next stance
                continue
            if e - i > self.max_n_:
                self.lost_ = True
                i = e
                continue
            if e >= n:
                if not final:
                    keep = i - 1  # wait for the stance after it
                break  # (final: an open end, NaN)
            self._swing(aw, i - 1, e, out)
            i = e
        if keep == n and not final and n and st[n - 1] and self.started_:
            keep = n - 1  # the last stance sample anchors a swing that may follow
        stop = keep + 1 if keep < n else n  # the anchor is emitted once
        blk = Block(t[first:stop].copy(), out[first:stop].copy()) if stop > first \
            else empty_block(POSITION)
        self.anchor_ = keep < n
        self.t_, self.aw_, self.st_ = t[keep:], aw[keep:], st[keep:]
        return blk

    def _swing(self, aw: np.ndarray, a: int, j: int, out: np.ndarray) -> None:
        """Smooth the swing between the stance samples ``a`` and ``j`` into ``out``."""
        seg = np.ascontiguousarray(aw[a:j + 1])
        pos, vel = np.empty((j - a + 1, 3)), np.empty((j - a + 1, 3))
        args = (self.dt_, self.gravity, self.acc_noise, self.gyro_noise, self.velocity_sigma,
                math.radians(self.tilt_sigma_deg), self.zupt_sigma)
        level = self.level_floor is True
        if self.level_floor == "auto":
            rts_swing(seg, *args, False, self.level_sigma, pos, vel)
            level = abs(pos[-1, 2]) <= self.auto_tol_m + self.slope_ * math.hypot(
                pos[-1, 0], pos[-1, 1])
        rts_swing(seg, *args, bool(level), self.level_sigma, pos, vel)
        out[a + 1:j, :3] = self.p_ + pos[1:-1]
        out[a + 1:j, 3:] = vel[1:-1]
        end = self.p_ + pos[-1]
        if level:
            end[2] = self.p_[2]  # the stance after a level swing keeps the height
        self.p_ = end

    @property
    def buffered(self) -> int:
        """Samples held back (the current swing and its anchor)."""
        return len(getattr(self, "st_", ()))
