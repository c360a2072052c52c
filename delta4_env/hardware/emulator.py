"""The rig in software: the MCU protocol served on a pseudo-terminal, a simulated robot behind it.

``Emulator(backend, description)`` opens a pty pair (``os.openpty``); the host opens
:attr:`Emulator.device` like any serial port. The emulated MCU (:class:`~.mcu.Mcu`) answers
every frame and runs its 1 kHz tick on the emulator's own monotonic clock: the torque watchdog,
the e-stop input and the drive alarms are timed there.

Physics is *command-clocked*: each received TORQUE frame first gets its STATE reply (the joint
state at the instant the command is applied, as on the rig), then the backend is stepped once
with the torque the MCU actually outputs (zero unless ENABLED). While no command arrives the
plant is frozen, but the watchdog keeps counting; the latency from the last command to zero
torque is recorded in :attr:`EmulatorStats.watchdog_latencies_s`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import select
import threading
import time
import tty

import numpy as np

from delta4_env import kinematics
from delta4_env.backends.base import Backend
from delta4_env.description import RobotDescription
from delta4_env.hardware.faults import FaultConfig, FaultInjector, FaultStats
from delta4_env.hardware.mcu import Mcu, McuConfig
from delta4_env.hardware.protocol import McuState, MsgType, decode, mcu_parser


@dataclasses.dataclass(frozen=True)
class EmulatorStats:
    """A snapshot of what the emulated rig saw."""

    mcu_state: McuState
    fault_flags: int
    frames_rx: int
    bad_frames_rx: int
    frames_tx: int
    tx_dropped: int
    torque_commands: int
    plant_steps: int
    watchdog_trips: int
    watchdog_latencies_s: tuple[float, ...]
    applied_torque: tuple[float, ...]
    zero_torque_since: float | None  # emulator clock time the output last went to zero
    link: FaultStats


class Emulator:
    """Serve the protocol on a new pty for ``backend``; :meth:`start` a thread or :meth:`serve`."""

    def __init__(
        self,
        backend: Backend,
        description: RobotDescription,
        *,
        watchdog_periods: int = 5,
        faults: FaultConfig | None = None,
        q0: np.ndarray | None = None,
        config: McuConfig | None = None,
        busy_poll: bool = False,
    ) -> None:
        self.backend = backend
        self.description = description
        self.config = config or McuConfig.from_description(
            description, backend.control_dt, watchdog_periods
        )
        self.dt = self.config.control_dt
        self.injector = FaultInjector(faults)
        self.busy_poll = bool(busy_poll)  # spin instead of sleeping in select: MCU-like latency
        self._clock = time.monotonic
        self.mcu = Mcu(self.config, self._clock())
        self._parser = mcu_parser()
        pose = np.asarray(description.home_pose, dtype=float)
        q = kinematics.inverse(description, pose) if q0 is None else np.asarray(q0, dtype=float)
        # One throw-away step first: a JIT-compiled plant pays its compile time now, not on the
        # first command (which would stall the emulated MCU for hundreds of ms).
        backend.reset(q, np.zeros(4), pose)
        backend.step(np.zeros(4))
        backend.reset(q, np.zeros(4), pose)
        self.mcu.set_measurement(*backend.joint_state())
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation, before anyone opens it
        os.set_blocking(self._master, False)
        self.device = os.ttyname(self._slave)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._frozen = threading.Event()
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._frames_tx = 0
        self._tx_dropped = 0
        self._plant_steps = 0
        self._zero_since: float | None = self._clock()
        self.error: BaseException | None = None

    # ---- running -------------------------------------------------------------------------
    def start(self) -> str:
        """Serve in a daemon thread; return the device path."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._thread = threading.Thread(target=self._run, name="delta4-mcu-emulator", daemon=True)
        self._thread.start()
        return self.device

    def serve(self, stop: threading.Event | None = None) -> None:
        """Serve in the calling thread until :meth:`stop` (or ``stop`` is set)."""
        if stop is not None:
            self._stop = stop
        self._run()

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # reported through .error; the thread ends
            self.error = exc
        finally:
            self._close_fds()

    def _loop(self) -> None:
        next_tick = self._clock() + self.dt
        while not self._stop.is_set():
            if self._frozen.is_set():  # a hung MCU: reads nothing, ticks nothing
                self._paused.set()
                time.sleep(self.dt)
                next_tick = self._clock() + self.dt
                continue
            now = self._clock()
            wake = next_tick
            due = self.injector.next_due()
            if due is not None:
                wake = min(wake, due)
            timeout = 0.0 if self.busy_poll else max(0.0, wake - now)
            self._receive(timeout)
            now = self._clock()
            if now >= next_tick:
                # Bytes that arrived while this process was not scheduled are taken first: the
                # emulator's own scheduling gaps must not count against the host's watchdog.
                while self._receive(0.0):
                    pass
                now = self._clock()
                with self._lock:
                    self._send(self.mcu.tick(now), now)
                    self._track_zero(now)
                next_tick += self.dt
                if now - next_tick > 10 * self.dt:  # fell far behind: re-anchor, do not burst
                    next_tick = now + self.dt
            late = self.injector.pop_due(now)
            if late:
                self._write(late)

    def _receive(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for bytes and handle them; True if any came."""
        readable, _, _ = select.select([self._master], [], [], timeout)
        if not readable or self._frozen.is_set():
            return False
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return False
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open (cannot happen: we hold one)
                return False
            raise
        if data:
            self._on_bytes(data)
        return bool(data)

    def _on_bytes(self, data: bytes) -> None:
        data = self.injector.rx(data)
        parser = self._parser
        bad_before = parser.stats.bad_frames
        frames = parser.feed_raw(data)
        with self._lock:
            self.mcu.on_bad_frame(parser.stats.bad_frames - bad_before)
            for f in frames:
                now = self._clock()
                msg = decode(f.type, f.seq, f.payload)
                self._send(self.mcu.on_frame(msg, now), now)
                if msg.type == MsgType.TORQUE:
                    self._step_plant(now)
                self._track_zero(now)

    def _step_plant(self, now: float) -> None:
        try:
            self.backend.step(np.array(self.mcu.applied))
            self._plant_steps += 1
            self.mcu.set_measurement(*self.backend.joint_state())
        except Exception:  # a diverged plant is a rig fault, not an emulator crash
            self._send(self.mcu.plant_fault(now), now)

    def _track_zero(self, now: float) -> None:
        if any(self.mcu.applied):
            self._zero_since = None
        elif self._zero_since is None:
            self._zero_since = now

    def _send(self, frames: list[bytes], now: float) -> None:
        for frame in frames:
            self._frames_tx += 1
            out = self.injector.tx(frame, now)
            if out:
                self._write(out)

    def _write(self, data: bytes) -> None:
        try:
            n = os.write(self._master, data)
        except BlockingIOError:  # the host is not reading: drop, as a UART TX would
            n = 0
        except OSError:
            n = 0
        if n < len(data):
            self._tx_dropped += 1

    # ---- stopping ------------------------------------------------------------------------
    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving and close the pty (the host then sees a hang-up)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._thread is None or not self._thread.is_alive():
            self._close_fds()

    kill = stop  # the MCU vanishes: same effect on the host as pulling the USB cable

    def close(self) -> None:
        """Stop, then close the backend."""
        self.stop()
        self.backend.close()

    def _close_fds(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for fd in (self._master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- rig-side faults -----------------------------------------------------------------
    def freeze(self, frozen: bool = True) -> None:
        """A hung MCU: it stops reading and answering (the host must time out, not hang)."""
        if frozen:
            self._paused.clear()
            self._frozen.set()
            if self._thread is not None and self._thread.is_alive():
                self._paused.wait(1.0)  # return only once the loop has stopped answering
        else:
            self._frozen.clear()

    def press_estop(self) -> None:
        self.mcu.estop_button = True

    def release_estop(self) -> None:
        self.mcu.estop_button = False

    def set_drive_alarm(self, joint: int, active: bool = True) -> None:
        """Drive ``joint`` (0-based) asserts (or releases) its ALM output."""
        self.mcu.drive_alarm[joint] = bool(active)

    # ---- observing -----------------------------------------------------------------------
    @property
    def clock(self) -> float:
        """The emulator's clock (s), the one its watchdog uses."""
        return self._clock()

    def stats(self) -> EmulatorStats:
        with self._lock:
            m = self.mcu
            return EmulatorStats(
                mcu_state=m.state,
                fault_flags=m.flags(),
                frames_rx=self._parser.stats.frames,
                bad_frames_rx=self._parser.stats.bad_frames,
                frames_tx=self._frames_tx,
                tx_dropped=self._tx_dropped,
                torque_commands=m.torque_commands,
                plant_steps=self._plant_steps,
                watchdog_trips=m.watchdog_trips,
                watchdog_latencies_s=tuple(m.watchdog_latencies),
                applied_torque=tuple(float(x) for x in m.applied),
                zero_torque_since=self._zero_since,
                link=dataclasses.replace(self.injector.stats),
            )
