"""What the per-weight work of a 10-seed DDPG update costs: fused Adam (actor and
critic), the Polyak update of the targets, and, for scale, a plain copy of as many
floats (the machine's memory bandwidth). These three touch every weight of every seed
once or more per update, whatever the batch, so on a machine with little memory
bandwidth they take a fixed share of the update that no matmul tuning removes.

Side by side in one run, 1 and 2 torch threads, median of repeats (wall ms):

    python benchmarks/weight_traffic.py      # -> benchmarks/results/weight_traffic.json
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import torch

from report import header
from safeplan.agents.ddpg import SeedBatchedDDPG, preset

RESULTS = Path(__file__).parent / "results" / "weight_traffic.json"
SEEDS = 10
CASES = {"pendulum (obs 3, 1 action)": (3, 1, "symmetric"), "driving (obs 78, 3 actions)": (78, 3, "driving")}  # fmt: skip


def median_ms(fn, repeats: int = 7, calls: int = 20) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls * 1e3)
    return statistics.median(times)


def measure(obs_dim: int, act_dim: int, squash: str, threads: int) -> dict:
    torch.set_num_threads(threads)
    learner = SeedBatchedDDPG(preset("default"), obs_dim, list(range(SEEDS)), act_dim, squash)
    weights = list(learner.actor.parameters()) + list(learner.critic.parameters())
    gen = torch.Generator().manual_seed(0)
    for w in weights:
        w.grad = 1e-3 * torch.randn(w.shape, generator=gen)
    n = sum(w.numel() for w in weights)
    source, target = torch.ones(n), torch.zeros(n)

    def adam() -> None:
        learner.actor_opt.step()
        learner.critic_opt.step()

    return {
        "threads": threads,
        "weights": n,
        "fused_adam_ms": median_ms(adam),
        "polyak_ms": median_ms(learner._soft_update),
        "copy_ms": median_ms(lambda: target.copy_(source)),
    }


def main() -> None:
    rows = []
    for name, (obs_dim, act_dim, squash) in CASES.items():
        for threads in (1, 2):
            row = {"case": name, **measure(obs_dim, act_dim, squash, threads)}
            row["copy_gb_per_s"] = 2 * 4 * row["weights"] / (row["copy_ms"] * 1e-3) / 1e9
            rows.append(row)
            print(json.dumps(row))
    torch.set_num_threads(1)
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({**header("weight_traffic"), "torch": torch.__version__,
                                   "seeds": SEEDS, "rows": rows}, indent=2) + "\n")  # fmt: skip
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
