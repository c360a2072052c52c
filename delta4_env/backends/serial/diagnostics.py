"""Why the MCU stopped, in words: the cause the MCU gave, told apart from a host stall.

A watchdog trip means "no fresh TORQUE for N periods", which has two very different causes:
the host did not send (its loop stalled) or the link lost what it sent (corrupted or dropped
frames). :class:`StepMonitor` keeps the last steps' periods and bad-frame counts so that
:func:`stop_cause` can say which, with the figures; an e-stop, a drive alarm or a limit is named
as such. The message becomes the ``BackendError`` of ``step()`` and so the episode's
``termination_reason``.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Any

import numpy as np

from delta4_env.backends.serial.protocol import Fault, McuState, describe_faults
from delta4_env.errors import BackendError


class McuStoppedError(BackendError):
    """The MCU left ENABLED by itself; the message names the cause (:func:`stop_cause`)."""

    def __init__(self, message: str, state: McuState, flags: int) -> None:
        super().__init__(message)
        self.state = state
        self.flags = flags


LIVE = Fault.TORQUE_CLAMPED | Fault.RX_ERROR | Fault.LIMIT_RECOVERY


@dataclasses.dataclass(frozen=True)
class StepRecord:
    period_s: float | None  # since the previous command (None for the first of a run)
    bad_at_mcu: int  # cumulative bad frames the MCU reported
    bad_at_host: int  # cumulative bad frames the host's receiver saw
    missed: int  # cumulative replies not back in time


class StepMonitor:
    """The last ``depth`` steps of a run, for :func:`stop_cause`."""

    def __init__(self, depth: int = 64) -> None:
        self.steps: collections.deque[StepRecord] = collections.deque(maxlen=depth)
        self.longest_period_s = 0.0

    def clear(self) -> None:
        self.steps.clear()

    def record(
        self, period_s: float | None, bad_at_mcu: int, bad_at_host: int, missed: int
    ) -> None:
        self.steps.append(StepRecord(period_s, bad_at_mcu, bad_at_host, missed))
        if period_s is not None:
            self.longest_period_s = max(self.longest_period_s, period_s)

    def window(self, n: int) -> tuple[float, int, int, int]:
        """(longest period, bad frames at the MCU, at the host, missed replies) over the last n
        steps."""
        recent = list(self.steps)[-n:]
        if not recent:
            return 0.0, 0, 0, 0
        first, last = recent[0], recent[-1]
        longest = max((r.period_s or 0.0) for r in recent)
        return (
            longest,
            last.bad_at_mcu - first.bad_at_mcu,
            last.bad_at_host - first.bad_at_host,
            last.missed - first.missed,
        )


def stop_cause(
    state: McuState, flags: int, monitor: StepMonitor, watchdog_periods: int, dt: float
) -> str:
    """One sentence: what the MCU reported and what caused it."""
    latched = describe_faults(flags & ~LIVE)
    head = f"MCU stopped ({state.name}, {latched})"
    if state == McuState.ESTOP:
        if flags & Fault.ESTOP_BUTTON:
            return f"{head}: the e-stop button on the rig was pressed"
        return f"{head}: an ESTOP frame reached the MCU (this host or another one sent it)"
    for i in range(4):
        if flags & (int(Fault.DRIVE_ALARM_1) << i):
            return f"{head}: drive {i + 1} raised its alarm (ALM{i + 1}): read the drive's display"
    if flags & Fault.WATCHDOG:
        limit = watchdog_periods * dt
        longest, bad_mcu, bad_host, missed = monitor.window(watchdog_periods + 3)
        if longest > limit:
            return (
                f"{head}: the host loop stalled: {longest * 1e3:.1f} ms between two commands "
                f"(watchdog {limit * 1e3:.0f} ms)"
            )
        if bad_mcu or bad_host or missed:
            return (
                f"{head}: the link lost commands: {bad_mcu} bad frames at the MCU, {bad_host} at "
                f"the host and {missed} missed replies in the last {watchdog_periods + 3} "
                f"periods, while the host sent every {longest * 1e3:.1f} ms or faster"
            )
        return (
            f"{head}: no fresh command reached the MCU for {watchdog_periods} periods although "
            f"the host sent every {longest * 1e3:.1f} ms or faster and saw no bad frame "
            "(dropped bytes or latency on the link)"
        )
    if flags & Fault.BUFFER_UNDERRUN:
        longest = monitor.longest_period_s
        return (
            f"{head}: the host fell behind the law's reference buffer on the MCU: it held, "
            f"ramped the torque to zero and stopped (the host's longest step {longest * 1e3:.0f} "
            "ms)"
        )
    causes = {
        Fault.JOINT_LIMIT: "a joint left the firmware's hard limits",
        Fault.OVERSPEED: "a joint exceeded the firmware's velocity limit",
        Fault.ENCODER: "an encoder read error",
        Fault.BAD_COMMAND: "a non-finite torque reached the MCU",
        Fault.PLANT: "the emulator's simulated plant diverged",
    }
    for bit, text in causes.items():
        if flags & bit:
            return f"{head}: {text}"
    return f"{head}: the MCU left ENABLED"


def link_report(channel: Any, timing: dict[str, Any], stop: str | None) -> dict[str, Any]:
    """The serial backend's ``diagnostics()``: :meth:`McuChannel.counters` plus the loop's
    timing and the stop cause (JSON-serializable)."""
    out: dict[str, Any] = dict(channel.counters())
    out.update(
        {
            "steps": timing["steps"],
            "missed_replies": timing["missed_replies"],
            "longest_host_period_ms": _ms(timing["period_max_ms"]),
            "host_period_p50_ms": _ms(timing["period_p50_ms"]),
            "host_period_p99_ms": _ms(timing["period_p99_ms"]),
            "rtt_p50_ms": _ms(timing["rtt_p50_ms"]),
            "rtt_p99_ms": _ms(timing["rtt_p99_ms"]),
            "overruns": timing["overruns"],
            "gaps_over_watchdog": timing["gaps_over_watchdog"],
            "stop_cause": stop,
        }
    )
    return out


def _ms(x: float | None) -> float | None:
    return None if x is None else round(float(x), 3)


class LinkReporting:
    """Timing, watchdog latency and the link object of a :class:`~.host.SerialBackend`."""

    _ch: Any
    clock: Any
    info: Any
    control_dt: float
    steps: int
    missed_replies: int
    stop_reason: str | None
    last_command_mcu_time_us: int | None
    _onboard: Any

    @property
    def applied_torque(self) -> np.ndarray:
        """What the MCU reports it outputs to the drives (N*m)."""
        return self._ch.tau_applied.copy()

    def watchdog_latency_mcu(self) -> float | None:
        """Last command -> the MCU's watchdog trip, in s on the MCU's clock (None if no trip)."""
        applied = self._ch.torque_applied_us
        if applied is None:
            return None
        for t_us, _, flags in self._ch.events:  # the first trip after it (v4: the stop's later
            after = (t_us - applied) & 0xFFFFFFFF  # EVENTs carry the latched flag too)
            if flags & Fault.WATCHDOG and after < 0x80000000:
                return after * 1e-6
        return None

    def timing_stats(self, watchdog_periods: int | None = None) -> dict[str, Any]:
        """Loop timing since construction (ms): the period between commands and the round trip
        (p50/p99/max), the lateness of each command after its boundary; ``overruns``: steps
        entered more than 5 % of a period after their boundary (the loop re-anchors after a
        whole missed period); ``missed_replies``: STATEs not back within ``reply_timeout``;
        ``gaps_over_watchdog``: periods longer than ``watchdog_periods`` control periods (default:
        the MCU's N), each of which trips the MCU's watchdog."""
        n = watchdog_periods or (self.info.watchdog_periods if self.info else 5)
        stats = self.clock.stats(n * self.control_dt)
        stats.update(
            {
                "steps": self.steps,
                "watchdog_periods": n,
                "missed_replies": self.missed_replies,
                "host_bad_frames": self._ch.parser.stats.bad_frames,
                "mcu_bad_frames": self._ch.mcu_bad_total,
                "mcu_frames_lost": self._ch.mcu_frames_lost,
            }
        )
        return stats

    def diagnostics(self) -> dict[str, Any]:
        """The link object of ``evaluate --json``: frames each way, bad frames at either end,
        watchdog trips, retries, the longest host period and why the run stopped (if it did)."""
        if self._ch.frames_sent == 0:
            return {}
        report = link_report(self._ch, self.timing_stats(), self.stop_reason)
        if self._onboard is not None:
            report["onboard"] = self._onboard.counters()
        return report

    @property
    def overruns(self) -> int:
        return self.clock.overruns
