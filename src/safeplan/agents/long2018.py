"""The ``long2018-ppo`` baseline: Long et al. 2018, "Towards optimally decentralized
multi-robot collision avoidance via deep reinforcement learning" (ICRA 2018,
arXiv:1709.10082), adapted to highway emergencies, with Stable-Baselines3's PPO algorithm.

What is kept from Long et al.: ONE stochastic policy shared by every AV, each AV
acting on its own observation (decentralized execution), every AV's experience
pooled into one PPO update (centralized learning), a two-stage curriculum, and their
reward shape (progress to the goal, arrival bonus, collision penalty, penalty on large
steering).

The trainer is :mod:`safeplan.agents.ppo`: SB3's PPO algorithm per seed, with
several seeds' weights stacked in one process (``safeplan train --algo long2018-ppo``,
``safeplan reproduce``); ``benchmarks/sb3_long2018.py`` trains with SB3's ``PPO``
itself, the outside reference it is compared with (``tests/agents/test_ppo_vs_sb3.py``,
``benchmarks/ppo_learning.py``). This module holds what the trainer and the policy
share: the configuration, the curriculum, the trained state, its checkpoint file and
the policy that acts from it.

Reward: :mod:`safeplan.envs.long2018_reward` (Long et al. eq. 4-7, the road's end as
the goal). The env's own multi-objective reward is not used for learning; it is
logged as ``return``.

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

Seeding, per seed s: the initial weights are drawn as SB3's ``PPO(seed=s)`` draws
them (torch's generator seeded s, then each layer's default and orthogonal init), and
the action noise goes on from that stream; the minibatch shuffles draw from
``default_rng(s)``; env copy k is seeded ``1000 s + k`` in stage 2 (the DDPG trainer's
episodes) and ``1000 s + 500 + k`` in stage 1; one thread (``configure_cpu()``), and
denormals flushed to zero while learning (``cpu.flushed_denormals``). The caller's
global generators are left as they were. Same seed, same weights on CPU (tested).

Checkpoints hold tensors and JSON only (``format`` "safeplan-ppo", ``version`` 1),
read with ``torch.load(weights_only=True)``; :class:`Long2018Policy` acts with a plain
torch MLP rebuilt from them (the Gaussian mean, clipped to the action box). Neither
training nor acting needs SB3, and SB3's ``PPO.load`` (which unpickles) is never used.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from safeplan.agents.checkpoint import MAX_WIDTH, CheckpointError, save_tensors
from safeplan.agents.policy import Policy
from safeplan.envs import EnvConfig
from safeplan.envs.long2018_reward import Long2018Reward
from safeplan.errors import ConfigError
from safeplan.seeds import ENV_SEED_STRIDE
from safeplan.sim import make_scenario
from safeplan.sim.params import check_range, whole
from safeplan.sim.step import ACTION_HIGH, ACTION_LOW

FORMAT = "safeplan-ppo"
VERSION = 1
POLICY_NAME = "long2018-ppo"
STAGE1_SEED_OFFSET = ENV_SEED_STRIDE // 2  # stage-1 copy k of seed s: 1000 s + 500 + k
MAX_ENVS_PER_SEED = STAGE1_SEED_OFFSET  # keeps the two stages' env seeds apart


# -- configuration -------------------------------------------------------------------
CONFIG_RANGES = {  # allowed [low, high] of Long2018Config's plain number fields
    "gamma": (0.0, 1.0), "gae_lambda": (0.0, 1.0), "clip_range": (1e-3, 10.0),
    "ent_coef": (0.0, 10.0), "vf_coef": (0.0, 100.0), "max_grad_norm": (1e-3, 1e3),
    "log_std_init": (-10.0, 5.0), "stage1_fraction": (0.0, 0.95),
}  # fmt: skip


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


# -- a trained run ----------------------------------------------------------------------
@dataclass
class Long2018State:
    """A trained policy: JSON-able ``meta``, the plain actor MLP's state dict, the
    policy's state dict in SB3's ``ActorCriticPolicy`` layout (actor, critic, log std)
    and its Adam state in the layout of that policy's optimizer."""

    meta: dict[str, Any]
    actor: dict[str, torch.Tensor]
    policy: dict[str, torch.Tensor]
    optimizer: dict[str, Any]


@contextlib.contextmanager
def global_random_state_kept():
    """Training draws from torch's global generator (the layers' initial weights, as
    SB3 draws them); the caller's program finds Python's, NumPy's and torch's global
    generators as it left them."""
    python_state, numpy_state = random.getstate(), np.random.get_state()  # noqa: NPY002
    torch_state = torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(python_state)
        np.random.set_state(numpy_state)  # noqa: NPY002
        torch.set_rng_state(torch_state)


def check_run(seed: int, episodes: int, envs_per_seed: int) -> tuple[int, int, int]:
    """A seed's run settings, checked (one line naming the bad one) and made ints."""
    for name, value, high in (("seed", seed, 2**31 // ENV_SEED_STRIDE - 1),
                              ("episodes", episodes, 10**9),
                              ("envs_per_seed", envs_per_seed, MAX_ENVS_PER_SEED)):  # fmt: skip
        check_range("long2018", name, value, 0 if name == "seed" else 1, high)
    return (whole("long2018", "seed", seed), whole("long2018", "episodes", episodes),
            whole("long2018", "envs_per_seed", envs_per_seed))  # fmt: skip


def run_meta(
    config, env_config: EnvConfig, seed, envs_per_seed, stages, num_timesteps: int, n_steps: int
) -> dict:
    """A trained seed's ``meta`` (JSON), as its checkpoint holds it."""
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
        "num_timesteps": int(num_timesteps),
        "n_steps": int(n_steps),
    }


def actor_from_policy(obs_dim: int, hidden, policy: dict[str, torch.Tensor]) -> nn.Sequential:
    """The plain actor (:func:`actor_mlp`) holding the policy MLP and action head of a
    policy state dict (named as SB3's ``ActorCriticPolicy`` names its parameters)."""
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
