"""The trainers a run group can hold, behind the one protocol the run layer
(:mod:`safeplan.experiments.train`) drives: DDPG / TD3 and the planner
(:class:`~safeplan.agents.trainer.Trainer`) and the ``long2018-ppo`` baseline
(:class:`~safeplan.agents.ppo.SeedBatchedLong2018`).

The run layer owns everything around the training: ``train.json``, the checkpoints
(a learner's ``snapshot()`` and ``restore()``, in the files of ``train.py``), the
progress rows, TensorBoard and the bar, ``final.pt`` as each seed ends, and
``config.json``. A learner only trains, a step at a time (:meth:`GroupLearner.advance`),
and says what it has done.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from safeplan.agents.checkpoint import save_learner
from safeplan.agents.long2018 import Long2018Config, save_long2018
from safeplan.agents.ppo import SeedBatchedLong2018
from safeplan.agents.trainer import Trainer
from safeplan.envs import EnvConfig

DDPG, PPO = "ddpg", "long2018-ppo"
ALGOS = (DDPG, PPO)


@dataclass(frozen=True)
class CheckpointFormat:
    """A checkpoint kind: its name in the files, the version written, the versions
    read, and what it is called in errors."""

    name: str
    version: int
    readable: tuple[int, ...]
    label: str


# version 2: which seeds still train (a version-1 run kept every seed to the end)
DDPG_CHECKPOINT = CheckpointFormat("safeplan-trainer", 2, (1, 2), "safeplan trainer")
PPO_CHECKPOINT = CheckpointFormat("safeplan-ppo-group", 1, (1,), "safeplan PPO group")

OnEpisode = Callable[[int, dict], None]  # (slot, progress row)


class GroupLearner(Protocol):
    """What the run layer needs of a seed-batched trainer."""

    checkpoint: CheckpointFormat
    step_count: int  # a checkpoint's name: env steps (DDPG) or rollouts (PPO) so far
    env_steps: int  # steps of the group's batched env so far (done.json)
    done: bool

    def advance(self, on_episode: OnEpisode, finals: list[Path]) -> None:
        """Train a little (one env step, one rollout); each episode that ends goes to
        ``on_episode``, each seed that reaches its budget is saved to ``finals[slot]``."""

    def records(self, slot: int) -> list[dict]:
        """Seed ``slot``'s finished training episodes so far, in order."""

    def losses(self, slot: int) -> dict[str, float]:
        """The seed's latest training losses, for TensorBoard (``train/NAME``)."""

    def resolved(self, slot: int) -> dict[str, Any]:
        """The learner's part of the seed's ``config.json``."""

    def snapshot(self) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, torch.Tensor]]:
        """The whole evolving state (arrays, JSON, tensors) between two ``advance``."""

    def restore(self, arrays: dict, meta: dict, tensors: dict) -> None:
        """Continue from a ``snapshot`` of a learner made from the same spec."""


def make_learner(spec, env_config: EnvConfig) -> GroupLearner:
    """The learner of a ``TrainSpec``, by its ``algo``."""
    return PPOGroup(spec, env_config) if spec.algo == PPO else DDPGGroup(spec, env_config)


class DDPGGroup:
    """DDPG / TD3 (and the planner preset): :class:`~safeplan.agents.trainer.Trainer`."""

    checkpoint = DDPG_CHECKPOINT

    def __init__(self, spec, env_config: EnvConfig):
        self.spec, self.config = spec, spec.ddpg_config()
        self.trainer = Trainer(
            env_config, list(spec.seeds), self.config, spec.envs_per_seed, spec.sharing,
            spec.share_every_steps, episodes=spec.episodes, threads=spec.threads,
        )  # fmt: skip

    @property
    def step_count(self) -> int:
        return self.trainer.step_count

    @property
    def env_steps(self) -> int:
        return self.trainer.step_count

    @property
    def done(self) -> bool:
        return self.trainer.done

    def advance(self, on_episode: OnEpisode, finals: list[Path]) -> None:
        def on_seed_done(slot: int, learner, layout: str) -> None:
            save_learner(learner, finals[slot], layout=layout)

        self.trainer.run(on_episode=on_episode, on_seed_done=on_seed_done, stop_after_steps=1)

    def records(self, slot: int) -> list[dict]:
        return self.trainer.records[slot][: self.spec.episodes]

    def losses(self, slot: int) -> dict[str, float]:
        slots = self.trainer.layout.slots_of_seed(slot)
        return {name: float(np.mean(v[slots])) for name, v in self.trainer.last_losses.items()}

    def resolved(self, slot: int) -> dict[str, Any]:
        spec = self.spec
        return {"preset": spec.preset, "sharing": spec.sharing,
                "share_every_steps": spec.share_every_steps,
                "ddpg": dataclasses.asdict(self.config)}  # fmt: skip

    def snapshot(self):
        return self.trainer.snapshot()

    def restore(self, arrays, meta, tensors) -> None:
        self.trainer.restore(arrays, meta, tensors)


class PPOGroup:
    """The ``long2018-ppo`` baseline: :class:`~safeplan.agents.ppo.SeedBatchedLong2018`,
    a rollout per ``advance``; a seed's rows reach ``on_episode`` after the rollout
    they end in."""

    checkpoint = PPO_CHECKPOINT

    def __init__(self, spec, env_config: EnvConfig):
        self.config: Long2018Config = spec.ppo_config()
        self.trainer = SeedBatchedLong2018(
            env_config, list(spec.seeds), spec.episodes, self.config, spec.envs_per_seed
        )
        self.slot_of = {seed: k for k, seed in enumerate(spec.seeds)}
        self.reported = [len(self.records(k)) for k in range(len(spec.seeds))]

    @property
    def step_count(self) -> int:
        return self.trainer.step_count

    @property
    def env_steps(self) -> int:  # the longest-running seed's (a seed's sub-envs step together)
        return max(run.num_timesteps for run in self.trainer.runs) // self.trainer.n_envs

    @property
    def done(self) -> bool:
        return self.trainer.done

    def advance(self, on_episode: OnEpisode, finals: list[Path]) -> None:
        def on_seed_done(seed: int, state, _records) -> None:
            save_long2018(finals[self.slot_of[seed]], state)

        self.trainer.advance(on_seed_done)
        for slot in range(len(self.reported)):
            rows = self.records(slot)
            for row in rows[self.reported[slot] :]:
                on_episode(slot, row)
            self.reported[slot] = len(rows)

    def records(self, slot: int) -> list[dict]:
        return self.trainer.records_so_far(slot)

    def losses(self, slot: int) -> dict[str, float]:
        losses = self.trainer.last_losses
        return {name: float(v[slot]) for name, v in losses.items() if not np.isnan(v[slot])}

    def resolved(self, slot: int) -> dict[str, Any]:
        return {"long2018": dataclasses.asdict(self.config),
                "stages": self.trainer.runs[slot].stages_meta,  # the stages done so far
                "n_steps": self.trainer.n_steps}  # fmt: skip

    def snapshot(self):
        return self.trainer.snapshot()

    def restore(self, arrays, meta, tensors) -> None:
        self.trainer.restore(arrays, meta, tensors)
        self.reported = [len(self.records(k)) for k in range(len(self.reported))]
