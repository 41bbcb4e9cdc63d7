"""``safeplan train --seeds 0-9`` as one process on one thread, on two threads
(``--threads 2``) and split over two processes (``--workers 2``), side by side in one
run: wall time.

One process on one thread leaves a core of a 2-core machine idle. ``--threads 2``
lets torch split each batched matmul over both cores; the env steps and the Python
between them stay on one. ``--workers 2`` gives each core a share of the seeds. All
three train the same runs (a split seed's differ only by batched-matmul rounding), so
the wall times compare the same work. They are timed in turns (``--repeats`` rounds),
on the mixed scenario with 2 AVs and 2 CVs as in ``reproduce``, for ``--episodes``
episodes per seed. Each split run also reports its processes' own training times: a
share lasts as long as its seeds' episodes, which differ by seed, so the split is only
as fast as its slowest share (and each process spends seconds importing torch first).
Whether the two-thread run's final actors equal the one-thread run's bit for bit is
reported too (MKL does not promise it across thread counts).

    python benchmarks/train_workers.py            # -> benchmarks/results/train_workers.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from report import header
from safeplan.experiments.train import TrainSpec, run_training

RESULTS = Path(__file__).parent / "results" / "train_workers.json"


SETUPS = {"one process": {}, "threads 2": {"threads": 2}, "workers 2": {"workers": 2}}


def actors(run: Path) -> list:
    from safeplan.agents.checkpoint import load_learner

    return [[p.detach() for p in load_learner(f / "final.pt").actor.parameters()]
            for f in sorted(run.glob("seed_*"))]  # fmt: skip


def timed(spec: TrainSpec) -> tuple[dict, list]:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_training(Path(tmp) / "run", spec)
        wall = time.perf_counter() - start
        done = json.loads((Path(tmp) / "run" / "done.json").read_text())
        parts = [json.loads(f.read_text()) for f in sorted(Path(tmp).glob("run/parts/*/done.json"))]
        weights = actors(Path(tmp) / "run")
    # parts: each process's training time and batched env steps (start-up excluded)
    return {"wall_s": wall, "env_steps": done["env_steps"], "parts": parts}, weights


def same_bits(a: list, b: list) -> bool:
    return all(torch.equal(x, y) for seed_a, seed_b in zip(a, b, strict=True)
               for x, y in zip(seed_a, seed_b, strict=True))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30, help="episodes per seed")
    parser.add_argument("--repeats", type=int, default=2, help="rounds timed in turns")
    args = parser.parse_args()
    base = TrainSpec(scenario="mixed", mode="cooperative", n_avs=2, episodes=args.episodes,
                     seeds=tuple(range(10)), fields={"n_cvs": 2})  # fmt: skip
    timed(dataclasses.replace(base, episodes=1))  # compile the env kernels first, untimed
    runs: dict[str, list[dict]] = {name: [] for name in SETUPS}
    weights: dict[str, list] = {}
    for _ in range(args.repeats):
        for name, change in SETUPS.items():
            row, weights[name] = timed(dataclasses.replace(base, **change))
            runs[name].append(row)
            parts = ", ".join(f"{p['wall_s']:.1f} s" for p in row["parts"])
            print(f"{name}: {row['wall_s']:.1f} s ({parts or 'one group'})", flush=True)
    wall = {name: float(np.median([r["wall_s"] for r in rows])) for name, rows in runs.items()}
    speedup = {name: wall["one process"] / wall[name] for name in SETUPS}
    result = {
        **header("train_workers"), "cpus": os.cpu_count(), "episodes": args.episodes,
        "seeds": 10, "scenario": "mixed, 2 AVs, 2 CVs", "runs": runs,
        "median_wall_s": wall, "speedup_over_one_process": speedup,
        "threads_2_same_actors_as_1_thread": same_bits(weights["one process"],
                                                       weights["threads 2"]),
    }  # fmt: skip
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    for name in ("threads 2", "workers 2"):
        print(f"{name} over one process: {speedup[name]:.2f}x")
    print(
        f"threads 2, same actors as one thread: {result['threads_2_same_actors_as_1_thread']}"
        f"  -> {RESULTS}"
    )


if __name__ == "__main__":
    main()
