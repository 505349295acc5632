"""Bilateral gait parameters: both feet of one run in one world frame.

Input per side (:class:`SideData`): the stride table (``strides/v1`` rows), the gait events
(heel strike, toe off) and the foot-flat stances with the mean foot position of each
(:func:`stance_positions` from ``intervals/v1`` and the foot track).  Output
(:func:`bilateral`): step time, step length, step width, double and single support, the
stride parameters with their SD and CV per side, and the left/right symmetry of stride time,
stride length, stance and swing; each over the straight strides and over all strides
(labelled), from the stride table's ``turn`` flags.

**One world frame.**  Each foot's path comes in its own frame: the origin is that foot at the
start, and the heading is its own (the declared or estimated mounting of that foot, or the
filter's arbitrary start heading), so two feet that are not parallel in the standing pose
(toes out) walk in directions a few degrees apart.  The common frame is made from the walk
itself: per foot, the *direction of progression* is the direction of the sum of its first
straight stride vectors (stance to stance, at least ``min_stride_m`` long, up to
``heading_strides`` of them, stopping at the first that turns more than ``max_turn_deg`` from
the ones before; the very first stride, which leaves the standing pose sideways when the
feet stand wider than they walk, is left out when a second one follows); each path is rotated about its first stance so that this direction is
+X.  The first stances (the standing pose) are then placed side by side, left at
``+w/2`` and right at ``-w/2`` on Y, where ``w`` is the standing separation of the feet (the
subject's ``hip_width``: distance between the two ankle centres standing).  Step width is
measured relative to that placement, so without ``hip_width`` it is not reported (``None``):
two independent foot paths cannot see how far apart the feet are.  Step length and step time
do not depend on ``w``.

Definitions (after Huxham et al. 2006, *Gait & Posture* 23:140; Robinson et al. 1987):

* a **step** of foot B ends with B's heel strike; it starts at the other foot A's preceding
  heel strike (step time), which must lie inside B's stride (the feet alternate: two heel
  strikes of B in a row, as in a knee raise or a pivot, make no step) and, with stride
  tables, inside a stride of either foot (no pause between); heel strikes that make no step
  are counted (``skipped.heel_strikes_not_a_step``).  Its length and width come from the foot-flat positions:
  ``d`` = B's stance after that heel strike minus A's stance during it; step length is ``d``
  along A's stride direction (A's stance before to A's stance after), step width the distance
  across it;
* **double support** of a stride of foot S (heel strike to heel strike): the time both feet
  are in stance (heel strike to toe off of each foot, the stride table's stance), in % of the
  stride; **single support** of S: S in stance while the other foot swings;
* **symmetry**: ratio left/right of the side means, and the symmetry index
  ``SI = 100 |L - R| / ((L + R) / 2)`` (Robinson et al. 1987; 0 = symmetric);
* **variability**: SD (sample, n - 1) and CV = 100 SD / mean per side; the median beside
  the mean (a short recording with a few odd strides).

A value that cannot be computed (too few strides, no heel strike events, no ``hip_width``)
is ``None``, never NaN; the counts of what was left out are in ``skipped``.
"""
from __future__ import annotations

__all__ = ["SideData", "bilateral", "stance_positions", "common_frame", "PARAMS",
           "side_data_from_streams", "heading_drift", "stance_intervals_stream",
           "progression_angles"]

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gaitflow.kin.streams import EVENT_CODES, STRIDES

HS, TO = EVENT_CODES["heel_strike"], EVENT_CODES["toe_off"]
PARAMS = (("stride_time_s", "duration_s"), ("stride_length_m", "length_m"),
          ("stance_pct", "stance_pct"), ("swing_pct", "swing_pct"),
          ("cadence_spm", "cadence_spm"), ("speed_m_s", "speed_m_s"))
"""(summary name, strides/v1 column) of the per-stride parameters summarised per side."""
SYMMETRY = ("stride_time_s", "stride_length_m", "stance_pct", "swing_pct")


@dataclass
class SideData:
    """What the bilateral parameters need of one foot.

    ``strides``: (n, STRIDES.width) rows; ``events_t`` [s] / ``events_code``: the gait
    events (codes of ``gaitflow.kin.streams.EVENT_CODES``); ``stances``: (m, 5) rows
    ``[t_start_s, t_end_s, x, y, z]``, the foot-flat intervals with the mean foot position
    [m] in that foot's own frame."""

    strides: np.ndarray = field(default_factory=lambda: np.zeros((0, STRIDES.width)))
    events_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    events_code: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stances: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    stances_skipped: int = 0


def stance_positions(intervals: np.ndarray, t_s: np.ndarray, pos: np.ndarray
                     ) -> tuple[np.ndarray, int]:
    """Rows ``[t_start, t_end, x, y, z]`` of the stance intervals (``(k, 2)`` [s]) with the
    mean of the finite rows of ``pos`` (n, >= 3) [m] at times ``t_s`` inside each, and the
    count of intervals left out (no finite position inside: e.g. the open end)."""
    skipped = 0
    if len(t_s) == 0:
        return np.zeros((0, 5)), int(len(intervals))
    if not len(intervals):
        return np.zeros((0, 5)), 0
    lo = np.searchsorted(t_s, intervals[:, 0], "left")
    hi = np.searchsorted(t_s, intervals[:, 1], "right")
    # intervals whose rows are all finite (the usual case): their sums at once, by
    # np.add.reduceat over the rows (row after row, as mean(axis=0) adds them), divided by
    # the count as mean() does; the others one by one, over their finite rows
    n = len(pos)
    cnt = np.maximum(hi - lo, 0)
    fin = np.isfinite(pos[:, :3])
    if fin.all():  # one pass over the whole array instead of a test per row
        ok = None
        full = cnt > 0
    else:
        ok = fin[:, 0] & fin[:, 1] & fin[:, 2]
        nbad = np.concatenate([[0], np.cumsum(~ok)])
        full = (cnt > 0) & (nbad[np.maximum(hi, lo)] - nbad[lo] == 0)
    res = np.empty((len(intervals), 5))
    res[:, :2] = intervals[:, :2]
    keep = full.copy()
    if full.any():
        if int(hi[full].max()) < n:
            p3 = pos[:, :3]
        else:  # reduceat's indices must be rows: one more, so that an interval may end last
            p3 = np.empty((n + 1, 3))
            p3[:n] = pos[:, :3]
            p3[n] = 0.0
        idx = np.empty(2 * int(full.sum()), np.intp)
        idx[0::2], idx[1::2] = lo[full], hi[full]
        sums = np.add.reduceat(p3, idx, axis=0)[0::2]
        res[full, 2:] = sums / cnt[full][:, None]
    for k in np.flatnonzero(~full):
        i, j = int(lo[k]), int(hi[k])
        sel = ok[i:j] if ok is not None else np.zeros(0, bool)  # (all finite: empty ones)
        if not sel.any():
            skipped += 1
            continue
        res[k, 2:] = pos[i:j, :3][sel].mean(axis=0)
        keep[k] = True
    out = res[keep]
    return (out if len(out) else np.zeros((0, 5))), skipped


def progression_angles(intervals: np.ndarray, pos_t_s: np.ndarray, pos: np.ndarray,
                       foot_t_s: np.ndarray, foot_q: np.ndarray,
                       min_length_m: float = 0.5) -> np.ndarray:
    """The foot progression angle [deg] per stride of at least ``min_length_m``: the
    horizontal direction from one stance's mean position to the next (``intervals`` (k, 2)
    [s], ``pos`` at ``pos_t_s``, world frame) minus the foot's mean yaw in the stance before
    it (``foot_q`` (n, 4) scalar-first segment->world quaternions at ``foot_t_s``); positive
    when the stride points to the foot's left.  Includes any error of the foot's yaw."""
    from gaitflow.kin import quat

    st, _ = stance_positions(intervals, pos_t_s, pos)
    out = []
    for a, b in zip(st[:-1], st[1:]):
        d = b[2:4] - a[2:4]
        m = (foot_t_s >= a[0]) & (foot_t_s <= a[1])
        if np.hypot(*d) < min_length_m or not m.any():
            continue
        yaw = np.angle(np.mean(np.exp(1j * quat.yaw_of(foot_q[m]))))
        out.append(np.degrees(np.angle(np.exp(1j * (np.arctan2(d[1], d[0]) - yaw)))))
    return np.array(out)


def _wrap(a: np.ndarray | float) -> Any:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def progression_heading(stances: np.ndarray, *, min_stride_m: float = 0.3,
                        heading_strides: int = 4, max_turn_deg: float = 25.0
                        ) -> float | None:
    """Direction [rad] of progression of one foot at the start of its walk (see the module
    docstring), or None when it has no stride of ``min_stride_m``."""
    if len(stances) < 2:
        return None
    d = np.diff(stances[:, 2:4], axis=0)
    n = np.hypot(d[:, 0], d[:, 1])
    first = int(np.argmax(n >= min_stride_m)) if np.any(n >= min_stride_m) else len(n)
    if first + 1 < len(n) and n[first + 1] >= min_stride_m:
        # the first stride leaves the standing pose, where the feet stand wider (or
        # narrower) than they walk: it moves sideways, so it is left out
        d, n = d[first + 1:], n[first + 1:]
    acc = np.zeros(2)
    used = 0
    for v, length in zip(d, n):
        if length < min_stride_m:
            if used:
                break  # a pause or a shuffle after the first strides: stop there
            continue
        if used and abs(_wrap(math.atan2(v[1], v[0]) - math.atan2(acc[1], acc[0]))) > \
                math.radians(max_turn_deg):
            break
        acc += v
        used += 1
        if used >= heading_strides:
            break
    return math.atan2(acc[1], acc[0]) if used else None


def common_frame(sides: dict[str, SideData], standing_width_m: float | None
                 ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Stance positions of every side in the common frame (module docstring) and a report
    ``{"heading_deg": {side: rotation applied}, "standing_width_m": w, "how": ...}``."""
    out: dict[str, np.ndarray] = {}
    head: dict[str, float | None] = {}
    w = standing_width_m if standing_width_m is not None and math.isfinite(
        standing_width_m) else None
    for side, d in sides.items():
        st = d.stances
        th = progression_heading(st)
        head[side] = None if th is None else math.degrees(th)
        if not len(st):
            out[side] = st
            continue
        c, s = (math.cos(-th), math.sin(-th)) if th is not None else (1.0, 0.0)
        xy = st[:, 2:4] - st[0, 2:4]
        rot = np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)
        y0 = 0.0 if w is None else (w / 2 if side == "left" else -w / 2)
        rot[:, 1] += y0
        out[side] = np.column_stack([st[:, :2], rot, st[:, 4] - st[0, 4]])
    return out, {"heading_deg": head, "standing_width_m": w,
                 "how": "each foot's path rotated so that its first straight strides point "
                        "along +X; first stances side by side, standing_width_m apart"}


def _stats(x: np.ndarray) -> dict[str, Any]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0, "mean": None, "sd": None, "cv_pct": None, "median": None}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if len(x) > 1 else None
    cv = 100.0 * sd / abs(mean) if sd is not None and mean != 0 else None
    return {"n": int(len(x)), "mean": mean, "sd": sd, "cv_pct": cv,
            "median": float(np.median(x))}


def _stance_intervals(d: SideData) -> np.ndarray:
    """(k, 2) [s]: each heel strike to the next toe off of the same foot."""
    t, c = np.asarray(d.events_t, float), np.asarray(d.events_code)
    order = np.argsort(t, kind="stable")
    t, c = t[order], c[order]
    hs, to = t[c == HS], t[c == TO]
    out = []
    for h in hs:
        j = np.searchsorted(to, h, "right")
        if j < len(to):
            nxt = np.searchsorted(hs, h, "right")
            if nxt >= len(hs) or to[j] < hs[nxt]:
                out.append((h, to[j]))
    return np.array(out, float).reshape(-1, 2)


def _overlap(iv: np.ndarray, a: float, b: float) -> float:
    """Total length of the intervals ``iv`` inside [a, b]."""
    if not len(iv):
        return 0.0
    lo = np.clip(iv[:, 0], a, b)
    hi = np.clip(iv[:, 1], a, b)
    return float(np.sum(np.maximum(hi - lo, 0.0)))


def _inter(x: np.ndarray, y: np.ndarray, a: float, b: float) -> float:
    """Time inside [a, b] covered by both interval sets."""
    tot = 0.0
    for s, e in x:
        s, e = max(s, a), min(e, b)
        if e > s:
            tot += _overlap(y, s, e)
    return tot


def _turning(strides: dict[str, np.ndarray], a: float, b: float) -> bool:
    """Whether a stride of either foot overlapping [a, b] is flagged as turning."""
    k0, k1, kt = STRIDES.index("start_s"), STRIDES.index("end_s"), STRIDES.index("turn")
    for rows in strides.values():
        if not len(rows):
            continue
        m = (rows[:, k0] < b) & (rows[:, k1] > a)
        if np.any(rows[m, kt] == 1.0):
            return True
    return False


def bilateral(sides: dict[str, SideData], *, standing_width_m: float | None = None
              ) -> dict[str, Any] | None:
    """The bilateral parameters of the module docstring; None unless both ``left`` and
    ``right`` are given."""
    if not all(s in sides for s in ("left", "right")):
        return None
    L, R = sides["left"], sides["right"]
    kt = STRIDES.index("turn")
    rows = {s: np.asarray(d.strides, float).reshape(-1, STRIDES.width) for s, d in sides.items()
            if s in ("left", "right")}
    has_turn = any(len(r) and np.isfinite(r[:, kt]).any() for r in rows.values())
    stances, frame = common_frame({"left": L, "right": R}, standing_width_m)
    stance_iv = {s: _stance_intervals(d) for s, d in (("left", L), ("right", R))}
    have_events = all(len(v) for v in stance_iv.values())

    # per-stride parameters, double / single support per stride
    per_stride: dict[str, dict[str, np.ndarray]] = {}
    for side in ("left", "right"):
        r = rows[side]
        other = "right" if side == "left" else "left"
        ds = np.full(len(r), np.nan)
        ss = np.full(len(r), np.nan)
        if have_events:
            k0, k1 = STRIDES.index("start_s"), STRIDES.index("end_s")
            for i, (a, b) in enumerate(r[:, [k0, k1]]):
                if not (np.isfinite(a) and np.isfinite(b) and b > a):
                    continue
                # the other foot's events must cover the stride, else it is not known
                ot = stance_iv[other]
                if not len(ot) or ot[0, 0] > a or ot[-1, 1] < b:
                    continue
                both = _inter(stance_iv[side], ot, a, b)
                mine = _overlap(stance_iv[side], a, b)
                ds[i] = 100.0 * both / (b - a)
                ss[i] = 100.0 * (mine - both) / (b - a)
        per_stride[side] = {name: r[:, STRIDES.index(col)] for name, col in PARAMS}
        per_stride[side]["double_support_pct"] = ds
        per_stride[side]["single_support_pct"] = ss
        per_stride[side]["turn"] = (r[:, kt] == 1.0) if len(r) else np.zeros(0, bool)

    steps = _steps(sides, stances, rows, frame["standing_width_m"] is not None)

    def block(straight: bool) -> dict[str, Any]:
        out: dict[str, Any] = {"strides": {}, "steps": {}}
        for side in ("left", "right"):
            p = per_stride[side]
            m = ~p["turn"] if straight else np.ones(len(p["turn"]), bool)
            out["strides"][side] = int(np.count_nonzero(m))
            for name in [n for n, _ in PARAMS] + ["double_support_pct", "single_support_pct"]:
                out.setdefault(name, {})[side] = _stats(p[name][m])
            st = steps[side]
            sm = ~st["turn"] if straight else np.ones(len(st["turn"]), bool)
            out["steps"][side] = int(np.count_nonzero(sm))
            for name in ("step_time_s", "step_length_m", "step_width_m"):
                out.setdefault(name, {})[side] = _stats(st[name][sm])
        sym: dict[str, Any] = {}
        for name in SYMMETRY:
            lm, rm = out[name]["left"]["mean"], out[name]["right"]["mean"]
            if lm is None or rm is None or rm == 0 or lm + rm == 0:
                sym[name] = {"ratio": None, "symmetry_index_pct": None}
            else:
                sym[name] = {"ratio": lm / rm,
                             "symmetry_index_pct": 100.0 * abs(lm - rm) / ((lm + rm) / 2)}
        out["symmetry"] = sym
        return out

    res = {"over": {"straight_strides": block(True), "all_strides": block(False)},
           "turn_flags": bool(has_turn),
           "frame": frame,
           "heading_drift_deg_per_stride": {s: heading_drift(stances[s], rows[s])
                                            for s in ("left", "right")},
           "skipped": {"stances_without_position": {"left": L.stances_skipped,
                                                    "right": R.stances_skipped},
                       "steps_without_position": {s: int(steps[s]["no_pos"])
                                                  for s in ("left", "right")},
                       "heel_strikes_not_a_step": {s: int(steps[s]["not_step"])
                                                   for s in ("left", "right")}}}
    if not has_turn:
        res["over"]["straight_strides"]["note"] = "no turn flags in the stride tables: " \
                                                  "every stride counted as straight"
    if not have_events:
        res["note_support"] = "no heel strike / toe off events on both sides: double and " \
                              "single support and step time are not known"
    return res


def _steps(sides: dict[str, SideData], stances: dict[str, np.ndarray],
           rows: dict[str, np.ndarray], width_known: bool
           ) -> dict[str, dict[str, np.ndarray]]:
    """Per side B, the steps that end with B's heel strike: time, length, width (NaN when
    the standing separation is not known), turn."""
    hs = {s: np.sort(np.asarray(d.events_t, float)[np.asarray(d.events_code) == HS])
          for s, d in sides.items() if s in ("left", "right")}
    out: dict[str, dict[str, np.ndarray]] = {}
    for side in ("left", "right"):
        other = "right" if side == "left" else "left"
        t_step, length, width, turn = [], [], [], []
        no_pos = not_step = 0
        sb, sa = stances[side], stances[other]
        for i, h in enumerate(hs[side]):
            j = np.searchsorted(hs[other], h, "left") - 1
            if j < 0:
                continue
            h0 = hs[other][j]
            k = np.searchsorted(hs[other], h, "left")
            # a step alternates: the other foot's heel strike lies inside this foot's stride
            # (two heel strikes of B in a row, as in a knee raise or a pivot, are no step),
            # and it lies inside a stride of either foot (no pause between: the stride
            # tables hold no stride across a pause)
            if (i > 0 and hs[side][i - 1] >= h0) or not _in_a_stride(rows, h0, h):
                not_step += 1
                continue
            t_step.append(h - h0)
            turn.append(_turning(rows, h0, h))
            # B's stance after its heel strike; A's stance in which B's heel strikes
            ib = np.searchsorted(sb[:, 0], h, "left") if len(sb) else 0
            ia = (np.searchsorted(sa[:, 0], h, "right") - 1) if len(sa) else -1
            if len(sb) == 0 or ib >= len(sb) or ia < 0 or (
                    k < len(hs[other]) and sb[ib, 0] > hs[other][k]):
                length.append(np.nan)
                width.append(np.nan)
                no_pos += 1
                continue
            d = sb[ib, 2:4] - sa[ia, 2:4]
            if ia + 1 < len(sa):
                u = sa[ia + 1, 2:4] - sa[ia, 2:4]
            elif ia > 0:
                u = sa[ia, 2:4] - sa[ia - 1, 2:4]
            else:
                u = np.array([1.0, 0.0])
            nu = math.hypot(u[0], u[1])
            u = u / nu if nu > 1e-9 else np.array([1.0, 0.0])
            length.append(float(d @ u))
            width.append(abs(float(u[0] * d[1] - u[1] * d[0])) if width_known else np.nan)
        out[side] = {"step_time_s": np.array(t_step, float),
                     "step_length_m": np.array(length, float),
                     "step_width_m": np.array(width, float),
                     "turn": np.array(turn, bool), "no_pos": no_pos, "not_step": not_step}
    return out


def _in_a_stride(rows: dict[str, np.ndarray], a: float, b: float) -> bool:
    """Whether [a, b] lies inside a stride (heel strike to heel strike) of either foot's
    stride table; True when neither foot has a stride table (events only)."""
    k0, k1 = STRIDES.index("start_s"), STRIDES.index("end_s")
    if not any(len(r) for r in rows.values()):
        return True
    eps = 1e-6
    return any(bool(np.any((r[:, k0] <= a + eps) & (r[:, k1] >= b - eps)))
               for r in rows.values() if len(r))


def heading_drift(stances: np.ndarray, rows: np.ndarray) -> float | None:
    """Slope [deg per stride] of the direction of the straight stride vectors (stance to
    stance, at least 0.3 m) of one foot against their index: the heading the foot path still
    drifts by; None with fewer than three such strides."""
    if len(stances) < 4:
        return None
    d = np.diff(stances[:, 2:4], axis=0)
    n = np.hypot(d[:, 0], d[:, 1])
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    idx = np.arange(len(d))
    keep = n >= 0.3
    if len(rows):
        # a stride vector ending in a turning stride (by its end time) is left out
        k1, kt = STRIDES.index("end_s"), STRIDES.index("turn")
        turning = rows[rows[:, kt] == 1.0, k1]
        for t in turning:
            keep &= ~((stances[:-1, 1] < t) & (stances[1:, 0] >= t - 1e-9) &
                      (stances[1:, 0] <= t + 0.5))
    # only the longest run of consecutive straight strides without a direction jump
    a = ang[keep]
    if len(a) < 3:
        return None
    jumps = np.flatnonzero(np.abs(np.diff(a)) > math.radians(30))
    bounds = np.concatenate([[0], jumps + 1, [len(a)]])
    i = int(np.argmax(np.diff(bounds)))
    seg = a[bounds[i]:bounds[i + 1]]
    x = idx[keep][bounds[i]:bounds[i + 1]]
    if len(seg) < 3:
        return None
    return float(math.degrees(np.polyfit(x, seg, 1)[0]))


def stance_intervals_stream(found: list) -> Any:
    """Of the ``intervals/v1`` streams ``(topic, info, block)`` of one side, the stance
    phases: a stance detector's ``.../intervals`` output (other interval streams, such as
    walking bouts or turns, are not stances); the last such, else None."""
    stance = [f for f in found if f[0].rsplit("/", 1)[-1] in ("intervals", "stance_intervals")]
    return stance[-1] if stance else None


def side_data_from_streams(view: Any, side: str, track_of: Any) -> SideData | None:
    """:class:`SideData` of one side from whole streams (a :class:`~.metrics.View`);
    ``track_of(view, side)`` gives the (t_ns, positions) of the foot track or None."""
    st = view.last("strides/v1", side)
    ev = view.last("events/v1", side)
    iv = stance_intervals_stream(view.find("intervals/v1", side))
    if st is None and ev is None and iv is None:
        return None
    d = SideData()
    if st is not None:
        d.strides = np.asarray(st[2].values, float).reshape(-1, STRIDES.width)
    if ev is not None and len(ev[2]):
        d.events_t = ev[2].t_ns * 1e-9
        d.events_code = np.asarray(ev[2].values[:, 0])
    tr = track_of(view, side)
    if iv is not None and len(iv[2]) and tr is not None:
        t_ns, pos = tr
        ivals = np.asarray(iv[2].values[:, :2], float)
        d.stances, d.stances_skipped = stance_positions(ivals, t_ns * 1e-9, pos)
    return d
