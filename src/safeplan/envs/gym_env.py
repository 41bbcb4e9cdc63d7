"""Single-AV Gymnasium environment over the batched core (one copy, one AV)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safeplan.envs.core import EmergencyCore, EnvConfig
from safeplan.envs.render import HumanViewer, render_frame
from safeplan.envs.reward import RewardConfig
from safeplan.envs.spaces import action_space, checked_action, observation_space
from safeplan.errors import ConfigError
from safeplan.sim import SimParams

RENDER_FPS = 10  # = 1 / dt


def scalar_info(info: dict[str, Any], env: int = 0, agent: int = 0) -> dict[str, Any]:
    """One AV's entries of a batched info dict, as Python scalars."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = scalar_info(value, env, agent)
        else:
            out[key] = np.asarray(value).item(env, agent)
    return out


class EmergencyEnv(gym.Env):
    """One AV in a highway emergency. Keyword arguments besides the named ones are
    scenario fields (``gymnasium.make("safeplan/SuddenSlowdown-v0", n_cvs=4)``)."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": RENDER_FPS}

    def __init__(
        self,
        scenario: str = "sudden-slowdown",
        render_mode: str | None = None,
        mode: str = "cooperative",
        neighbours: int = 8,
        reward: RewardConfig | None = None,
        params: SimParams | None = None,
        **fields: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode: must be one of rgb_array, human or None; got {render_mode!r}"
            )
        self.config = EnvConfig.make(scenario, mode, neighbours, reward, params, **fields)
        if self.config.n_avs != 1:
            raise ConfigError(
                f"{scenario}.n_avs: EmergencyEnv drives one AV, got {self.config.n_avs}; "
                "use safeplan.parallel_env or BatchedEmergencyEnv for several"
            )
        self.render_mode = render_mode
        self.observation_space = observation_space(self.config.obs_dim)
        self.action_space = action_space()
        self.core: EmergencyCore | None = None
        self._episode_over = False
        self._viewer = HumanViewer(RENDER_FPS) if render_mode == "human" else None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._episode_over = False
        if self.core is None:
            self.core = EmergencyCore(self.config, num_envs=1, seed=seed)
        else:
            self.core.reset(seed=seed)
        if self._viewer is not None:
            self._viewer.show(self.render_frame())
        return self.core.observe()[0, 0], self._reset_info()

    def _reset_info(self) -> dict[str, Any]:
        return {
            "scenario": self.core.sim.scenario.name,
            "time_limit_s": float(self.core.state.time_limit_s[0]),
        }

    def step(self, action):
        if self.core is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._episode_over:  # Gymnasium's convention: an ended episode steps no more
            raise gym.error.ResetNeeded(
                "the episode has ended (terminated or truncated); call reset()"
            )
        obs, reward, terminated, truncated, info = self.core.step(checked_action(action, (1, 1, 3)))
        self._episode_over = bool(terminated[0, 0] or truncated[0, 0])
        if self._viewer is not None:
            self._viewer.show(self.render_frame())
        return (
            obs[0, 0],
            float(reward[0, 0]),
            bool(terminated[0, 0]),
            bool(truncated[0, 0]),
            scalar_info(info),
        )

    def render_frame(self) -> np.ndarray:
        return render_frame(self.core.state, self.config.params)

    def render(self):
        if self.core is None or self.render_mode is None:
            return None
        if self.render_mode == "rgb_array":
            return self.render_frame()
        return None  # "human" frames are shown in step and reset

    def close(self):
        if self._viewer is not None:
            self._viewer.close()
