"""Blocks: the unit of data that moves through a pipeline.

A :class:`Block` is ``n`` consecutive rows of one stream: ``t_ns`` (int64 nanoseconds in the
recording's time base, non-decreasing) and ``values`` (an ``n x k`` array, one column per field
of the stream's :class:`~gaitflow.types.StreamType`).  Blocks may have any length, including 0;
stages must give the same result whatever the block lengths are (see
:mod:`gaitflow.testing.contract`).
"""
from __future__ import annotations

__all__ = ["Block", "concat", "empty_block", "regular_times", "block_from_rate"]

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .types import StreamType


@dataclass(frozen=True)
class Block:
    """``n`` rows of a stream: ``t_ns`` (n,) int64 and ``values`` (n, k)."""

    t_ns: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        if self.t_ns.ndim != 1 or self.values.ndim != 2 or len(self.t_ns) != len(self.values):
            raise ValueError(f"bad block shapes: t {self.t_ns.shape}, values {self.values.shape}")

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def t_s(self) -> np.ndarray:
        """Times in seconds (float64)."""
        return self.t_ns * 1e-9

    def slice(self, start: int, stop: int | None = None) -> "Block":
        return Block(self.t_ns[start:stop], self.values[start:stop])

    def split_at_time(self, t_last_ns: int) -> tuple["Block", "Block"]:
        """Split into rows with ``t <= t_last_ns`` and the rest."""
        k = int(np.searchsorted(self.t_ns, t_last_ns, side="right"))
        return self.slice(0, k), self.slice(k)

    def column(self, stype: StreamType, name: str) -> np.ndarray:
        return self.values[:, stype.index(name)]

    def columns(self, stype: StreamType, names: Sequence[str]) -> np.ndarray:
        return self.values[:, [stype.index(n) for n in names]]


def empty_block(stype: StreamType) -> Block:
    return Block(np.zeros(0, np.int64), np.zeros((0, stype.width), stype.np_dtype))


def concat(blocks: Sequence[Block], stype: StreamType | None = None) -> Block:
    """Concatenate blocks of one stream (in time order)."""
    blocks = [b for b in blocks if len(b)] or list(blocks[:1])
    if not blocks:
        if stype is None:
            raise ValueError("concat of no blocks needs the stream type")
        return empty_block(stype)
    if len(blocks) == 1:
        return blocks[0]
    return Block(np.concatenate([b.t_ns for b in blocks]),
                 np.concatenate([b.values for b in blocks]))


def regular_times(n: int, rate_hz: float, first_index: int = 0, t0_ns: int = 0) -> np.ndarray:
    """Timestamps (int64 ns) of samples ``first_index .. first_index+n-1`` at ``rate_hz``:
    ``t0_ns + round(i * 1e9 / rate_hz)`` (the time base of every regular stream)."""
    period = 1e9 / rate_hz
    if period == int(period) and (first_index + n) * period < 2.0 ** 53:
        # an integer number of ns (256 Hz, 100 Hz, ...): the float formula is exact there, so
        # integer arithmetic gives the same times in a third of the passes
        return t0_ns + np.arange(first_index, first_index + n, dtype=np.int64) * int(period)
    i = np.arange(first_index, first_index + n, dtype=np.float64)
    return t0_ns + np.round(i * period).astype(np.int64)


def block_from_rate(values: np.ndarray, rate_hz: float, first_index: int = 0,
                    t0_ns: int = 0) -> Block:
    """A block of regular samples starting at sample ``first_index``."""
    values = np.asarray(values)
    if values.ndim == 1:
        values = values[:, None]
    return Block(regular_times(len(values), rate_hz, first_index, t0_ns), values)
