"""What one periodic checkpoint of a reproduce-sized DDPG group costs: 10 seeds, 2 AVs,
``mixed``, ``default`` preset, the replay rings full (200k transitions per seed, as
for most of a 500-episode 2-AV run), written as ``np.savez_compressed`` (zlib) and as
``np.savez`` (raw), side by side in one run, then loaded back.

The rings are filled by repeating the transitions of a short real run, so the data
compress like the simulator's own (many exact zeros from empty observation slots);
repeats lie megabytes apart, beyond zlib's 32 kB window, so they do not help it.

    python benchmarks/checkpoint_cost.py      # -> benchmarks/results/checkpoint_cost.json
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from report import header
from safeplan.agents.trainer import Trainer
from safeplan.experiments.train import TrainSpec

RESULTS = Path(__file__).parent / "results" / "checkpoint_cost.json"
SCRATCH = Path(__file__).parent / "results" / ".checkpoint_cost_scratch.npz"
SEEDS, WARMUP_STEPS = 10, 300


def full_trainer() -> Trainer:
    spec = TrainSpec(scenario="mixed", mode="cooperative", n_avs=2, seeds=tuple(range(SEEDS)))
    trainer = Trainer(spec.env_config(), list(spec.seeds), spec.ddpg_config(),
                      spec.envs_per_seed, spec.sharing, spec.share_every_steps,
                      episodes=spec.episodes)  # fmt: skip
    trainer.run(stop_after_steps=WARMUP_STEPS)
    replay = trainer.replay
    for name in ("obs", "next_obs", "action", "reward", "terminal", "agent"):
        rings = getattr(replay, name)
        for seed in range(SEEDS):
            real = rings[seed, : replay.size[seed]]
            reps = -(-replay.capacity // len(real))
            rings[seed] = np.concatenate([real] * reps)[: replay.capacity]
    replay.size[:] = replay.capacity
    return trainer


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(arrays: dict, writer) -> dict:
    write_s = timed(lambda: writer(SCRATCH, **arrays))
    size_mb = SCRATCH.stat().st_size / 1e6

    def load() -> None:
        with np.load(SCRATCH, allow_pickle=False) as data:
            for key in data.files:
                data[key]

    load_s = timed(load)
    SCRATCH.unlink()
    return {"write_s": write_s, "load_s": load_s, "file_mb": size_mb}


def main() -> None:
    torch.set_num_threads(1)
    arrays, _meta, _tensors = full_trainer().snapshot()
    raw_mb = sum(a.nbytes for a in arrays.values()) / 1e6
    rows = {"savez_compressed": measure(arrays, np.savez_compressed),
            "savez": measure(arrays, np.savez)}  # fmt: skip
    ratio = rows["savez_compressed"]["write_s"] / rows["savez"]["write_s"]
    result = {**header("checkpoint_cost"), "seeds": SEEDS, "n_avs": 2,
              "arrays_mb": raw_mb, "rows": rows, "write_ratio_compressed_over_raw": ratio}  # fmt: skip
    print(json.dumps(result, indent=2))
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
