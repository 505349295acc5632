"""``gaitflow.zupt``: the drift-free foot path (zero-velocity update + linear de-drift).

Per sample, the specific force is rotated into the world frame with the orientation stream and
gravity is removed.  In stance the velocity is zero and the position does not change.  Each
swing (from the last stance sample before it to the first stance sample after it) is
integrated from zero velocity; the velocity it ends with is pure drift, so the ramp from 0 at
the swing's start to that value at its end is subtracted (the velocity is zero again at the
next stance); the position is integrated from the corrected velocity.  With
``level_floor: true`` the height of every stance is reset to the floor (the first stance's
height, or ``floor_height_m``) and the height error of each swing is removed linearly too;
with ``level_floor: auto`` that is decided per swing: a height change within what the tilt
and integration errors make (``auto_tol_m`` plus ``tan(auto_slope_deg)`` times the swing's
horizontal displacement) is drift and removed (the stance stays at the height of the one before
it), a larger one is a real rise (stairs, ramps) and kept.

Streaming: stance samples are emitted as they arrive (they are final); the samples of a swing
are emitted when the next stance begins, so the latency is at most one stride and the stage
keeps at most the current swing in memory (bounded by ``max_swing_s``).  The whole recording
in one block gives exactly the same numbers.  Details and the start/end-in-motion policy:
``docs/stance-and-foot-path.md``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from gaitflow import Block, InputError, Param, Port, Stage, empty_block
from gaitflow.kin.conventions import GRAVITY
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import IMU_RAW, ORIENTATION, POSITION, STANCE

from . import _kernels as K

__all__ = ["Zupt"]


class Zupt(Stage):
    """Foot path by ZUPT: world-frame acceleration integrated per swing, velocity reset to 0
    in stance, the swing's velocity drift removed linearly between stances, position from the
    corrected velocity; optional level-floor constraint.  Output in the world frame (Z up),
    origin = the sensor's position at the start of the recording."""

    name = "gaitflow.zupt"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.world_acceleration, K.zupt_run)
    version = "1"
    same_grid = True
    inputs = {
        "imu": Port(IMU_RAW, "raw IMU of the foot: acc [m/s^2] specific force (gyr unused)"),
        "orientation": Port(ORIENTATION, "sensor -> world quaternion of the same sensor"),
        "stance": Port(STANCE, "1 while the foot is still (from a stance detector)"),
    }
    outputs = {"position": Port(POSITION, "sensor position [m] and velocity [m/s], world "
                                          "frame, origin = the sensor at the start")}
    latency = "one stride"

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: a swing is emitted when the next stance begins; longer ones are not integrated."""
        return float(self.max_swing_s)
    params = {
        "integration": Param("str", "trapezoidal", "integration scheme of velocity and "
                                                   "position: 'trapezoidal' or 'rectangular' "
                                                   "(backward Euler, as x-io's script)",
                             choices=("trapezoidal", "rectangular")),
        "level_floor": Param("any", False, "false: heights as integrated; true: every stance "
                                           "on the floor, each swing's height drift removed "
                                           "linearly (a level floor); 'auto': per swing, "
                                           "level when its height change is within "
                                           "auto_tol_m + tan(auto_slope_deg) x its horizontal "
                                           "displacement, else the rise is kept (stairs, ramps)",
                             choices=(False, True, "auto")),
        "auto_tol_m": Param("float", 0.04, "level_floor auto: height change of a swing always "
                                           "taken as drift", unit="m", bounds=(0.0, 1.0)),
        "auto_slope_deg": Param("float", 20.0, "level_floor auto: slope below which a swing's "
                                              "height change (over its horizontal "
                                              "displacement) is taken as drift", unit="deg",
                                bounds=(0.0, 45.0)),
        "floor_height_m": Param("float", None, "floor height for level_floor (None = the "
                                               "height of the first stance)", unit="m",
                                bounds=(-1e4, 1e4), nullable=True),
        "gravity": Param("float", GRAVITY, "gravity removed from the world-frame specific "
                                           "force", unit="m/s^2", bounds=(0.1, 100.0)),
        "open_ends": Param("str", "nan", "samples before the first / after the last stance, "
                                         "where no zero-velocity anchor exists on one side: "
                                         "'nan' (position unknown) or 'integrate' (integrate "
                                         "backwards from the first stance / forwards from the "
                                         "last, without de-drift)",
                           choices=("nan", "integrate")),
        "max_swing_s": Param("float", 10.0, "longest swing integrated; a longer one (no stance "
                                            "found) is written as NaN up to the next stance, "
                                            "and bounds the memory", unit="s",
                             bounds=(0.01, 3600.0)),
    }

    # -- life cycle ------------------------------------------------------------------------
    def reset(self, inputs: dict[str, StreamInfo], ctx: Any) -> None:
        self.where_ = f"stage {getattr(ctx, 'stage_id', '') or self.name!r}"
        rate = float(inputs["imu"].rate_hz or 0.0)
        if not (rate > 0.0 and math.isfinite(rate)):
            raise InputError(f"{self.where_}, input 'imu': the stream has no sample rate "
                             f"(rate_hz={rate!r}); the integration uses dt = 1/rate_hz",
                             field="rate_hz",
                             fix="import the recording onto a regular time grid (the importer "
                                 "sets rate_hz)")
        self.rate_ = rate
        self.dt_ = 1.0 / rate
        self.max_swing_n_ = max(1, int(round(self.max_swing_s * rate)))
        self.floor_ = math.nan if self.floor_height_m is None else float(self.floor_height_m)
        self.level_ = {False: K.LEVEL_OFF, True: K.LEVEL_ON, "auto": K.LEVEL_AUTO}[
            self.level_floor if isinstance(self.level_floor, str) else bool(self.level_floor)]
        self.auto_slope_ = math.tan(math.radians(self.auto_slope_deg))
        self.fs_ = np.zeros(K.F_SIZE)
        self.ist_ = np.zeros(2, np.int64)
        self.aw_ = np.zeros((0, 3))
        self.st_ = np.zeros(0, np.uint8)
        self.t_ = np.zeros(0, np.int64)

    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        imu, q, st = blocks["imu"], blocks["orientation"], blocks["stance"]
        n = len(imu)  # one time grid: the engine checks same_grid
        if n:
            acc = np.ascontiguousarray(imu.values[:, 3:6], dtype=np.float64)
            qv = np.ascontiguousarray(q.values, dtype=np.float64)
            self._check_finite(imu.t_ns, acc, IMU_RAW.fields[3:6], "imu")
            self._check_finite(q.t_ns, qv, ORIENTATION.fields, "orientation")
            aw = np.empty((n, 3))
            K.world_acceleration(qv, acc, self.gravity, aw)
            self.aw_ = np.concatenate([self.aw_, aw])
            self.st_ = np.concatenate([self.st_, st.values[:, 0].astype(np.uint8)])
            self.t_ = np.concatenate([self.t_, imu.t_ns.astype(np.int64)])
        return {"position": self._run(final=False)}

    def finish(self) -> dict[str, Block]:
        return {"position": self._run(final=True)}

    # -- helpers ---------------------------------------------------------------------------
    def _run(self, final: bool) -> Block:
        n = len(self.st_)
        if not n:
            return empty_block(POSITION)
        out = np.empty((n, 6))
        k = K.zupt_run(self.aw_, self.st_, final, self.fs_, self.ist_, self.dt_,
                       self.integration == "trapezoidal", self.level_,
                       self.open_ends == "integrate", self.max_swing_n_, self.floor_,
                       self.auto_tol_m, self.auto_slope_, out)
        blk = Block(self.t_[:k].copy(), out[:k].copy())
        self.aw_ = self.aw_[k:]
        self.st_ = self.st_[k:]
        self.t_ = self.t_[k:]
        return blk

    def _check_finite(self, t_ns: np.ndarray, v: np.ndarray, fields, port: str) -> None:
        ok = np.isfinite(v)
        if ok.all():
            return
        row, col = np.argwhere(~ok)[0]
        raise InputError(f"{self.where_}, input {port!r}: {fields[col]} is not finite at t = "
                         f"{t_ns[row] * 1e-9:.6f} s; the foot path cannot integrate through it",
                         field=fields[col],
                         fix="fill or cut the gap in the recording (importer) before the "
                             "orientation and zupt stages")

    @property
    def buffered(self) -> int:
        """Samples held back (the current swing, or the samples before the first stance)."""
        return len(getattr(self, "st_", ()))
