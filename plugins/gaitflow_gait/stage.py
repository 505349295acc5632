"""The ``gaitflow.gait_params`` stage: gait events, strides and gait-cycle curves.

Streaming with one stride of latency: a stride (heel strike to heel strike) is emitted when
the stance that follows it has ended, because its length uses the foot-flat position of that
stance.  The stage keeps only the samples since the previous heel strike (bounded memory),
in a buffer that is appended to in place and compacted or doubled only when full (amortised
O(1) per sample).  All per-sample and per-stride work of a block is one call of the compiled
kernel :func:`gaitflow_gait._kernels.gait_block`; the Python here only checks the inputs,
manages the buffer's capacity and wraps the kernel's arrays into blocks.
"""
from __future__ import annotations

import numpy as np

from gaitflow import Block, Param, Port, Stage
from gaitflow.errors import InputError
from gaitflow.kin.streams import EVENTS, GAIT_CYCLE, JOINT_ANGLES, SKELETON, STANCE, STRIDES

from . import _kernels as K

_MIN_CAPACITY = 4096


class GaitParams(Stage):
    """Heel strike, toe off, strides and spatio-temporal parameters from the stick leg.

    Per stride (heel strike to heel strike): length, duration, speed, cadence, stance and
    swing percentage, maximum foot (ankle) clearance, minimum toe clearance, turning angle and
    the sagittal range of motion of hip, knee and ankle; the sagittal angles resampled to
    0..100 % of the cycle (101 points).  Definitions: ``docs/gait-parameters.md`` (and the
    plain-numpy helpers of :mod:`gaitflow_gait.events`); the work of a block runs in one
    compiled kernel (:mod:`gaitflow_gait._kernels`).
    """

    name = "gaitflow.gait_params"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.gait_block,)
    version = "1"
    same_grid = True
    inputs = {"skeleton": Port(SKELETON, "stick leg (ankle, toe, knee, hip, segment "
                                         "orientations)"),
              "joint_angles": Port(JOINT_ANGLES, "anatomical joint angles"),
              "stance": Port(STANCE, "stance flags of the foot (same time grid)")}
    outputs = {"events": Port(EVENTS, "heel strike, toe off, stance start and end"),
               "strides": Port(STRIDES, "one row per stride"),
               "gait_cycle": Port(GAIT_CYCLE, "sagittal angles over the normalised cycle")}
    latency = "one stride (a stride is final when the next stance has ended)"

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: a stride is final when the next stance has ended: at most a stride and a stance."""
        return 2.0 * float(self.max_stride_s)
    params = {
        "max_stride_s": Param("float", 2.5, "strides longer than this (a pause) are dropped",
                              unit="s", bounds=(0.2, None)),
        "min_stride_s": Param("float", 0.4, "strides shorter than this are dropped",
                              unit="s", bounds=(0.0, None)),
        "toe_off_speed": Param("float", 0.1, "toe speed that marks toe off (then extrapolated "
                               "back to zero speed)", unit="m/s", bounds=(0.0, None)),
    }

    def reset(self, inputs, ctx):
        self.buf_ = np.zeros((_MIN_CAPACITY, K.NCOL))  # samples since the last heel strike
        self.bt_ = np.zeros(_MIN_CAPACITY, np.int64)   # their times [ns]
        self.ist_ = np.zeros(K.NI, np.int64)           # integer state (see _kernels.I_*)
        self.ist_[K.I_OPEN] = -1
        self.fst_ = np.zeros(K.NF)                     # the last stance (see _kernels.F_*)
        self.prm_ = np.array([self.min_stride_s, self.max_stride_s, self.toe_off_speed], float)
        self.rate_ = inputs["skeleton"].rate_hz

    # -- buffer --------------------------------------------------------------------------
    def _make_room(self, m: int) -> None:
        """Make room for ``m`` more samples: move the live rows to the front, or double the
        capacity when they would fill more than half of it (amortised O(1) per sample)."""
        off, n = int(self.ist_[K.I_OFF]), int(self.ist_[K.I_N])
        cap = self.bt_.shape[0]
        need = n + m
        if 2 * need > cap:
            cap = max(2 * need, 2 * cap)
            buf = np.empty((cap, K.NCOL))
            bt = np.empty(cap, np.int64)
        else:
            buf, bt = self.buf_, self.bt_
        buf[:n] = self.buf_[off:off + n]  # (a forward move when in place: safe)
        bt[:n] = self.bt_[off:off + n]
        self.buf_, self.bt_ = buf, bt
        self.ist_[K.I_OFF] = 0

    # -- main ----------------------------------------------------------------------------
    def process(self, blocks):
        sk, an, st = blocks["skeleton"], blocks["joint_angles"], blocks["stance"]
        t_sk, t_an, t_st = sk.t_ns, an.t_ns, st.t_ns
        n = len(t_sk)  # one time grid: the engine checks same_grid
        if n == 0:
            return {}
        return self._run(t_sk, t_an, t_st, sk.values, an.values, st.values[:, 0], False)

    def finish(self):
        if self.ist_[K.I_OPEN] >= 0 and self.ist_[K.I_N] > 0:
            t = np.zeros(0, np.int64)
            return self._run(t, t, t, np.zeros((0, SKELETON.width)),
                             np.zeros((0, JOINT_ANGLES.width)), np.zeros(0, np.int8), True)
        return {}

    def _run(self, t_sk, t_an, t_st, skel, ang, flags, close):
        t_sk = np.ascontiguousarray(t_sk, np.int64)
        t_an = np.ascontiguousarray(t_an, np.int64)
        t_st = np.ascontiguousarray(t_st, np.int64)
        skel = np.ascontiguousarray(skel, np.float64)
        ang = np.ascontiguousarray(ang, np.float64)
        flags = flags.astype(np.int8)
        while True:
            status, t_bad, ev_t, ev_v, st_t, strides, cycles = K.gait_block(
                self.buf_, self.bt_, self.ist_, self.fst_, self.prm_, t_sk, t_an, t_st,
                skel, ang, flags, close)
            if status != K.NEED_ROOM:
                break
            self._make_room(len(t_sk))
        if status != K.OK:
            self._fail(status, t_bad)
        out = {}
        if len(ev_t):
            out["events"] = Block(ev_t, ev_v)
        if len(st_t):
            out["strides"] = Block(st_t, strides)
            out["gait_cycle"] = Block(st_t.copy(), cycles)
        return out

    def _fail(self, status: int, t_bad: float) -> None:
        if status == K.GRID_MISMATCH:
            raise ValueError(_GRID_MESSAGE)
        if status == K.EMPTY_STRIDE:
            raise ValueError("array of sample points is empty")  # as np.interp says
        what = ("the heel strike before the stance at" if status == K.BAD_HEEL_STRIKE else
                "the toe off after the heel off at")
        raise InputError(
            f"{self.name}: {what} t = {t_bad:.3f} s is not a number: the skeleton has NaN or "
            "infinite foot orientations or toe positions there", field="skeleton",
            fix="check the orientation and IK stages upstream (a sensor dropout, or an "
                "orientation filter that diverged)")


_GRID_MESSAGE = ("skeleton, joint_angles and stance must share one time grid (resample the "
                 "stance flags or run the stance detector on the same recording)")
