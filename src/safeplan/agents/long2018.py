"""The ``long2018-ppo`` baseline: Long et al. 2018, "Towards optimally decentralized
multi-robot collision avoidance via deep reinforcement learning" (ICRA 2018,
arXiv:1709.10082), adapted to highway emergencies and built on Stable-Baselines3's PPO.

What is kept from Long et al.: ONE stochastic policy shared by every AV, each AV
acting on its own observation (decentralized execution), every AV's experience
pooled into one PPO update (centralized learning), a two-stage curriculum, and their
reward shape (progress to the goal, arrival bonus, collision penalty, penalty on large
steering).

Two trainers. :func:`train_long2018` trains one seed with SB3's ``PPO`` itself; the
run-folder writer (``safeplan train --algo long2018-ppo``, ``safeplan reproduce``)
trains several seeds at once with :mod:`safeplan.agents.long2018_seeds`, the same
algorithm per seed with the seeds' weights stacked, tested against this one.

Sub-envs. :class:`AVVecEnv` is an SB3 ``VecEnv`` over a
:class:`~safeplan.envs.BatchedEmergencyEnv` of E copies x A AVs: AV i of copy e is
sub-env ``e * A + i``, so the one policy sees every AV's own observation.

Finished AVs. The batched env keeps a copy running until all its AVs are done and
restarts it on the NEXT step, so an AV that crashed, left the road or arrived early
has no episode of its own until its copy restarts (its car is ignored or gone, its
actions are ignored). The adapter reports ``done`` on the step the AV finishes (with
``terminal_observation``, and ``TimeLimit.truncated`` at the time limit so PPO
bootstraps through time-outs but not through crashes), then keeps returning reward 0
and ``done`` False for that sub-env until the copy restarts. PPO cannot skip a sub-env
(its rollout buffer is a fixed (n_steps, n_envs) grid), so the transitions of those
"dead" steps are stored but flagged: :class:`LiveRolloutBuffer` records, per entry,
whether the AV was still in its episode when it acted (``AVVecEnv.live``: ``active``
before the step; the copy's autoreset step is never live) and draws PPO's minibatches
from the live entries only. Their advantages are unaffected by the dead ones: GAE
runs backwards and stops at the AV's ``done``, so no live entry looks past its own
episode's end. Chosen over dropping the AVs (the sub-env count is fixed) or resetting
them alone (the simulator restarts whole copies, and an AV's episode is tied to the
others'). Within a copy some AV is live on every step but the autoreset step, so any
rollout of n_steps >= 2 holds live entries. SB3's logged "explained variance" still
counts the dead entries (a log figure only).

Reward (per AV and step, for AVs in the episode at the start of the step; Long et
al. eq. 4-7 with the robot's goal replaced by the road's end, x = ``road.length_m``):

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
The env's own multi-objective reward is not used for learning; it is logged as
``return``.

Two stages (Long et al.'s multi-stage training): stage 1 trains on a simple scenario
with few vehicles (``stage1_scenario`` with ``stage1_n_cvs`` CVs, the same AV count
and mode; default
sudden-slowdown with 1 CV) for ``stage1_fraction`` of the episode budget; stage 2
goes on with the same weights and optimizer on the scenario asked for. Both count
towards ``episodes``. Long et al. lower the learning rate in stage 2 (5e-5 -> 2e-5);
stage 2 here uses ``learning_rate_stage2``.

Hyperparameters (:class:`Long2018Config`): gamma 0.99 and GAE lambda 0.95 are Long et
al.'s (Table I). Long et al. use PPO's adaptive-KL variant on large multi-robot
batches; SB3 implements the clipped objective, so its settings come from
Schulman et al. 2017 (clipped PPO, MuJoCo): 2048 transitions per update, minibatch
64, 10 epochs, Adam 3e-4, clip 0.2 (also SB3's defaults, as are value coefficient
0.5, gradient clip 0.5, no entropy bonus, log std 0). The stage-2 learning rate keeps
Long et al.'s ratio: 3e-4 x 2e-5 / 5e-5 = 1.2e-4. The MLP is Long et al.'s after
their laser encoder: 256 then 128 ReLU units, for the policy and (separately) the
value, with a state-independent log std.

Seeding: SB3 ``seed=`` (initial weights, action sampling; SB3 seeds Python's, NumPy's
and torch's global generators, whose states are restored when training ends, so the
caller's program finds them as it left them); the minibatch shuffles draw from a generator seeded
with the same seed; env copy k is seeded ``1000 * seed + k``
in stage 2 (the DDPG trainer's episodes) and ``1000 * seed + 500 + k`` in stage 1;
``configure_cpu()`` (one thread); PPO learns with denormals flushed to zero
(``cpu.flushed_denormals``). Same seed, same weights on CPU (tested).

Checkpoints hold tensors and JSON only (``format`` "safeplan-ppo", ``version`` 1),
read with ``torch.load(weights_only=True)``; :class:`Long2018Policy` acts with a plain
torch MLP rebuilt from them (the Gaussian mean, clipped to the action box), so SB3 is
needed to train, not to act, and SB3's ``PPO.load`` (which unpickles) is never used.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import itertools
import json
import math
import random
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from safeplan.agents.checkpoint import MAX_WIDTH, CheckpointError, save_tensors
from safeplan.agents.cpu import configure_cpu, flushed_denormals
from safeplan.agents.policy import Policy
from safeplan.agents.trainer import episode_record
from safeplan.envs import BatchedEmergencyEnv, EnvConfig
from safeplan.errors import ConfigError
from safeplan.seeds import ENV_SEED_STRIDE
from safeplan.sim import make_scenario
from safeplan.sim.params import check_range, whole
from safeplan.sim.step import ACTION_HIGH, ACTION_LOW

if TYPE_CHECKING:
    from stable_baselines3 import PPO

FORMAT = "safeplan-ppo"
VERSION = 1
POLICY_NAME = "long2018-ppo"
STAGE1_SEED_OFFSET = ENV_SEED_STRIDE // 2  # stage-1 copy k of seed s: 1000 s + 500 + k
MAX_ENVS_PER_SEED = STAGE1_SEED_OFFSET  # keeps the two stages' env seeds apart
NO_STEP_LIMIT = 2**62  # PPO.learn needs a step budget; the episode callback stops it


# -- configuration -------------------------------------------------------------------
CONFIG_RANGES = {  # allowed [low, high] of Long2018Config's plain number fields
    "gamma": (0.0, 1.0), "gae_lambda": (0.0, 1.0), "clip_range": (1e-3, 10.0),
    "ent_coef": (0.0, 10.0), "vf_coef": (0.0, 100.0), "max_grad_norm": (1e-3, 1e3),
    "log_std_init": (-10.0, 5.0), "stage1_fraction": (0.0, 0.95),
}  # fmt: skip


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


@dataclass(frozen=True)
class Long2018Config:
    """PPO hyperparameters, the two-stage schedule and the reward weights (sources in
    the module docstring)."""

    learning_rate_stage1: float = 3e-4  # Schulman et al. 2017 / SB3
    learning_rate_stage2: float = 1.2e-4  # x 2/5: Long et al.'s stage-2 reduction
    rollout_steps: int = 2048  # transitions per update, over all sub-envs (Schulman)
    batch_size: int = 64  # Schulman et al. 2017
    n_epochs: int = 10  # Schulman et al. 2017
    gamma: float = 0.99  # Long et al. Table I
    gae_lambda: float = 0.95  # Long et al. Table I
    clip_range: float = 0.2  # Schulman et al. 2017
    ent_coef: float = 0.0  # SB3 default; Long et al. have no entropy bonus
    vf_coef: float = 0.5  # SB3 default
    max_grad_norm: float = 0.5  # SB3 default
    log_std_init: float = 0.0  # SB3 default: std 1 on a box of width 1 or 2
    hidden: tuple[int, ...] = (256, 128)  # Long et al.'s layers after the laser encoder
    stage1_fraction: float = 0.3  # share of the episode budget in stage 1 (safeplan's)
    stage1_scenario: str = "sudden-slowdown"
    stage1_n_cvs: int = 1
    reward: Long2018Reward = field(default_factory=Long2018Reward)

    def __post_init__(self) -> None:
        for name in ("learning_rate_stage1", "learning_rate_stage2"):
            check_range("long2018", name, getattr(self, name), 1e-9, 1.0)
        self._check_whole("rollout_steps", 2, 10**7)
        self._check_whole("batch_size", 2, 10**6)  # advantage normalization needs 2
        self._check_whole("n_epochs", 1, 1000)
        for name, (low, high) in CONFIG_RANGES.items():
            check_range("long2018", name, getattr(self, name), low, high)
        self._check_hidden()
        self._check_whole("stage1_n_cvs", 1, 255)
        make_scenario(self.stage1_scenario, n_cvs=self.stage1_n_cvs)  # names a bad field
        if not isinstance(self.reward, Long2018Reward):
            raise ConfigError(f"long2018.reward: must be a Long2018Reward, got {self.reward!r}")

    def _check_whole(self, name: str, low: int, high: int) -> None:
        value = getattr(self, name)
        check_range("long2018", name, value, low, high)
        object.__setattr__(self, name, whole("long2018", name, value))

    def _check_hidden(self) -> None:
        hidden = self.hidden
        if isinstance(hidden, (int, str)) or not 1 <= len(hidden) <= 4:
            raise ConfigError(f"long2018.hidden: give 1 to 4 layer widths, got {hidden!r}")
        for width in hidden:
            check_range("long2018", "hidden", width, 1, 4096)
        object.__setattr__(self, "hidden", tuple(whole("long2018", "hidden", w) for w in hidden))

    @staticmethod
    def from_dict(data: dict[str, Any]) -> Long2018Config:
        """The inverse of ``dataclasses.asdict`` (JSON meta of a checkpoint)."""
        values = dict(data)
        values["hidden"] = tuple(values["hidden"])
        values["reward"] = Long2018Reward(**values["reward"])
        return Long2018Config(**values)


@dataclass(frozen=True)
class Stage:
    """One stage of the curriculum: its env, episode budget, learning rate and the
    first env seed of its copies."""

    number: int
    env_config: EnvConfig
    episodes: int
    learning_rate: float
    env_seed_base: int


def stage_plan(
    env_config: EnvConfig, config: Long2018Config, episodes: int, seed: int
) -> list[Stage]:
    """Stage 1 gets ``floor(stage1_fraction * episodes)`` episodes (at least 1 when the
    fraction is positive and the budget is >= 2), stage 2 the rest (at least 1)."""
    n1 = math.floor(config.stage1_fraction * episodes)
    if config.stage1_fraction > 0 and episodes >= 2:
        n1 = min(max(n1, 1), episodes - 1)
    stage1_env = EnvConfig.make(
        config.stage1_scenario, mode=env_config.mode, neighbours=env_config.neighbours,
        reward=env_config.reward, params=env_config.params, n_avs=env_config.n_avs,
        n_cvs=config.stage1_n_cvs,
    )  # fmt: skip
    base = ENV_SEED_STRIDE * seed
    stages = [
        Stage(1, stage1_env, n1, config.learning_rate_stage1, base + STAGE1_SEED_OFFSET),
        Stage(2, env_config, episodes - n1, config.learning_rate_stage2, base),
    ]
    return [s for s in stages if s.episodes > 0]


# -- the Long-2018 reward ------------------------------------------------------------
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


# -- SB3 adapter -----------------------------------------------------------------------
class _AVVecEnvLogic:
    """The body of :class:`AVVecEnv`, an SB3 ``VecEnv`` (composed on first use, so
    that importing this module, and acting, need no SB3): AV i of copy e of a
    ``BatchedEmergencyEnv`` is sub-env ``e*A + i``.

    Rewards are the Long-2018 reward; ``live`` (after each step) says which sub-envs
    acted inside their episode; finished copy episodes are appended to ``records``
    (``episode_record`` rows + ``long2018_return``), ``env_step`` counted from
    ``step_offset``. Env copy k is seeded ``env_seed_base + k`` at the first reset."""

    render_mode = None

    def __init__(
        self, env_config: EnvConfig, num_envs: int, env_seed_base: int,
        reward: Long2018Reward, step_offset: int = 0,
    ):  # fmt: skip
        self.batched = _batched_env(env_config, num_envs)
        self.n_copies, self.n_avs = num_envs, self.batched.n_avs
        self.env_seeds = [env_seed_base + k for k in range(num_envs)]
        self.reward_config = reward
        self.road_length_m = env_config.params.road.length_m
        self.step_offset, self.env_steps = step_offset, 0
        self.records: list[dict] = []
        self.live = np.zeros(num_envs * self.n_avs, dtype=bool)
        self._actions: np.ndarray | None = None
        shape = (num_envs, self.n_avs)
        self.episode_return, self.long_return = np.zeros(shape), np.zeros(shape)
        self.term_sums: dict[str, np.ndarray] = {}  # the env's reward terms, by name
        super().__init__(
            num_envs * self.n_avs,
            self.batched.single_observation_space,
            self.batched.single_action_space,
        )

    # -- VecEnv API ---------------------------------------------------------------
    def reset(self) -> np.ndarray:
        first = self.batched.core is None
        obs, _ = self.batched.reset(seed=self.env_seeds if first else None)
        self._clear_sums(np.ones(self.n_copies, dtype=bool))
        return self._flat(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.n_copies, self.n_avs, 3)

    def step_wait(self):
        core = self.batched.core
        av = core.av_slice
        was_active = core.active.copy()
        before = (core.state.x_m[:, av].copy(), core.last_action[..., 0].copy(),
                  core.state.crashed[:, av].copy())  # fmt: skip
        obs, reward, terminated, truncated, info = self.batched.step(self._actions)
        step = self._long_step(was_active, *before)
        long_reward = long2018_reward(step, self.reward_config, self.road_length_m)
        self._accumulate(reward, long_reward, info, was_active & ~info["autoreset"][:, None])
        self._record_finished(info)
        self.live = was_active.reshape(-1)
        self.env_steps += 1
        done = (terminated | truncated).reshape(-1)
        infos = self._infos(obs, done, (truncated & ~terminated).reshape(-1))
        return self._flat(obs), long_reward.reshape(-1).astype(np.float32), done, infos

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Env seeds are fixed at construction (``env_seed_base + k``); SB3's are ignored."""
        return [None] * self.num_envs

    def close(self) -> None:
        self.batched.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    # -- pieces -----------------------------------------------------------------------
    def _flat(self, array: np.ndarray) -> np.ndarray:
        return array.reshape(self.n_copies * self.n_avs, *array.shape[2:])

    def _long_step(self, was_active, x_before_m, steer_before, crashed_before) -> LongStep:
        """The step's outcome per AV, as the core classifies it (crash before off-road
        before arrival)."""
        core = self.batched.core
        state, av = core.state, core.av_slice
        crashed_now = state.crashed[:, av] & ~crashed_before & was_active
        off_road_now = state.off_road[:, av] & was_active & ~crashed_now
        arrived_now = state.arrived[:, av] & was_active & ~crashed_now & ~off_road_now
        return LongStep(
            dx_m=np.where(was_active, state.x_m[:, av] - x_before_m, 0.0),
            steer_change=np.where(was_active, core.last_action[..., 0] - steer_before, 0.0),
            crashed_now=crashed_now,
            off_road_now=off_road_now,
            arrived_now=arrived_now,
            active=was_active,
        )

    def _clear_sums(self, env_mask: np.ndarray) -> None:
        for total in (self.episode_return, self.long_return, *self.term_sums.values()):
            total[env_mask] = 0.0

    def _accumulate(self, reward, long_reward, info, stored) -> None:
        self.episode_return += reward * stored
        self.long_return += long_reward * stored
        for name, value in info["reward_terms"].items():
            self.term_sums.setdefault(name, np.zeros_like(self.episode_return))
            self.term_sums[name] += value * stored

    def _record_finished(self, info) -> None:
        done_env = self.batched.core.episode_over & ~info["autoreset"]
        step = self.step_offset + self.env_steps
        for e in np.flatnonzero(done_env):
            row = episode_record(e, self.episode_return, self.term_sums, info, step)
            row["long2018_return"] = float(self.long_return[e].sum())
            self.records.append(row)
        self._clear_sums(done_env)

    def _infos(self, obs, done, timed_out) -> list[dict]:
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        flat_obs = self._flat(obs)
        for j in np.flatnonzero(done):
            infos[j]["terminal_observation"] = flat_obs[j].copy()
            infos[j]["TimeLimit.truncated"] = bool(timed_out[j])
        return infos


def _batched_env(env_config: EnvConfig, num_envs: int) -> BatchedEmergencyEnv:
    return BatchedEmergencyEnv(
        num_envs=num_envs, scenario=env_config.scenario, mode=env_config.mode,
        neighbours=env_config.neighbours, reward=env_config.reward, params=env_config.params,
        **dict(env_config.fields),
    )  # fmt: skip


class _LiveRolloutBufferLogic:
    """The body of :class:`LiveRolloutBuffer`: SB3's rollout buffer that also stores,
    per entry, whether the AV was in its episode when it acted (read from
    ``live_env.live``), and yields minibatches of those entries only. The trainer
    sets ``live_env`` for each stage and ``rng`` (the minibatch shuffles, seeded from
    the run's seed) once."""

    live_env: _AVVecEnvLogic | None = None
    rng: np.random.Generator | None = None

    def reset(self) -> None:
        super().reset()
        self.live = np.zeros((self.buffer_size, self.n_envs), dtype=bool)

    def add(self, *args, **kwargs) -> None:
        self.live[self.pos] = self.live_env.live
        super().add(*args, **kwargs)

    def get(self, batch_size: int | None = None):
        assert self.full, "the rollout is not complete"
        live = self.live.swapaxes(0, 1).reshape(-1)  # the order of swap_and_flatten
        order = self.rng.permutation(self.buffer_size * self.n_envs)
        order = order[live[order]]
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        size = batch_size or len(order)
        for start in range(0, len(order), size):
            yield self._get_samples(order[start : start + size])


class _StopAfterEpisodesLogic:
    """(An SB3 ``BaseCallback``.) Stops ``PPO.learn`` once the adapter has logged
    ``episodes`` copy episodes."""

    def __init__(self, adapter: _AVVecEnvLogic, episodes: int):
        super().__init__()
        self.adapter, self.episodes = adapter, episodes

    def _on_step(self) -> bool:
        return len(self.adapter.records) < self.episodes


@functools.cache
def _sb3_classes() -> dict[str, type]:
    """The SB3-based classes, composed when training first needs them."""
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnv

    return {
        "AVVecEnv": type("AVVecEnv", (_AVVecEnvLogic, VecEnv), {"__module__": __name__}),
        "LiveRolloutBuffer": type(
            "LiveRolloutBuffer", (_LiveRolloutBufferLogic, RolloutBuffer), {"__module__": __name__}
        ),
        "StopAfterEpisodes": type(
            "StopAfterEpisodes", (_StopAfterEpisodesLogic, BaseCallback), {"__module__": __name__}
        ),
    }


def __getattr__(name: str):
    """``AVVecEnv`` and ``LiveRolloutBuffer`` are built (importing SB3) on first access."""
    if name in ("AVVecEnv", "LiveRolloutBuffer"):
        return _sb3_classes()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# -- training --------------------------------------------------------------------------
@dataclass
class Long2018State:
    """A trained policy: JSON-able ``meta``, the plain actor MLP's state dict, SB3's
    policy state dict (actor, critic, log std) and its optimizer's state."""

    meta: dict[str, Any]
    actor: dict[str, torch.Tensor]
    policy: dict[str, torch.Tensor]
    optimizer: dict[str, Any]


def train_long2018(
    env_config: EnvConfig,
    seed: int,
    episodes: int,
    config: Long2018Config | None = None,
    envs_per_seed: int = 1,
) -> tuple[Long2018State, list[dict]]:
    """Train one shared PPO policy for ``episodes`` copy episodes (stage 1 and stage 2
    together; each stage stops at its budget, dropping its unfinished rollout).
    Returns the state and one record per episode, stage 1's first: ``episode_record``'s
    keys (``return``: the env's own reward summed over AVs) + ``long2018_return``."""
    config = config or Long2018Config()
    seed, episodes, envs_per_seed = _check_run(seed, episodes, envs_per_seed)
    configure_cpu()
    with _global_random_state_kept():
        return _train(env_config, seed, episodes, config, envs_per_seed)


@contextlib.contextmanager
def _global_random_state_kept():
    """SB3 seeds and draws from Python's, NumPy's and torch's global generators; the
    caller's program finds them as it left them."""
    python_state, numpy_state = random.getstate(), np.random.get_state()  # noqa: NPY002
    torch_state = torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(python_state)
        np.random.set_state(numpy_state)  # noqa: NPY002
        torch.set_rng_state(torch_state)


def _train(env_config, seed, episodes, config, envs_per_seed):
    model = None
    records: list[dict] = []
    stages_meta: list[dict] = []
    env_steps = 0
    for stage in stage_plan(env_config, config, episodes, seed):
        adapter = _sb3_classes()["AVVecEnv"](
            stage.env_config, envs_per_seed, stage.env_seed_base, config.reward, env_steps
        )
        model = _enter_stage(model, adapter, stage, config, seed)
        with flushed_denormals():
            model.learn(
                NO_STEP_LIMIT,
                callback=_sb3_classes()["StopAfterEpisodes"](adapter, stage.episodes),
                reset_num_timesteps=not stages_meta,
            )
        records += adapter.records[: stage.episodes]
        env_steps += adapter.env_steps
        stages_meta.append(_stage_meta(stage, adapter, model))
    meta = _meta(config, env_config, seed, envs_per_seed, stages_meta, model)
    return _state_of(model, meta), records


def _check_run(seed: int, episodes: int, envs_per_seed: int) -> tuple[int, int, int]:
    for name, value, high in (("seed", seed, 2**31 // ENV_SEED_STRIDE - 1),
                              ("episodes", episodes, 10**9),
                              ("envs_per_seed", envs_per_seed, MAX_ENVS_PER_SEED)):  # fmt: skip
        check_range("long2018", name, value, 0 if name == "seed" else 1, high)
    return (whole("long2018", "seed", seed), whole("long2018", "episodes", episodes),
            whole("long2018", "envs_per_seed", envs_per_seed))  # fmt: skip


def _enter_stage(model, adapter: _AVVecEnvLogic, stage: Stage, config: Long2018Config, seed: int):
    """A new PPO on the first stage; later stages keep weights and optimizer and
    change env (reset on the next learn) and learning rate."""
    if model is None:
        model = _make_ppo(adapter, config, seed, stage.learning_rate)
        model.rollout_buffer.rng = np.random.default_rng(seed)
    else:
        model.set_env(adapter, force_reset=True)
        model.learning_rate = stage.learning_rate
        model.lr_schedule = _constant_schedule(stage.learning_rate)
    model.rollout_buffer.live_env = adapter
    return model


def _constant_schedule(value: float):
    """SB3's schedule protocol (progress remaining -> value), constant."""

    def schedule(_progress_remaining: float) -> float:
        return value

    return schedule


def _make_ppo(
    adapter: _AVVecEnvLogic, config: Long2018Config, seed: int, learning_rate: float
) -> PPO:
    from stable_baselines3 import PPO

    n_steps = max(2, math.ceil(config.rollout_steps / adapter.num_envs))
    with warnings.catch_warnings():
        # SB3 warns when minibatches do not tile the rollout; ours draw from live entries
        warnings.filterwarnings("ignore", message=".*mini-batch size.*")
        return PPO(
            "MlpPolicy", adapter, learning_rate=learning_rate, n_steps=n_steps,
            batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
            gae_lambda=config.gae_lambda, clip_range=config.clip_range,
            ent_coef=config.ent_coef, vf_coef=config.vf_coef,
            max_grad_norm=config.max_grad_norm,
            rollout_buffer_class=_sb3_classes()["LiveRolloutBuffer"],
            policy_kwargs={
                "net_arch": {"pi": list(config.hidden), "vf": list(config.hidden)},
                "activation_fn": nn.ReLU, "log_std_init": config.log_std_init,
                # SB3's Adam (eps 1e-5) as one fused kernel: on CPU torch otherwise
                # steps parameter by parameter, a third of PPO's update time here
                "optimizer_kwargs": {"eps": 1e-5, "fused": True},
            },
            seed=seed, device="cpu", verbose=0,
        )  # fmt: skip


def _stage_meta(stage: Stage, adapter: _AVVecEnvLogic, model: PPO) -> dict:
    return {
        "stage": stage.number,
        "scenario": stage.env_config.scenario,
        "scenario_fields": stage.env_config.built_scenario.fields_dict(),
        "episodes": stage.episodes,
        "env_steps": adapter.env_steps,
        "learning_rate": stage.learning_rate,
        "env_seeds": adapter.env_seeds,
        "ppo_epochs_so_far": int(model._n_updates),  # SB3 counts epochs over rollouts
    }


def _meta(config, env_config: EnvConfig, seed, envs_per_seed, stages, model: PPO) -> dict:
    return {
        "algo": POLICY_NAME,
        "config": dataclasses.asdict(config),
        "obs_dim": env_config.obs_dim,
        "seed": seed,
        "envs_per_seed": envs_per_seed,
        "scenario": env_config.scenario,
        "mode": env_config.mode,
        "n_avs": env_config.n_avs,
        "stages": stages,
        "num_timesteps": int(model.num_timesteps),
        "n_steps": int(model.n_steps),
    }


def _state_of(model: PPO, meta: dict) -> Long2018State:
    policy = model.policy
    weights = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    actor = actor_from_sb3(meta["obs_dim"], meta["config"]["hidden"], weights)
    return Long2018State(
        meta=meta,
        actor=actor.state_dict(),
        policy=weights,
        optimizer=copy.deepcopy(policy.optimizer.state_dict()),
    )


def actor_from_sb3(obs_dim: int, hidden, policy: dict[str, torch.Tensor]) -> nn.Sequential:
    """The plain actor (:func:`actor_mlp`) holding the policy MLP and action head of an
    SB3 ``ActorCriticPolicy`` state dict."""
    actor = actor_mlp(obs_dim, hidden)
    sources = [f"mlp_extractor.policy_net.{2 * k}" for k in range(len(hidden))] + ["action_net"]
    targets = [m for m in actor if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for name, layer in zip(sources, targets, strict=True):
            layer.weight.copy_(policy[f"{name}.weight"])
            layer.bias.copy_(policy[f"{name}.bias"])
    return actor


def actor_mlp(obs_dim: int, hidden) -> nn.Sequential:
    """The deterministic actor: SB3's policy MLP (ReLU) and action head, as one
    ``nn.Sequential`` (Linear layers at even indices)."""
    layers: list[nn.Module] = []
    width = int(obs_dim)
    for out in hidden:
        layers += [nn.Linear(width, int(out)), nn.ReLU()]
        width = int(out)
    layers.append(nn.Linear(width, 3))
    return nn.Sequential(*layers)


# -- checkpoints -------------------------------------------------------------------------
def save_long2018(path: str | Path, state: Long2018State) -> Path:
    """``torch.save`` of state dicts and a JSON meta string (tensors-only)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "meta": json.dumps(state.meta),
        "actor": state.actor,
        "policy": state.policy,
        "optimizer": state.optimizer,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_tensors(payload, tmp)
    tmp.replace(path)  # a crash mid-write never leaves a half checkpoint under the name
    return path


def checkpoint_format(path: str | Path) -> str:
    """The ``format`` tag of a tensors-only safeplan checkpoint (e.g. to dispatch
    between "safeplan-ddpg" and "safeplan-ppo"); CheckpointError for anything else."""
    payload = _read_payload(Path(path))
    tag = payload.get("format") if isinstance(payload, dict) else None
    if not isinstance(tag, str):
        raise CheckpointError(f"checkpoint {path}: not a safeplan checkpoint")
    return tag


def load_long2018(path: str | Path) -> Long2018State:
    """Read and check a ``save_long2018`` file; CheckpointError (one line naming the
    file and the problem) for anything that is not one."""
    path = Path(path)
    payload = _read_payload(path)
    tag = payload.get("format") if isinstance(payload, dict) else None
    if tag != FORMAT:
        what = f"a {tag} checkpoint" if tag == "safeplan-ddpg" else "not a safeplan checkpoint"
        raise CheckpointError(f"checkpoint {path}: {what}, not a {POLICY_NAME} ({FORMAT}) one")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path}: format version {payload.get('version')!r}, this safeplan reads {VERSION}"
        )
    try:
        state = _state_from_payload(payload)
    except CheckpointError as err:
        raise CheckpointError(f"checkpoint {path}: {err}") from None
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as err:
        raise CheckpointError(
            f"checkpoint {path}: damaged contents ({type(err).__name__})"
        ) from None
    return state


def _read_payload(path: Path):
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for bad files; none may escape
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path}: not a readable tensors-only file ({reason[:120]})"
        ) from None


def _state_from_payload(payload: dict) -> Long2018State:
    meta = json.loads(payload["meta"])
    config = Long2018Config.from_dict(meta["config"])  # ConfigError is a ValueError
    widths = [int(meta["obs_dim"]), *(int(h) for h in config.hidden), 3]
    carried = sum(t.numel() for t in payload["actor"].values() if isinstance(t, torch.Tensor))
    declared = sum(a * b + b for a, b in itertools.pairwise(widths))
    if not all(1 <= w <= MAX_WIDTH for w in widths) or declared > carried:
        # refused before anything is built: a hostile file costs no more than its size
        raise CheckpointError(
            f"declares an actor of widths {widths} ({declared} weights) but holds {carried}"
        )
    actor = actor_mlp(int(meta["obs_dim"]), config.hidden)
    actor.load_state_dict(payload["actor"])  # strict: names and shapes must match
    for name in ("policy", "optimizer"):
        if not isinstance(payload[name], dict):
            raise TypeError(name)
    if not all(isinstance(v, torch.Tensor) for v in payload["policy"].values()):
        raise TypeError("policy")
    return Long2018State(meta, actor.state_dict(), payload["policy"], payload["optimizer"])


# -- acting ---------------------------------------------------------------------------
class Long2018Policy(Policy):
    """The trained shared policy, acting deterministically: the Gaussian mean of every
    AV's own observation, clipped to the action box. Plain torch, no SB3."""

    name = POLICY_NAME

    def __init__(self, state: Long2018State):
        self.meta = state.meta
        self.obs_dim = int(state.meta["obs_dim"])
        self.net = actor_mlp(self.obs_dim, state.meta["config"]["hidden"])
        self.net.load_state_dict(state.actor)
        self.net.eval()

    @classmethod
    def from_file(cls, path: str | Path) -> Long2018Policy:
        return cls(load_long2018(path))

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        """obs (E, A, obs_dim) -> actions (E, A, 3)."""
        obs = np.asarray(obs)
        if obs.shape[-1] != self.obs_dim:
            raise ConfigError(
                f"{self.name}: observations have {obs.shape[-1]} floats, the policy was "
                f"trained on {self.obs_dim}"
            )
        flat = torch.as_tensor(obs.reshape(-1, self.obs_dim), dtype=torch.float32)
        with torch.no_grad():
            mean = self.net(flat).numpy().astype(np.float64)
        return np.clip(mean, ACTION_LOW, ACTION_HIGH).reshape(*obs.shape[:-1], 3)
