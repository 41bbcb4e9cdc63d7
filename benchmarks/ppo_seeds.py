"""The long2018-ppo baseline trained seed-batched (``agents.ppo``: S seeds
in one process, weights stacked) against SB3's PPO one seed at a time, the way it
was trained before: side by side in one run, the same protocol (``mixed``, 2 CVs,
default Long2018Config, 4 env copies per seed), the same episode budget per seed.

Seeds spend their episodes in different numbers of transitions (a seed that survives
runs longer episodes), so the figure compared is env transitions per second of wall
time: SB3's over its seeds in turn, the batched trainer's over all its seeds at once.

    python benchmarks/ppo_seeds.py [--n-avs 1] [--episodes 300] [--seeds 10] [--sb3-seeds 2]
                                   # -> benchmarks/results/ppo_seeds.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
import torch._dynamo  # fused Adam imports it on first use: here, out of the timing

from report import header
from safeplan.agents.ppo import train_long2018
from safeplan.envs import EnvConfig
from sb3_long2018 import train_sb3_long2018

RESULTS = Path(__file__).parent / "results" / "ppo_seeds.json"
ENVS_PER_SEED = 4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-avs", type=int, default=1)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--seeds", type=int, default=10, help="trained at once, batched")
    parser.add_argument("--sb3-seeds", type=int, default=2, help="trained in turn by SB3")
    args = parser.parse_args()
    env = EnvConfig.make("mixed", mode="cooperative", n_avs=args.n_avs, n_cvs=2)
    sb3_s, sb3_transitions = 0.0, 0
    for seed in range(args.sb3_seeds):
        start = time.perf_counter()
        state, _ = train_sb3_long2018(env, seed, args.episodes, None, ENVS_PER_SEED)
        sb3_s += time.perf_counter() - start
        sb3_transitions += state.meta["num_timesteps"]
    start = time.perf_counter()
    runs = train_long2018(env, list(range(args.seeds)), args.episodes, None, ENVS_PER_SEED)
    batched_s = time.perf_counter() - start
    batched_transitions = [state.meta["num_timesteps"] for state, _ in runs]
    sb3_rate, batched_rate = sb3_transitions / sb3_s, sum(batched_transitions) / batched_s
    result = {
        **header("ppo_seeds"), "torch": torch.__version__, "n_avs": args.n_avs,
        "episodes_per_seed": args.episodes,
        "sb3": {"seeds": args.sb3_seeds, "wall_s": sb3_s, "transitions": sb3_transitions,
                "transitions_per_s": sb3_rate},
        "seed_batched": {"seeds": args.seeds, "wall_s": batched_s,
                         "transitions": batched_transitions, "transitions_per_s": batched_rate},
        "speedup": batched_rate / sb3_rate,
    }  # fmt: skip
    print(json.dumps(result, indent=2))
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
