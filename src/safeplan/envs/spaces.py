"""The observation and action spaces shared by every view."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

ACTION_LOW = np.array([-1.0, 0.0, 0.0], dtype=np.float32)  # steer, throttle, brake
ACTION_HIGH = np.array([1.0, 1.0, 1.0], dtype=np.float32)


def action_space() -> spaces.Box:
    return spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)


OBS_BOUND = 10.0  # every scaled feature is clipped to [-OBS_BOUND, OBS_BOUND]


def observation_space(obs_dim: int) -> spaces.Box:
    return spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(obs_dim,), dtype=np.float32)
