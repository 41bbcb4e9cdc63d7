"""The Long et al. 2018 reward, a second reward of the env layer beside the
multi-objective one of :mod:`safeplan.envs.reward` (the ``long2018-ppo`` baseline
learns from it; the env's own reward is still reported).

Per AV and step, for AVs in the episode at the start of the step (Long et al. eq.
4-7, with the robot's goal replaced by the road's end, x = ``road.length_m``):

    r = r_g + r_c + r_w
    r_g = +w_arrival                                 on the step the AV arrives
          w_progress * (x_t - x_{t-1}) / road_length  otherwise (metres gained along x)
    r_c = -w_collision   on the step the AV is first in an impact (once: it then stops)
          -w_off_road    on the step it leaves the road (Long et al.'s robots hitting
                         a wall is a collision; the road edge is the wall here)
    r_w = -w_steer * |d_steer|  if |d_steer| > steer_change_threshold, else 0,
          d_steer = steer_t - steer_{t-1}, the change of the (clipped) steer command in
          [-1, 1] between consecutive steps (0 before the first step)

Long et al. use r_arrival 15, r_collision -15, w_g 2.5 per metre to goals a few metres
away, and w_w -0.1 on |omega| > 0.7 rad/s. Here arrival and collision stay 15; progress
is scaled so the whole road pays w_progress = 15, the same order as the arrival bonus,
as in Long et al. (2.5 per metre on an 886 m road would dwarf every other term); the
steering term keeps w = 0.1 but is charged on the steering rate (a car's wheel angle is
the state, its change is the manoeuvre): a change above 0.1 of full lock (4.5 deg of
wheel) within one 0.1 s step; smaller corrections are free, as slow turns are there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safeplan.sim.params import check_range


@dataclass(frozen=True)
class Long2018Reward:
    """Weights of the Long-2018 reward (formulas in the module docstring)."""

    w_progress: float = 15.0  # paid for the whole road length (Long: 2.5 per metre)
    w_arrival: float = 15.0  # Long et al.'s r_arrival
    w_collision: float = 15.0  # Long et al.'s -r_collision
    w_off_road: float = 15.0  # the road edge as Long et al.'s wall
    w_steer: float = 0.1  # Long et al.'s -w_w
    steer_change_threshold: float = 0.1  # |d_steer| per step, in steer-command units

    def __post_init__(self) -> None:
        for name in ("w_progress", "w_arrival", "w_collision", "w_off_road", "w_steer"):
            check_range("long2018.reward", name, getattr(self, name), 0.0, 1e6)
        check_range(
            "long2018.reward", "steer_change_threshold", self.steer_change_threshold, 0.0, 2.0
        )


@dataclass
class LongStep:
    """What the Long-2018 reward needs about each AV this step, arrays (E, A)."""

    dx_m: np.ndarray  # x gained along the road this step
    steer_change: np.ndarray  # steer command now minus the previous one
    crashed_now: np.ndarray  # bool: first impact this step
    off_road_now: np.ndarray  # bool
    arrived_now: np.ndarray  # bool
    active: np.ndarray  # bool: in the episode at the start of the step


def long2018_terms(
    step: LongStep, cfg: Long2018Reward, road_length_m: float
) -> dict[str, np.ndarray]:
    """Each weighted term (E, A), zero for AVs not in the episode; they sum to r."""
    large_steer = np.abs(step.steer_change) > cfg.steer_change_threshold
    terms = {
        "progress": cfg.w_progress * step.dx_m / road_length_m * ~step.arrived_now,
        "arrival": cfg.w_arrival * step.arrived_now,
        "collision": -cfg.w_collision * step.crashed_now,
        "off_road": -cfg.w_off_road * step.off_road_now,
        "steer": -cfg.w_steer * np.abs(step.steer_change) * large_steer,
    }
    return {name: value * step.active for name, value in terms.items()}


def long2018_reward(step: LongStep, cfg: Long2018Reward, road_length_m: float) -> np.ndarray:
    return sum(long2018_terms(step, cfg, road_length_m).values())


def step_with_long2018(env, actions: np.ndarray, cfg: Long2018Reward):
    """One step of a started :class:`~safeplan.envs.BatchedEmergencyEnv`, scored
    with the Long-2018 reward too: ``env.step``'s (obs, reward, terminated,
    truncated, info), then the Long-2018 reward (E, A) and which AVs were in their
    episode when they acted (E, A)."""
    core = env.core
    av = core.av_slice
    was_active = core.active.copy()
    x_before_m = core.state.x_m[:, av].copy()
    steer_before = core.last_action[..., 0].copy()
    crashed_before = core.state.crashed[:, av].copy()
    obs, reward, terminated, truncated, info = env.step(actions)
    state = core.state
    # the step's outcome per AV, as the core classifies it: crash, then off-road, then arrival
    crashed_now = state.crashed[:, av] & ~crashed_before & was_active
    off_road_now = state.off_road[:, av] & was_active & ~crashed_now
    step = LongStep(
        dx_m=np.where(was_active, state.x_m[:, av] - x_before_m, 0.0),
        steer_change=np.where(was_active, core.last_action[..., 0] - steer_before, 0.0),
        crashed_now=crashed_now,
        off_road_now=off_road_now,
        arrived_now=state.arrived[:, av] & was_active & ~crashed_now & ~off_road_now,
        active=was_active,
    )
    long_reward = long2018_reward(step, cfg, env.config.params.road.length_m)
    return obs, reward, terminated, truncated, info, long_reward, was_active
