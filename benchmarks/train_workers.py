"""``safeplan train --seeds 0-9`` as one process against ``--workers 2`` (the seeds
split over two processes), side by side in one run: wall time.

One process trains its seeds seed-batched on one torch thread, so on a 2-core machine
it leaves a core idle; ``--workers 2`` gives each core a share of the seeds. Both
train the same runs (a seed's differ only by batched-matmul rounding), so the wall
times compare the same work. The two are timed in turns (``--repeats`` pairs), on the mixed
scenario with 2 AVs and 2 CVs as in ``reproduce``, for ``--episodes`` episodes per seed.
Each split run also reports its processes' own training times: a share lasts as long
as its seeds' episodes, which differ by seed, so the split is only as fast as its
slowest share (and each process spends seconds importing torch first).

    python benchmarks/train_workers.py            # -> benchmarks/results/train_workers.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from safeplan.experiments.train import TrainSpec, run_training

RESULTS = Path(__file__).parent / "results" / "train_workers.json"


def timed(spec: TrainSpec) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_training(Path(tmp) / "run", spec)
        wall = time.perf_counter() - start
        done = json.loads((Path(tmp) / "run" / "done.json").read_text())
        parts = [json.loads(f.read_text()) for f in sorted(Path(tmp).glob("run/parts/*/done.json"))]
    # parts: each process's training time and batched env steps (start-up excluded)
    return {"wall_s": wall, "env_steps": done["env_steps"], "parts": parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30, help="episodes per seed")
    parser.add_argument("--repeats", type=int, default=2, help="pairs timed in turns")
    args = parser.parse_args()
    base = TrainSpec(scenario="mixed", mode="cooperative", n_avs=2, episodes=args.episodes,
                     seeds=tuple(range(10)), fields={"n_cvs": 2})  # fmt: skip
    runs: dict[int, list[dict]] = {1: [], 2: []}
    for _ in range(args.repeats):
        for workers in (1, 2):
            row = timed(dataclasses.replace(base, workers=workers))
            runs[workers].append(row)
            parts = ", ".join(f"{p['wall_s']:.1f} s" for p in row["parts"])
            print(f"workers {workers}: {row['wall_s']:.1f} s ({parts or 'one group'})", flush=True)
    wall = {w: float(np.median([r["wall_s"] for r in rows])) for w, rows in runs.items()}
    result = {
        "machine": platform.platform(), "cpus": os.cpu_count(), "episodes": args.episodes,
        "seeds": 10, "scenario": "mixed, 2 AVs, 2 CVs", "runs": runs,
        "median_wall_s": wall, "speedup_workers_2_over_1": wall[1] / wall[2],
    }  # fmt: skip
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(f"--workers 2 over one process: {wall[1] / wall[2]:.2f}x  -> {RESULTS}")


if __name__ == "__main__":
    main()
