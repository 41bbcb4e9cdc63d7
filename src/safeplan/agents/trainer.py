"""Seed-batched off-policy training on the batched env: S seeds x M env copies x A AVs.

Env copy group ``s`` (copies ``s*M ... s*M + M - 1``) belongs to seed s and is seeded
``1000 * seed_s + k``, so seed s sees the same episodes whether it trains alone or
beside others. Every env step: one forward pass of the stacked actors for all copies
and AVs, exploration noise per learner, then ``gradient_steps_per_env_step`` updates.
Transitions bootstrap through truncation but not termination; an AV's transitions
stop when it leaves the episode, and the autoreset step (a new episode's first
observation) is never stored.

Sharing modes (how the AVs of one seed relate to its learners, "slots"):

- ``shared``: one actor and critic per seed for all its AVs; every AV's transition
  goes into the seed's buffer with its agent index.
- ``independent``: one learner per AV (slot ``s * A + a``, seeded
  ``AGENT_SEED_STRIDE * seed + a``), each with its own buffer and noise.
- ``leader-follower`` (the paper, III-B): in each env copy the AV in front at the
  episode's start leads. Only the leader learns (its transitions alone enter the
  buffer, its actions alone carry exploration noise; with ``learn_from_followers``
  the followers' transitions enter the buffer too, each with its own reward, and with
  ``explore_followers`` the followers' actions carry noise too). Every
  ``share_every_steps`` decision steps of an episode (step 0 included) it sends its
  actor parameters to the followers within V2V range (80 m); followers act with the
  last parameters they received, deterministically, and have no learner of their
  own. Each follower of each env copy holds its own copy of the parameters, since
  copies differ in who was in range.

Retiring seeds. With an episode budget, a seed that has finished its episodes leaves
the learner: its rows of the stacked networks, optimizer moments, noise and random
streams go, so each update costs only the seeds still training. Seeds learn to
survive at different rates and a surviving seed's episodes are longer, so in the
paper's grid the slowest seed needs 1.4-1.7x the env steps of the mean one (measured
on the committed grid; docs/decisions.md). A retired seed's env copies run on with
``RETIRED_ACTION`` (the simulator steps every copy together, and a step costs little
beside an update); their episodes, past the budget, are not stored. The seeds still
training compute what they would without it, up to the float rounding of batched
matmuls, as for any seeds trained together.

``Trainer`` holds every piece of a run and steps it; ``snapshot``/``restore`` save and
load all of it (env, buffers, noise, random streams, counters, episode records), so a
resumed run ends with the same weights as an uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from safeplan.agents.cpu import MAX_THREADS, configure_cpu
from safeplan.agents.ddpg import DDPGConfig, SeedBatchedDDPG
from safeplan.agents.networks import LANE_TARGET_LANES, LANE_TARGET_STEER
from safeplan.agents.noise import GaussianNoise, LaneExcursions, OUNoise
from safeplan.agents.normalization import RunningNormalizer
from safeplan.agents.replay import SeedReplay
from safeplan.agents.safety import CHECKS, shield_layer
from safeplan.envs import BatchedEmergencyEnv, EnvConfig
from safeplan.envs.observation import learner_obs_dim, learner_observation
from safeplan.envs.spaces import in_box
from safeplan.errors import ConfigError
from safeplan.seeds import AGENT_SEED_STRIDE, ENV_SEED_STRIDE
from safeplan.sim.params import check_range, whole
from safeplan.sim.step import ACTION_HIGH, ACTION_LOW

SHARING_MODES = ("shared", "leader-follower", "independent")
RETIRED_ACTION = np.zeros(3)  # what a retired seed's AVs do: straight, no pedals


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
        "av_collisions": int(info["collision"][e].sum()),  # AVs that crashed
        "mean_delta_v": float(info["delta_v"][e].mean()),
        "min_ttc": float(info["min_ttc"][e].min()),
        "arrived": float(arrived.mean()),
        **outcome_rates(info["collision"][e], info["off_road"][e], arrived),
    }
    return row


def outcome_rates(collided: np.ndarray, off_road: np.ndarray, arrived: np.ndarray) -> dict:
    """Shares of one episode's AVs (A,) that arrived, succeeded (arrived with no impact
    and never off the road) and failed (an impact or off the road)."""
    failed = collided | off_road
    return {
        "arrival_rate": float(arrived.mean()),
        "success_rate": float((arrived & ~failed).mean()),
        "failure_rate": float(failed.mean()),
    }


class SlotLayout:
    """Maps (E, A, ...) env arrays to (slots, N, ...) learner arrays and back.

    shared / leader-follower: slot s holds its M copies x A AVs (N = M A);
    independent: slot s A + a holds AV a of seed s's M copies (N = M)."""

    def __init__(self, sharing: str, n_seeds: int, envs_per_seed: int, n_avs: int):
        self.sharing, self.n_seeds, self.m, self.n_avs = sharing, n_seeds, envs_per_seed, n_avs
        self.per_agent = sharing == "independent"
        self.n_slots = n_seeds * n_avs if self.per_agent else n_seeds

    def learner_seeds(self, seeds: list[int]) -> list[int]:
        if not self.per_agent:
            return list(seeds)
        return [AGENT_SEED_STRIDE * s + a for s in seeds for a in range(self.n_avs)]

    def slots_of_seed(self, slot: int) -> list[int]:
        """The learner slots that make up seed ``slot``'s run."""
        a = self.n_avs
        return list(range(slot * a, (slot + 1) * a)) if self.per_agent else [slot]

    def to_slots(self, x: np.ndarray) -> np.ndarray:
        s, m, a = self.n_seeds, self.m, self.n_avs
        rest = x.shape[2:]
        if not self.per_agent:
            return x.reshape(s, m * a, *rest)
        return x.reshape(s, m, a, *rest).swapaxes(1, 2).reshape(s * a, m, *rest)

    def from_slots(self, y: np.ndarray) -> np.ndarray:
        s, m, a = self.n_seeds, self.m, self.n_avs
        rest = y.shape[2:]
        if not self.per_agent:
            return y.reshape(s * m, a, *rest)
        return y.reshape(s, a, m, *rest).swapaxes(1, 2).reshape(s * m, a, *rest)


class Followers:
    """Leader-follower distribution: who leads each env copy, and the actor parameters
    each AV of each copy last received (rows ``e * A + a`` of one stacked actor)."""

    def __init__(self, learner: SeedBatchedDDPG, layout: SlotLayout, share_every_steps: int):
        self.layout, self.every = layout, share_every_steps
        n_rows = layout.n_seeds * layout.m * layout.n_avs
        gens = [torch.Generator().manual_seed(0) for _ in range(n_rows)]  # overwritten below
        # the leader's network: its head too
        self.actor = learner.new_actor(gens).requires_grad_(False)
        # the observation statistics each AV received with the parameters (normalize_obs)
        self.obs_norm = (
            None if learner.obs_norm is None else RunningNormalizer(n_rows, learner.obs_dim)
        )
        self.leader = np.zeros(layout.n_seeds * layout.m, dtype=np.int64)  # AV index per copy
        self.episode_step = np.zeros(layout.n_seeds * layout.m, dtype=np.int64)
        everyone = np.ones((layout.n_seeds * layout.m, layout.n_avs), dtype=bool)
        self.receive(learner, everyone)  # followers start from the leader's initial actor

    def choose_leaders(self, av_x_m: np.ndarray, copies: np.ndarray) -> None:
        """The AV in front (largest x) leads, for the copies starting an episode."""
        self.leader[copies] = np.argmax(av_x_m[copies], axis=1)

    def is_leader(self) -> np.ndarray:
        """(E, A) bool."""
        return np.arange(self.layout.n_avs)[None, :] == self.leader[:, None]

    @torch.no_grad()
    def receive(
        self, learner: SeedBatchedDDPG, mask: np.ndarray, learner_row: np.ndarray | None = None
    ) -> None:
        """AVs where ``mask`` (E, A) is True get their seed's current actor: seed s's
        is row ``learner_row[s]`` of the learner (default s; -1: retired, none sent)."""
        rows = np.flatnonzero(mask.reshape(-1))
        seed_of_row = rows // (self.layout.m * self.layout.n_avs)
        if learner_row is not None:
            seed_of_row = learner_row[seed_of_row]
            rows = rows[seed_of_row >= 0]
            seed_of_row = seed_of_row[seed_of_row >= 0]
        if rows.size == 0:
            return
        source, index = torch.as_tensor(seed_of_row), torch.as_tensor(rows)
        for p_dst, p_src in zip(self.actor.parameters(), learner.actor.parameters(), strict=True):
            p_dst.index_copy_(0, index, p_src.index_select(0, source))
        if self.obs_norm is not None:
            self.obs_norm.copy_rows(rows, learner.obs_norm, seed_of_row)

    def broadcast(
        self, learner: SeedBatchedDDPG, in_range: np.ndarray, learner_row: np.ndarray
    ) -> None:
        """Every ``every`` steps of a copy's episode, the followers in the leader's
        range (``in_range`` (E, A, A) from the env) receive its parameters."""
        due = self.episode_step % self.every == 0
        if not due.any():
            return
        copies = np.arange(len(self.leader))
        reached = in_range[copies, self.leader] & due[:, None]  # (E, A) from the leader
        self.receive(learner, reached & ~self.is_leader(), learner_row)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """(E, A, 3) deterministic actions of every AV with the parameters it holds."""
        e, a, d = obs.shape
        rows = obs.reshape(e * a, 1, d)
        if self.obs_norm is not None:
            rows = self.obs_norm.apply(rows)
        actions = self.actor(torch.as_tensor(rows, dtype=torch.float32)).numpy().reshape(e, a, 3)
        return in_box(actions)  # as the leader's explored actions are

    def advance(self, restarted: np.ndarray) -> None:
        self.episode_step += 1
        self.episode_step[restarted] = 0


class Trainer:
    """One seed-batched training run: env, learners, buffers, noise and records.

    ``episodes`` (per seed) or ``env_steps`` (decision steps of the batched env) is the
    budget. ``on_episode(slot, record)`` hears every finished episode of seed slot;
    ``on_seed_done(slot, learner, layout)`` gets each seed's learner as it stood when
    its own episode budget was reached."""

    def __init__(
        self,
        env_config: EnvConfig,
        seeds: list[int],
        config: DDPGConfig,
        envs_per_seed: int = 1,
        sharing: str = "shared",
        share_every_steps: int = 10,
        episodes: int | None = None,
        env_steps: int | None = None,
        threads: int = 1,
    ):
        if sharing not in SHARING_MODES:
            raise ConfigError(
                f"sharing: must be one of {', '.join(SHARING_MODES)}, got {sharing!r}"
            )
        check_range("train", "share_every_steps", share_every_steps, 1, 10**6)
        check_range("train", "envs_per_seed", envs_per_seed, 1, ENV_SEED_STRIDE - 1)
        if (episodes is None) == (env_steps is None):
            raise ConfigError("train: give exactly one budget, episodes or env_steps")
        threads = whole("train", "threads", threads)
        check_range("train", "threads", threads, 1, MAX_THREADS)
        configure_cpu(threads)
        self.config, self.seeds, self.episodes, self.env_steps = (
            config,
            list(seeds),
            episodes,
            env_steps,
        )
        n_seeds, m = len(seeds), envs_per_seed
        self.env = BatchedEmergencyEnv.of(env_config, n_seeds * m)
        obs, _ = self.env.reset(seed=[ENV_SEED_STRIDE * s + k for s in seeds for k in range(m)])
        self.obs = self._observed(obs)
        n_avs = self.env.n_avs
        self.layout = SlotLayout(sharing, n_seeds, m, n_avs)
        lay = self.layout
        obs_dim = learner_obs_dim(env_config.neighbours, config.observation)
        self.learner = SeedBatchedDDPG(
            config, obs_dim, lay.learner_seeds(seeds), squash=config.action_head
        )
        self.live = np.arange(lay.n_slots)  # the learner's rows: slots still training
        self.replay = SeedReplay(lay.n_slots, config.buffer_size, obs_dim)
        self.action_shape = (lay.n_slots, n_seeds * m * n_avs // lay.n_slots, 3)
        noise_cls = OUNoise if config.noise == "ou" else GaussianNoise
        self.noise = noise_cls(self.action_shape, self.learner.noise_rngs, sigma=config.noise_scale)
        self.excursions = None
        if config.lane_excursion_rate_per_s > 0.0:
            dt_s = env_config.params.dt_s
            self.excursions = LaneExcursions(
                self.action_shape[:2], self.learner.noise_rngs,
                rate_per_step=config.lane_excursion_rate_per_s * dt_s,
                max_steps=round(config.lane_excursion_max_s / dt_s),
                steer_per_lane=LANE_TARGET_STEER / LANE_TARGET_LANES,
            )  # fmt: skip
        agent = np.broadcast_to(np.arange(n_avs), (n_seeds * m, n_avs))
        self.agent_index = lay.to_slots(agent)  # (slots, N)
        self.followers = None
        if sharing == "leader-follower":
            self.followers = Followers(self.learner, lay, share_every_steps)
            self.followers.choose_leaders(self._av_x(), np.arange(n_seeds * m))
        self.records: list[list[dict]] = [[] for _ in seeds]
        self.episode_return = np.zeros((n_seeds * m, n_avs))
        self.safety = None
        if config.shield != "none":
            params = env_config.params
            self.safety = shield_layer(config, params.vehicle, params.dt_s, deployed=False)
        # per AV of each copy's episode: decision steps driven, and those each check fired
        self.av_steps = np.zeros((n_seeds * m, n_avs))
        self.shield_fired = {name: np.zeros((n_seeds * m, n_avs)) for name in CHECKS}
        self.term_sums: dict[str, np.ndarray] = {}
        self.seed_done = [False] * n_seeds
        self.grad_credit = 0.0
        self.step_count = 0
        self.last_losses: dict[str, np.ndarray] = {}

    # -- the loop -------------------------------------------------------------
    @property
    def done(self) -> bool:
        if self.episodes is None:
            return self.step_count >= self.env_steps
        return all(self.seed_done)

    def run(
        self,
        on_episode: Callable[[int, dict], None] | None = None,
        on_seed_done: Callable[[int, SeedBatchedDDPG, str], None] | None = None,
        stop_after_steps: int | None = None,
    ) -> None:
        """Step until the budget is spent (or ``stop_after_steps`` more steps)."""
        stop_at = None if stop_after_steps is None else self.step_count + stop_after_steps
        while not self.done and (stop_at is None or self.step_count < stop_at):
            for slot, record in self.step():
                if on_episode is not None:
                    on_episode(slot, record)
                if self.episodes is not None and not self.seed_done[slot]:
                    if len(self.records[slot]) >= self.episodes:
                        self.seed_done[slot] = True
                        if on_seed_done is not None:
                            on_seed_done(slot, *self.seed_learner(slot))
                        self._retire(slot)
            self._learn()
            self.step_count += 1

    def seed_learner(self, slot: int) -> tuple[SeedBatchedDDPG, str]:
        """Seed ``slot``'s learner(s) alone, and how its slots act (checkpoint layout)."""
        layout = "per-agent" if self.layout.per_agent else "shared"
        rows = self.learner_row()[self.layout.slots_of_seed(slot)]
        if (rows < 0).any():
            raise ValueError(f"seed slot {slot} has retired; its learner was handed over then")
        return self.learner.subset(rows.tolist()), layout

    def learner_row(self) -> np.ndarray:
        """(slots,) each slot's row in the learner, -1 for retired slots."""
        row = np.full(self.layout.n_slots, -1)
        row[self.live] = np.arange(len(self.live))
        return row

    def _retire(self, slot: int) -> None:
        """Seed ``slot`` has spent its episode budget: its slots leave the learner and
        the noise (the last seed to finish stays: nothing runs after it)."""
        gone = self.layout.slots_of_seed(slot)
        staying = [s for s in self.live.tolist() if s not in gone]
        if staying:
            self._keep_slots(staying)

    def _keep_slots(self, slots: list[int]) -> None:
        """Only ``slots`` (a subset of the live ones, in order) go on training."""
        rows = self.learner_row()[slots]
        if (rows < 0).any() or len(rows) == 0:
            raise ValueError(f"cannot keep slots {slots}: the live ones are {self.live.tolist()}")
        if len(rows) == len(self.live):
            return
        self.learner = self.learner.subset(rows.tolist())
        self.noise.keep(rows.tolist(), self.learner.noise_rngs)
        if self.excursions is not None:
            self.excursions.keep(rows.tolist(), self.learner.noise_rngs)
        self.live = np.array(slots, dtype=np.int64)

    def step(self) -> list[tuple[int, dict]]:
        """One env step for every copy; returns the episodes it finished (seed slot, record)."""
        lay = self.layout
        active = self.env.active  # (E, A) AVs in the episode before this step
        if self.followers is not None:
            self.followers.broadcast(self.learner, self.env.avs_in_range(), self.learner_row())
        proposed = self._actions()
        action, intervened = self._shielded(proposed)
        next_obs, reward, terminated, _truncated, info = self.env.step(action)
        next_obs = self._observed(next_obs)
        restarted = info["autoreset"]
        stored = active & ~restarted[:, None]
        if self.followers is not None and not self.config.learn_from_followers:
            stored &= self.followers.is_leader()  # the paper: followers' steps are not learned
        penalty = self.config.shield_penalty * intervened
        if self.config.shield_store == "both":  # the executed action earned the reward;
            # the proposed one, where the layer replaced it, pays the penalty
            self._store(action, reward, next_obs, terminated, stored)
            self._store(proposed, reward - penalty, next_obs, terminated, stored & intervened)
        else:
            self._store(action, reward - penalty, next_obs, terminated, stored)
        in_episode = active & ~restarted[:, None]  # every AV's reward counts, leaders' or not
        self.episode_return += reward * in_episode
        for name, value in info["reward_terms"].items():
            self.term_sums.setdefault(name, np.zeros_like(self.episode_return))
            self.term_sums[name] += value * in_episode
        done_env = self.env.episode_over & ~restarted
        finished = []
        for e in np.flatnonzero(done_env):
            slot = e // lay.m
            if self.seed_done[slot]:
                continue  # a retired seed's copies: past its budget, nothing is kept
            record = episode_record(e, self.episode_return, self.term_sums, info, self.step_count)
            if self.safety is not None:
                record.update(self._shield_rates(e))
            self.records[slot].append(record)
            finished.append((slot, record))
        self.episode_return[done_env] = 0.0
        for total in (*self.term_sums.values(), self.av_steps, *self.shield_fired.values()):
            total[done_env] = 0.0
        restart_noise = lay.to_slots(np.repeat(done_env[:, None], lay.n_avs, axis=1))
        self.noise.reset(restart_noise[self.live])
        if self.excursions is not None:
            self.excursions.reset(restart_noise[self.live])
        if self.followers is not None:
            self.followers.advance(restarted)
            self.followers.choose_leaders(self._av_x(), restarted)
        self.obs = next_obs
        return finished

    def _observed(self, env_obs: np.ndarray) -> np.ndarray:
        """What the learner takes in: the env's observation, and with the planner's
        observation its lane-resolved block (of the state the env is now in)."""
        view = None if self.config.observation == "paper" else self.env.sensor_view()
        return learner_observation(env_obs, view, self.config.observation)

    def _shielded(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the action the car executes, (E, A) whether the safety layer changed it);
        counts the interventions of the AVs still driving."""
        if self.safety is None:
            return action, np.zeros(action.shape[:-1], dtype=bool)
        safe, fired = self.safety.filter(action, self.env.sensor_view())
        driving = self.env.active
        self.av_steps += driving
        for name, hit in fired.items():
            self.shield_fired[name] += hit & driving
        return safe, np.logical_or.reduce(list(fired.values()))

    def _shield_rates(self, e: int) -> dict[str, float]:
        """Env copy ``e``'s episode: the share of its AVs' decision steps each check
        changed the action in."""
        steps = max(float(self.av_steps[e].sum()), 1.0)
        return {
            f"shield_{name}": float(hit[e].sum()) / steps for name, hit in self.shield_fired.items()
        }

    def _actions(self) -> np.ndarray:
        """(E, A, 3): uniform during the warm-up, then actor + noise (leader-follower:
        followers act with the parameters they hold, without noise unless
        ``explore_followers``; retired seeds: ``RETIRED_ACTION``)."""
        lay = self.layout
        if self.learner.obs_norm is not None:  # what the actor drives on, AVs in an episode
            self.learner.obs_norm.update(
                lay.to_slots(self.obs)[self.live], lay.to_slots(self.env.active)[self.live]
            )
        if self.step_count < self.config.warmup_steps and self.config.warmup_actions == "uniform":
            explored = np.stack([
                ACTION_LOW + (ACTION_HIGH - ACTION_LOW) * rng.random(self.action_shape[1:])
                for rng in self.learner.noise_rngs
            ])  # fmt: skip
            noise = None  # the followers explore with the same uniform actions
        else:
            noise = self._exploration_noise()
            explored = self.learner.act(lay.to_slots(self.obs)[self.live]) + noise
        if len(self.live) < lay.n_slots:
            every = np.broadcast_to(RETIRED_ACTION, self.action_shape).copy()
            every[self.live] = explored
            explored = every
        action = lay.from_slots(in_box(explored))
        if self.followers is not None:
            follow = self.followers.act(self.obs)
            if self.config.explore_followers:
                follow = action if noise is None else in_box(follow + self._env_rows(noise))
            action = np.where(self.followers.is_leader()[..., None], action, follow)
        return action

    def _exploration_noise(self) -> np.ndarray:
        """(live slots, N, 3) this step's noise: the process's, decayed, with the lane
        excursions' steer offsets."""
        lay = self.layout
        noise = self.noise.sample()
        if self.config.noise_decay_episodes:
            noise = noise * self._noise_factor()[:, None, None]
        if self.excursions is not None:  # whole lane changes: not scaled by the decay
            view = self.env.sensor_view()
            lane = lay.to_slots(view.lane)[self.live]
            noise[..., 0] += self.excursions.steer_offsets(lane, view.n_lanes)
        return noise

    def _env_rows(self, per_live_slot: np.ndarray) -> np.ndarray:
        """(E, A, ...) of an array over the live slots' rows; retired slots' rows zero."""
        every = np.zeros((self.layout.n_slots, *per_live_slot.shape[1:]), per_live_slot.dtype)
        every[self.live] = per_live_slot
        return self.layout.from_slots(every)

    def _noise_factor(self) -> np.ndarray:
        """(live slots,) noise multiplier from each slot's seed's finished episodes."""
        lay = self.layout
        seed_of_slot = self.live // lay.n_avs if lay.per_agent else self.live
        done = np.array([len(self.records[s]) for s in seed_of_slot])
        return self.config.noise_factor(done)

    def _store(self, action, reward, next_obs, terminated, stored) -> None:
        lay = self.layout
        obs, act, nxt = lay.to_slots(self.obs), lay.to_slots(action), lay.to_slots(next_obs)
        rew, term = lay.to_slots(reward), lay.to_slots(terminated.astype(np.float32))
        keep = lay.to_slots(stored)
        for s in self.live:
            k = keep[s]
            self.replay.add(s, obs[s][k], act[s][k], rew[s][k], nxt[s][k], term[s][k],
                            self.agent_index[s][k])  # fmt: skip

    def _learn(self) -> None:
        # learning starts after the warm-up whatever the other seeds hold (step 0 put
        # every slot's first transitions in its buffer; a slot with none yet waits)
        cfg = self.config
        live = self.live
        if self.step_count < max(cfg.warmup_steps, 1) or (self.replay.size[live] == 0).any():
            return
        self.grad_credit += cfg.gradient_steps_per_env_step
        while self.grad_credit >= 1.0:
            losses = self.learner.update(
                self.replay.sample(cfg.batch_size, self.learner.sample_rngs, live)
            )
            for name, per_row in losses.items():  # per slot; a retired slot keeps its last
                per_slot = self.last_losses.setdefault(name, np.zeros(self.layout.n_slots))
                per_slot[live] = per_row
            self.grad_credit -= 1.0

    def _av_x(self) -> np.ndarray:
        return self.env.av_positions_m()

    # -- resuming -------------------------------------------------------------
    def snapshot(self) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, Any]]:
        """(arrays, JSON, torch state dicts) holding everything that evolves."""
        env_arrays, env_meta = self.env.snapshot()
        arrays = {f"env.{k}": v for k, v in env_arrays.items()}
        used = int(self.replay.size.max())  # the unfilled tail of the rings is zeros
        for name in ("obs", "next_obs", "action", "reward", "terminal", "agent"):
            arrays[f"replay.{name}"] = getattr(self.replay, name)[:, :used]
        arrays["replay.position"], arrays["replay.size"] = self.replay.position, self.replay.size
        arrays["obs"], arrays["episode_return"] = self.obs, self.episode_return
        if isinstance(self.noise, OUNoise):
            arrays["noise.x"] = self.noise.x
        if self.excursions is not None:
            arrays["excursion.target"] = self.excursions.target
            arrays["excursion.steps_left"] = self.excursions.steps_left
        for name, total in self.term_sums.items():
            arrays[f"term.{name}"] = total
        if self.safety is not None:
            arrays["shield.av_steps"] = self.av_steps
            for name, hit in self.shield_fired.items():
                arrays[f"shield.{name}"] = hit
        tensors: dict[str, Any] = {
            name: getattr(self.learner, name).state_dict()
            for name in (
                "actor",
                "critic",
                "actor_target",
                "critic_target",
                "actor_opt",
                "critic_opt",
            )
        }
        if self.learner.obs_norm is not None:
            tensors["obs_norm"] = self.learner.obs_norm.state_dict()
        if self.followers is not None:
            arrays["followers.leader"] = self.followers.leader
            arrays["followers.episode_step"] = self.followers.episode_step
            tensors["followers"] = self.followers.actor.state_dict()
            if self.followers.obs_norm is not None:
                tensors["followers_obs_norm"] = self.followers.obs_norm.state_dict()
        meta = {
            "env": env_meta,
            "learner_random": self.learner.random_state(),
            "updates": self.learner.updates,
            "step_count": self.step_count,
            "grad_credit": self.grad_credit,
            "seed_done": self.seed_done,
            "live": self.live.tolist(),
            "records": self.records,
            "last_losses": {k: v.tolist() for k, v in self.last_losses.items()},
        }
        return {k: np.ascontiguousarray(v) for k, v in arrays.items()}, meta, tensors

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any], tensors: dict) -> None:
        """Continue from a ``snapshot`` of a trainer built with the same arguments."""
        env_arrays = {k[4:]: v for k, v in arrays.items() if k.startswith("env.")}
        self.obs = self._observed(self.env.restore(env_arrays, meta["env"]))
        used = int(np.asarray(arrays["replay.size"]).max())
        for name in ("obs", "next_obs", "action", "reward", "terminal", "agent"):
            target = getattr(self.replay, name)
            target[:] = 0
            target[:, :used] = arrays[f"replay.{name}"]
        self.replay.position[:] = arrays["replay.position"]
        self.replay.size[:] = arrays["replay.size"]
        self.episode_return = np.array(arrays["episode_return"], dtype=np.float64)
        # the snapshot's learner holds its live slots (before "live" was kept: all)
        self.seed_done = [bool(x) for x in meta["seed_done"]]
        if "live" in meta:
            self._keep_slots([int(s) for s in meta["live"]])
        if isinstance(self.noise, OUNoise):
            self.noise.x = np.array(arrays["noise.x"], dtype=np.float64)
        if self.excursions is not None:
            self.excursions.target = np.array(arrays["excursion.target"], dtype=np.int64)
            self.excursions.steps_left = np.array(arrays["excursion.steps_left"], dtype=np.int64)
        self.term_sums = {k[5:]: np.array(v) for k, v in arrays.items() if k.startswith("term.")}
        if self.safety is not None:
            self.av_steps = np.array(arrays["shield.av_steps"], dtype=np.float64)
            for name in CHECKS:
                self.shield_fired[name] = np.array(arrays[f"shield.{name}"], dtype=np.float64)
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self.learner, name).load_state_dict(tensors[name])
        self.learner.set_random_state(meta["learner_random"])
        self.learner.updates = int(meta["updates"])
        if self.learner.obs_norm is not None:
            self.learner.obs_norm.load_state_dict(tensors["obs_norm"])
        if "live" not in meta:
            for slot in np.flatnonzero(self.seed_done):
                self._retire(int(slot))
        if self.followers is not None:
            self.followers.leader = np.array(arrays["followers.leader"], dtype=np.int64)
            self.followers.episode_step = np.array(arrays["followers.episode_step"], dtype=np.int64)
            self.followers.actor.load_state_dict(tensors["followers"])
            if self.followers.obs_norm is not None:
                self.followers.obs_norm.load_state_dict(tensors["followers_obs_norm"])
        self.step_count = int(meta["step_count"])
        self.grad_credit = float(meta["grad_credit"])
        self.records = [list(r) for r in meta["records"]]
        self.last_losses = {k: np.array(v) for k, v in meta["last_losses"].items()}


def train(
    env_config: EnvConfig,
    seeds: list[int],
    env_steps: int,
    config: DDPGConfig,
    envs_per_seed: int = 1,
    episodes: int | None = None,
    sharing: str = "shared",
    share_every_steps: int = 10,
) -> tuple[SeedBatchedDDPG, EpisodeLog]:
    """Train ``len(seeds)`` independent runs for ``env_steps`` steps of their envs, or
    (with ``episodes``) until every seed has finished that many episodes. Returns the
    learner as it ends (with ``episodes``: the last seed to finish, the others having
    retired; ``log.final[s]`` is seed s's) and the log."""
    trainer = Trainer(
        env_config, seeds, config, envs_per_seed, sharing, share_every_steps,
        episodes=episodes, env_steps=None if episodes is not None else env_steps,
    )  # fmt: skip
    log = EpisodeLog(final=[None] * len(seeds))

    def keep_final(slot: int, learner: SeedBatchedDDPG, _layout: str) -> None:
        log.final[slot] = learner

    trainer.run(on_seed_done=keep_final)
    log.records = [r[:episodes] if episodes else r for r in trainer.records]
    log.returns = [[row["return"] for row in rows] for rows in log.records]
    log.collisions = [[bool(row["av_collided"]) for row in rows] for rows in log.records]
    return trainer.learner, log
