"""``safeplan train --algo long2018-ppo``: the Long et al. 2018 PPO baseline into one
run folder per seed, the layout of :mod:`safeplan.experiments.train`.

``OUT/seed_K/`` holds ``config.json`` (the resolved run, ``"algo": "long2018-ppo"``,
the PPO config and both stages), ``progress.csv`` (one row per training episode, stage
1's first: the DDPG runs' columns, with ``return`` the env's own reward, plus
``long2018_return``, the reward PPO learned from) and ``final.pt`` (a ``safeplan-ppo``
tensors-only checkpoint). The seeds train together, seed-batched
(:mod:`safeplan.agents.long2018_seeds`: per seed, SB3's PPO algorithm); each seed's
folder is written when that seed finishes, so a run killed midway keeps the seeds
already done; ``OUT/progress.json`` holds each seed's episodes so far.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from pathlib import Path

from safeplan.agents.long2018 import POLICY_NAME, Long2018Config, save_long2018
from safeplan.agents.long2018_seeds import SeedBatchedLong2018
from safeplan.envs import EnvConfig
from safeplan.errors import ConfigError


def run_long2018_training(
    out: Path, scenario: str, mode: str, n_avs: int, episodes: int, seeds: list[int],
    envs_per_seed: int, *, ppo_config: Long2018Config | None = None, **fields,
) -> list[Path]:  # fmt: skip
    """Train the seeds together; returns the run folders (in ``seeds`` order).
    ``fields``: scenario fields of stage 2 (the scenario asked for)."""
    env_config = EnvConfig.make(scenario, mode=mode, n_avs=n_avs, **fields)
    config = ppo_config or Long2018Config()
    for seed in seeds:  # a finished run is never overwritten
        if (Path(out) / f"seed_{seed}" / "final.pt").is_file():
            raise ConfigError(f"--out {out}: seed_{seed} holds a finished run; use another --out")
    trainer = SeedBatchedLong2018(env_config, list(seeds), episodes, config, envs_per_seed)
    started = time.perf_counter()
    folders: dict[int, Path] = {}

    def write_seed(seed: int, state, records: list[dict]) -> None:
        folder = Path(out) / f"seed_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        resolved = {
            "algo": POLICY_NAME, "scenario": scenario, "mode": mode, "n_avs": n_avs,
            "episodes": episodes, "seed": seed, "seeds_trained_together": list(seeds),
            "envs_per_seed": envs_per_seed, "long2018": dataclasses.asdict(config),
            "stages": state.meta["stages"], "n_steps": state.meta["n_steps"],
            "scenario_fields": env_config.built_scenario.fields_dict(),
            "reward": dataclasses.asdict(env_config.reward),
            "wall_s": time.perf_counter() - started,  # the group's, until this seed ended
        }  # fmt: skip
        (folder / "config.json").write_text(json.dumps(resolved, indent=2) + "\n")
        _write_progress(folder / "progress.csv", records[:episodes])
        save_long2018(folder / "final.pt", state)  # last: a folder with final.pt is complete
        folders[seed] = folder

    def write_progress(episodes: list[int]) -> None:  # for `safeplan reproduce`'s status
        tmp = Path(out) / ".progress.json.tmp"
        tmp.write_text(json.dumps({"seeds": list(seeds), "episodes": episodes}))
        tmp.replace(Path(out) / "progress.json")

    Path(out).mkdir(parents=True, exist_ok=True)
    trainer.train(on_seed_done=write_seed, on_rollout=write_progress)
    return [folders[seed] for seed in seeds]


def _write_progress(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["episode", *rows[0].keys()])
        writer.writeheader()
        for k, row in enumerate(rows):
            writer.writerow({"episode": k, **row})
