"""Sensor noise for a batch of robots, each drawn from its own episode generator in the env's
order (per control period: 4 angle values if the angle std > 0, then 4 velocity values if the
velocity std > 0; :mod:`delta4_env.episode`), in blocks, and with each generator left exactly
where the single env leaves it when its episode ends (the next reset draws from there).
"""

from __future__ import annotations

import numpy as np

BLOCK = 1024  # control periods of noise drawn at once per robot


class BatchNoise:
    """Per-robot noise of ``angle_std`` and ``velocity_std`` (N,) from ``rngs`` (N generators)."""

    def __init__(self, angle_std: np.ndarray, velocity_std: np.ndarray) -> None:
        self.angle = np.asarray(angle_std, dtype=float)
        self.velocity = np.asarray(velocity_std, dtype=float)
        n = len(self.angle)
        self.width = 4 * ((self.angle > 0).astype(int) + (self.velocity > 0).astype(int))
        self.any = bool(self.width.any())
        self.q = np.zeros((n, 4))
        self.dq = np.zeros((n, 4))
        self._blocks: list[np.ndarray | None] = [None] * n
        self._used = np.zeros(n, dtype=np.int64)  # rows of the block used
        self._saved: list[dict | None] = [None] * n  # the generator's state at the block's start

    def start(self, i: int) -> None:
        """Robot ``i`` starts an episode: nothing drawn ahead."""
        self._blocks[i] = None
        self._used[i] = 0
        self._saved[i] = None

    def finish(self, i: int, rng: np.random.Generator) -> None:
        """Robot ``i``'s episode ended: put ``rng`` where the single env's is (the rows used of
        the block drawn from the saved state, the rest not drawn)."""
        saved = self._saved[i]
        if saved is None:
            return
        rng.bit_generator.state = saved
        used = int(self._used[i])
        if used:
            rng.standard_normal((used, int(self.width[i])))
        self.start(i)

    def draw(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """This period's noise of the robots ``rows`` into :attr:`q` and :attr:`dq`."""
        if not self.any:
            return
        for i in rows:
            w = int(self.width[i])
            if not w:
                continue
            block = self._blocks[i]
            j = int(self._used[i])
            if block is None or j >= len(block):  # (a used-up block's draws are the env's)
                self._saved[i] = rngs[i].bit_generator.state
                block = self._blocks[i] = rngs[i].standard_normal((BLOCK, w))
                j = self._used[i] = 0
            z = block[j]
            col = 0
            if self.angle[i] > 0:
                self.q[i] = self.angle[i] * z[:4]
                col = 4
            if self.velocity[i] > 0:
                self.dq[i] = self.velocity[i] * z[col : col + 4]
            self._used[i] = j + 1
