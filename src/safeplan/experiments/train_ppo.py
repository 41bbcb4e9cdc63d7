"""``safeplan train --algo long2018-ppo``: the Long et al. 2018 PPO baseline into one
run folder per seed, the layout of :mod:`safeplan.experiments.train`.

``OUT/seed_K/`` holds ``config.json`` (the resolved run, ``"algo": "long2018-ppo"``,
the PPO config and both stages), ``progress.csv`` (one row per training episode, stage
1's first: the DDPG runs' columns, with ``return`` the env's own reward, plus
``long2018_return``, the reward PPO learned from) and ``final.pt`` (a ``safeplan-ppo``
tensors-only checkpoint). The seeds train together, seed-batched
(:mod:`safeplan.agents.ppo`: per seed, SB3's PPO algorithm); each seed's
folder is written when that seed finishes; ``OUT/progress.json`` holds each seed's
episodes so far.

With ``checkpoint_every`` the group's whole state is written, between two rollouts,
each time its slowest seed has finished that many more episodes
(``OUT/checkpoints/``, as ``safeplan train`` writes them: arrays, JSON and tensors,
nothing pickled); ``resume=True`` continues from the last one and, the training
being deterministic and the group the same, ends with the same weights and records
as if it had never stopped. The checkpoints are removed when the group ends.

``safeplan train --algo long2018-ppo`` goes through :func:`run_ppo_training`: it
writes ``OUT/train.json`` (a :class:`PPOTrainSpec`, ``"algo": "long2018-ppo"``) and
checkpoints every ``--checkpoint-every`` episodes, so ``safeplan train --resume OUT``
continues it as it does a DDPG run.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safeplan.agents.checkpoint import CheckpointError
from safeplan.agents.long2018 import POLICY_NAME, Long2018Config, save_long2018
from safeplan.agents.ppo import SeedBatchedLong2018
from safeplan.envs import EnvConfig
from safeplan.errors import ConfigError
from safeplan.experiments.locks import folder_lock
from safeplan.experiments.train import (
    CHECKPOINT_EVERY,
    CheckpointFormat,
    check_group_counts,
    latest_checkpoint,
    load_checkpoint,
    load_group_spec,
    next_checkpoint_at,
    read_checkpoint_meta,
    save_checkpoint,
    spec_from_json,
    write_train_json,
)

PPO_CHECKPOINT = CheckpointFormat("safeplan-ppo-group", 1, (1,), "safeplan PPO group")


@dataclass(frozen=True)
class PPOTrainSpec:
    """Everything a PPO baseline group is made from (``train.json``)."""

    scenario: str = "sudden-slowdown"
    mode: str = "cooperative"
    n_avs: int = 1
    episodes: int = 500
    seeds: tuple[int, ...] = (0,)
    envs_per_seed: int = 4
    checkpoint_every: int = CHECKPOINT_EVERY  # episodes of the slowest seed between checkpoints
    fields: dict[str, Any] = field(default_factory=dict)  # scenario fields (of stage 2)
    ppo: dict[str, Any] = field(default_factory=dict)  # Long2018Config settings, but reward

    def __post_init__(self) -> None:
        """Every check that can fail, before anything is written or trained."""
        check_group_counts(self)
        for option, given in (("--set", self.fields), ("long2018", self.ppo)):
            if not isinstance(given, dict):
                raise ConfigError(f"{option}: must be FIELD=VALUE settings, got {given!r}")
        self.env_config()  # a bad scenario, mode or field fails here
        self.ppo_config()

    def env_config(self) -> EnvConfig:
        return EnvConfig.make(self.scenario, mode=self.mode, n_avs=self.n_avs, **self.fields)

    def ppo_config(self) -> Long2018Config:
        known = sorted(f.name for f in dataclasses.fields(Long2018Config) if f.name != "reward")
        for key in sorted(set(self.ppo) - set(known)):
            raise ConfigError(f"long2018: unknown setting {key!r}; valid: {', '.join(known)}")
        return Long2018Config(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in self.ppo.items()})  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return {"algo": POLICY_NAME, **dataclasses.asdict(self), "seeds": list(self.seeds)}

    @staticmethod
    def from_json(data: dict[str, Any]) -> PPOTrainSpec:
        return spec_from_json(PPOTrainSpec, data, tag_keys=frozenset({"algo"}))


def load_ppo_spec(out: Path) -> PPOTrainSpec:
    return load_group_spec(out, PPOTrainSpec.from_json, POLICY_NAME, "PPO")


def run_ppo_training(
    out: Path, spec: PPOTrainSpec | None = None, resume: bool = False
) -> list[Path]:
    """Train the group ``spec`` into ``OUT`` (writing ``train.json`` first) or, with
    ``resume``, continue the one ``OUT/train.json`` describes from its last checkpoint
    (a finished group is left as it is); returns the seed folders."""
    out = Path(out)
    if resume:
        load_ppo_spec(out)  # "no run here" before a lock file is made
    elif spec is None:
        raise ValueError("run_ppo_training: give a spec, or resume=True")
    with folder_lock(out, "--resume" if resume else "--out"):
        if resume:
            spec = load_ppo_spec(out)
        elif (out / "train.json").exists():
            raise ConfigError(f"--out {out}: already holds a run; resume it with --resume {out}")
        elif any(out.glob("seed_*/final.pt")):  # a run of before train.json; never overwritten
            raise ConfigError(f"--out {out}: holds finished runs; use another --out")
        else:
            write_train_json(out, spec)
        return run_long2018_training(
            out, spec.scenario, spec.mode, spec.n_avs, spec.episodes, list(spec.seeds),
            spec.envs_per_seed, ppo_config=spec.ppo_config(),
            checkpoint_every=spec.checkpoint_every, resume=resume, **spec.fields,
        )  # fmt: skip


def run_long2018_training(
    out: Path, scenario: str, mode: str, n_avs: int, episodes: int, seeds: list[int],
    envs_per_seed: int, *, ppo_config: Long2018Config | None = None,
    checkpoint_every: int | None = None, resume: bool = False, **fields,
) -> list[Path]:  # fmt: skip
    """Train the seeds together; returns the run folders (in ``seeds`` order).
    ``fields``: scenario fields of stage 2 (the scenario asked for). ``resume``: go on
    from ``OUT``'s last checkpoint (its group: ``seeds`` or some of them), or, without
    one, train the seeds not finished yet."""
    out = Path(out)
    env_config = EnvConfig.make(scenario, mode=mode, n_avs=n_avs, **fields)
    config = ppo_config or Long2018Config()
    checkpoint = latest_checkpoint(out) if resume else None
    finished = [s for s in seeds if (out / f"seed_{s}" / "final.pt").is_file()]
    if finished and not resume:  # a finished run is never overwritten
        raise ConfigError(
            f"--out {out}: seed_{finished[0]} holds a finished run; use another --out"
        )
    if checkpoint is not None:  # the group that was training (maybe a resumed smaller one)
        group = _checkpoint_group(checkpoint, seeds)
    else:
        group = [s for s in seeds if s not in finished]
    if not group:
        return [out / f"seed_{seed}" for seed in seeds]
    trainer = SeedBatchedLong2018(env_config, group, episodes, config, envs_per_seed)
    wall_before = (
        0.0 if checkpoint is None else load_checkpoint(trainer, checkpoint, PPO_CHECKPOINT)
    )
    started = time.perf_counter()

    def write_seed(seed: int, state, records: list[dict]) -> None:
        folder = out / f"seed_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        resolved = {
            "algo": POLICY_NAME, "scenario": scenario, "mode": mode, "n_avs": n_avs,
            "episodes": episodes, "seed": seed, "seeds_trained_together": group,
            "envs_per_seed": envs_per_seed, "long2018": dataclasses.asdict(config),
            "stages": state.meta["stages"], "n_steps": state.meta["n_steps"],
            "scenario_fields": env_config.built_scenario.fields_dict(),
            "reward": dataclasses.asdict(env_config.reward),
            # the group's, until this seed ended
            "wall_s": wall_before + time.perf_counter() - started,
        }  # fmt: skip
        (folder / "config.json").write_text(json.dumps(resolved, indent=2) + "\n")
        _write_progress(folder / "progress.csv", records[:episodes])
        save_long2018(folder / "final.pt", state)  # last: a folder with final.pt is complete

    next_checkpoint = None
    if checkpoint_every is not None:
        next_checkpoint = next_checkpoint_at(min(trainer.episodes_done()), checkpoint_every)

    def after_rollout(episodes_done: list[int]) -> None:
        nonlocal next_checkpoint
        tmp = out / ".progress.json.tmp"  # for `safeplan reproduce`'s status
        tmp.write_text(json.dumps({"seeds": group, "episodes": episodes_done}))
        tmp.replace(out / "progress.json")
        if next_checkpoint is not None and min(episodes_done) >= next_checkpoint:
            save_checkpoint(trainer, out, wall_before + time.perf_counter() - started,
                            PPO_CHECKPOINT)  # fmt: skip
            while next_checkpoint <= min(episodes_done):
                next_checkpoint += checkpoint_every

    out.mkdir(parents=True, exist_ok=True)
    trainer.train(on_seed_done=write_seed, on_rollout=after_rollout)
    shutil.rmtree(out / "checkpoints", ignore_errors=True)  # the finals are what remains
    return [out / f"seed_{seed}" for seed in seeds]


def _checkpoint_group(folder: Path, seeds: list[int]) -> list[int]:
    """The seeds a PPO group checkpoint holds, which must be among ``seeds``."""
    meta = read_checkpoint_meta(folder, PPO_CHECKPOINT)
    try:
        group = [int(s) for s in meta["identity"]["seeds"]]
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"checkpoint {folder}: trainer.json is damaged") from None
    if not set(group) <= set(seeds):
        raise CheckpointError(f"checkpoint {folder}: holds seeds {group}, not among {list(seeds)}")
    return group


def _write_progress(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["episode", *rows[0].keys()])
        writer.writeheader()
        for k, row in enumerate(rows):
            writer.writerow({"episode": k, **row})
