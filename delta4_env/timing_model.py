"""The protocol's timing as a simulation option: what a law on the host sees over the serial link.

The simulators' convention (``ideal``): the state observed after ``step(tau_k)`` is the one
``tau_k`` produced, x(t_{k+1}). Over the delta4 protocol with the law on the host
(docs/protocol.md section 7) it is not: the host sends TORQUE at its period boundary, the MCU
applies it on reception and answers at once with the encoders of its last tick, so the host
waits (the reply wait, at most 0.6 T) for a state taken *before* ``tau_k`` acts, x(t_k), and
computes ``tau_{k+1}`` from it. The ``serial`` model is exactly that one-period state delay:

- the observation after step k is built from x(t_k) (through the env's sensor model, the
  velocity differenced between delayed samples as the MCU does), with the reference row of
  step k + 1, as the host sees it;
- the tracking and synchronization errors (the RMSEs of eq 37) are scored at the instant of
  the state: x(t_k) against q_d(t_k), as :class:`delta4_env.backends.serial.SerialBackend`
  scores its own delayed states (its ``state_delay``), so that a simulation and a serial run
  cover the same instants.

``Delta4Env(timing="serial")`` (``--timing serial``) answers "what does running the law on the
host cost" without a pty; the law on the MCU runs at the tick on the tick's own sample, which
is ``ideal``. A late or lost reply (the host then acts on a two-period-old state) depends on the
host's scheduling and is not modelled.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TimingModel:
    """How old (control periods) the state a policy acts on is, against the simulators'."""

    name: str
    state_delay: int
    doc: str

    def __post_init__(self) -> None:
        if isinstance(self.state_delay, bool) or not (
            isinstance(self.state_delay, int) and 0 <= self.state_delay <= 10
        ):
            raise ValueError(f"state_delay must be 0..10 control periods, got {self.state_delay!r}")


IDEAL = TimingModel("ideal", 0, "the simulators' convention: act on the state tau_k produced")
SERIAL = TimingModel(
    "serial",
    1,
    "a law on the host over the delta4 protocol: each command from the encoders of the tick "
    "before it acts (docs/protocol.md section 7)",
)
TIMING_MODELS: dict[str, TimingModel] = {m.name: m for m in (IDEAL, SERIAL)}
DEFAULT_TIMING = IDEAL.name


def timing_model(spec: str | TimingModel) -> TimingModel:
    """A timing model by name (``ideal``, ``serial``) or passed through; ValueError names it."""
    if isinstance(spec, TimingModel):
        return spec
    try:
        return TIMING_MODELS[spec]
    except (KeyError, TypeError):
        raise ValueError(
            f"timing must be one of {', '.join(TIMING_MODELS)} (or a TimingModel), got {spec!r}"
        ) from None


class StateDelay:
    """The per-episode line of true states: push x(t_{k+1}), get x(t_{k+1-d}) back."""

    def __init__(self, periods: int) -> None:
        self.periods = int(periods)
        self._q: list[np.ndarray] = []
        self._dq: list[np.ndarray] = []

    def __bool__(self) -> bool:
        return self.periods > 0

    def reset(self, q: np.ndarray, dq: np.ndarray) -> None:
        """An episode starts at (q, dq): before it the robot is taken to have been there."""
        self._q = [q] * self.periods
        self._dq = [dq] * self.periods

    def __call__(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._q.append(q)
        self._dq.append(dq)
        return self._q.pop(0), self._dq.pop(0)


def errors_at(q_ref: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """e = q_ref - q, eps = H e (eq 7: e_i - e_{i+1}, 4 & 1 closing), |e|^2, |eps|^2 (rad)."""
    e = q_ref - q
    eps = e - np.roll(e, -1)
    return e, eps, float(e @ e), float(eps @ eps)


__all__ = [
    "DEFAULT_TIMING",
    "IDEAL",
    "SERIAL",
    "TIMING_MODELS",
    "StateDelay",
    "TimingModel",
    "errors_at",
    "timing_model",
]
