"""Real-time pacing of the host loop: sleep, then spin, to each period boundary; keep statistics."""

from __future__ import annotations

import collections
import time
from typing import Any

import numpy as np


def percentiles_ms(values: collections.deque[float]) -> dict[str, float | None]:
    """p50, p99 and max of durations in s, as ms (None when empty)."""
    if not values:
        return {"p50": None, "p99": None, "max": None}
    a = np.fromiter(values, dtype=float) * 1e3
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


class LoopClock:
    """Period boundaries on :func:`time.perf_counter`, overruns, and the timing record.

    :meth:`wait` returns at the next boundary (``period`` after the previous one). A call that
    arrives more than 5 % of a period after its boundary is an overrun; more than a whole period
    late, the schedule re-anchors at now instead of bursting to catch up.
    """

    def __init__(self, period: float, spin: float = 3e-4, history: int = 200_000) -> None:
        self.period = float(period)
        self.spin = float(spin)
        self._deadline: float | None = None
        self._last: float | None = None
        self.periods: collections.deque[float] = collections.deque(maxlen=history)
        self.lateness: collections.deque[float] = collections.deque(maxlen=history)
        self.rtts: collections.deque[float] = collections.deque(maxlen=history)
        self.overruns = 0

    def restart(self) -> None:
        """The next :meth:`wait` returns at once and starts a new schedule (no period counted)."""
        self._deadline = None
        self._last = None

    def wait(self) -> float:
        """Sleep, then spin, to the next boundary; return the time it was reached."""
        now = time.perf_counter()
        if self._deadline is None:
            deadline = now
        else:
            deadline = self._deadline + self.period
            if now > deadline + 0.05 * self.period:
                self.overruns += 1
                if now > deadline + self.period:
                    deadline = now
        self._deadline = deadline
        remaining = deadline - now
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while time.perf_counter() < deadline:
            pass
        t = time.perf_counter()
        if self._last is not None:
            self.periods.append(t - self._last)
        self.lateness.append(t - deadline)
        self._last = t
        return t

    def stats(self, gap_threshold: float) -> dict[str, Any]:
        """Period, lateness and round-trip figures (ms); gaps: periods above ``gap_threshold`` s."""
        per, late, rtt = (percentiles_ms(v) for v in (self.periods, self.lateness, self.rtts))
        return {
            "control_dt_ms": self.period * 1e3,
            "period_p50_ms": per["p50"],
            "period_p99_ms": per["p99"],
            "period_max_ms": per["max"],
            "lateness_p99_ms": late["p99"],
            "lateness_max_ms": late["max"],
            "rtt_p50_ms": rtt["p50"],
            "rtt_p99_ms": rtt["p99"],
            "rtt_max_ms": rtt["max"],
            "overruns": self.overruns,
            "gaps_over_watchdog": sum(1 for p in self.periods if p > gap_threshold),
        }
