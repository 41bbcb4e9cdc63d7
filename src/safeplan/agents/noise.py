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


class LaneExcursions:
    """Lane changes held as exploration, for the lane-keeping head (whose steer noise
    the controller takes back within a step or two): each AV not in an excursion
    starts one with probability ``rate_per_step``, toward the lane left or right of it
    (either, where the road has both), and its steer is offset by ``steer_per_lane``
    per lane it still has to go: the head's target line moved onto that lane's centre.
    An excursion ends in the lane it went for, or after ``max_steps``. A one-step
    deviation is worth next to nothing to a critic (the next step's policy steers
    back); a lane change is worth what it is only when held, as epsilon-z-greedy
    exploration holds a random action (Dabney et al., ICLR 2021)."""

    def __init__(self, shape: tuple[int, ...], rngs: list[np.random.Generator],
                 rate_per_step: float, max_steps: int, steer_per_lane: float):  # fmt: skip
        self.rngs, self.rate, self.max_steps = rngs, rate_per_step, int(max_steps)
        self.steer_per_lane = steer_per_lane
        self.target = np.full(shape, -1, dtype=np.int64)  # the lane gone for; -1: none
        self.steps_left = np.zeros(shape, dtype=np.int64)

    def steer_offsets(self, lane: np.ndarray, n_lanes: int) -> np.ndarray:
        """(S, N) steer to add to the actor's for AVs in lanes ``lane`` (S, N), after
        ending the excursions that arrived or ran out and starting new ones."""
        done = (self.target == lane) | (self.steps_left <= 0)
        self.target = np.where(done, -1, self.target)
        draws = np.stack([rng.random((2, *lane.shape[1:])) for rng in self.rngs], axis=1)
        start, side = (self.target < 0) & (draws[0] < self.rate), draws[1] < 0.5
        left_ok, right_ok = lane + 1 < n_lanes, lane - 1 >= 0
        go_left = left_ok & (side | ~right_ok)
        target = np.where(go_left, lane + 1, lane - 1)
        start &= left_ok | right_ok
        self.target = np.where(start, target, self.target)
        self.steps_left = np.where(start, self.max_steps, self.steps_left)
        going = self.target >= 0
        self.steps_left = np.where(going, self.steps_left - 1, 0)  # this step's spent
        return np.where(going, self.steer_per_lane * (self.target - lane), 0.0)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """No excursion (where ``mask``, of shape (S, N), is True)."""
        if mask is None:
            self.target[:] = -1
        else:
            self.target[mask] = -1

    def keep(self, rows: list[int], rngs: list[np.random.Generator]) -> None:
        """Only the seed rows ``rows`` go on, drawing from ``rngs``."""
        self.target, self.steps_left = self.target[rows], self.steps_left[rows]
        self.rngs = rngs
