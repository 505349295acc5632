"""Stage ``gaitflow.ccd``: the kinematic model adjustment of Ahmadi et al.

The stick leg built from the segment orientations (foot -> shank -> thigh) is adjusted to a
kinematic model with a 3-DoF hip, a 1-DoF (hinge) knee and a 3-DoF ankle, each within
biomechanical limits (swing-twist for the ball joints).  Per frame, with the hip fixed at its
measured position, Cyclic Coordinate Descent rotates the knee and the hip so that the ankle
reaches its measured position, clamping every joint after every step; the foot then takes its
measured orientation, clamped to the ankle limits.  See ``docs/ik.md``.
"""
from __future__ import annotations

__all__ = ["CCD", "HEADING_WINDOW_S", "HEADING_MIN_TRAVEL_M", "estimate_lengths",
           "pelvis_heading"]

import math
from typing import Any

import numpy as np

from gaitflow.kin import anatomy
from gaitflow.block import Block, concat, empty_block
from gaitflow.errors import GaitflowError, InputError
from gaitflow.params import Param
from gaitflow.stage import Port, RunContext, Stage
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import JOINT_ANGLES, SKELETON

from . import _kernels as K
from .limits import JointLimits

HEADING_WINDOW_S = 1.0
"""Pelvis heading: the hip's horizontal displacement is taken over this window [s]."""
HEADING_MIN_TRAVEL_M = 0.2
"""Pelvis heading: updated only when the hip moved at least this far [m] over the window."""

_SEGMENTS = ("foot", "shank", "thigh")


def estimate_lengths(values: np.ndarray) -> np.ndarray:
    """Median foot, shank and thigh lengths [m] of (n, 24) SKELETON rows with finite values:
    ``|toe - ankle|``, ``|knee - ankle|``, ``|hip - knee|``.  NaN if there is no such row."""
    v = np.asarray(values, float)
    v = v[np.all(np.isfinite(v), axis=1)]
    if not len(v):
        return np.full(3, np.nan)
    ankle, toe, knee, hip = v[:, 0:3], v[:, 3:6], v[:, 6:9], v[:, 9:12]
    return np.array([np.median(np.linalg.norm(toe - ankle, axis=1)),
                     np.median(np.linalg.norm(knee - ankle, axis=1)),
                     np.median(np.linalg.norm(hip - knee, axis=1))])


class _Heading:
    """Pelvis heading estimator (state carried across blocks; see :func:`pelvis_heading`).
    The stage hands the same state to :func:`gaitflow_ik._kernels.ccd_stage_nb`."""

    def __init__(self, method: str, rate_hz: float, stance_speed: float) -> None:
        self.method = method
        self.code = K.HEADINGS.index(method)
        self.stance_speed = float(stance_speed)
        self.ring = np.zeros((max(1, int(round(HEADING_WINDOW_S * rate_hz))), 2))
        self.hstate = np.zeros(4)
        self.sstate = np.zeros(6)
        self.t_prev = np.zeros(1, np.int64)

    def __call__(self, values: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
        n = len(values)
        if self.method == "fixed":
            return np.where(np.all(np.isfinite(values), axis=1), 0.0, np.nan)
        if self.method == "hip_travel":
            return K.pelvis_heading_nb(np.ascontiguousarray(values[:, 9:11]),
                                       np.ascontiguousarray(values[:, 12:16]), self.ring,
                                       self.hstate, HEADING_MIN_TRAVEL_M)
        return K.stance_heading_nb(np.ascontiguousarray(values[:, 0:3]),
                                   np.ascontiguousarray(values[:, 12:16]),
                                   np.ascontiguousarray(t_ns, dtype=np.int64).reshape(n),
                                   self.sstate, self.t_prev, self.stance_speed)


def pelvis_heading(values: np.ndarray, t_ns: np.ndarray, method: str = "last_stance",
                   stance_speed: float = 0.05, rate_hz: float = 256.0) -> np.ndarray:
    """Heading [rad] of the pelvis frame for (n, 24) SKELETON rows at times ``t_ns``, exactly
    as the stage computes it (``method`` = its ``heading`` parameter):

    * ``last_stance``: the heading of the foot's X axis at the most recent frame whose ankle
      speed is below ``stance_speed`` [m/s] (the definition of ``gaitflow.stickleg``);
    * ``hip_travel``: the direction of the hip's horizontal travel over the last
      :data:`HEADING_WINDOW_S`, updated while the hip moved at least
      :data:`HEADING_MIN_TRAVEL_M` over that window, else held (before that: the heading of
      the foot's X axis at the first valid frame);
    * ``fixed``: 0 (the pelvis faces +X).
    """
    v = np.ascontiguousarray(values, dtype=np.float64)
    return _Heading(method, rate_hz, stance_speed)(v, np.asarray(t_ns))


class CCD(Stage):
    """Kinematic model adjustment (Ahmadi et al.): CCD inverse kinematics of the stick leg
    with swing-twist joint limits (hip and ankle 3 DoF, knee hinge).

    Input ``skeleton``: the stick leg (:data:`~gaitflow.kin.streams.SKELETON`).  Outputs: the
    adjusted ``skeleton`` (hip at its measured position, ankle within ``tolerance_m`` of its
    measured position when reachable, every joint inside its limits, constant segment lengths)
    and the anatomical ``joint_angles`` of the adjusted leg (:func:`gaitflow.kin.anatomy.joint_angles`;
    pelvis frame upright, heading per the ``heading`` parameter, by default the foot's heading
    in the last stance as in ``gaitflow.stickleg``).

    Segment lengths [m]: the ``*_length_m`` parameters, else ``subject.{foot,shank,thigh}_length``
    of the recording metadata, else the median over the first ``length_window_s`` of valid
    frames of the skeleton (the output of that window is held back until it is complete).
    """

    name = "gaitflow.ccd"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.ccd_stage_nb, K.spline_eval_array)
    version = "1"
    inputs = {"skeleton": Port(SKELETON, "stick leg from the segment orientations")}
    outputs = {"skeleton": Port(SKELETON, "model-adjusted stick leg"),
               "joint_angles": Port(JOINT_ANGLES, "joint angles of the adjusted leg")}
    params = {
        "tolerance_m": Param("float", 1e-4, "stop when the ankle is this close to its target",
                             unit="m", bounds=(1e-9, 1.0)),
        "max_iterations": Param("int", 20, "CCD iterations per frame at most (one iteration "
                                "= a knee step and a hip step)", bounds=(0, 100000)),
        "limits": Param("str", "default", "joint limits YAML file (format: docs/ik.md), or "
                        "'default' for the shipped published ranges of motion"),
        "side": Param("str", "auto", "leg side; 'auto' takes it from the skeleton stream",
                      choices=("auto", "left", "right")),
        "warm_start": Param("str", "measured", "start each frame from the measured segment "
                            "orientations (the paper) or from the previous frame's solution",
                            choices=("measured", "previous")),
        "heading": Param("str", "last_stance", "pelvis heading: the foot's heading in the last "
                         "stance (as gaitflow.stickleg), the direction of hip travel, or fixed "
                         "(+X)", choices=("last_stance", "hip_travel", "fixed")),
        "stance_speed": Param("float", 0.05, "ankle speed below which the foot is on the ground "
                              "(heading: last_stance)", unit="m/s", bounds=(0.0, 10.0)),
        "knee_step": Param("str", "analytic", "first knee step of each frame: closed-form "
                           "(the knee angle matching the hip-target distance) or the classic "
                           "CCD step throughout (slow near a straight knee)",
                           choices=("analytic", "classic")),
        "foot_length_m": Param("float", None, "ankle-to-toe length (default: recording "
                               "subject.foot_length, else estimated)", unit="m",
                               bounds=(0.0, 2.0), nullable=True),
        "shank_length_m": Param("float", None, "ankle-to-knee length (default: recording "
                                "subject.shank_length, else estimated)", unit="m",
                                bounds=(0.01, 2.0), nullable=True),
        "thigh_length_m": Param("float", None, "knee-to-hip length (default: recording "
                                "subject.thigh_length, else estimated)", unit="m",
                                bounds=(0.01, 2.0), nullable=True),
        "length_window_s": Param("float", 1.0, "segment lengths not given: estimate them over "
                                 "this much valid data at the start", unit="s",
                                 bounds=(0.0, 600.0)),
    }
    latency = ("length_window_s at the start when the segment lengths are estimated from the "
               "skeleton; none when they are given")

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: the segment-length window at the start (when lengths are estimated)."""
        return float(self.length_window_s)

    # -- set-up ----------------------------------------------------------------------------
    def reset(self, inputs: dict[str, StreamInfo], ctx: RunContext) -> None:
        info = inputs["skeleton"]
        side = self.side if self.side != "auto" else info.side
        if side not in ("left", "right"):
            raise GaitflowError(
                f"{self.name}: the skeleton stream does not say which leg it is "
                f"(side {info.side!r})", field="side",
                fix="set the stage parameter side: left or side: right")
        self.side_ = side
        self.limits_ = JointLimits.load(self.limits)
        self.hipp_ = self.limits_.hip.packed(side)
        self.ankp_ = self.limits_.ankle.packed(side)
        self.knee_lo_, self.knee_hi_ = self.limits_.knee.range_rad
        rate = info.rate_hz if info.rate_hz > 0 else 256.0
        self.rate_ = rate
        given = self._given_lengths(ctx)
        self.given_lengths_ = given
        self.lengths_ = None if any(v is None for v in given) else np.array(given, float)
        self.window_ = max(1, int(round(self.length_window_s * rate)))
        self.pending_: list[Block] = []
        self.heading_ = _Heading(self.heading, rate, self.stance_speed)
        self.cstate_ = np.zeros(6)
        self.side_sign_ = 1.0 if side == "left" else -1.0
        self.diag_ = np.zeros(len(K.DIAG))
        self.args_ = np.empty((anatomy.JOINT_ANGLE_ARGS, 0))
        self.work_ = np.empty((K.N_WORK, K.CHUNK))

    def _given_lengths(self, ctx: RunContext) -> list[float | None]:
        subject = (ctx.recording or {}).get("subject") or {}
        if not isinstance(subject, dict):
            raise InputError("recording metadata 'subject' is not a mapping",
                             field="recording.subject",
                             fix="give subject: {foot_length: m, shank_length: m, "
                                 "thigh_length: m}")
        out: list[float | None] = []
        for seg in _SEGMENTS:
            v = getattr(self, f"{seg}_length_m")
            if v is None and subject.get(f"{seg}_length") is not None:
                raw = subject[f"{seg}_length"]
                ok = isinstance(raw, (int, float)) and not isinstance(raw, bool) and \
                    math.isfinite(float(raw)) and (0.0 if seg == "foot" else 0.01) <= raw <= 2.0
                if not ok:
                    raise InputError(
                        f"{seg} length {raw!r} is not a length in metres",
                        field=f"recording.subject.{seg}_length",
                        fix=f"give the {seg} length in m (e.g. 0.4), or set the stage "
                            f"parameter {seg}_length_m")
                v = float(raw)
            out.append(v)
        return out

    def output_infos(self, inputs: dict[str, StreamInfo]) -> dict[str, StreamInfo]:
        infos = super().output_infos(inputs)
        meta = {"joint_limits": self.limits_.source, "side": self.side_}
        return {k: v.derive(side=self.side_, meta=meta) for k, v in infos.items()}

    # -- data ------------------------------------------------------------------------------
    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        b = blocks["skeleton"]
        if self.lengths_ is not None:
            return self._solve(b)
        if len(b):
            self.pending_.append(b)
        allb = concat(self.pending_, SKELETON)
        valid = np.all(np.isfinite(allb.values), axis=1)
        if int(valid.sum()) < self.window_:
            return self._empty()
        first = np.flatnonzero(valid)[: self.window_]
        self._set_lengths(estimate_lengths(allb.values[first]))
        self.pending_ = []
        return self._solve(allb)

    def finish(self) -> dict[str, Block]:
        if self.lengths_ is not None or not self.pending_:
            return {}
        allb = concat(self.pending_, SKELETON)
        self.pending_ = []
        self._set_lengths(estimate_lengths(allb.values))
        return self._solve(allb)

    def _set_lengths(self, est: np.ndarray) -> None:
        lengths = np.array([g if g is not None else e for g, e in zip(self.given_lengths_, est)])
        for seg, v, lo, field in zip(_SEGMENTS, lengths, (0.0, 0.01, 0.01),
                                     ("toe_*", "knee_*", "hip_*")):
            if math.isfinite(v) and not lo <= v <= 2.0:
                raise InputError(
                    f"{self.name}: the {seg} length estimated from the skeleton is {v:.4g} m",
                    field=f"skeleton.{field}",
                    fix=f"check the skeleton input, or set the stage parameter {seg}_length_m")
        self.lengths_ = np.ascontiguousarray(lengths, dtype=np.float64)

    def _empty(self) -> dict[str, Block]:
        return {"skeleton": empty_block(SKELETON), "joint_angles": empty_block(JOINT_ANGLES)}

    def _solve(self, b: Block) -> dict[str, Block]:
        """The block through :func:`gaitflow_ik._kernels.ccd_stage_nb` (heading, CCD, outputs,
        diagnostics) and :func:`gaitflow.kin.anatomy.angles_from_args` (the joint angles, numpy's
        vectorised arcsin/arctan2): a fixed number of calls per block, whatever its length."""
        n = len(b)
        if n == 0:
            return self._empty()
        vals = b.values
        if vals.dtype != np.float64 or not vals.flags.c_contiguous:
            vals = np.ascontiguousarray(vals, dtype=np.float64)
        t_ns = b.t_ns
        if t_ns.dtype != np.int64 or not t_ns.flags.c_contiguous:
            t_ns = np.ascontiguousarray(t_ns, dtype=np.int64)
        skel = np.empty((n, 24))
        ang = np.empty((n, 7))
        h = self.heading_
        lengths = self.lengths_
        if np.isfinite(lengths).all():
            if self.args_.shape[1] != n:  # scratch, reused while the block size stays
                self.args_ = np.empty((anatomy.JOINT_ANGLE_ARGS, n))
            args = self.args_
            K.ccd_stage_nb(vals, t_ns, h.code, h.stance_speed, h.sstate, h.t_prev, h.ring,
                           h.hstate, HEADING_MIN_TRAVEL_M, lengths, self.hipp_,
                           self.knee_lo_, self.knee_hi_, self.ankp_, self.tolerance_m,
                           self.max_iterations, self.warm_start == "previous",
                           self.knee_step == "analytic", self.cstate_, skel, args,
                           self.diag_, self.work_)
            anatomy.angles_from_args(args, self.side_sign_, ang)
        else:  # no segment lengths (no valid frame at all): the heading still advances
            h(vals, t_ns)
            skel[:] = np.nan
            ang[:] = np.nan
            self.diag_[0] += n
        return {"skeleton": Block(b.t_ns, skel), "joint_angles": Block(b.t_ns, ang)}

    def describe_state(self) -> dict[str, Any]:
        """Counters since the last reset: frames, solved, frames clamped or missed, frames whose
        ankle missed the tolerance (unreachable targets), largest remaining ankle error [m] and
        the total CCD iterations."""
        d = {k: int(v) for k, v in zip(K.DIAG, self.diag_)}
        d["max_error_m"] = float(self.diag_[K.DIAG.index("max_error_m")])
        return d
