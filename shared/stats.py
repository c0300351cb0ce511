"""Latency accounting with bounded memory and no per-value bookkeeping, shared by both sides.

A value is recorded by one store into a preallocated buffer (:meth:`LatencyStats.record_us`: about 0.2 us, the
cost a 1 kHz tick can afford eleven times); a full buffer is folded at once, vectorised, into a fixed-size
log-linear histogram with HdrHistogram's layout for 3 significant digits (values up to 2047 exact, then 1024
sub-buckets per power of two, so a bucket is at most 0.1 % wide). Percentiles and the mean are HdrHistogram's
(the highest value equivalent to the bucket reached; the mean over bucket midpoints), tests check both against
the hdrh package on random data; the max is the exact largest value recorded. Memory is fixed however long the
run: 4096 pending values and 17408 bucket counts.

:meth:`LatencyStats.fold` empties the buffer early (when the loop has time to spare); :meth:`summary` folds first.
"""

from __future__ import annotations

import numpy as np

_MAX_US = 60_000_000
_SUB = 2048  # sub-buckets of the first bucket: 3 significant digits, as HdrHistogram(1, max, 3)
_HALF = _SUB // 2
_BUFFER = 4096


def _bucket_shift(values: np.ndarray) -> np.ndarray:
    """Per value v >= 0 (integers < 2^53), the bucket's unit as a shift: 0 below 2048, then bit_length(v) - 11."""
    _, exp = np.frexp(values.astype(np.float64))  # v = m 2^exp with m in [0.5, 1): exp = bit_length(v)
    return np.maximum(exp - (_SUB.bit_length() - 1), 0).astype(np.int64)


class LogHistogram:
    """Counts of non-negative integers below ``max_value`` in HdrHistogram's 3-digit log-linear buckets."""

    def __init__(self, max_value: int) -> None:
        self.max_value = int(max_value)
        top = _bucket_shift(np.array([self.max_value]))[0]
        self.counts = np.zeros(int(top * _HALF + _SUB), dtype=np.int64)
        self.total = 0

    def add(self, values: np.ndarray) -> None:
        """Count integer ``values`` (already clipped to [0, max_value])."""
        v = np.asarray(values, dtype=np.int64)
        if not len(v):
            return
        shift = _bucket_shift(v)
        self.counts += np.bincount((v >> shift) + shift * _HALF, minlength=len(self.counts))
        self.total += len(v)

    @staticmethod
    def _lowest(index: np.ndarray | int):
        """The smallest value of bucket ``index`` and the bucket's width."""
        index = np.asarray(index, dtype=np.int64)
        shift = np.where(index < _SUB, 0, index // _HALF - 1)
        return (index - shift * _HALF) << shift, np.left_shift(1, shift)

    def percentile(self, p: float) -> int:
        """HdrHistogram's value at percentile ``p``: the highest value equivalent to the bucket where the count
        reaches round(p / 100 * total) (at least 1); p = 0: that bucket's lowest value."""
        if not self.total:
            return 0
        target = max(int(min(p, 100.0) * self.total / 100 + 0.5), 1)
        index = int(np.searchsorted(np.cumsum(self.counts), target))
        low, width = self._lowest(index)
        return int(low + width - 1) if p else int(low)

    def mean(self) -> float:
        """HdrHistogram's mean: each count at its bucket's midpoint."""
        if not self.total:
            return 0.0
        used = np.flatnonzero(self.counts)
        low, width = self._lowest(used)
        return float(np.dot(self.counts[used], low + (width >> 1))) / self.total


class LatencyStats:
    """p50 / p99 / max of a latency in microseconds."""

    __slots__ = ("_buf", "_n", "_hist", "_max_us")

    def __init__(self) -> None:
        self._buf = np.zeros(_BUFFER)
        self._n = 0
        self._hist = LogHistogram(_MAX_US)
        self._max_us = 0.0

    def record_us(self, value_us: float) -> None:
        """Record one value [us]; values below 1 us count as 1 us, above 60 s (or NaN) as 60 s."""
        self._buf[self._n] = value_us
        self._n += 1
        if self._n == _BUFFER:
            self.fold()

    def fold(self) -> None:
        """Move the pending values into the histogram (vectorised; the loop calls it when it has time)."""
        n = self._n
        if not n:
            return
        v = self._buf[:n]
        self._max_us = max(self._max_us, float(np.max(v)))  # NaN propagates to the max: a broken clock shows
        self._hist.add(np.clip(np.nan_to_num(np.rint(v), nan=_MAX_US), 1, _MAX_US))
        self._n = 0

    @property
    def count(self) -> int:
        return self._hist.total + self._n

    @property
    def pending(self) -> int:
        """Values recorded but not yet folded into the histogram."""
        return self._n

    def percentile_us(self, p: float) -> float:
        self.fold()
        return float(self._hist.percentile(p)) if self._hist.total else 0.0

    def summary(self) -> dict[str, float]:
        """{"count", "p50", "p99", "max", "mean"}; max is the exact largest value recorded."""
        self.fold()
        if not self.count:
            return {"count": 0, "p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
        return {"count": self.count, "p50": self.percentile_us(50), "p99": self.percentile_us(99),
                "max": round(self._max_us, 1), "mean": round(self._hist.mean(), 1)}

    def summary_us(self) -> dict[str, float]:
        """:meth:`summary`'s percentiles, max and mean under the keys the benchmarks write: {"p50_us", "p99_us",
        "max_us", "mean_us"}."""
        s = self.summary()
        return {f"{k}_us": s[k] for k in ("p50", "p99", "max", "mean")}


class RunLength:
    """Counts events and the longest run of consecutive ones (e.g. deadline misses)."""

    __slots__ = ("total", "current", "longest")

    def __init__(self) -> None:
        self.total = 0
        self.current = 0
        self.longest = 0

    def hit(self) -> None:
        self.total += 1
        self.current += 1
        if self.current > self.longest:
            self.longest = self.current

    def clear(self) -> None:
        self.current = 0


class EffectiveSampleStats:
    """p5 / p50 / min of the effective sample size (sum w)^2 / sum w^2 of eq. 25's weights, one value per solve.

    Recorded in thousandths into a :class:`LogHistogram` (3 significant digits), so memory is fixed however long
    the run; solves with no finite sample (ESS 0) are counted apart. As :class:`LatencyStats` does, a value is one
    store into a buffer, folded into the histogram vectorised when the buffer is full or a figure is asked for (one
    histogram update per value cost 37 us on dev, sixteen a turn in the fleet server: its 17408 counts added whole)."""

    _SCALE = 1000
    _MAX = (1 << 16) * _SCALE

    def __init__(self) -> None:
        self._hist = LogHistogram(self._MAX)
        self.none_finite = 0
        self._min = float("inf")
        self.below_1_5 = 0
        self._buf = np.zeros(_BUFFER)
        self._n = 0

    def record(self, ess: float) -> None:
        self._buf[self._n] = ess
        self._n += 1
        if self._n == _BUFFER:
            self.fold()

    def fold(self) -> None:
        """The buffered values into the histogram and the counts: 0 or NaN (no finite sample) counted apart, the
        rest as thousandths rounded half to even (Python's round), capped at the histogram's top."""
        v = self._buf[:self._n]
        self._n = 0
        ok = v >= 1.0
        self.none_finite += int(len(v) - np.count_nonzero(ok))
        v = v[ok]
        if not len(v):
            return
        self._min = min(self._min, float(v.min()))
        self.below_1_5 += int(np.count_nonzero(v < 1.5))
        self._hist.add(np.minimum(np.round(v * self._SCALE), self._MAX).astype(np.int64))

    @property
    def count(self) -> int:
        self.fold()
        return self._hist.total

    def percentile(self, p: float) -> float:
        return float(self._hist.percentile(p)) / self._SCALE if self.count else 0.0

    def summary(self) -> dict[str, float]:
        """{"count", "p5", "p50", "min", "below_1_5" (share of solves with ESS < 1.5), "none_finite"}."""
        n = self.count  # (folds first)
        return {"count": n, "p5": self.percentile(5), "p50": self.percentile(50),
                "min": round(self._min, 3) if n else 0.0, "below_1_5": round(self.below_1_5 / n, 4) if n else 0.0,
                "none_finite": self.none_finite}
