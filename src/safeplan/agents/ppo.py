"""The PPO trainer of the ``long2018-ppo`` baseline (:mod:`safeplan.agents.long2018`):
S seeds' runs in one process, each Stable-Baselines3's PPO algorithm (clipped
objective, GAE, the finished-AV masking below and the two-stage curriculum), with
every seed's weights stacked on a leading seed axis so that one batched matmul serves
all seeds, as the DDPG learner does.

Why. SB3 trains one seed per process, and its minibatch step (batch 64, two small
MLPs) is bound by per-op overhead, not arithmetic: ten seeds cost ten times one.
Stacked, the per-op overhead is paid once per step for all seeds. SB3's own ``PPO``
is the outside reference (``benchmarks/sb3_long2018.py``); what each seed keeps from
it, exactly:
- its initial weights: the layers SB3's ``ActorCriticPolicy`` builds, drawn in its
  order from torch's generator seeded as ``PPO(seed=seed)`` seeds it, then SB3's
  orthogonal init (:func:`initial_policy`; bit for bit, tested);
- its action noise: a ``torch.Generator`` started from the torch RNG state SB3's PPO
  samples from after building the policy, drawing the same standard normals;
- its minibatch order: ``numpy`` ``default_rng(seed)``, one permutation per epoch of
  the rollout's live entries, as SB3's rollout buffer would draw them;
- the update: the clipped surrogate, advantage normalization per minibatch, value
  MSE, entropy term, gradient clipping by the global norm of that seed's gradients,
  Adam (eps 1e-5) with that seed's own step count and learning rate.
What differs: floating-point rounding (a batched matmul sums in another order than
SB3's per-seed one), so runs agree with SB3's to float tolerance at first and then
drift apart as any two rounding orders of the same training do; they are the same
algorithm, not the same bits (``tests/agents/test_ppo_vs_sb3.py`` checks initial
weights, the first rollout and one update against SB3).

Sub-envs. AV i of env copy e is sub-env ``e * A + i``, so the one policy sees every
AV's own observation; a seed has ``envs_per_seed * A`` sub-envs.

Finished AVs. The batched env keeps a copy running until all its AVs are done and
restarts it on the NEXT step, so an AV that crashed, left the road or arrived early
has no episode of its own until its copy restarts (its car is ignored or gone, its
actions are ignored). Its sub-env reports ``done`` on the step the AV finishes (and a
time-out at the time limit, so PPO bootstraps through time-outs but not through
crashes), then reward 0 and ``done`` False until the copy restarts. PPO's rollout is
a fixed (n_steps, sub-envs) grid, so the transitions of those "dead" steps are stored
but flagged: each entry records whether the AV was still in its episode when it acted
(``StageEnv.live``: active before the step; the copy's autoreset step is never live),
and PPO's minibatches are drawn from the live entries only. Their advantages are
unaffected by the dead ones: GAE runs backwards and stops at the AV's ``done``, so no
live entry looks past its own episode's end. Chosen over dropping the AVs (the
sub-env count is fixed) or resetting them alone (the simulator restarts whole copies,
and an AV's episode is tied to the others'). Within a copy some AV is live on every
step but the autoreset step, so any rollout of n_steps >= 2 holds live entries.

Lockstep. Every seed collects ``n_steps`` steps per rollout, then all train. A seed
whose stage ends inside a rollout drops that unfinished rollout (as SB3's ``learn``
does when the episode callback stops it) and waits, stepping nothing, until the
rollout boundary, where it starts its next stage or retires; its own sequence of env
steps and updates is SB3's. Seeds that have retired cost nothing.

Weights of one seed live in one row of a flat (S, P) tensor, in the order of SB3's
``policy.parameters()`` (matrices transposed, :class:`ParamLayout`); layers are
views into it. Gradient clipping runs on the whole (S, P) block, and Adam is torch's
fused one with one parameter (a row view) per seed.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from safeplan.agents.cpu import configure_cpu, flushed_denormals
from safeplan.agents.long2018 import (
    ACTION_HIGH,
    ACTION_LOW,
    Long2018Config,
    Long2018State,
    actor_from_policy,
    check_run,
    global_random_state_kept,
    run_meta,
    stage_plan,
)
from safeplan.agents.trainer import episode_record
from safeplan.envs import BatchedEmergencyEnv, EnvConfig
from safeplan.envs.core import matching_copy
from safeplan.envs.long2018_reward import Long2018Reward, step_with_long2018
from safeplan.errors import ConfigError

ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-5  # SB3's PPO optimizer eps
CLIP_EPS = 1e-6  # torch.nn.utils.clip_grad_norm_'s
ADV_EPS = 1e-8  # SB3's advantage normalization
LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
ACT_DIM = 3  # [steer, throttle, brake]
# SB3's orthogonal-init gains: hidden layers, the action head and the value head
HIDDEN_GAIN, ACTION_GAIN, VALUE_GAIN = math.sqrt(2), 0.01, 1


# -- the initial policy ---------------------------------------------------------------
def _layers(in_dim: int, hidden) -> list[nn.Linear]:
    widths = [int(in_dim), *(int(h) for h in hidden)]
    return [nn.Linear(a, b) for a, b in itertools.pairwise(widths)]


def initial_policy(obs_dim: int, config: Long2018Config, seed: int):
    """Seed ``seed``'s initial policy as ``PPO(seed=seed)`` builds SB3's
    ``ActorCriticPolicy``: torch's generator seeded ``seed``; the policy and value
    MLPs, the action head, the log std and the value head made in that order (each
    layer drawing its default init); then the orthogonal init of the MLPs' layers
    (gain sqrt 2), the action head's (0.01) and the value head's (1), biases zero.
    Returns (its parameters named and ordered as SB3's ``named_parameters()``, and the
    torch RNG state PPO goes on to sample actions from); the caller's RNG state is
    left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        policy_net, value_net = _layers(obs_dim, config.hidden), _layers(obs_dim, config.hidden)
        action_net = nn.Linear(int(config.hidden[-1]), ACT_DIM)
        log_std = torch.ones(ACT_DIM) * config.log_std_init
        value_head = nn.Linear(int(config.hidden[-1]), 1)
        gains = [(layer, HIDDEN_GAIN) for layer in policy_net + value_net]
        for layer, gain in [*gains, (action_net, ACTION_GAIN), (value_head, VALUE_GAIN)]:
            nn.init.orthogonal_(layer.weight, gain=gain)
            layer.bias.data.fill_(0.0)
        rng_state = torch.get_rng_state()
    named = [("log_std", log_std)]  # a module's own parameters come before its layers'
    for prefix, layers in (("policy_net", policy_net), ("value_net", value_net)):
        for k, layer in enumerate(layers):  # Linear at even indices of SB3's Sequential
            named += [(f"mlp_extractor.{prefix}.{2 * k}.weight", layer.weight),
                      (f"mlp_extractor.{prefix}.{2 * k}.bias", layer.bias)]  # fmt: skip
    named += [("action_net.weight", action_net.weight), ("action_net.bias", action_net.bias),
              ("value_net.weight", value_head.weight), ("value_net.bias", value_head.bias)]  # fmt: skip
    return [(name, p.detach().clone()) for name, p in named], rng_state


@dataclass(frozen=True)
class ParamLayout:
    """Where each SB3 parameter sits in a seed's flat row. Weight matrices are stored
    transposed, (in, out): ``x @ W`` then needs no transposed operand, and the
    batched matmuls of forward and backward run 1.2-1.8x faster that way here."""

    names: tuple[str, ...]
    sb3_shapes: tuple[tuple[int, ...], ...]  # as SB3 holds them; (out, in) for weights

    @staticmethod
    def of(named: list[tuple[str, torch.Tensor]]) -> ParamLayout:
        return ParamLayout(tuple(n for n, _ in named), tuple(tuple(p.shape) for _, p in named))

    @functools.cached_property
    def shapes(self) -> tuple[tuple[int, ...], ...]:
        """Stored shapes: matrices transposed."""
        return tuple(shape[::-1] if len(shape) == 2 else shape for shape in self.sb3_shapes)

    @functools.cached_property
    def offsets(self) -> list[int]:
        sizes = [math.prod(s) for s in self.shapes]
        return [sum(sizes[:k]) for k in range(len(sizes) + 1)]

    def views(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """(S, P) -> name: (S, *stored shape) views."""
        off = self.offsets
        return {
            name: flat[:, off[k] : off[k + 1]].view(flat.shape[0], *shape)
            for k, (name, shape) in enumerate(zip(self.names, self.shapes, strict=True))
        }

    def row(self, named: list[tuple[str, torch.Tensor]]) -> torch.Tensor:
        """SB3's parameters (name, tensor), in order -> one flat row."""
        return torch.cat([_stored(p).reshape(-1) for _, p in named])

    def sb3(self, row: torch.Tensor) -> list[torch.Tensor]:
        """One flat row (P,) -> every parameter in SB3's layout (copies), in order."""
        off = self.offsets
        return [_stored(row[off[k] : off[k + 1]].view(shape)).clone()
                for k, shape in enumerate(self.shapes)]  # fmt: skip


def _stored(t: torch.Tensor) -> torch.Tensor:
    """A matrix transposed (its own inverse), anything else as it is."""
    return t.T.contiguous() if t.dim() == 2 else t


# -- the stacked policy -----------------------------------------------------------------
def _mlp(x: torch.Tensor, p: dict[str, torch.Tensor], prefix: str, n_layers: int) -> torch.Tensor:
    """SB3's ``mlp_extractor`` branch: Linear + ReLU per hidden layer, x (S, B, in)."""
    for k in range(n_layers):
        w, b = p[f"{prefix}.{2 * k}.weight"], p[f"{prefix}.{2 * k}.bias"]
        x = torch.relu(torch.baddbmm(b.unsqueeze(1), x, w))
    return x


def _head(x: torch.Tensor, p: dict[str, torch.Tensor], name: str) -> torch.Tensor:
    w, b = p[f"{name}.weight"], p[f"{name}.bias"]
    return torch.baddbmm(b.unsqueeze(1), x, w)


def mean_and_value(p: dict[str, torch.Tensor], obs: torch.Tensor, n_layers: int):
    """Gaussian mean (S, B, 3) and value (S, B) of obs (S, B, D)."""
    mean = _head(_mlp(obs, p, "mlp_extractor.policy_net", n_layers), p, "action_net")
    value = _head(_mlp(obs, p, "mlp_extractor.value_net", n_layers), p, "value_net")
    return mean, value.squeeze(-1)


def value_only(p: dict[str, torch.Tensor], obs: torch.Tensor, n_layers: int) -> torch.Tensor:
    return _head(_mlp(obs, p, "mlp_extractor.value_net", n_layers), p, "value_net").squeeze(-1)


def gaussian_scale(mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """SB3's ``ones_like(mean) * exp(log_std)``: the std per entry; log_std (S, 3)."""
    return torch.ones_like(mean) * log_std.exp().unsqueeze(1)


def gaussian_log_prob(actions, mean, log_std) -> torch.Tensor:
    """torch ``Normal(mean, ones * exp(log_std)).log_prob(actions).sum(-1)``, op for op
    as SB3's ``DiagGaussianDistribution`` computes it; log_std (S, 3)."""
    scale = gaussian_scale(mean, log_std)
    var = scale**2
    return (-((actions - mean) ** 2) / (2 * var) - scale.log() - LOG_SQRT_2PI).sum(-1)


# -- per-seed Adam ------------------------------------------------------------------
class SeedAdam:
    """SB3's optimizer (``torch.optim.Adam``, fused, eps 1e-5) for every seed: seed s's
    weights are one parameter, a view of row s of the flat block, so each seed has its
    own moments and step count; seeds sharing a learning rate share a param group
    (one fused kernel per group and step); a seed without a gradient this step does
    not step."""

    def __init__(self, flat: torch.Tensor, lr: list[float]):
        self.rows = [nn.Parameter(flat[s]) for s in range(flat.shape[0])]  # views, not copies
        groups = [{"params": [row for row, rate in zip(self.rows, lr, strict=True)
                              if rate == value], "lr": value} for value in dict.fromkeys(lr)]  # fmt: skip
        self.torch = torch.optim.Adam(groups, betas=ADAM_BETAS, eps=ADAM_EPS, fused=True)

    def _group_of(self, s: int) -> dict:
        return next(
            g for g in self.torch.param_groups if any(p is self.rows[s] for p in g["params"])
        )

    def set_lr(self, s: int, lr: float) -> None:
        """Move seed s to the param group of ``lr`` (its moments stay with it)."""
        row, groups, old = self.rows[s], self.torch.param_groups, self._group_of(s)
        if old["lr"] == lr:
            return
        old["params"] = [p for p in old["params"] if p is not row]
        if not old["params"]:
            groups.remove(old)
        new = next((g for g in groups if g["lr"] == lr), None)
        if new is None:
            self.torch.add_param_group({"params": [row], "lr": lr})
        else:
            new["params"].append(row)

    def step(self, grad: torch.Tensor, seeds: np.ndarray) -> None:
        """grad (S, P): rows ``seeds`` hold their gradients; only those seeds step."""
        stepping = set(seeds.tolist())
        for s, row in enumerate(self.rows):
            row.grad = grad[s] if s in stepping else None
        self.torch.step()

    def steps(self, s: int) -> int:
        state = self.torch.state.get(self.rows[s])
        return int(state["step"]) if state else 0

    def sb3_state_dict(self, s: int, layout: ParamLayout) -> dict:
        """Seed s's moments as SB3's ``policy.optimizer.state_dict()`` (one entry per
        policy parameter, in ``parameters()`` order, in SB3's layout)."""
        state = self.torch.state.get(self.rows[s], {})
        entries = {}
        if state:
            moments = zip(
                layout.sb3(state["exp_avg"]), layout.sb3(state["exp_avg_sq"]), strict=True
            )
            for k, (exp_avg, exp_avg_sq) in enumerate(moments):
                entries[k] = {"step": state["step"].clone(), "exp_avg": exp_avg,
                              "exp_avg_sq": exp_avg_sq}  # fmt: skip
        group = {key: value for key, value in self._group_of(s).items() if key != "params"}
        group["params"] = list(range(len(layout.names)))
        return {"state": entries, "param_groups": [group]}


# -- one stage's env for every seed ------------------------------------------------------
def _batched_env(env_config: EnvConfig, num_envs: int) -> BatchedEmergencyEnv:
    return BatchedEmergencyEnv.of(env_config, num_envs)


class StageEnv:
    """One curriculum stage's env for every seed of a group, stepped as one batched
    env: copies ``[k E, (k+1) E)`` are those of the group's k-th seed, AV i of copy e
    is sub-env ``e A + i``. A seed's copies start when it enters the stage, seeded
    ``env_seed_base + j``, and run as that seed's own env would (copies never share a
    number); once the seed has left, its copies are stepped with zero actions and
    ignored. Rewards are the Long-2018 reward; ``live`` (after each step) says which
    sub-envs acted inside their episode; each seed's finished copy episodes are
    appended to ``records[k]`` (``episode_record`` rows + ``long2018_return``),
    ``env_step`` counted from the seed's ``step_offset``. Outputs are per seed:
    (S, E A, ...)."""

    def __init__(self, env_config: EnvConfig, envs_per_seed: int, seed_bases: list[int],
                 reward: Long2018Reward) -> None:  # fmt: skip
        self.n_seeds, self.m = len(seed_bases), envs_per_seed
        self.batched = _batched_env(env_config, self.n_seeds * envs_per_seed)
        self.started = False
        self.n_copies, self.n_avs = self.n_seeds * envs_per_seed, self.batched.n_avs
        self.seed_env_seeds = [[base + j for j in range(envs_per_seed)] for base in seed_bases]
        self.copy_seeds = [seed for seeds in self.seed_env_seeds for seed in seeds]
        self.reward_config = reward
        self.member = np.zeros(self.n_seeds, dtype=bool)
        self.records: list[list[dict]] = [[] for _ in range(self.n_seeds)]
        self.env_steps = np.zeros(self.n_seeds, dtype=np.int64)
        self.step_offset = np.zeros(self.n_seeds, dtype=np.int64)
        shape = (self.n_copies, self.n_avs)
        self.episode_return, self.long_return = np.zeros(shape), np.zeros(shape)
        self.term_sums: dict[str, np.ndarray] = {}  # the env's reward terms, by name
        self.live = np.zeros((self.n_seeds, envs_per_seed * self.n_avs), dtype=bool)

    def _copies_of(self, k: int) -> np.ndarray:
        mask = np.zeros(self.n_copies, dtype=bool)
        mask[k * self.m : (k + 1) * self.m] = True
        return mask

    def start(self) -> np.ndarray:
        """Every copy's first episode (each seeded by its number); all observations."""
        obs, _ = self.batched.reset(seed=self.copy_seeds)
        self.started = True
        return obs

    def enter(self, k: int, step_offset: int) -> np.ndarray:
        """Seed k starts the stage; its observations (E A, D)."""
        mask = self._copies_of(k)
        if not self.started:
            obs = self.start()
        else:
            obs = self.batched.reset_copies(mask, self.copy_seeds)
        self._clear_sums(mask)
        self.member[k], self.records[k] = True, []
        self.env_steps[k], self.step_offset[k] = 0, step_offset
        return obs[mask].reshape(self.m * self.n_avs, -1)

    def leave(self, k: int) -> None:
        self.member[k] = False

    def step(self, actions: np.ndarray):
        """actions (S, E A, 3) -> obs (S, E A, D), Long-2018 rewards (float32), dones,
        time-outs (S, E A), for every member seed at once."""
        acts = np.asarray(actions, dtype=np.float64).reshape(self.n_copies, self.n_avs, 3)
        obs, reward, terminated, truncated, info, long_reward, was_active = step_with_long2018(
            self.batched, acts, self.reward_config
        )
        self._accumulate(reward, long_reward, info, was_active & ~info["autoreset"][:, None])
        self._record_finished(info)
        self.live = was_active.reshape(self.n_seeds, -1)
        self.env_steps[self.member] += 1
        per_seed = (self.n_seeds, self.m * self.n_avs)
        return (obs.reshape(*per_seed, -1), long_reward.reshape(per_seed).astype(np.float32),
                (terminated | truncated).reshape(per_seed),
                (truncated & ~terminated).reshape(per_seed))  # fmt: skip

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
        done_env = self.batched.episode_over & ~info["autoreset"]
        for e in np.flatnonzero(done_env):
            k = e // self.m
            if self.member[k]:
                step = int(self.step_offset[k] + self.env_steps[k])
                row = episode_record(e, self.episode_return, self.term_sums, info, step)
                row["long2018_return"] = float(self.long_return[e].sum())
                self.records[k].append(row)
        self._clear_sums(done_env)


# -- one seed's run -----------------------------------------------------------------------
@dataclass(eq=False)
class SeedRun:
    """One seed's state outside the weights: stage, observations, SB3's counters."""

    slot: int  # the seed's row in the weights, its place in the group
    seed: int
    stages: list
    action_gen: torch.Generator
    minibatch_rng: np.random.Generator
    stage_index: int = -1
    last_obs: np.ndarray | None = None
    last_episode_starts: np.ndarray | None = None
    collecting: bool = False  # False: waiting for the rollout boundary (or retired)
    retired: bool = False
    final: tuple | None = None  # (Long2018State, records), made when the seed retires
    n_updates: int = 0  # SB3's _n_updates: epochs over rollouts
    num_timesteps: int = 0
    records: list = field(default_factory=list)
    stages_meta: list = field(default_factory=list)

    @property
    def stage(self):
        return self.stages[self.stage_index]


class SeedBatchedLong2018:
    """S seeds of the long2018-ppo baseline, trained in lockstep (module docstring)."""

    def __init__(self, env_config: EnvConfig, seeds: list[int], episodes: int,
                 config: Long2018Config, envs_per_seed: int):  # fmt: skip
        # one thread from here on: the orthogonal init (a QR factorization) rounds
        # differently on two threads
        configure_cpu()
        checked = [check_run(s, episodes, envs_per_seed) for s in seeds]
        self.seeds = [c[0] for c in checked]
        self.episodes, self.envs_per_seed = checked[0][1], checked[0][2]
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"long2018: seeds repeat: {seeds}")
        self.env_config, self.config = env_config, config
        self.n_layers = len(config.hidden)
        self.runs = [SeedRun(k, s, stage_plan(env_config, config, self.episodes, s),
                             torch.Generator(), np.random.default_rng(s))
                     for k, s in enumerate(self.seeds)]  # fmt: skip
        self.stage_envs: list[StageEnv | None] = [None] * len(self.runs[0].stages)
        first = self._stage_env(0)
        self.n_envs = first.m * first.n_avs  # SB3's sub-envs per seed: copies x AVs
        self.n_steps = max(2, math.ceil(config.rollout_steps / self.n_envs))
        self.obs_dim = env_config.obs_dim
        self.flat, self.layout = self._initial_weights()
        self.params = self.layout.views(self.flat)  # name -> (S, *shape) views
        self.flat_grad = torch.zeros_like(self.flat)
        self.grads = self.layout.views(self.flat_grad)
        self.optimizer = SeedAdam(self.flat, [run.stages[0].learning_rate for run in self.runs])
        self.rollouts = 0  # lockstep rollouts collected
        # each seed's losses of its latest minibatch, under SB3's log names (not in snapshots)
        self.last_losses = {name: np.full(len(self.runs), np.nan)
                            for name in ("policy_gradient_loss", "value_loss", "entropy_loss")}  # fmt: skip
        for run in self.runs:
            self._enter_stage(run)

    # -- setup ------------------------------------------------------------------------
    def _stage_env(self, index: int) -> StageEnv:
        """Stage ``index``'s env, built when the first seed enters it."""
        if self.stage_envs[index] is None:
            stages = [run.stages[index] for run in self.runs]
            self.stage_envs[index] = StageEnv(stages[0].env_config, self.envs_per_seed,
                                              [s.env_seed_base for s in stages], self.config.reward)  # fmt: skip
        return self.stage_envs[index]

    def _initial_weights(self) -> tuple[torch.Tensor, ParamLayout]:
        rows, layout = [], None
        for run in self.runs:
            named, rng_state = initial_policy(self.obs_dim, self.config, run.seed)
            run.action_gen.set_state(rng_state)
            layout = ParamLayout.of(named)
            rows.append(layout.row(named))
        return torch.stack(rows), layout

    def _enter_stage(self, run: SeedRun) -> None:
        """Next stage: its env copies start, the stage's learning rate; SB3's
        ``set_env(force_reset=True)`` then ``learn(reset_num_timesteps=False)``."""
        k = run.slot
        run.stage_index += 1
        steps_before = sum(m["env_steps"] for m in run.stages_meta)
        run.last_obs = self._stage_env(run.stage_index).enter(k, steps_before)
        run.last_episode_starts = np.ones(self.n_envs, dtype=bool)
        self.optimizer.set_lr(k, run.stage.learning_rate)
        run.collecting = True

    def _finish_stage(self, run: SeedRun) -> None:
        k, stage = run.slot, run.stage
        env = self.stage_envs[run.stage_index]
        run.records += env.records[k][: stage.episodes]
        run.stages_meta.append({
            "stage": stage.number, "scenario": stage.env_config.scenario,
            "scenario_fields": stage.env_config.built_scenario.fields_dict(),
            "episodes": stage.episodes, "env_steps": int(env.env_steps[k]),
            "learning_rate": stage.learning_rate, "env_seeds": env.seed_env_seeds[k],
            "ppo_epochs_so_far": run.n_updates,
        })  # fmt: skip
        env.leave(k)
        run.collecting = False

    # -- the loop ---------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return all(run.retired for run in self.runs)

    def train(self, on_seed_done=None, on_rollout=None) -> list[tuple[Long2018State, list[dict]]]:
        """Run every seed to its budget; (state, records) per seed, in seed order (None
        for a seed that had retired before a :meth:`restore`).
        ``on_seed_done(seed, state, records)`` is called as each seed retires,
        ``on_rollout(episodes)`` after each rollout with each seed's episodes so far."""
        while not self.done:
            self.advance(on_seed_done)
            if on_rollout is not None and not self.done:
                on_rollout(self.episodes_done())
        return [run.final for run in self.runs]

    def advance(self, on_seed_done=None) -> None:
        """One lockstep rollout and update of every seed still collecting; seeds at the
        end of a stage first start their next one or retire (``on_seed_done`` as in
        :meth:`train`)."""
        configure_cpu()
        with global_random_state_kept(), flushed_denormals():
            self._rollout_boundary(on_seed_done)
            rows = [k for k, run in enumerate(self.runs) if run.collecting]
            if not rows:  # every seed has retired
                return
            buffer = self._collect(rows)
            complete = [k for k in rows if self.runs[k].collecting]  # a stage may end
            if complete:
                self._learn(buffer, rows, complete)
            self.rollouts += 1

    def episodes_done(self) -> list[int]:
        """Each seed's finished training episodes (both stages), at most its budget."""
        return [len(self.records_so_far(k)) for k in range(len(self.runs))]

    def records_so_far(self, k: int) -> list[dict]:
        """Seed k's finished training episodes, in order (the last ones of a stage past
        its budget left out, as the seed's final records leave them)."""
        run = self.runs[k]
        env = self.stage_envs[run.stage_index] if run.stage_index >= 0 else None
        running = env.records[k][: run.stage.episodes] if env is not None and env.member[k] else []
        return (run.records + running)[: self.episodes]

    def _rollout_boundary(self, on_seed_done) -> None:
        for run in self.runs:
            if run.collecting or run.retired:
                continue
            if run.stage_index + 1 < len(run.stages):
                self._enter_stage(run)
            else:
                run.retired = True
                run.final = self._final_state(run)  # inside train: actor_mlp draws
                if on_seed_done is not None:
                    on_seed_done(run.seed, *run.final)

    # -- collection -------------------------------------------------------------------
    def _collect(self, rows: list[int]) -> dict[str, np.ndarray]:
        """n_steps steps of every seed in ``rows``: SB3's ``collect_rollouts``."""
        s, t, e, d = len(rows), self.n_steps, self.n_envs, self.obs_dim
        buffer = {
            "obs": np.zeros((s, t, e, d), np.float32), "actions": np.zeros((s, t, e, 3), np.float32),
            "rewards": np.zeros((s, t, e), np.float32), "episode_starts": np.zeros((s, t, e), np.float32),
            "values": np.zeros((s, t, e), np.float32), "log_probs": np.zeros((s, t, e), np.float32),
            "live": np.zeros((s, t, e), bool), "last_values": np.zeros((s, e), np.float32),
            "last_dones": np.zeros((s, e), bool),
        }  # fmt: skip
        index = torch.as_tensor(rows)
        params = self.layout.views(self.flat.index_select(0, index))
        log_std = params["log_std"]
        for step in range(t):
            obs = torch.as_tensor(np.stack([self.runs[k].last_obs for k in rows]))
            with torch.no_grad():
                mean, values = mean_and_value(params, obs, self.n_layers)
                noise = torch.stack([self._action_noise(self.runs[k]) for k in rows])
                actions = mean + noise * gaussian_scale(mean, log_std)
                log_probs = gaussian_log_prob(actions, mean, log_std)
            outcome = self._step_envs(rows, actions.numpy())
            for j, k in enumerate(rows):
                run = self.runs[k]
                if run.collecting:
                    stepped = [part[k] for part in outcome[run.stage_index]]
                    self._record_step(run, j, step, buffer, params, actions[j].numpy(),
                                      values[j], log_probs[j], *stepped)  # fmt: skip
        for j, k in enumerate(rows):
            run = self.runs[k]
            if run.collecting:
                obs = torch.as_tensor(run.last_obs).unsqueeze(0)
                with torch.no_grad():
                    buffer["last_values"][j] = value_only(_row(params, j), obs, self.n_layers)[0]
                buffer["last_dones"][j] = run.last_episode_starts
        return buffer

    def _action_noise(self, run: SeedRun) -> torch.Tensor:
        """The standard normals SB3's ``Normal.rsample`` draws; none once the seed
        has stopped collecting (SB3 draws nothing after ``learn`` returns)."""
        if not run.collecting:
            return torch.zeros((self.n_envs, 3))
        return torch.empty((self.n_envs, 3)).normal_(generator=run.action_gen)

    def _step_envs(self, rows: list[int], actions: np.ndarray) -> dict[int, tuple]:
        """One step of every stage env with seeds in it; seed k's actions (``rows[j]``:
        ``actions[j]``) clipped to the box as SB3 clips them. Returns, per stage
        index, (obs, rewards, dones, time-outs), arrays (S, E A, ...)."""
        outcome = {}
        for index, env in enumerate(self.stage_envs):
            if env is None or not env.member.any():
                continue
            full = np.zeros((len(self.runs), self.n_envs, 3), dtype=np.float32)
            for j, k in enumerate(rows):
                if env.member[k]:
                    full[k] = np.clip(actions[j], ACTION_LOW, ACTION_HIGH)
            outcome[index] = env.step(full)
        return outcome

    def _record_step(self, run: SeedRun, j, step, buffer, params, actions, values, log_probs,
                     new_obs, rewards, dones, timed_out) -> None:  # fmt: skip
        """What SB3's ``collect_rollouts`` does after ``env.step`` for one seed."""
        run.num_timesteps += self.n_envs
        env = self.stage_envs[run.stage_index]
        k = run.slot
        if len(env.records[k]) >= run.stage.episodes:  # SB3's callback stops learn here
            self._finish_stage(run)
            return
        for idx in np.flatnonzero(dones & timed_out):  # bootstrap through time-outs (SB3 #633)
            obs = torch.as_tensor(new_obs[idx]).view(1, 1, -1)  # one at a time, as SB3
            with torch.no_grad():
                terminal_value = value_only(_row(params, j), obs, self.n_layers)[0, 0]
            rewards[idx] += (self.config.gamma * terminal_value).numpy()
        buffer["obs"][j, step] = run.last_obs
        buffer["actions"][j, step] = actions
        buffer["rewards"][j, step] = rewards
        buffer["episode_starts"][j, step] = run.last_episode_starts
        buffer["values"][j, step] = values.numpy()
        buffer["log_probs"][j, step] = log_probs.numpy()
        buffer["live"][j, step] = env.live[k]
        run.last_obs, run.last_episode_starts = new_obs.copy(), dones.copy()

    # -- learning ---------------------------------------------------------------------
    def _learn(self, buffer: dict[str, np.ndarray], collected: list[int], rows: list[int]):
        """SB3's ``compute_returns_and_advantage`` then ``PPO.train`` for each seed in
        ``rows`` (those of ``collected``, the buffer's seeds, whose rollouts are complete)."""
        slot = [collected.index(k) for k in rows]
        data = _flatten({key: buffer[key][slot] for key in buffer}, self.config)
        k_rows = np.asarray(rows)
        for _epoch in range(self.config.n_epochs):
            batches = [self._minibatch_order(self.runs[k], data["live"][j])
                       for j, k in enumerate(rows)]  # fmt: skip
            for b in range(max(len(x) for x in batches)):
                have = [j for j, x in enumerate(batches) if b < len(x)]
                self._minibatch_step(data, [batches[j][b] for j in have], np.asarray(have),
                                     k_rows[have])  # fmt: skip
            for k in rows:
                self.runs[k].n_updates += 1

    def _minibatch_order(self, run: SeedRun, live: np.ndarray) -> list[np.ndarray]:
        """The minibatches of an epoch: one permutation of all entries,
        the live ones kept, cut into batch_size pieces."""
        order = run.minibatch_rng.permutation(len(live))
        order = order[live[order]]
        size = self.config.batch_size
        return [order[start : start + size] for start in range(0, len(order), size)]

    def _minibatch_step(self, data, pieces, local: np.ndarray, seeds: np.ndarray) -> None:
        """One gradient step of every seed in ``seeds`` on its minibatch ``pieces``
        (index arrays into that seed's rows of ``data``, ``local`` the seed's place
        in ``data``); pieces may differ in length (the last of an epoch): padded
        entries are masked out of every sum."""
        cfg = self.config
        width = max(len(p) for p in pieces)
        index = np.zeros((len(pieces), width), dtype=np.int64)
        mask = np.zeros((len(pieces), width), dtype=bool)
        for j, piece in enumerate(pieces):
            index[j, : len(piece)], mask[j, : len(piece)] = piece, True
        at = (torch.as_tensor(local)[:, None], torch.as_tensor(index))
        batch = {key: value[at] for key, value in data.items() if key != "live"}
        m = torch.as_tensor(mask, dtype=torch.float32)
        n = m.sum(1)
        every = len(seeds) == len(self.runs)  # seeds are sorted: then they are 0..S-1
        rows = torch.as_tensor(seeds)
        leaves = {name: (view if every else view.index_select(0, rows)).detach().requires_grad_()
                  for name, view in self.params.items()}  # fmt: skip
        mean, values = mean_and_value(leaves, batch["obs"], self.n_layers)
        log_prob = gaussian_log_prob(batch["actions"], mean, leaves["log_std"])
        adv = _normalized(batch["advantages"], m, n)
        ratio = torch.exp(log_prob - batch["old_log_prob"])
        clipped = torch.clamp(ratio, 1 - cfg.clip_range, 1 + cfg.clip_range)
        policy_loss = -(torch.min(adv * ratio, adv * clipped) * m).sum(1) / n
        value_loss = (((batch["returns"] - values) ** 2) * m).sum(1) / n
        entropy = (0.5 + 0.5 * math.log(2 * math.pi) + leaves["log_std"]).sum(1)  # per entry
        loss = policy_loss + cfg.ent_coef * (-entropy) + cfg.vf_coef * value_loss
        for name, value in (("policy_gradient_loss", policy_loss), ("value_loss", value_loss),
                            ("entropy_loss", -entropy)):  # fmt: skip
            self.last_losses[name][seeds] = value.detach().numpy()
        # seeds do not mix: d(sum of losses) / d(seed s's weights) = d loss_s / d(...)
        grads = torch.autograd.grad(loss.sum(), list(leaves.values()))
        for name, grad in zip(leaves, grads, strict=True):
            if every:
                self.grads[name].copy_(grad)
            else:
                self.grads[name].index_copy_(0, rows, grad)
        self._clip_gradients(rows, every)
        self.optimizer.step(self.flat_grad, seeds)

    def _clip_gradients(self, rows: torch.Tensor, every: bool) -> None:
        """``clip_grad_norm_(max_grad_norm)`` per seed, over all of its gradients."""
        grad = self.flat_grad if every else self.flat_grad.index_select(0, rows)
        total_norm = torch.linalg.vector_norm(grad, dim=1, keepdim=True)
        coef = torch.clamp(self.config.max_grad_norm / (total_norm + CLIP_EPS), max=1.0)
        if every:
            self.flat_grad.mul_(coef)
        else:
            self.flat_grad.index_copy_(0, rows, grad * coef)

    # -- checkpoints ------------------------------------------------------------------
    @property
    def step_count(self) -> int:
        """Rollouts done (a checkpoint's name)."""
        return self.rollouts

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must have been made from to be restored here (JSON)."""
        env = self.env_config
        return json.loads(json.dumps({
            "seeds": self.seeds, "episodes": self.episodes, "envs_per_seed": self.envs_per_seed,
            "config": dataclasses.asdict(self.config), "scenario": env.scenario,
            "mode": env.mode, "n_avs": env.n_avs, "fields": env.built_scenario.fields_dict(),
        }))  # fmt: skip

    def snapshot(self) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, torch.Tensor]]:
        """Everything that evolves, between two rollouts (call it from ``on_rollout``):
        (arrays, JSON, tensors), for :meth:`restore`. Restored into a trainer built
        with the same arguments, training goes on bit for bit as if never stopped (the
        group keeps its size, so its batched kernels round as before)."""
        arrays: dict[str, np.ndarray] = {}
        stages = []
        for i, env in enumerate(self.stage_envs):
            stage_arrays, stage_meta = _stage_snapshot(i, env) if env is not None else ({}, None)
            arrays |= stage_arrays
            stages.append(stage_meta)
        obs_shape = (len(self.runs), self.n_envs, self.obs_dim)
        arrays["last_obs"] = np.zeros(obs_shape, np.float32)
        arrays["last_episode_starts"] = np.zeros(obs_shape[:2], bool)
        for run in self.runs:
            if run.last_obs is not None:
                arrays["last_obs"][run.slot] = run.last_obs
                arrays["last_episode_starts"][run.slot] = run.last_episode_starts
        runs = [{
            "stage_index": run.stage_index, "collecting": run.collecting, "retired": run.retired,
            "n_updates": run.n_updates, "num_timesteps": run.num_timesteps,
            "records": run.records, "stages_meta": run.stages_meta,
            "minibatch_rng": run.minibatch_rng.bit_generator.state,
            "has_obs": run.last_obs is not None,
        } for run in self.runs]  # fmt: skip
        meta = {"identity": self.identity(), "rollouts": self.rollouts, "runs": runs,
                "stages": stages}  # fmt: skip
        return {k: np.ascontiguousarray(v) for k, v in arrays.items()}, meta, self._tensors()

    def _tensors(self) -> dict[str, torch.Tensor]:
        """Weights, every seed's Adam moments and step count, action-noise streams."""
        moments = torch.zeros((2, *self.flat.shape))
        steps = torch.full((len(self.runs),), -1.0)  # -1: the seed has not stepped yet
        for s, row in enumerate(self.optimizer.rows):
            state = self.optimizer.torch.state.get(row)
            if state:
                moments[0, s], moments[1, s] = state["exp_avg"], state["exp_avg_sq"]
                steps[s] = state["step"]
        return {
            "flat": self.flat.detach().clone(), "adam.exp_avg": moments[0],
            "adam.exp_avg_sq": moments[1], "adam.step": steps,
            "action_gen": torch.stack([run.action_gen.get_state() for run in self.runs]),
        }  # fmt: skip

    @torch.no_grad()
    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any],
                tensors: dict[str, torch.Tensor]) -> None:  # fmt: skip
        """Continue from a :meth:`snapshot` of a trainer built with the same arguments
        (else ``ValueError`` naming what differs). Seeds that had retired stay retired;
        their ``final`` is not kept (it was handed to ``on_seed_done`` when they did)."""
        mine = self.identity()
        for key, value in meta["identity"].items():
            if mine.get(key) != value:
                raise ValueError(f"it holds another run ({key}: {value!r}, not {mine.get(key)!r})")
        self.flat.copy_(_shaped(tensors, "flat", self.flat))
        moments = [_shaped(tensors, f"adam.{k}", self.flat) for k in ("exp_avg", "exp_avg_sq")]
        steps = _shaped(tensors, "adam.step", self.flat[:, 0])
        gens = tensors["action_gen"]
        for s, row in enumerate(self.optimizer.rows):
            self.optimizer.torch.state.pop(row, None)
            if steps[s] >= 0:
                self.optimizer.torch.state[row] = {
                    "step": steps[s].clone(), "exp_avg": moments[0][s].clone(),
                    "exp_avg_sq": moments[1][s].clone(),
                }  # fmt: skip
        for i, stage in enumerate(meta["stages"]):
            if stage is not None:
                self._restore_stage_env(i, arrays, stage)
        for run, saved in zip(self.runs, meta["runs"], strict=True):
            run.stage_index, run.collecting = int(saved["stage_index"]), bool(saved["collecting"])
            run.retired, run.final = bool(saved["retired"]), None
            run.n_updates, run.num_timesteps = int(saved["n_updates"]), int(saved["num_timesteps"])
            run.records, run.stages_meta = list(saved["records"]), list(saved["stages_meta"])
            run.minibatch_rng.bit_generator.state = saved["minibatch_rng"]
            run.action_gen.set_state(gens[run.slot].to(torch.uint8).clone())
            run.last_obs = arrays["last_obs"][run.slot].copy() if saved["has_obs"] else None
            run.last_episode_starts = arrays["last_episode_starts"][run.slot].copy()
            self.optimizer.set_lr(run.slot, run.stage.learning_rate)
        self.rollouts = int(meta["rollouts"])

    def _restore_stage_env(self, i: int, arrays: dict[str, np.ndarray], stage: dict) -> None:
        env = self._stage_env(i)
        if not env.started:
            env.start()
        prefix = f"stage{i}.env."
        env.batched.restore({k[len(prefix):]: v for k, v in arrays.items()
                             if k.startswith(prefix)}, stage["env"])  # fmt: skip
        for name in ("member", "env_steps", "step_offset", "episode_return", "long_return", "live"):
            setattr(env, name, matching_copy(arrays, f"stage{i}.{name}", getattr(env, name)))
        term = f"stage{i}.term."
        env.term_sums = {
            k[len(term) :]: np.array(v) for k, v in arrays.items() if k.startswith(term)
        }
        env.records = [list(r) for r in stage["records"]]
        if len(env.records) != env.n_seeds:
            raise ValueError(
                f"stage {i} has records of {len(env.records)} seeds, need {env.n_seeds}"
            )

    # -- results ----------------------------------------------------------------------
    def policy_state(self, s: int) -> dict[str, torch.Tensor]:
        """Seed s's weights as SB3's ``policy.state_dict()``."""
        return dict(zip(self.layout.names, self.layout.sb3(self.flat[s]), strict=True))

    def _final_state(self, run: SeedRun) -> tuple[Long2018State, list[dict]]:
        s = run.slot
        policy = self.policy_state(s)
        meta = run_meta(self.config, self.env_config, run.seed, self.envs_per_seed,
                        run.stages_meta, run.num_timesteps, self.n_steps)  # fmt: skip
        actor = actor_from_policy(self.obs_dim, self.config.hidden, policy)
        optimizer = self.optimizer.sb3_state_dict(s, self.layout)
        return Long2018State(meta, actor.state_dict(), policy, optimizer), run.records


def _stage_snapshot(i: int, env: StageEnv) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Stage env ``i``'s arrays (keys ``stage{i}.``) and JSON, for a group snapshot."""
    env_arrays, env_meta = env.batched.snapshot()
    own = {"member": env.member, "env_steps": env.env_steps, "step_offset": env.step_offset,
           "episode_return": env.episode_return, "long_return": env.long_return,
           "live": env.live}  # fmt: skip
    own |= {f"term.{name}": total for name, total in env.term_sums.items()}
    arrays = {f"stage{i}.env.{k}": v for k, v in env_arrays.items()}
    arrays |= {f"stage{i}.{k}": v for k, v in own.items()}
    return arrays, {"env": env_meta, "records": env.records}


def _shaped(tensors: dict[str, torch.Tensor], name: str, like: torch.Tensor) -> torch.Tensor:
    """``tensors[name]`` if it has the shape and dtype of ``like``."""
    value = tensors[name]
    if (
        not isinstance(value, torch.Tensor)
        or value.shape != like.shape
        or value.dtype != like.dtype
    ):
        raise ValueError(f"{name!r} is not a {like.dtype} tensor of shape {list(like.shape)}")
    return value


def _row(params: dict[str, torch.Tensor], j: int) -> dict[str, torch.Tensor]:
    return {name: v[j : j + 1] for name, v in params.items()}


def _flatten(buffer: dict[str, np.ndarray], config: Long2018Config) -> dict[str, torch.Tensor]:
    """GAE (SB3's ``compute_returns_and_advantage``, vectorized over seeds and
    sub-envs), then each seed's entries in SB3's ``swap_and_flatten`` order (sub-env
    major) as tensors."""
    values, rewards, starts = buffer["values"], buffer["rewards"], buffer["episode_starts"]
    advantages = np.zeros_like(values)
    last_gae = np.zeros_like(values[:, 0])
    gamma, lam = config.gamma, config.gae_lambda
    n_steps = values.shape[1]
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            non_terminal = 1.0 - buffer["last_dones"].astype(np.float32)
            next_values = buffer["last_values"]
        else:
            non_terminal = 1.0 - starts[:, step + 1]
            next_values = values[:, step + 1]
        delta = rewards[:, step] + gamma * next_values * non_terminal - values[:, step]
        last_gae = delta + gamma * lam * non_terminal * last_gae
        advantages[:, step] = last_gae
    returns = advantages + values

    def flat(a: np.ndarray) -> np.ndarray:  # (S, T, E, ...) -> (S, E * T, ...)
        a = a.swapaxes(1, 2)
        return a.reshape(a.shape[0], a.shape[1] * a.shape[2], *a.shape[3:])

    out = {"obs": buffer["obs"], "actions": buffer["actions"], "old_log_prob": buffer["log_probs"],
           "advantages": advantages, "returns": returns}  # fmt: skip
    tensors = {key: torch.as_tensor(flat(value)) for key, value in out.items()}
    tensors["live"] = flat(buffer["live"])
    return tensors


def _normalized(adv: torch.Tensor, m: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """SB3's per-minibatch (adv - mean) / (std + 1e-8), std unbiased, over the unmasked
    entries; a minibatch of one is left as it is (SB3 skips it too)."""
    mean = (adv * m).sum(1, keepdim=True) / n.unsqueeze(1)
    var = (((adv - mean) ** 2) * m).sum(1, keepdim=True) / (n.unsqueeze(1) - 1).clamp(min=1)
    normalized = (adv - mean) / (var.sqrt() + ADV_EPS)
    return torch.where((n > 1).unsqueeze(1), normalized, adv)


def train_long2018(
    env_config: EnvConfig, seeds: list[int], episodes: int,
    config: Long2018Config | None = None, envs_per_seed: int = 1,
) -> list[tuple[Long2018State, list[dict]]]:  # fmt: skip
    """Train ``seeds`` at once for ``episodes`` copy episodes each (stage 1 and stage 2
    together; each stage stops at its budget, dropping its unfinished rollout); per
    seed, in ``seeds`` order, (state, one record per episode, stage 1's first:
    ``episode_record``'s keys, ``return`` the env's own reward summed over AVs, and
    ``long2018_return``)."""
    trainer = SeedBatchedLong2018(env_config, list(seeds), episodes,
                                  config or Long2018Config(), envs_per_seed)  # fmt: skip
    return trainer.train()
