"""The batched multi-agent core under every view: ``num_envs`` copies x ``n_avs``
agents, arrays in and out. The Gymnasium, vector and PettingZoo envs are thin
wrappers over it.

Episode rules (per AV): it terminates when it crashes (takes part in an impact), leaves
the road, or reaches the road's end; every AV still driving is truncated at the
scenario's duration. A terminated AV's car stays: a crashed car is a wreck on the
road, an off-road car brakes to a stop (its actions are ignored), an arrived car leaves.
An env copy's episode ends when none of its AVs is still driving.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from safeplan.envs import kernels
from safeplan.envs.observation import obs_dim, observe
from safeplan.envs.reward import MODES, REWARD_TERMS, RewardConfig, combine, config_array
from safeplan.errors import ConfigError
from safeplan.sim import SimParams, Simulator, make_scenario
from safeplan.sim.params import check_choice
from safeplan.sim.state import SimState
from safeplan.sim.step import ACTION_HIGH, ACTION_LOW, checked_av_action

STOPPED_ACTION = np.array([0.0, 0.0, 1.0])  # what a terminated AV's car does: brake straight
INFO_KEYS = (
    "collision", "collisions", "chain_collisions", "delta_v", "injury_risk", "min_ttc",
    "rss_violation_s", "off_road", "arrived", "time_of_arrival", "jerk",
)  # fmt: skip


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an environment besides the number of copies."""

    scenario: str = "sudden-slowdown"
    fields: tuple[tuple[str, Any], ...] = ()  # scenario field overrides
    mode: str = "cooperative"
    neighbours: int = 8  # K nearest vehicles in the observation
    reward: RewardConfig = field(default_factory=RewardConfig)
    params: SimParams = field(default_factory=SimParams)

    def __post_init__(self) -> None:
        check_choice("env", "mode", self.mode, MODES)
        if (
            isinstance(self.neighbours, bool)
            or not isinstance(self.neighbours, int)
            or not 0 <= self.neighbours <= 64
        ):
            raise ConfigError(
                f"env.neighbours: must be a whole number in [0, 64], got {self.neighbours!r}"
            )
        scenario = make_scenario(self.scenario, **dict(self.fields))  # validates the fields
        if int(scenario.n_avs) < 1:
            raise ConfigError(
                f"{self.scenario}.n_avs: an environment needs at least 1 AV, got {scenario.n_avs}"
            )
        object.__setattr__(self, "_scenario", scenario)

    @staticmethod
    def make(scenario: str = "sudden-slowdown", mode: str = "cooperative", neighbours: int = 8,
             reward: RewardConfig | None = None, params: SimParams | None = None, **fields: Any) -> EnvConfig:  # fmt: skip
        return EnvConfig(
            scenario=scenario, fields=tuple(sorted(fields.items())), mode=mode,
            neighbours=neighbours, reward=reward or RewardConfig(), params=params or SimParams(),
        )  # fmt: skip

    @property
    def built_scenario(self):
        return self._scenario  # type: ignore[attr-defined]

    @property
    def n_avs(self) -> int:
        return int(self.built_scenario.n_avs)

    @property
    def obs_dim(self) -> int:
        return obs_dim(self.neighbours)


class EmergencyCore:
    """Batched episodes: ``reset`` and ``step`` over (num_envs, n_avs) arrays."""

    def __init__(self, config: EnvConfig, num_envs: int = 1, seed: int | None = None):
        self.config = config
        self.sim = Simulator(
            config.built_scenario, num_envs=num_envs, params=config.params, seed=seed
        )
        self.num_envs = num_envs
        self.n_avs = config.n_avs
        shape = (num_envs, self.n_avs)
        self.active = np.ones(shape, dtype=bool)
        self.last_action = np.zeros((*shape, 3))
        self.min_ttc_s = np.zeros(shape)
        self.rss_violation_s = np.zeros(shape)
        self._reward_cfg = config_array(config.reward)
        self._start_episode(np.ones(num_envs, dtype=bool))

    @property
    def state(self):
        return self.sim.state

    @property
    def av_slice(self) -> slice:
        v = self.state.num_vehicles
        return slice(v - self.n_avs, v)

    # -- episodes -----------------------------------------------------------
    def reset(
        self, seed: int | None = None, env_mask: np.ndarray | None = None, observe: bool = True
    ) -> np.ndarray | None:
        """New episodes for all copies (or those in ``env_mask``); returns observations
        (of every copy) unless ``observe`` is False."""
        self.sim.reset(seed=seed, env_mask=env_mask)
        everyone = np.ones(self.num_envs, dtype=bool)
        self._start_episode(everyone if env_mask is None else np.asarray(env_mask, dtype=bool))
        return self.observe() if observe else None

    def _start_episode(self, mask: np.ndarray) -> None:
        self.active[mask] = True
        self.last_action[mask] = 0.0
        self.min_ttc_s[mask] = self.state.ttc_s[mask][:, self.av_slice]
        self.rss_violation_s[mask] = 0.0

    def observe(self) -> np.ndarray:
        return observe(self.state, self.config.params, self.last_action, self.config.neighbours)

    def step(self, actions: np.ndarray, observe: bool = True):
        """Advance every copy; ``actions`` (E, A, 3). Returns obs (E, A, D) (None unless
        ``observe``), reward, terminated, truncated (E, A) and info (dict of (E, A)
        arrays). AVs no longer in the episode get reward 0 and False flags."""
        state, params = self.state, self.config.params
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (*self.active.shape, 3):
            checked_av_action(actions, state)  # raises, naming the shape
        was_active = self.active.copy()
        applied, crashed_before, bad = kernels.start_step(
            actions, was_active, state.crashed, ACTION_LOW, ACTION_HIGH, STOPPED_ACTION
        )
        if bad != kernels.NONE:
            checked_av_action(actions, state)  # raises, naming the value
        self.sim.advance(applied)
        road = params.road
        terms, own, _, _, arrived_now, terminated, truncated = kernels.settle_step(
            state.arrays, was_active, crashed_before, applied, self.sim.done,
            road.lane_width_m, road.n_lanes, params.dt_s, self._reward_cfg, self.active,
            self.last_action, self.min_ttc_s, self.rss_violation_s,
        )  # fmt: skip
        named_terms = dict(zip(REWARD_TERMS, terms, strict=True))
        if self.n_avs == 1:  # the modes coincide: nothing shared
            reward, shared = own, np.zeros_like(own)
        else:
            reward, shared = combine(
                self.config.mode, own, self.avs_in_range(), arrived_now,
                was_active & ~arrived_now, self.config.reward,
            )  # fmt: skip
            shared = shared * was_active
            reward = reward * was_active
        named_terms["shared"] = shared
        info = self.info(named_terms)
        return (self.observe() if observe else None), reward, terminated, truncated, info

    # -- pieces -------------------------------------------------------------
    def avs_in_range(self) -> np.ndarray:
        """(E, A, A) bool: distinct AV pairs within V2V range of each other."""
        if self.n_avs == 1:
            return np.zeros((self.num_envs, 1, 1), dtype=bool)
        state, av = self.state, self.av_slice
        x, y = state.x_m[:, av], state.y_m[:, av]
        dist2 = (x[:, :, None] - x[:, None, :]) ** 2 + (y[:, :, None] - y[:, None, :]) ** 2
        within = dist2 <= self.config.params.v2v.comm_range_m**2
        within &= ~np.eye(self.n_avs, dtype=bool)
        return within

    def info(self, terms: dict[str, np.ndarray]) -> dict[str, Any]:
        """The info dict of the current state, with these reward terms."""
        state = self.state
        flags, counts, values = kernels.av_info(state.arrays, self.min_ttc_s, self.rss_violation_s)
        return {
            "collision": flags[0],
            "collisions": counts[0],
            "chain_collisions": counts[1],
            "delta_v": values[0],
            "injury_risk": values[1],
            "min_ttc": values[2],
            "rss_violation_s": values[3],
            "off_road": flags[1],
            "arrived": flags[2],
            "time_of_arrival": values[4],  # inf: not arrived
            "jerk": values[5],
            "reward_terms": terms,
        }

    # -- snapshots (resuming training) ---------------------------------------
    _CORE_ARRAYS = ("active", "last_action", "min_ttc_s", "rss_violation_s")

    def snapshot(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Everything that evolves, as arrays plus JSON (the env copies' random streams),
        so that ``restore`` continues exactly where this left off."""
        arrays = {f"state.{f.name}": getattr(self.state, f.name) for f in fields(SimState)}
        arrays.update({name: getattr(self, name) for name in self._CORE_ARRAYS})
        return arrays, {"rngs": self.sim.rng_states()}

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Load a ``snapshot`` of a core with the same config and number of copies;
        a mismatch raises ``ValueError`` naming the array."""
        for name in self._CORE_ARRAYS:
            setattr(self, name, matching_copy(arrays, name, getattr(self, name)))
        for f in fields(SimState):
            key = f"state.{f.name}"
            setattr(self.state, f.name, matching_copy(arrays, key, getattr(self.state, f.name)))
        if len(meta["rngs"]) != self.num_envs:
            raise ValueError(
                f"snapshot has {len(meta['rngs'])} env generators, need {self.num_envs}"
            )
        self.sim.set_rng_states(meta["rngs"])

    @property
    def episode_over(self) -> np.ndarray:
        """(E,) copies with no AV still driving."""
        return ~self.active.any(axis=1)


def matching_copy(arrays: dict[str, np.ndarray], name: str, like: np.ndarray) -> np.ndarray:
    """``arrays[name]`` if it has the shape and dtype of ``like`` (a copy)."""
    if name not in arrays:
        raise ValueError(f"snapshot lacks {name!r}")
    value = np.asarray(arrays[name])
    if value.shape != like.shape or value.dtype != like.dtype:
        raise ValueError(
            f"snapshot {name!r} is {value.dtype}{list(value.shape)}, need {like.dtype}{list(like.shape)}"
        )
    return value.copy()
