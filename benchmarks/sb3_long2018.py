"""The outside reference for safeplan's PPO: the ``long2018-ppo`` baseline trained
for one seed by Stable-Baselines3's ``PPO`` itself, on the same stage envs, reward,
curriculum and finished-AV masking as :mod:`safeplan.agents.ppo`, which must equal
it per seed (``tests/agents/test_ppo_vs_sb3.py``; learning side by side in
``benchmarks/ppo_learning.py``). Not part of the package: safeplan trains with its
own seed-batched PPO and needs SB3 neither to train nor to act.

    from benchmarks.sb3_long2018 import train_sb3_long2018   # from the repository root
    state, records = train_sb3_long2018(env_config, seed=3, episodes=40)

SB3 pieces: :class:`AVVecEnv`, an SB3 ``VecEnv`` over one seed's
:class:`~safeplan.agents.ppo.StageEnv` (AV i of copy e is sub-env ``e A + i``; a
finished AV's sub-env reports ``done`` once, with ``terminal_observation`` and
``TimeLimit.truncated`` at the time limit, then reward 0 until its copy restarts);
:class:`LiveRolloutBuffer`, SB3's rollout buffer drawing minibatches from the live
entries only (the AV was in its episode when it acted); :class:`StopAfterEpisodes`,
the callback that ends a stage at its episode budget.
"""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from safeplan.agents.cpu import configure_cpu, flushed_denormals
from safeplan.agents.long2018 import (
    Long2018Config,
    Long2018State,
    Stage,
    actor_from_policy,
    check_run,
    global_random_state_kept,
    run_meta,
    stage_plan,
)
from safeplan.agents.ppo import ADAM_EPS, StageEnv
from safeplan.envs import EnvConfig
from safeplan.envs.long2018_reward import Long2018Reward

NO_STEP_LIMIT = 2**62  # PPO.learn needs a step budget; the episode callback stops it


class AVVecEnv(VecEnv):
    """One seed's stage env as an SB3 ``VecEnv``: E copies x A AVs, sub-env ``e A + i``;
    rewards are the Long-2018 reward; copy k is seeded ``env_seed_base + k``."""

    render_mode = None

    def __init__(self, env_config: EnvConfig, num_envs: int, env_seed_base: int,
                 reward: Long2018Reward, step_offset: int = 0):  # fmt: skip
        self.stage = StageEnv(env_config, num_envs, [env_seed_base], reward)
        self.step_offset = step_offset
        self._actions: np.ndarray | None = None
        env = self.stage.batched
        super().__init__(num_envs * env.n_avs, env.single_observation_space,
                         env.single_action_space)  # fmt: skip

    @property
    def records(self) -> list[dict]:
        return self.stage.records[0]

    @property
    def live(self) -> np.ndarray:
        return self.stage.live[0]

    @property
    def env_steps(self) -> int:
        return int(self.stage.env_steps[0])

    @property
    def env_seeds(self) -> list[int]:
        return self.stage.seed_env_seeds[0]

    def reset(self) -> np.ndarray:
        return self.stage.enter(0, self.step_offset)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(1, self.num_envs, 3)

    def step_wait(self):
        obs, reward, done, timed_out = (part[0] for part in self.stage.step(self._actions))
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for j in np.flatnonzero(done):
            infos[j]["terminal_observation"] = obs[j].copy()
            infos[j]["TimeLimit.truncated"] = bool(timed_out[j])
        return obs, reward, done, infos

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Env seeds are fixed at construction (``env_seed_base + k``); SB3's are ignored."""
        return [None] * self.num_envs

    def close(self) -> None:
        self.stage.batched.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


class LiveRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer that also stores, per entry, whether the AV was in its
    episode when it acted (read from ``live_env.live``), and yields minibatches of
    those entries only. The trainer sets ``live_env`` for each stage and ``rng`` (the
    minibatch shuffles, seeded from the run's seed) once."""

    live_env: AVVecEnv | None = None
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


class StopAfterEpisodes(BaseCallback):
    """Stops ``PPO.learn`` once the adapter has logged ``episodes`` copy episodes."""

    def __init__(self, adapter: AVVecEnv, episodes: int):
        super().__init__()
        self.adapter, self.episodes = adapter, episodes

    def _on_step(self) -> bool:
        return len(self.adapter.records) < self.episodes


def train_sb3_long2018(
    env_config: EnvConfig, seed: int, episodes: int,
    config: Long2018Config | None = None, envs_per_seed: int = 1,
) -> tuple[Long2018State, list[dict]]:  # fmt: skip
    """One seed, as :func:`safeplan.agents.ppo.train_long2018` trains each of its seeds:
    (state, one record per episode, stage 1's first)."""
    config = config or Long2018Config()
    seed, episodes, envs_per_seed = check_run(seed, episodes, envs_per_seed)
    configure_cpu()
    with global_random_state_kept():  # SB3 seeds Python's, NumPy's and torch's
        model, records, env_steps, stages_meta = None, [], 0, []
        for stage in stage_plan(env_config, config, episodes, seed):
            adapter = AVVecEnv(stage.env_config, envs_per_seed, stage.env_seed_base,
                               config.reward, env_steps)  # fmt: skip
            model = enter_stage(model, adapter, stage, config, seed)
            with flushed_denormals():
                model.learn(NO_STEP_LIMIT, callback=StopAfterEpisodes(adapter, stage.episodes),
                            reset_num_timesteps=not stages_meta)  # fmt: skip
            records += adapter.records[: stage.episodes]
            env_steps += adapter.env_steps
            stages_meta.append(stage_meta(stage, adapter, model))
        meta = run_meta(config, env_config, seed, envs_per_seed, stages_meta,
                        model.num_timesteps, model.n_steps)  # fmt: skip
        return state_of(model, meta), records


def enter_stage(model: PPO | None, adapter: AVVecEnv, stage: Stage, config: Long2018Config,
                seed: int) -> PPO:  # fmt: skip
    """A new PPO on the first stage; later stages keep weights and optimizer and
    change env (reset on the next learn) and learning rate."""
    if model is None:
        model = make_ppo(adapter, config, seed, stage.learning_rate)
        model.rollout_buffer.rng = np.random.default_rng(seed)
    else:
        model.set_env(adapter, force_reset=True)
        model.learning_rate = stage.learning_rate
        model.lr_schedule = constant_schedule(stage.learning_rate)
    model.rollout_buffer.live_env = adapter
    return model


def constant_schedule(value: float):
    """SB3's schedule protocol (progress remaining -> value), constant."""

    def schedule(_progress_remaining: float) -> float:
        return value

    return schedule


def make_ppo(adapter: AVVecEnv, config: Long2018Config, seed: int, learning_rate: float) -> PPO:
    n_steps = max(2, math.ceil(config.rollout_steps / adapter.num_envs))
    with warnings.catch_warnings():
        # SB3 warns when minibatches do not tile the rollout; ours draw from live entries
        warnings.filterwarnings("ignore", message=".*mini-batch size.*")
        model = PPO(
            "MlpPolicy", adapter, learning_rate=learning_rate, n_steps=n_steps,
            batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
            gae_lambda=config.gae_lambda, clip_range=config.clip_range,
            ent_coef=config.ent_coef, vf_coef=config.vf_coef,
            max_grad_norm=config.max_grad_norm, rollout_buffer_class=LiveRolloutBuffer,
            policy_kwargs={
                "net_arch": {"pi": list(config.hidden), "vf": list(config.hidden)},
                "activation_fn": nn.ReLU, "log_std_init": config.log_std_init,
                # SB3's Adam (eps 1e-5) as one fused kernel: on CPU torch otherwise
                # steps parameter by parameter, a third of PPO's update time here
                "optimizer_kwargs": {"eps": ADAM_EPS, "fused": True},
            },
            seed=seed, device="cpu", verbose=0,
        )  # fmt: skip
    model.set_logger(silent_logger())
    return model


def silent_logger() -> Logger:
    """A logger that writes nothing: without one, every ``learn`` makes an empty
    ``SB3-<date>`` folder in the system's temporary folder."""
    return Logger(folder=None, output_formats=[])


def stage_meta(stage: Stage, adapter: AVVecEnv, model: PPO) -> dict:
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


def state_of(model: PPO, meta: dict) -> Long2018State:
    policy = model.policy
    weights = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    actor = actor_from_policy(meta["obs_dim"], meta["config"]["hidden"], weights)
    return Long2018State(meta=meta, actor=actor.state_dict(), policy=weights,
                         optimizer=copy.deepcopy(policy.optimizer.state_dict()))  # fmt: skip
