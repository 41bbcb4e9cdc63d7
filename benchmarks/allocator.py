"""What keeping freed memory (``safeplan.agents.cpu.keep_freed_memory``) saves in real
training: 10 seeds of Pendulum DDPG at batch 32 on one thread, glibc's default
allocator settings against safeplan's, in fresh processes run in alternating pairs (so
that a shared machine's drift hits both alike). Each process trains past the warm-up,
then times ``--steps`` env steps (one update each) and counts its minor page faults.

    python benchmarks/allocator.py [--pairs 4] [--steps 200]
                                  # -> benchmarks/results/allocator.json
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "allocator.json"
SEEDS = 10
BATCH = 32


def child(setting: str, steps: int) -> dict:
    """One timed training run in this process; ``setting`` is "default" or "kept"."""
    import torch

    from safeplan.agents import cpu

    if setting == "default":
        cpu.keep_freed_memory = lambda: False  # configure_cpu then leaves glibc as it is
    sys.path.insert(0, str(Path(__file__).parent))
    from ddpg_vs_sb3 import WARMUP, safeplan_config
    from safeplan.agents.gym_trainer import GymTrainer

    trainer = GymTrainer("Pendulum-v1", list(range(SEEDS)), safeplan_config(BATCH))
    torch.set_num_threads(1)
    trainer.run(WARMUP + 20)
    before = resource.getrusage(resource.RUSAGE_SELF)
    start = time.process_time()
    trainer.run(steps)
    cpu_s = time.process_time() - start
    after = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "setting": setting,
        "ms_per_step": 1e3 * cpu_s / steps,
        "page_faults_per_step": (after.ru_minflt - before.ru_minflt) / steps,
        "kernel_ms_per_step": 1e3 * (after.ru_stime - before.ru_stime) / steps,
    }


def run_child(setting: str, steps: int) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--child", setting, "--steps", str(steps)],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return json.loads(out.stdout.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200, help="timed env steps per process")
    parser.add_argument("--child", choices=("default", "kept"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.steps)))
        return
    runs = []
    for pair in range(args.pairs):
        order = ("default", "kept") if pair % 2 == 0 else ("kept", "default")
        for setting in order:
            runs.append(run_child(setting, args.steps))
            print(json.dumps(runs[-1]))
    by = {s: [r for r in runs if r["setting"] == s] for s in ("default", "kept")}
    ratios = [
        d["ms_per_step"] / k["ms_per_step"] for d, k in zip(by["default"], by["kept"], strict=True)
    ]
    from report import header  # torch only after the children ran

    summary = {
        **header("allocator"),
        "case": f"Pendulum-v1, {SEEDS} seeds at once, batch {BATCH}, 1 thread, CPU time",
        "speedup_kept_vs_default_per_pair": ratios,
        "speedup_median": float(np.median(ratios)),
        "page_faults_per_step_median": {
            s: float(np.median([r["page_faults_per_step"] for r in rs])) for s, rs in by.items()
        },
        "runs": runs,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "runs"}, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
