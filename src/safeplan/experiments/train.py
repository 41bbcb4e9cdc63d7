"""``safeplan train``: seed-batched DDPG / TD3 training into one run folder per seed.

``OUT/seed_K/`` holds ``config.json`` (everything the run was made from, resolved),
``progress.csv`` (one row per training episode: return, each reward term, collisions,
chain collisions, mean delta-v, min TTC, arrival) and ``final.pt`` (the seed's learner,
a tensors-only checkpoint).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from pathlib import Path

from safeplan.agents.checkpoint import save_learner
from safeplan.agents.ddpg import preset
from safeplan.agents.trainer import train
from safeplan.envs import EnvConfig
from safeplan.errors import ConfigError


def parse_seeds(text: str) -> list[int]:
    """``"3"``, ``"0-9"`` or ``"1,4,7"`` -> a list of distinct seeds."""
    try:
        seeds: list[int] = []
        for part in text.split(","):
            low, _, high = part.strip().partition("-")
            seeds.extend(range(int(low), int(high) + 1) if high else [int(low)])
    except ValueError:
        raise ConfigError(f"--seeds: give N, A-B or A,B,C (whole numbers), got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ConfigError(f"--seeds: need distinct non-negative seeds, got {text!r}")
    return seeds


def run_training(
    out: Path, scenario: str, mode: str, n_avs: int, episodes: int, seeds: list[int],
    preset_name: str, td3: bool, envs_per_seed: int, **fields,
) -> list[Path]:  # fmt: skip
    env_config = EnvConfig.make(scenario, mode=mode, n_avs=n_avs, **fields)
    config = preset(preset_name, td3=td3)
    started = time.perf_counter()
    _, log = train(
        env_config,
        seeds,
        env_steps=0,
        config=config,
        envs_per_seed=envs_per_seed,
        episodes=episodes,
    )
    wall = time.perf_counter() - started
    folders = []
    for slot, seed in enumerate(seeds):
        folder = Path(out) / f"seed_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        resolved = {
            "scenario": scenario, "mode": mode, "n_avs": n_avs, "episodes": episodes, "seed": seed,
            "seeds_trained_together": seeds, "envs_per_seed": envs_per_seed, "preset": preset_name,
            "ddpg": dataclasses.asdict(config), "scenario_fields": env_config.built_scenario.fields_dict(),
            "reward": dataclasses.asdict(env_config.reward), "wall_s": wall,
        }  # fmt: skip
        (folder / "config.json").write_text(json.dumps(resolved, indent=2) + "\n")
        rows = log.records[slot][:episodes]
        with open(folder / "progress.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=["episode", *rows[0].keys()])
            writer.writeheader()
            for k, row in enumerate(rows):
                writer.writerow({"episode": k, **row})
        save_learner(log.final[slot], folder / "final.pt")
        folders.append(folder)
    return folders
