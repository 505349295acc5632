"""Stance (zero-velocity) detectors: ``gaitflow.stance_threshold``, ``gaitflow.shoe``,
``gaitflow.ared``.

Each stage reads a raw IMU stream and writes

* ``stance``: one ``uint8`` per sample, 1 while the foot is still;
* ``intervals``: one row per stance interval (``start_s``, ``end_s`` = times of its first and
  last still sample), emitted when the interval has ended; row time = start.

All three compute a test statistic over a centred window of ``W = 2 h + 1`` samples
(``h = round(window_s * rate / 2)``), compare it with a threshold, then clean the raw
decisions: gaps (non-still runs) shorter than ``min_gap_s`` between two still samples are
filled, and stances shorter than ``min_stance_s`` are dropped.  At the start and the end of
the recording the window is clipped to the samples that exist.

Streaming: a centred window needs ``h`` samples of look-ahead, and the clean-up needs up to
``max(min_stance_s, min_gap_s)`` more; the stage holds those samples back and labels each
sample once, as soon as its label is final, so the output does not depend on the block sizes
(``gaitflow.testing.check_stage_contract``).  Details: ``docs/stance-and-foot-path.md``.
"""
from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from gaitflow import Block, InputError, Param, Port, Stage
from gaitflow.kin.conventions import DEG, GRAVITY
from gaitflow.types import StreamInfo
from gaitflow.kin.streams import IMU_RAW, INTERVALS, STANCE

from . import _kernels as K

__all__ = ["StanceDetector", "StanceThreshold", "Shoe", "Ared"]


class StanceDetector(Stage):
    """Base class of the windowed stance detectors (common parameters, buffering, clean-up).

    Subclasses implement :meth:`_decide` (raw decisions for rows ``[i0, i1)`` of ``x``, the
    ``n x 6`` array ``gyr_x..z [rad/s], acc_x..z [m/s^2]``, with windows clipped to ``x``).
    """

    inputs: ClassVar[dict[str, Port]] = {
        "imu": Port(IMU_RAW, "raw IMU of the foot: gyr [rad/s], acc [m/s^2] specific force")}
    outputs: ClassVar[dict[str, Port]] = {
        "stance": Port(STANCE, "1 while the foot is still, per sample (same grid as imu)"),
        "intervals": Port(INTERVALS, "one row per stance interval: start_s, end_s (first and "
                                     "last still sample); emitted when the interval ends"),
    }
    latency = "half a window + max(min_stance_s, min_gap_s)"

    @property
    def latency_s(self) -> float:
        """Upper bound [s] of the look-ahead: half a window plus the shortest stance or gap
        that decides a flag."""
        half = 0.5 * float(getattr(self, "window_s", 0.0) or 0.0)
        return half + max(float(self.min_stance_s), float(self.min_gap_s))

    common_params: ClassVar[dict[str, Param]] = {
        "min_stance_s": Param("float", 0.05, "shortest stance kept; shorter still runs are "
                                             "labelled swing (0 = keep all)", unit="s",
                              bounds=(0.0, 60.0)),
        "min_gap_s": Param("float", 0.0, "gaps (non-still runs) shorter than this between "
                                         "two still samples are filled as stance (0 = off)",
                           unit="s", bounds=(0.0, 60.0)),
    }

    # -- life cycle ------------------------------------------------------------------------
    def reset(self, inputs: dict[str, StreamInfo], ctx: Any) -> None:
        info = inputs["imu"]
        rate = float(info.rate_hz or 0.0)
        where = f"stage {getattr(ctx, 'stage_id', '') or self.name!r}, input 'imu'"
        if not (rate > 0.0 and math.isfinite(rate)):
            raise InputError(f"{where}: the stream has no sample rate (rate_hz={rate!r}); the "
                             "detector's window and durations are converted to samples with it",
                             field="rate_hz",
                             fix="import the recording onto a regular time grid (the importer "
                                 "sets rate_hz)")
        self.rate_ = rate
        self.h_ = int(round(self.window_s * rate / 2.0))
        self.min_stance_n_ = max(1, int(round(self.min_stance_s * rate)))
        self.min_gap_n_ = max(1, int(round(self.min_gap_s * rate)))
        self._setup()
        self.x_ = np.zeros((0, 6))      # rows from global index x0_ on (history + look-ahead)
        self.x0_ = 0
        self.n_in_ = 0                  # samples received
        self.next_ = 0                  # next sample that needs a raw decision
        self.t_ = np.zeros(0, np.int64)  # times of samples not yet labelled (from t0_ on)
        self.t0_ = 0
        self.machine_ = K.new_machine()

    def _setup(self) -> None:
        """Precompute parameters in SI units (override)."""

    def _decide(self, x: np.ndarray, i0: int, i1: int, out: np.ndarray) -> None:
        raise NotImplementedError

    def process(self, blocks: dict[str, Block]) -> dict[str, Block]:
        b = blocks["imu"]
        if len(b):
            v = np.ascontiguousarray(b.values[:, :6], dtype=np.float64)
            self.x_ = np.concatenate([self.x_, v]) if len(self.x_) else v
            self.t_ = np.concatenate([self.t_, b.t_ns.astype(np.int64)])
            self.n_in_ += len(b)
        return self._advance(self.n_in_ - self.h_, final=False)

    def finish(self) -> dict[str, Block]:
        out = self._advance(self.n_in_, final=True)
        labels = np.zeros(int(self.machine_[K.M_PEND]) + 1, np.uint8)
        iv = np.zeros((1, 2), np.int64)
        nl, ni = K.finish_machine(self.machine_, labels, iv)
        tail = self._emit(labels[:nl], iv[:ni])
        return {p: _cat(out[p], tail[p]) for p in out}

    # -- helpers ---------------------------------------------------------------------------
    def _advance(self, upto: int, final: bool) -> dict[str, Block]:
        """Raw decisions for samples ``[next_, upto)`` (their windows are complete, or the
        stream has ended), then the clean-up machine; returns the final labels."""
        i0, i1 = self.next_, max(self.next_, upto)
        raw = np.zeros(i1 - i0, np.uint8)
        if i1 > i0:
            self._decide(self.x_, i0 - self.x0_, i1 - self.x0_, raw)
        t_raw = self.t_[i0 - self.t0_: i1 - self.t0_]
        labels = np.zeros(int(self.machine_[K.M_PEND]) + len(raw) + 1, np.uint8)
        iv = np.zeros((len(raw) + 1, 2), np.int64)
        nl, ni = K.label_runs(raw, t_raw, self.machine_, self.min_stance_n_, self.min_gap_n_,
                              labels, iv)
        self.next_ = i1
        # keep h rows of history before the next sample to decide
        keep = max(self.x0_, self.next_ - self.h_)
        if keep > self.x0_:
            self.x_ = self.x_[keep - self.x0_:]
            self.x0_ = keep
        return self._emit(labels[:nl], iv[:ni])

    def _emit(self, labels: np.ndarray, iv: np.ndarray) -> dict[str, Block]:
        n = len(labels)
        t = self.t_[:n]
        self.t_ = self.t_[n:]
        self.t0_ += n
        stance = Block(t.copy(), labels.reshape(-1, 1).astype(np.uint8))
        ivb = Block(iv[:, 0].copy(), (iv.astype(np.float64) * 1e-9).reshape(-1, 2))
        return {"stance": stance, "intervals": ivb}


def _cat(a: Block, b: Block) -> Block:
    if not len(b):
        return a
    if not len(a):
        return b
    return Block(np.concatenate([a.t_ns, b.t_ns]), np.concatenate([a.values, b.values]))


_WINDOW = Param("float", 0.1, "length of the centred window of the test statistic "
                              "(W = 2 round(window_s rate / 2) + 1 samples)", unit="s",
                bounds=(0.0, 10.0))
_GRAVITY = Param("float", GRAVITY, "gravity magnitude the specific force is compared with",
                 unit="m/s^2", bounds=(0.1, 100.0))


class StanceThreshold(StanceDetector):
    """Stance by the seed paper's rule: | |acc| - g | below ``acc_threshold`` and |gyr| below
    ``gyr_threshold``, both combined over a centred window (``combine``: the window mean, or
    the window maximum so that every sample of the window must pass)."""

    name = "gaitflow.stance_threshold"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.finish_machine, K.label_runs, K.decide_threshold)
    version = "1"
    params = {
        "window_s": _WINDOW,
        "acc_threshold": Param("float", 0.5, "threshold on | |acc| - g | (specific force "
                                             "magnitude minus gravity)", unit="m/s^2",
                               bounds=(0.0, 100.0)),
        "gyr_threshold": Param("float", 0.6, "threshold on the angular rate magnitude |gyr|",
                               unit="rad/s", bounds=(0.0, 100.0)),
        "combine": Param("str", "mean", "how the window combines the per-sample values: "
                                        "'mean' or 'max' (every sample must pass)",
                         choices=("mean", "max")),
        "gravity": _GRAVITY,
        **StanceDetector.common_params,
    }

    def _decide(self, x, i0, i1, out):
        K.decide_threshold(x, i0, i1, self.h_, self.gravity, self.acc_threshold,
                           self.gyr_threshold, self.combine == "max", out)


class Shoe(StanceDetector):
    """SHOE, the stance hypothesis optimal detector (GLRT) of Skog, Händel, Nilsson, Rantakokko,
    "Zero-velocity detection — an algorithm evaluation", IEEE TBME 57(11), 2010:
    ``T = 1/W sum_k ( |a_k - g a_bar/|a_bar| |^2 / sigma_a^2 + |w_k|^2 / sigma_g^2 )`` over a
    centred window; still if ``T < threshold``."""

    name = "gaitflow.shoe"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.finish_machine, K.label_runs, K.decide_shoe, K.decide_shoe_adaptive)
    version = "2"
    params = {
        "window_s": _WINDOW,
        "sigma_a": Param("float", 0.01, "accelerometer noise std sigma_a", unit="m/s^2",
                         bounds=(1e-9, 100.0)),
        "sigma_g": Param("float", 0.1 * DEG, "gyroscope noise std sigma_g (default 0.1 deg/s)",
                         unit="rad/s", bounds=(1e-12, 100.0)),
        "threshold": Param("float", 1.0e5, "threshold gamma on the (dimensionless) GLRT "
                                           "statistic T (fixed mode), or its lowest value "
                                           "(adaptive mode)", unit="1", bounds=(0.0, None)),
        "threshold_mode": Param("str", "adaptive", "'fixed': T < threshold; 'adaptive': the "
                                                   "threshold follows the recording "
                                                   "(adapt_margin_dec decades above the "
                                                   "adapt_quantile of log10 T over the last "
                                                   "adapt_window_s, within [threshold, "
                                                   "threshold_max])",
                                choices=("adaptive", "fixed")),
        "adapt_quantile": Param("float", 0.1, "adaptive mode: quantile of the recent "
                                              "statistics taken as the stance level", unit="1",
                                bounds=(0.0, 1.0)),
        "adapt_margin_dec": Param("float", 0.5, "adaptive mode: threshold above that level, in "
                                                "decades of T", unit="1", bounds=(0.0, 6.0)),
        "threshold_max": Param("float", 3.0e6, "adaptive mode: highest threshold", unit="1",
                               bounds=(0.0, None)),
        "adapt_window_s": Param("float", 4.0, "adaptive mode: trailing window of statistics "
                                              "the threshold is taken from (a few strides)",
                                unit="s", bounds=(0.5, 600.0)),
        "adapt_every_s": Param("float", 0.25, "adaptive mode: the threshold is updated at "
                                              "this interval", unit="s",
                               bounds=(0.001, 60.0)),
        "gravity": _GRAVITY,
        **StanceDetector.common_params,
    }

    #: histogram of log10 T for the adaptive threshold: bins of [lo, hi]
    ADAPT_BINS, ADAPT_LO, ADAPT_HI = 120, -2.0, 10.0

    def _setup(self) -> None:
        self.inv_var_a_ = 1.0 / self.sigma_a ** 2
        self.inv_var_g_ = 1.0 / self.sigma_g ** 2
        self.window_n_ = max(1, int(round(self.adapt_window_s * self.rate_)))
        self.every_n_ = max(1, int(round(self.adapt_every_s * self.rate_)))
        self.hist_ = np.zeros(self.ADAPT_BINS, np.int64)
        self.ring_ = np.full(self.window_n_, -1, np.int64)
        self.ist_ = np.zeros(1, np.int64)
        self.fst_ = np.array([float(self.threshold)])

    def _decide(self, x, i0, i1, out):
        if self.threshold_mode == "fixed":
            K.decide_shoe(x, i0, i1, self.h_, self.gravity, self.inv_var_a_, self.inv_var_g_,
                          self.threshold, out)
            return
        K.decide_shoe_adaptive(x, i0, i1, self.h_, self.gravity, self.inv_var_a_,
                               self.inv_var_g_, float(self.threshold),
                               max(float(self.threshold), float(self.threshold_max)),
                               self.window_n_, self.every_n_, float(self.adapt_quantile),
                               float(self.adapt_margin_dec), self.ADAPT_LO, self.ADAPT_HI,
                               self.hist_, self.ring_, self.ist_, self.fst_, out)


class Ared(StanceDetector):
    """ARED, the angular rate energy detector (Skog et al. 2010): the window mean of
    |gyr|^2 below ``threshold`` [rad^2/s^2] (Skog's statistic with sigma_g = 1 rad/s)."""

    name = "gaitflow.ared"
    # compiled kernels, compiled before a run that has none cached yet (gaitflow.kin.jit)
    kernels = (K.finish_machine, K.label_runs, K.decide_ared)
    version = "1"
    params = {
        "window_s": _WINDOW,
        "threshold": Param("float", 0.2, "threshold on the window mean of |gyr|^2",
                           unit="rad^2/s^2", bounds=(0.0, None)),
        **StanceDetector.common_params,
    }

    def _decide(self, x, i0, i1, out):
        K.decide_ared(x, i0, i1, self.h_, self.threshold, out)
