"""Latency accounting with bounded memory, shared by both sides.

Values are recorded in microseconds into an HdrHistogram (3 significant digits, 1 us .. 60 s), so a run of any
length keeps a fixed-size record and its percentiles are exact to 0.1 %.
"""

from __future__ import annotations

from hdrh.histogram import HdrHistogram

_MAX_US = 60_000_000


class LatencyStats:
    """p50 / p99 / max of a latency in microseconds."""

    def __init__(self) -> None:
        self._hist = HdrHistogram(1, _MAX_US, 3)
        self._max_us = 0.0

    def record_us(self, value_us: float) -> None:
        """Record one value [us]; values below 1 us count as 1 us, above 60 s as 60 s."""
        self._max_us = max(self._max_us, value_us)
        self._hist.record_value(min(_MAX_US, max(1, int(round(value_us)))))

    @property
    def count(self) -> int:
        return self._hist.get_total_count()

    def percentile_us(self, p: float) -> float:
        return float(self._hist.get_value_at_percentile(p)) if self.count else 0.0

    def summary(self) -> dict[str, float]:
        """{"count", "p50", "p99", "max", "mean"}; max is the exact largest value recorded."""
        if not self.count:
            return {"count": 0, "p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
        return {"count": self.count, "p50": self.percentile_us(50), "p99": self.percentile_us(99),
                "max": round(self._max_us, 1), "mean": round(self._hist.get_mean_value(), 1)}


class RunLength:
    """Counts events and the longest run of consecutive ones (e.g. deadline misses)."""

    def __init__(self) -> None:
        self.total = 0
        self.current = 0
        self.longest = 0

    def hit(self) -> None:
        self.total += 1
        self.current += 1
        self.longest = max(self.longest, self.current)

    def clear(self) -> None:
        self.current = 0


class EffectiveSampleStats:
    """p5 / p50 / min of the effective sample size (sum w)^2 / sum w^2 of eq. 25's weights, one value per solve.

    Recorded in thousandths into an HdrHistogram (3 significant digits), so memory is fixed however long the run;
    solves with no finite sample (ESS 0) are counted apart."""

    _SCALE = 1000

    def __init__(self) -> None:
        self._hist = HdrHistogram(1, (1 << 16) * self._SCALE, 3)
        self.none_finite = 0
        self._min = float("inf")
        self.below_1_5 = 0

    def record(self, ess: float) -> None:
        if not ess >= 1.0:  # 0 (no finite sample) or NaN
            self.none_finite += 1
            return
        self._min = min(self._min, ess)
        self.below_1_5 += ess < 1.5
        self._hist.record_value(min((1 << 16) * self._SCALE, int(round(ess * self._SCALE))))

    @property
    def count(self) -> int:
        return self._hist.get_total_count()

    def percentile(self, p: float) -> float:
        return float(self._hist.get_value_at_percentile(p)) / self._SCALE if self.count else 0.0

    def summary(self) -> dict[str, float]:
        """{"count", "p5", "p50", "min", "below_1_5" (share of solves with ESS < 1.5), "none_finite"}."""
        n = self.count
        return {"count": n, "p5": self.percentile(5), "p50": self.percentile(50),
                "min": round(self._min, 3) if n else 0.0, "below_1_5": round(self.below_1_5 / n, 4) if n else 0.0,
                "none_finite": self.none_finite}
