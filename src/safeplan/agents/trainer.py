"""Seed-batched off-policy training on the batched env: S seeds x M env copies x A AVs.

Env copy group ``s`` (copies ``s*M ... s*M + M - 1``) belongs to seed s and is seeded
``1000 * seed_s + k``, so seed s sees the same episodes whether it trains alone or
beside others. Every env step: one forward pass of the stacked actors for all copies
and AVs (parameter sharing: one actor and critic per seed for all its AVs, every AV's
transition in the seed's buffer with its agent index), exploration noise per seed,
then ``gradient_steps_per_env_step`` updates. Transitions bootstrap through
truncation but not termination; an AV's transitions stop when it leaves the episode,
and the autoreset step (a new episode's first observation) is never stored.

This is the learner core of issue 4; sharing modes besides ``shared``, checkpoints,
logging and the ``safeplan train`` CLI build on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from safeplan.agents.ddpg import DDPGConfig, SeedBatchedDDPG
from safeplan.agents.noise import GaussianNoise, OUNoise
from safeplan.agents.replay import SeedReplay
from safeplan.envs import BatchedEmergencyEnv, EnvConfig

ENV_SEED_STRIDE = 1000  # env copy k of seed s is seeded 1000 * s + k


@dataclass
class EpisodeLog:
    """Finished episodes per seed: their returns (summed over AVs), whether an AV
    collided, and one record of every logged figure (see ``episode_record``). With an
    episode budget, ``final[s]`` is seed s's learner as it stood when its own budget
    was reached (seeds finish at different env steps; the others go on)."""

    returns: list[list[float]] = field(default_factory=list)
    collisions: list[list[bool]] = field(default_factory=list)
    records: list[list[dict]] = field(default_factory=list)
    final: list = field(default_factory=list)


def episode_record(e: int, episode_return, term_sums, info, step: int) -> dict:
    """The progress.csv row of env copy ``e``'s finished episode."""
    arrived = info["arrived"][e]
    row = {
        "env_step": step,
        "return": float(episode_return[e].sum()),
        **{f"reward_{name}": float(total[e].sum()) for name, total in term_sums.items()},
        "collisions": int(info["collisions"][e, 0]),
        "chain_collisions": int(info["chain_collisions"][e, 0]),
        "av_collided": int(info["collision"][e].any()),
        "mean_delta_v": float(info["delta_v"][e].mean()),
        "min_ttc": float(info["min_ttc"][e].min()),
        "arrived": float(arrived.mean()),
    }
    return row


def train(
    env_config: EnvConfig,
    seeds: list[int],
    env_steps: int,
    config: DDPGConfig,
    envs_per_seed: int = 1,
    episodes: int | None = None,
) -> tuple[SeedBatchedDDPG, EpisodeLog]:
    """Train ``len(seeds)`` independent learners for ``env_steps`` steps of their envs,
    or (with ``episodes``) until every seed has finished that many episodes."""
    torch.set_num_threads(1)
    n_seeds, m = len(seeds), envs_per_seed
    env = BatchedEmergencyEnv(
        num_envs=n_seeds * m, scenario=env_config.scenario, mode=env_config.mode,
        neighbours=env_config.neighbours, reward=env_config.reward, params=env_config.params,
        **dict(env_config.fields),
    )  # fmt: skip
    env_seeds = [ENV_SEED_STRIDE * s + k for s in seeds for k in range(m)]
    obs, _ = env.reset(seed=env_seeds)
    n_avs = env.n_avs
    learner = SeedBatchedDDPG(config, env_config.obs_dim, seeds)
    replay = SeedReplay(n_seeds, config.buffer_size, env_config.obs_dim)
    shape = (n_seeds, m * n_avs, 3)
    noise_cls = OUNoise if config.noise == "ou" else GaussianNoise
    noise = noise_cls(shape, learner.noise_rngs, sigma=config.noise_sigma)
    log = EpisodeLog(
        returns=[[] for _ in seeds],
        collisions=[[] for _ in seeds],
        records=[[] for _ in seeds],
        final=[None for _ in seeds],
    )
    episode_return = np.zeros((n_seeds * m, n_avs))
    term_sums: dict[str, np.ndarray] = {}
    agent_index = np.tile(np.arange(n_avs), m)
    grad_credit = 0.0
    step = 0
    while (step < env_steps) if episodes is None else min(len(r) for r in log.returns) < episodes:
        active = env.core.active.copy()  # (E, A) AVs in the episode before this step
        per_seed_obs = obs.reshape(n_seeds, m * n_avs, -1)
        if step < config.warmup_steps:
            action = _uniform_actions(learner.noise_rngs, shape)
        else:
            action = np.clip(learner.act(per_seed_obs) + noise.sample(), [-1, 0, 0], [1, 1, 1])
        next_obs, reward, terminated, _truncated, info = env.step(
            action.reshape(n_seeds * m, n_avs, 3)
        )
        stored = active & ~info["autoreset"][:, None]
        _store(
            replay, per_seed_obs, action, reward, next_obs, terminated, stored, agent_index, n_seeds
        )
        episode_return += reward * stored
        for name, value in info["reward_terms"].items():
            term_sums.setdefault(name, np.zeros_like(episode_return))
            term_sums[name] += value * stored
        done_env = env.core.episode_over & ~info["autoreset"]
        _log_episodes(log, done_env, episode_return, term_sums, info, m, step)
        episode_return[done_env] = 0.0
        for total in term_sums.values():
            total[done_env] = 0.0
        noise.reset(np.repeat(done_env.reshape(n_seeds, m), n_avs, axis=1))
        obs = next_obs
        if episodes is not None:
            for slot, done in enumerate(log.returns):
                if log.final[slot] is None and len(done) >= episodes:
                    log.final[slot] = learner.single(slot)  # as it would end alone
        # learning starts after the warm-up whatever the other seeds hold (step 0 put
        # every seed's first transitions in its buffer)
        if step >= max(config.warmup_steps, 1):
            grad_credit += config.gradient_steps_per_env_step
            while grad_credit >= 1.0:
                learner.update(replay.sample(config.batch_size, learner.sample_rngs))
                grad_credit -= 1.0
        step += 1
    return learner, log


def _uniform_actions(rngs: list[np.random.Generator], shape: tuple[int, ...]) -> np.ndarray:
    low, high = np.array([-1.0, 0.0, 0.0]), np.ones(3)
    return np.stack([low + (high - low) * rng.random(shape[1:]) for rng in rngs])


def _store(
    replay, per_seed_obs, action, reward, next_obs, terminated, stored, agent_index, n_seeds
) -> None:
    per_seed = lambda a: a.reshape(n_seeds, -1, *a.shape[2:])  # noqa: E731  (E, A, ...) -> (S, M*A, ...)
    keep = per_seed(stored)
    next_seed = per_seed(next_obs)
    rew, term = per_seed(reward), per_seed(terminated.astype(np.float32))
    for s in range(n_seeds):
        k = keep[s]
        replay.add(
            s,
            per_seed_obs[s][k],
            action[s][k],
            rew[s][k],
            next_seed[s][k],
            term[s][k],
            agent_index[k],
        )


def _log_episodes(
    log: EpisodeLog, done_env, episode_return, term_sums, info, envs_per_seed: int, step: int
) -> None:
    for e in np.flatnonzero(done_env):
        s = e // envs_per_seed
        log.returns[s].append(float(episode_return[e].sum()))
        log.collisions[s].append(bool(info["collision"][e].any()))
        log.records[s].append(episode_record(e, episode_return, term_sums, info, step))
