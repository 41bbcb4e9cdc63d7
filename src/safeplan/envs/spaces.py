"""The observation and action spaces shared by every view."""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from safeplan.envs.kernels import NONE, first_outside
from safeplan.sim import InvalidActionError
from safeplan.sim.step import ACTION_HIGH as SIM_ACTION_HIGH
from safeplan.sim.step import ACTION_LOW as SIM_ACTION_LOW

ACTION_LOW = SIM_ACTION_LOW.astype(np.float32)  # the simulator's box, as the spaces' dtype
ACTION_HIGH = SIM_ACTION_HIGH.astype(np.float32)
ACTION_NAMES = ("steer", "throttle", "brake")
_LOW64, _HIGH64 = ACTION_LOW.astype(np.float64), ACTION_HIGH.astype(np.float64)


def action_space() -> spaces.Box:
    return spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)


def in_box(action: np.ndarray) -> np.ndarray:
    """``action`` clipped into the simulator's box: where a learner's action leaves the
    actor (exploration noise on it; the lane-keeping head's steer is its target's plus
    the controller's, which can pass full lock)."""
    return np.clip(action, SIM_ACTION_LOW, SIM_ACTION_HIGH)


def checked_action(action, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float64 array of ``shape`` (..., 3) inside the action box.

    An env takes actions from its action space: one of another size, or outside the
    box, is refused rather than reshaped or clipped behind the caller's back (wrap the
    env in ``gymnasium.wrappers.ClipAction`` to clip). NaN is left to the simulator's
    own check, which names it."""
    if np.iscomplexobj(action):
        raise InvalidActionError(
            "action must be real numbers [steer, throttle, brake]; got complex values"
        )
    array = np.asarray(action, dtype=np.float64)
    if array.size != math.prod(shape):
        raise InvalidActionError(
            f"action must have {math.prod(shape)} values, shape {shape} "
            f"([steer, throttle, brake] per AV); got shape {array.shape}"
        )
    array = array.reshape(shape)
    first = first_outside(array.ravel(), _LOW64, _HIGH64)  # one compiled scan
    if first != NONE:
        where = tuple(int(v) for v in np.unravel_index(first, shape))
        slot = where[-1]
        raise InvalidActionError(
            f"action outside the box at {where[:-1]}: {ACTION_NAMES[slot]} = {array[where]} not in "
            f"[{ACTION_LOW[slot]:g}, {ACTION_HIGH[slot]:g}] (clip it, e.g. gymnasium.wrappers.ClipAction)"
        )
    return array


OBS_BOUND = 10.0  # every scaled feature is clipped to [-OBS_BOUND, OBS_BOUND]


def observation_space(obs_dim: int) -> spaces.Box:
    return spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(obs_dim,), dtype=np.float32)
