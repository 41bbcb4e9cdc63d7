"""safeplan's seed-batched DDPG / TD3 on any Gymnasium env with a Box action space
(e.g. ``Pendulum-v1``): the outside check that the learner is a correct DDPG, and a
way to use it beyond safeplan's own envs.

One env per seed, seeded with the seed (episode k continues the env's stream); the
actor's tanh outputs in [-1, 1] are scaled to the env's box. As SB3: before
``warmup_steps`` actions are uniform in the box (with ``warmup_actions="uniform"``),
then actor + noise; one update every ``1 / gradient_steps_per_env_step`` env steps;
bootstrapping through truncation, not termination.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from safeplan.agents.cpu import configure_cpu
from safeplan.agents.ddpg import DDPGConfig, SeedBatchedDDPG
from safeplan.agents.noise import GaussianNoise, OUNoise
from safeplan.agents.replay import SeedReplay
from safeplan.errors import ConfigError


class GymTrainer:
    """S independent runs of one Gymnasium env id, trained in one process."""

    def __init__(self, env_id: str, seeds: list[int], config: DDPGConfig, **env_kwargs):
        configure_cpu()
        self.envs = [gym.make(env_id, **env_kwargs) for _ in seeds]
        space = self.envs[0].action_space
        if not isinstance(space, gym.spaces.Box):
            raise ConfigError(f"{env_id}: needs a Box action space, has {space}")
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        obs_dim = int(np.prod(self.envs[0].observation_space.shape))
        act_dim = int(np.prod(space.shape))
        self.config, self.seeds = config, list(seeds)
        self.learner = SeedBatchedDDPG(config, obs_dim, self.seeds, act_dim, squash="symmetric")
        self.replay = SeedReplay(len(seeds), config.buffer_size, obs_dim, act_dim)
        shape = (len(seeds), 1, act_dim)
        noise_cls = OUNoise if config.noise == "ou" else GaussianNoise
        self.noise = noise_cls(shape, self.learner.noise_rngs, sigma=config.noise_sigma)
        self.obs = np.stack([env.reset(seed=s)[0] for env, s in zip(self.envs, seeds, strict=True)])
        self.episode_return = np.zeros(len(seeds))
        self.returns: list[list[float]] = [[] for _ in seeds]
        self.step_count, self.grad_credit = 0, 0.0

    def to_env(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> the env's box."""
        return self.low + 0.5 * (action + 1.0) * (self.high - self.low)

    def run(self, env_steps: int) -> None:
        cfg, n = self.config, len(self.seeds)
        for _ in range(env_steps):
            if self.step_count < cfg.warmup_steps and cfg.warmup_actions == "uniform":
                action = np.stack([rng.uniform(-1.0, 1.0, self.noise.shape[2:])
                                   for rng in self.learner.noise_rngs])  # fmt: skip
            else:
                action = self.learner.act(self.obs[:, None].astype(np.float32))[:, 0]
                action = np.clip(action + self.noise.sample()[:, 0], -1.0, 1.0)
            next_obs = np.empty_like(self.obs)
            for s, env in enumerate(self.envs):
                obs2, reward, terminated, truncated, _ = env.step(self.to_env(action[s]))
                self.replay.add(s, self.obs[s][None], action[s][None], np.array([reward]),
                                obs2[None], np.array([float(terminated)]), np.zeros(1, np.int64))  # fmt: skip
                self.episode_return[s] += reward
                if terminated or truncated:
                    self.returns[s].append(float(self.episode_return[s]))
                    self.episode_return[s] = 0.0
                    self.noise.reset(np.arange(n) == s)
                    obs2, _ = env.reset()
                next_obs[s] = obs2
            self.obs = next_obs
            self.step_count += 1
            if self.step_count >= max(cfg.warmup_steps, 1):
                self.grad_credit += cfg.gradient_steps_per_env_step
                while self.grad_credit >= 1.0:
                    self.learner.update(
                        self.replay.sample(cfg.batch_size, self.learner.sample_rngs)
                    )
                    self.grad_credit -= 1.0

    def evaluate(self, episodes: int, seed: int = 10_000) -> np.ndarray:
        """(S, episodes) returns of the deterministic actors on fresh envs seeded
        ``seed + k`` (the same episodes for every seed). Resets the envs: call it last."""
        out = np.zeros((len(self.seeds), episodes))
        for k in range(episodes):
            obs = np.stack([env.reset(seed=seed + k)[0] for env in self.envs])
            done = np.zeros(len(self.seeds), dtype=bool)
            while not done.all():
                action = self.learner.act(obs[:, None].astype(np.float32))[:, 0]
                for s, env in enumerate(self.envs):
                    if done[s]:
                        continue
                    obs[s], reward, terminated, truncated, _ = env.step(self.to_env(action[s]))
                    out[s, k] += reward
                    done[s] = terminated or truncated
        return out
