"""A preallocated replay buffer per seed, structure of arrays (after SB3's
``common/buffers.py``): arrays (S, capacity, ...), a ring per seed."""

from __future__ import annotations

import numpy as np


class SeedReplay:
    """Transitions of S independent runs, a ring per seed; each seed samples from its
    own data with its own generator."""

    def __init__(self, seeds: int, capacity: int, obs_dim: int, act_dim: int = 3):
        self.capacity = int(capacity)
        shape = (seeds, self.capacity)
        self.obs = np.zeros((*shape, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((*shape, obs_dim), dtype=np.float32)
        self.action = np.zeros((*shape, act_dim), dtype=np.float32)
        self.reward = np.zeros(shape, dtype=np.float32)
        self.terminal = np.zeros(shape, dtype=np.float32)  # 1: no bootstrap (not on truncation)
        self.agent = np.zeros(shape, dtype=np.int64)  # which AV the transition came from
        self.position = np.zeros(seeds, dtype=np.int64)
        self.size = np.zeros(seeds, dtype=np.int64)

    def add(self, seed: int, obs, action, reward, next_obs, terminal, agent) -> None:
        """Add N transitions of one seed: obs (N, D), action (N, A), the rest (N,)."""
        n = len(obs)
        if n == 0:
            return
        idx = (self.position[seed] + np.arange(n)) % self.capacity
        self.obs[seed, idx] = obs
        self.action[seed, idx] = action
        self.reward[seed, idx] = reward
        self.next_obs[seed, idx] = next_obs
        self.terminal[seed, idx] = terminal
        self.agent[seed, idx] = agent
        self.position[seed] = (self.position[seed] + n) % self.capacity
        self.size[seed] = min(self.size[seed] + n, self.capacity)

    def sample(
        self, batch: int, rngs: list[np.random.Generator], seeds: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """``batch`` transitions of each seed in ``seeds`` (default: all), each seed
        drawing from its own generator (``rngs[k]`` for ``seeds[k]``)."""
        rows = np.arange(len(self.size)) if seeds is None else np.asarray(seeds)
        idx = np.stack([
            rng.integers(0, size, size=batch)
            for rng, size in zip(rngs, self.size[rows], strict=True)
        ])  # fmt: skip
        rows = rows[:, None]
        return {
            "obs": self.obs[rows, idx],
            "action": self.action[rows, idx],
            "reward": self.reward[rows, idx],
            "next_obs": self.next_obs[rows, idx],
            "terminal": self.terminal[rows, idx],
            "agent": self.agent[rows, idx],
        }
