"""Exploration noise per seed, each process drawing from its seed's generator.

Ornstein-Uhlenbeck as in Lillicrap et al. (2015): ``x += theta (mu - x) dt +
sigma sqrt(dt) N(0, 1)`` with theta 0.15, sigma 0.2 (dt = 1: one step per decision);
Gaussian: ``sigma N(0, 1)`` each step."""

from __future__ import annotations

import numpy as np


class OUNoise:
    def __init__(self, shape: tuple[int, ...], rngs: list[np.random.Generator], theta: float = 0.15,
                 sigma: float = 0.2, dt: float = 1.0):  # fmt: skip
        self.shape = shape  # (S, ...) with S = len(rngs)
        self.rngs, self.theta, self.sigma, self.dt = rngs, theta, sigma, dt
        self.x = np.zeros(shape)

    def sample(self) -> np.ndarray:
        normal = np.stack([rng.standard_normal(self.shape[1:]) for rng in self.rngs])
        self.x += -self.theta * self.x * self.dt + self.sigma * np.sqrt(self.dt) * normal
        return self.x.copy()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Back to 0 (where ``mask``, of shape shape[:-1], is True)."""
        if mask is None:
            self.x[:] = 0.0
        else:
            self.x[mask] = 0.0

    def keep(self, rows: list[int], rngs: list[np.random.Generator]) -> None:
        """Only the processes of seed rows ``rows`` go on, drawing from ``rngs``."""
        self.x = self.x[rows]
        self.shape, self.rngs = self.x.shape, rngs


class GaussianNoise:
    def __init__(self, shape: tuple[int, ...], rngs: list[np.random.Generator], sigma: float = 0.1):
        self.shape, self.rngs, self.sigma = shape, rngs, sigma

    def sample(self) -> np.ndarray:
        return self.sigma * np.stack([rng.standard_normal(self.shape[1:]) for rng in self.rngs])

    def reset(self, mask: np.ndarray | None = None) -> None:
        pass

    def keep(self, rows: list[int], rngs: list[np.random.Generator]) -> None:
        """Only the seed rows ``rows`` go on, drawing from ``rngs``."""
        self.shape, self.rngs = (len(rows), *self.shape[1:]), rngs
