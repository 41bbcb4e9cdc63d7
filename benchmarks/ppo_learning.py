"""Does the seed-batched long2018-ppo baseline learn as SB3's PPO does? The same seeds
trained by both (``agents.ppo`` all at once, ``agents.long2018`` one SB3
run per seed), under ``reproduce``'s protocol (``mixed``, 2 CVs, 4 env copies per
seed, the default Long2018Config), then compared as two samples of runs.

Both start from the same weights and noise (tests/agents/test_ppo_vs_sb3.py), but
the batched kernels round differently, and PPO runs amplify rounding: after a few
updates two runs of one seed are as different as two seeds. So the comparison is of
distributions across seeds, not seed by seed: per trainer the mean (95% bootstrap
interval over seeds) of the first and last 50-episode block's AV collisions and of
the held-out collision rate (``reproduce``'s evaluation episodes), the difference
batched - SB3 with its interval, and a permutation test's two-sided p-value.

    python benchmarks/ppo_learning.py [--n-avs 1] [--episodes 500] [--seeds 10-19]
                                      [--workers 2] [--eval-episodes 200]
                                      # -> benchmarks/results/ppo_learning[_TAG].json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from report import header
from safeplan.agents.long2018 import Long2018Policy
from safeplan.agents.ppo import train_long2018
from safeplan.envs import EnvConfig
from safeplan.experiments.evaluate import run_policy
from safeplan.experiments.train import parse_seeds
from safeplan.seeds import EVAL_SEED
from sb3_long2018 import train_sb3_long2018

RESULTS = Path(__file__).parent / "results"
ENVS_PER_SEED = 4
SCENARIO, N_CVS = "mixed", 2
RESAMPLES = 10_000
STATS_SEED = 0


def env_config(n_avs: int) -> EnvConfig:
    return EnvConfig.make(SCENARIO, mode="cooperative", n_avs=n_avs, n_cvs=N_CVS)


def run_summary(state, records, n_avs: int, block: int, eval_episodes: int) -> dict:
    """One run: AV collisions per training block and the held-out collision rate."""
    collisions = np.array([r["av_collisions"] for r in records])
    n_blocks = len(collisions) // block
    per_block = collisions[: n_blocks * block].reshape(n_blocks, block).sum(axis=1)
    held_out = run_policy(Long2018Policy(state), SCENARIO, eval_episodes, EVAL_SEED,
                          n_avs=n_avs, n_cvs=N_CVS)  # fmt: skip
    return {
        "seed": int(state.meta["seed"]),
        "block_collisions": per_block.tolist(),
        "transitions": int(state.meta["num_timesteps"]),
        "held_out_collision_rate": float(held_out.collided.mean()),
    }


def train_sb3(seed: int, n_avs: int, episodes: int, eval_episodes: int) -> dict:
    start = time.perf_counter()
    state, records = train_sb3_long2018(env_config(n_avs), seed, episodes, None, ENVS_PER_SEED)
    summary = run_summary(state, records, n_avs, episodes // 10, eval_episodes)
    return summary | {"wall_s": time.perf_counter() - start}


def train_batched(seeds: list[int], n_avs: int, episodes: int, eval_episodes: int) -> list:
    start = time.perf_counter()
    runs = train_long2018(env_config(n_avs), seeds, episodes, None, ENVS_PER_SEED)
    wall_s = time.perf_counter() - start
    block = episodes // 10
    return [run_summary(s, r, n_avs, block, eval_episodes) | {"group_wall_s": wall_s}
            for s, r in runs]  # fmt: skip


def mean_interval(values: np.ndarray, rng: np.random.Generator) -> list[float]:
    draws = rng.choice(values, size=(RESAMPLES, len(values))).mean(axis=1)
    return [float(values.mean()), *np.quantile(draws, [0.025, 0.975]).tolist()]


def compare(batched: np.ndarray, sb3: np.ndarray, rng: np.random.Generator) -> dict:
    """Batched - SB3: difference of means with an unpaired bootstrap interval, and a
    permutation test of 'same distribution' (two-sided, on the difference of means)."""
    diff = batched.mean() - sb3.mean()
    boot = (rng.choice(batched, size=(RESAMPLES, len(batched))).mean(axis=1)
            - rng.choice(sb3, size=(RESAMPLES, len(sb3))).mean(axis=1))  # fmt: skip
    pooled = np.concatenate([batched, sb3])
    perm = rng.permuted(np.broadcast_to(pooled, (RESAMPLES, len(pooled))), axis=1)
    perm_diff = perm[:, : len(batched)].mean(axis=1) - perm[:, len(batched) :].mean(axis=1)
    p_value = float((np.abs(perm_diff) >= abs(diff) - 1e-12).mean())
    return {
        "batched": mean_interval(batched, rng),
        "sb3": mean_interval(sb3, rng),
        "difference": [float(diff), *np.quantile(boot, [0.025, 0.975]).tolist()],
        "permutation_p": p_value,
    }


def metrics(runs: list[dict]) -> dict[str, np.ndarray]:
    return {
        "first_block_collisions": np.array([r["block_collisions"][0] for r in runs], float),
        "last_block_collisions": np.array([r["block_collisions"][-1] for r in runs], float),
        "held_out_collision_rate": np.array([r["held_out_collision_rate"] for r in runs]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-avs", type=int, default=1)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seeds", default="10-19", help="e.g. 10-19 or 0,3,5")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--tag", default="", help="suffix of the results file")
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    common = (args.n_avs, args.episodes, args.eval_episodes)
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        batched_job = pool.submit(train_batched, seeds, *common)  # the longest job first
        sb3_jobs = [pool.submit(train_sb3, seed, *common) for seed in seeds]
        batched = batched_job.result()
        sb3 = [job.result() for job in sb3_jobs]
    rng = np.random.default_rng(STATS_SEED)
    batched_m, sb3_m = metrics(batched), metrics(sb3)
    result = {
        **header("ppo_learning"), "torch": torch.__version__, "n_avs": args.n_avs,
        "episodes_per_seed": args.episodes, "seeds": seeds, "envs_per_seed": ENVS_PER_SEED,
        "eval_episodes": args.eval_episodes, "wall_s": time.perf_counter() - start,
        "comparison": {name: compare(batched_m[name], sb3_m[name], rng) for name in batched_m},
        "runs": {"seed_batched": batched, "sb3": sb3},
    }  # fmt: skip
    print_table(result)
    path = RESULTS / f"ppo_learning{'_' + args.tag if args.tag else ''}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")


def print_table(result: dict) -> None:
    print(f"{len(result['seeds'])} seeds, {result['n_avs']} AV, "
          f"{result['episodes_per_seed']} episodes; wall {result['wall_s']:.0f} s")  # fmt: skip
    print(f"{'metric':26s} {'seed-batched':>22s} {'SB3':>22s} {'batched - SB3':>24s}  perm p")
    for name, row in result["comparison"].items():
        cells = [f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for m, lo, hi in
                 (row["batched"], row["sb3"], row["difference"])]  # fmt: skip
        print(f"{name:26s} {cells[0]:>22s} {cells[1]:>22s} {cells[2]:>24s}  "
              f"{row['permutation_p']:.3f}")  # fmt: skip
    for trainer, runs in result["runs"].items():
        last = [r["block_collisions"][-1] for r in runs]
        print(f"{trainer}: last-block collisions per seed {last}")


if __name__ == "__main__":
    main()
