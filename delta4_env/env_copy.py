"""Copies of a delta4 environment: ``copy.deepcopy`` and ``pickle`` rebuild it and replay.

An environment owns an engine (a PyBullet client, a MuJoCo model, a serial device), which cannot
be copied. A copy is therefore a new environment built from the same constructor arguments,
reset as the original's episode was (the same seed and generator state) and stepped through the
episode's actions so far: a simulated backend is bit-for-bit repeatable from a reset, and the
copy is checked against the original before it is returned. A real robot, a closed
environment, an argument that cannot be pickled, or a backend that does not repeat is a clear
``TypeError``.
"""

from __future__ import annotations

import copy
import pickle
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from delta4_env.env import Delta4Env


class CopyByReplay:
    """The deepcopy/pickle protocol of :class:`delta4_env.env.Delta4Env`."""

    def _copy_refused(self, what: str) -> str | None:
        if self._closed:
            return f"a closed delta4 environment cannot be {what}"
        if not self.backend.simulated:
            return (
                f"a delta4 environment on the real robot (backend {self.backend_name!r}) cannot "
                f"be {what}: there is one robot; create another environment for a simulation"
            )
        return None

    def _episode_state(self) -> dict[str, Any] | None:
        if self._episode is None:
            return None
        return {
            **self._episode,
            "actions": np.array(self._actions).reshape(-1, 4),
            "rng_now": self.np_random.bit_generator.state,
        }

    def __deepcopy__(self, memo: dict[int, Any]) -> Delta4Env:
        """An independent environment (its own engine) in the same state: rebuilt from the
        constructor's arguments, reset as this episode was, and the episode's actions replayed
        (a simulated backend is bit-for-bit repeatable from a reset). A real robot, or a closed
        env, is a TypeError."""
        refused = self._copy_refused("deep-copied")
        if refused:
            raise TypeError(refused)
        memo[id(self.description)] = self.description  # immutable, shared
        spec = copy.deepcopy(self._spec, memo)
        new = _rebuild(type(self), spec, self._episode_state())
        for key, value in self.__dict__.items():  # attributes set from outside (gym's spec)
            if key not in new.__dict__:
                new.__dict__[key] = copy.deepcopy(value, memo)
        _check_same_state(self, new)
        return new

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its constructor arguments and its episode (reset + actions), rebuilt and
        replayed on loading; arguments that cannot be pickled (a local function as the
        trajectory, say) are a TypeError naming them."""
        refused = self._copy_refused("pickled")
        if refused:
            raise TypeError(refused)
        for key, value in self._spec.items():
            try:
                pickle.dumps(value)
            except Exception as exc:
                raise TypeError(
                    f"this delta4 environment cannot be pickled: its {key} argument {value!r} "
                    f"cannot ({exc}); pass a name or 'module:attr' instead"
                ) from None
        extras = {"spec": self.__dict__["spec"]} if "spec" in self.__dict__ else {}  # gym.make's
        return (_rebuild, (type(self), self._spec, self._episode_state(), extras))


def _rebuild(
    cls: type[Delta4Env],
    spec: dict[str, Any],
    episode: dict[str, Any] | None,
    extras: dict[str, Any] | None = None,
) -> Delta4Env:
    """A new env from constructor arguments, put into ``episode``'s state (see __deepcopy__);
    ``extras``: attributes set from outside (gym.make's ``spec``)."""
    from delta4_env.env import Delta4Env

    env = cls.__new__(cls)
    Delta4Env.__init__(env, **spec)
    env.__dict__.update(extras or {})
    if episode is None:
        return env
    rng = np.random.Generator(getattr(np.random, episode["rng"]["bit_generator"])())
    rng.bit_generator.state = episode["rng"]
    env._np_random, env._np_random_seed = rng, episode["np_random_seed"]
    env._episode = {k: episode[k] for k in ("seed", "options", "rng", "np_random_seed")}
    env._actions = []
    env._start(episode["seed"])
    for action in episode["actions"]:
        env.step(action)
    env.np_random.bit_generator.state = episode["rng_now"]
    return env


def _check_same_state(a: Delta4Env, b: Delta4Env) -> None:
    """The copy must be where the original is, bit for bit, or it is no copy."""
    if a._episode is None:
        return
    qa, dqa = a.backend.joint_state()
    qb, dqb = b.backend.joint_state()
    if a._k != b._k or not (np.array_equal(qa, qb) and np.array_equal(dqa, dqb)):
        b.close()
        raise TypeError(
            f"backend {a.backend_name!r} did not repeat the episode from its reset: this "
            "environment cannot be copied"
        )
