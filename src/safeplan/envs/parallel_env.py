"""PettingZoo ``ParallelEnv`` for any number of AVs, agents ``av_0 ... av_{n-1}``
(one env copy). A finished agent (crashed, off the road, arrived or out of time)
leaves ``agents`` until the next reset."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from safeplan.envs.core import EmergencyCore, EnvConfig
from safeplan.envs.gym_env import scalar_info
from safeplan.envs.render import render_frame
from safeplan.envs.reward import RewardConfig
from safeplan.envs.spaces import action_space, checked_action, observation_space
from safeplan.errors import ConfigError
from safeplan.sim import SimParams


class EmergencyParallelEnv(ParallelEnv):
    metadata = {
        "name": "safeplan_emergency_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "sudden-slowdown",
        n_avs: int = 2,
        mode: str = "cooperative",
        render_mode: str | None = None,
        neighbours: int = 8,
        reward: RewardConfig | None = None,
        params: SimParams | None = None,
        **fields: Any,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode: must be rgb_array or None, got {render_mode!r}")
        self.config = EnvConfig.make(
            scenario, mode, neighbours, reward, params, n_avs=n_avs, **fields
        )
        self.render_mode = render_mode
        self.possible_agents = [f"av_{i}" for i in range(self.config.n_avs)]
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self._obs_space = observation_space(self.config.obs_dim)
        self._act_space = action_space()
        self.core: EmergencyCore | None = None

    @functools.cache  # noqa: B019 -- one space object per agent, as PettingZoo asks
    def observation_space(self, agent: str):
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str):
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if self.core is None:
            self.core = EmergencyCore(self.config, num_envs=1, seed=seed)
            obs = self.core.observe()
        else:
            obs = self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        observations = {a: obs[0, i] for a, i in self._index.items()}
        infos = {a: {} for a in self.agents}
        return observations, infos

    def step(self, actions: dict[str, np.ndarray]):
        if self.core is None:
            raise ConfigError("call reset() before step()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ConfigError(f"actions for agents not in the episode: {sorted(unknown)}")
        missing = set(self.agents) - set(actions)
        if missing:
            raise ConfigError(f"no action for agents in the episode: {sorted(missing)}")
        batch = np.zeros((1, self.config.n_avs, 3))
        for agent, action in actions.items():
            batch[0, self._index[agent]] = checked_action(action, (3,))
        obs, reward, terminated, truncated, info = self.core.step(batch)
        live = self.agents
        observations = {a: obs[0, self._index[a]] for a in live}
        rewards = {a: float(reward[0, self._index[a]]) for a in live}
        terminations = {a: bool(terminated[0, self._index[a]]) for a in live}
        truncations = {a: bool(truncated[0, self._index[a]]) for a in live}
        infos = {a: scalar_info(info, 0, self._index[a]) for a in live}
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode != "rgb_array" or self.core is None:
            return None
        return render_frame(self.core.state, self.config.params)

    def close(self):
        pass


def parallel_env(
    scenario: str = "sudden-slowdown", n_avs: int = 2, mode: str = "cooperative", **fields: Any
) -> EmergencyParallelEnv:
    """``safeplan.parallel_env(scenario=..., n_avs=..., mode=..., **fields)``."""
    return EmergencyParallelEnv(scenario=scenario, n_avs=n_avs, mode=mode, **fields)
