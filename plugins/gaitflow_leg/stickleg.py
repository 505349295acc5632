"""The stick leg of Ahmadi et al. (Eq. 1), with gaitflow's Z as the paper's up axis.

From the segment orientations ``q_a`` (foot), ``q_k`` (shank), ``q_h`` (thigh) in the common
world frame (identity in the standing pose) and the foot sensor path ``p_sensor``::

    p_a = p_sensor - q_a o q_a*            (o: foot sensor position relative to the ankle,
                                             foot frame)
    p_f = p_a + q_a (l_f X) q_a*           toe
    p_k = p_a + q_k (l_s Z) q_k*           knee
    p_h = p_k + q_h (l_t Z) q_h*           hip

The origin is moved so that the ankle of the first sample is (0, 0, 0).  Joint angles come from
:func:`gaitflow.kin.anatomy.joint_angles` with an upright pelvis frame whose heading is the foot's
heading during the most recent stance (causal, held through swing; ``heading: fixed`` keeps
the pelvis facing +X).

The stage computes all this in one compiled call per block
(:func:`gaitflow_leg._kernels.stickleg_block`): the joint positions are those of
:func:`stick_leg` bit for bit, the joint angles those of :func:`gaitflow.kin.anatomy.joint_angles`
on the pelvis of :func:`stance_heading` to a few units in the last place.  When the four
inputs arrive as blocks of one length on one time grid (what ``gaitflow.align`` and the engine
deliver) nothing is buffered or copied; otherwise the rows are held until all four have them.
"""
from __future__ import annotations

__all__ = ["StickLeg", "stick_leg", "stance_heading"]

from typing import Any

import numpy as np

from gaitflow import Block, Param, Port, Stage
from gaitflow.kin import quat
from gaitflow.errors import GaitflowError
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import JOINT_ANGLES, POSITION, SEGMENT_ORIENTATION, SKELETON

from . import _kernels as K
from ._buffer import Rows

_X = np.array([1.0, 0.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])
_SEGS = ("foot", "shank", "thigh")
_TYPICAL_M = {"foot": 0.20, "shank": 0.43, "thigh": 0.45}  # adult, for the example in a fix


def stick_leg(q_foot: np.ndarray, q_shank: np.ndarray, q_thigh: np.ndarray,
              p_sensor: np.ndarray, *, foot_length: float, shank_length: float,
              thigh_length: float, sensor_offset: np.ndarray,
              origin: np.ndarray | None = None) -> np.ndarray:
    """Joint positions (n, 12): ankle, toe, knee, hip (x, y, z each) [m] by Eq. 1.

    ``origin`` is subtracted from every position (the stage passes the first ankle position);
    ``None`` keeps the frame of ``p_sensor``.
    """
    p_a = p_sensor - quat.rotate(q_foot, np.asarray(sensor_offset, float))
    if origin is not None:
        p_a = p_a - origin
    p_f = p_a + quat.rotate(q_foot, foot_length * _X)
    p_k = p_a + quat.rotate(q_shank, shank_length * _Z)
    p_h = p_k + quat.rotate(q_thigh, thigh_length * _Z)
    return np.concatenate([p_a, p_f, p_k, p_h], axis=1)


def stance_heading(q_foot: np.ndarray, vel: np.ndarray, stance_speed: float,
                   previous: float) -> tuple[np.ndarray, float]:
    """Heading [rad] of the walking direction at each sample: the yaw of the foot's X axis at
    the most recent sample whose foot speed is below ``stance_speed`` (foot flat on the
    ground), held through swing; ``previous`` is the heading before the first row.  Returns the
    headings and the value to carry into the next block."""
    n = len(q_foot)
    if n == 0:
        return np.zeros(0), previous
    fwd = quat.rotate(q_foot, np.broadcast_to(_X, (n, 3)))
    yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    stance = np.linalg.norm(vel, axis=1) < stance_speed
    idx = np.where(stance, np.arange(n), -1)
    last = np.maximum.accumulate(idx)
    head = np.where(last >= 0, yaw[np.maximum(last, 0)], previous)
    return head, float(head[-1])


class StickLeg(Stage):
    """Stick-leg reconstruction (Eq. 1 of Ahmadi et al.): ankle, toe, knee and hip positions
    from the segment orientations and the foot sensor path, plus the joint angles."""

    name = "gaitflow.stickleg"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.stickleg_block, K.same_times, quat.rotate_array)  # quat.rotate's kernel
    version = "1"
    latency = "none"
    same_grid = True
    inputs = {
        "foot": Port(SEGMENT_ORIENTATION, "foot segment orientation (common world)"),
        "shank": Port(SEGMENT_ORIENTATION, "shank segment orientation"),
        "thigh": Port(SEGMENT_ORIENTATION, "thigh segment orientation"),
        "position": Port(POSITION, "foot sensor position in the common world frame"),
    }
    outputs = {
        "skeleton": Port(SKELETON, "joint positions and segment orientations"),
        "joint_angles": Port(JOINT_ANGLES, "anatomical joint angles"),
    }
    params = {
        "foot_length": Param("float", None, "ankle to toe along the foot's X; default: "
                             "recording subject.foot_length", unit="m", bounds=(0.0, 1.0),
                             nullable=True),
        "shank_length": Param("float", None, "ankle to knee; default: subject.shank_length",
                              unit="m", bounds=(0.0, 1.5), nullable=True),
        "thigh_length": Param("float", None, "knee to hip; default: subject.thigh_length",
                              unit="m", bounds=(0.0, 1.5), nullable=True),
        "foot_sensor_offset": Param("list", None, "foot sensor position relative to the ankle "
                                    "in the foot frame [x, y, z]; default: "
                                    "subject.foot_sensor_offset", unit="m", nullable=True),
        "heading": Param("str", "last_stance", "pelvis heading: the foot's heading in the last "
                         "stance, or fixed (+X)", choices=("last_stance", "fixed")),
        "stance_speed": Param("float", 0.05, "foot sensor speed below which the foot is taken "
                              "as flat on the ground (for the heading)", unit="m/s",
                              bounds=(0.0, 10.0)),
        "side": Param("str", None, "left or right (default: the foot stream's side, else left)",
                      choices=("left", "right"), nullable=True),
    }

    def reset(self, inputs: dict[str, StreamInfo], ctx) -> None:
        subject = (ctx.recording or {}).get("subject") or {}
        sid = ctx.stage_id or "stickleg"
        self.len_ = {}
        for seg in _SEGS:
            key = f"{seg}_length"
            v = getattr(self, key)
            if v is None:
                v = subject.get(key)
            if v is None:
                raise GaitflowError(
                    f"stickleg: the {seg} length is unknown: the recording metadata has no "
                    f"subject.{key} and the parameter {key} is not set", field=f"subject.{key}",
                    fix=f"import the recording with `--subject {key}=M`, or run with "
                        f"`--set {sid}.{key}=M`: the subject's {seg} length in m (an adult's "
                        f"is about {_TYPICAL_M[seg]:.2f} m; measure it)")
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise GaitflowError(f"stickleg: subject.{key} = {v!r} is not a number (m)",
                                    field=f"subject.{key}",
                                    fix=f"give a length in m, e.g. `--set {sid}.{key}="
                                        f"{_TYPICAL_M[seg]:.2f}`"
                                    ) from None
            if not (0.0 < v < 3.0):
                raise GaitflowError(f"stickleg: {key} = {v} m is not a plausible length",
                                    field=f"subject.{key}",
                                    fix=f"give the length in metres (`--set {sid}.{key}=...`)")
            self.len_[seg] = v
        off = self.foot_sensor_offset
        if off is None:
            off = subject.get("foot_sensor_offset")
        if off is None:
            raise GaitflowError(
                "stickleg: the foot sensor's position relative to the ankle is unknown: the "
                "recording metadata has no subject.foot_sensor_offset and the parameter "
                "foot_sensor_offset is not set", field="subject.foot_sensor_offset",
                fix=f"add subject.foot_sensor_offset [x, y, z] (m, foot frame) to the recording, "
                    f"or run with `--set {sid}.foot_sensor_offset=[0.08,0,0.05]`; "
                    f"[0,0,0] if the sensor sits at the ankle")
        try:
            off = np.asarray(off, float).reshape(3)
        except (TypeError, ValueError):
            raise GaitflowError(f"stickleg: foot_sensor_offset {off!r} is not three numbers (m)",
                                field="subject.foot_sensor_offset",
                                fix=f"e.g. `--set {sid}.foot_sensor_offset=[0.08,0,0.05]`"
                                ) from None
        self.offset_ = off
        self.side_ = self.side or inputs["foot"].side or "left"
        self.buf_ = {p: Rows(POSITION.width if p == "position" else 4) for p in self.inputs}
        self.origin_: np.ndarray | None = None
        self.pelvis_ = np.array([1.0, 0.0])  # held pelvis frame (cos, sin of heading/2)
        self.lengths_ = np.array([self.len_[s] for s in _SEGS])
        self.work_ = np.empty(K.N_WORK)
        self.fixed_ = self.heading == "fixed"
        self.side_sign_ = 1.0 if self.side_ != "right" else -1.0
        self.held_ = False  # rows buffered (inputs arrived unequal)

    def output_infos(self, inputs: dict[str, StreamInfo]) -> dict[str, StreamInfo]:
        meta: dict[str, Any] = {"lengths_m": dict(self.len_),
                                "foot_sensor_offset_m": [float(x) for x in self.offset_],
                                "heading": self.heading}
        base = inputs["foot"]
        return {"skeleton": base.derive(type=SKELETON, segment="", meta={"stickleg": meta}),
                "joint_angles": base.derive(type=JOINT_ANGLES, segment="",
                                            meta={"stickleg": meta})}

    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        rows = self._aligned(blocks)
        if rows is None:
            rows = self._buffered(blocks)
            if rows is None:
                return {}
        t, qf, qs, qt, pos = rows
        n = len(t)
        if self.origin_ is None:
            self.origin_ = pos[0, :3] - quat.rotate(qf[0], self.offset_)
        skel = np.empty((n, SKELETON.width))
        ang = np.empty((n, JOINT_ANGLES.width))
        K.stickleg_block(qf, qs, qt, pos, self.lengths_, self.offset_, self.origin_,
                         self.stance_speed, self.fixed_, self.side_sign_, self.pelvis_, skel,
                         ang, self.work_)
        return {"skeleton": Block(t, skel), "joint_angles": Block(t, ang)}

    def _aligned(self, blocks: dict[str, Block]) -> tuple[np.ndarray, ...] | None:
        """The common case, without copies: nothing buffered and four blocks of one length on
        one time grid.  Returns (t, foot, shank, thigh, position) or None."""
        if self.held_:
            return None
        f, s, h, p = (blocks.get("foot"), blocks.get("shank"), blocks.get("thigh"),
                      blocks.get("position"))
        if f is None or s is None or h is None or p is None:
            return None
        t = f.t_ns
        n = len(t)
        if n == 0 or len(s) != n or len(h) != n or len(p) != n or t.dtype != np.int64 or \
                not K.same_times(t, s.t_ns, h.t_ns, p.t_ns):
            return None
        c = np.ascontiguousarray
        return (t, c(f.values, np.float64), c(s.values, np.float64), c(h.values, np.float64),
                c(p.values, np.float64))

    def _buffered(self, blocks: dict[str, Block]) -> tuple[np.ndarray, ...] | None:
        """The general case: append to the buffers and take the rows that all four inputs
        have; the rest stays buffered.  Returns (t, foot, shank, thigh, position) or None."""
        for p, b in blocks.items():
            self.buf_[p].append(b)
        n = min(len(r) for r in self.buf_.values())
        if n == 0:
            self.held_ = any(len(r) for r in self.buf_.values())
            return None
        t = self.buf_["foot"].t[:n].copy()  # one time grid: the engine checks same_grid
        # views: the buffers are replaced below, so these rows are not overwritten
        vals = tuple(self.buf_[p].v[:n] for p in ("foot", "shank", "thigh", "position"))
        for p, r in self.buf_.items():  # keep the rows not yet matched
            rest = r.view(n)
            self.buf_[p] = Rows(r.v.shape[1])
            self.buf_[p].append(rest)
        self.held_ = any(len(r) for r in self.buf_.values())
        return (t,) + vals
