"""Batched views: ``BatchedEmergencyEnv`` for any number of AVs ((E, A, ...) arrays),
and ``EmergencyVectorEnv``, a ``gymnasium.vector.VectorEnv`` for one AV.

Autoreset follows Gymnasium's ``NEXT_STEP`` mode: the step after a copy's episode
ended returns that copy's first observation of a new episode, with reward 0 and
both flags False, and ignores its action.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safeplan.envs.core import EmergencyCore, EnvConfig
from safeplan.envs.render import render_frame
from safeplan.envs.reward import RewardConfig
from safeplan.envs.sensors import SensorView, sense
from safeplan.envs.spaces import action_space, checked_action, observation_space
from safeplan.errors import ConfigError
from safeplan.sim import SimParams
from safeplan.sim.params import check_range

MAX_ENV_COPIES = 100_000  # env copies one batch holds at once

VECTOR_METADATA = {
    "autoreset_mode": AutoresetMode.NEXT_STEP,
    "render_modes": ["rgb_array"],
    "render_fps": 10,  # = 1 / dt
}


class BatchedEmergencyEnv:
    """``num_envs`` copies x ``n_avs`` agents; observations (E, A, obs_dim)."""

    metadata = VECTOR_METADATA

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "sudden-slowdown",
        mode: str = "cooperative",
        neighbours: int = 8,
        reward: RewardConfig | None = None,
        params: SimParams | None = None,
        **fields: Any,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ConfigError(f"num_envs: must be a whole number, got {num_envs!r}")
        check_range("env", "num_envs", num_envs, 1, MAX_ENV_COPIES)
        self.config = EnvConfig.make(scenario, mode, neighbours, reward, params, **fields)
        self.num_envs = int(num_envs)
        self.n_avs = self.config.n_avs
        self.single_observation_space = observation_space(self.config.obs_dim)
        self.single_action_space = action_space()
        self.core: EmergencyCore | None = None
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    @classmethod
    def of(cls, env_config: EnvConfig, num_envs: int) -> BatchedEmergencyEnv:
        """``num_envs`` copies of the env ``env_config`` describes."""
        return cls(
            num_envs=num_envs, scenario=env_config.scenario, mode=env_config.mode,
            neighbours=env_config.neighbours, reward=env_config.reward, params=env_config.params,
            **dict(env_config.fields),
        )  # fmt: skip

    def reset(self, seed: int | None = None, options: dict | None = None):
        if self.core is None:
            self.core = EmergencyCore(self.config, num_envs=self.num_envs, seed=seed)
            obs = self.core.observe()
        else:
            obs = self.core.reset(seed=seed)
        self._needs_reset[:] = False
        return obs, {}

    def reset_copies(self, env_mask: np.ndarray, seed: list[int]) -> np.ndarray:
        """New episodes for the copies in ``env_mask`` only, each with a fresh generator
        seeded ``seed[e]`` (one seed per copy, as ``reset`` takes them; the others are
        not read): such a copy then runs as copy e of a fresh env reset with those
        seeds would. The other copies go on as they were. Returns every copy's
        observations."""
        if self.core is None:
            raise ConfigError("call reset() before reset_copies()")
        mask = np.asarray(env_mask, dtype=bool)
        self.core.reset(seed=seed, env_mask=mask, observe=False)
        self._needs_reset[mask] = False
        return self.core.observe()

    def step(self, actions: np.ndarray):
        """(E, A, 3) actions -> obs (E, A, D), reward, terminated, truncated (E, A), info."""
        if self.core is None:
            raise ConfigError("call reset() before step()")
        actions = checked_action(actions, (self.num_envs, self.n_avs, 3))
        _, reward, terminated, truncated, info = self.core.step(actions, observe=False)
        restart = self._needs_reset
        if restart.any():
            self.core.reset(env_mask=restart, observe=False)
            reward[restart] = 0.0
            terminated[restart] = False
            truncated[restart] = False
            # the restarted copies report their new episode, with no reward terms yet
            terms = {
                name: np.where(restart[:, None], 0.0, value)
                for name, value in info["reward_terms"].items()
            }
            info = self.core.info(terms)
        info["autoreset"] = restart.copy()
        self._needs_reset = self.core.episode_over.copy()
        return self.core.observe(), reward, terminated, truncated, info

    def snapshot(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The env's whole evolving state (arrays, JSON) after ``reset``; see ``restore``."""
        if self.core is None:
            raise ConfigError("call reset() before snapshot()")
        arrays, meta = self.core.snapshot()
        return {**arrays, "needs_reset": self._needs_reset}, meta

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> np.ndarray:
        """Continue from a ``snapshot`` of an env made with the same arguments (after
        ``reset``); returns the current observations."""
        if self.core is None:
            raise ConfigError("call reset() before restore()")
        self.core.restore(arrays, meta)
        self._needs_reset = np.asarray(arrays["needs_reset"], dtype=bool).copy()
        return self.core.observe()

    def render(self, env: int = 0) -> np.ndarray:
        return render_frame(self.core.state, self.config.params, env)

    # -- what a trainer reads besides observations (documented accessors) ---------
    @property
    def active(self) -> np.ndarray:
        """(E, A) bool: AVs still driving in their episode (not ended by a crash,
        leaving the road or arriving), a copy."""
        return self._started().active.copy()

    @property
    def episode_over(self) -> np.ndarray:
        """(E,) bool: copies with no AV still driving (they restart on the next step)."""
        return self._started().episode_over

    def av_positions_m(self) -> np.ndarray:
        """(E, A) x of each AV along the road [m] (who leads, for leader-follower)."""
        core = self._started()
        return core.state.x_m[:, core.av_slice].copy()

    def sensor_view(self) -> SensorView:
        """What each AV's sensors tell a planner or a safety layer, (E, A) arrays."""
        return sense(self._started().state, self.config.params)

    def avs_in_range(self) -> np.ndarray:
        """(E, A, A) bool: distinct AV pairs within V2V range of each other."""
        return self._started().avs_in_range()

    def _started(self) -> EmergencyCore:
        if self.core is None:
            raise ConfigError("call reset() before reading the env's state")
        return self.core

    def close(self) -> None:
        pass


class EmergencyVectorEnv(VectorEnv):
    """Gymnasium vector env of ``num_envs`` one-AV copies (the ids' vector entry point).
    Keyword arguments besides the named ones are scenario fields."""

    metadata = VECTOR_METADATA

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "sudden-slowdown",
        render_mode: str | None = None,
        mode: str = "cooperative",
        neighbours: int = 8,
        reward: RewardConfig | None = None,
        params: SimParams | None = None,
        **fields: Any,
    ):
        self.batched = BatchedEmergencyEnv(
            num_envs, scenario, mode, neighbours, reward, params, **fields
        )
        if self.batched.n_avs != 1:
            raise ConfigError(
                f"{scenario}.n_avs: EmergencyVectorEnv is for one AV; use BatchedEmergencyEnv"
            )
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode: must be rgb_array or None, got {render_mode!r}")
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.single_observation_space = self.batched.single_observation_space
        self.single_action_space = self.batched.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _ = self.batched.reset(seed=seed, options=options)
        return obs[:, 0], {}

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.batched.step(actions)  # checks them
        return obs[:, 0], reward[:, 0], terminated[:, 0], truncated[:, 0], _per_env_info(info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return tuple(self.batched.render(e) for e in range(self.num_envs))

    def close_extras(self, **kwargs) -> None:
        self.batched.close()


def _per_env_info(info: dict[str, Any]) -> dict[str, Any]:
    """(E, 1) info arrays -> (E,) arrays with Gymnasium's ``_key`` presence masks."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _per_env_info(value)
            out[f"_{key}"] = np.ones(len(next(iter(value.values()))), dtype=bool)
            continue
        array = np.asarray(value)
        out[key] = array[:, 0] if array.ndim == 2 else array
        out[f"_{key}"] = np.ones(array.shape[0], dtype=bool)
    return out
