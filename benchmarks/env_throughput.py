"""Environment steps per second, all in one run with random actions.

1. One safeplan Gymnasium env against highway-env's ``highway-v0`` configured the same
   way: 4 and then 20 vehicles on the road, 10 Hz simulation and decisions (0.1 s per
   env step), continuous actions; env steps/s and the ratio.
2. The batched vector env at 1, 16 and 256 copies of the default scenario
   (sudden-slowdown, 2 CVs, 1 AV): agent-steps/s.
Writes benchmarks/results/env_throughput.json. highway-env is optional
(``pip install safeplan[bench]``); without it part 1 reports safeplan alone.

    python benchmarks/env_throughput.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import safeplan  # noqa: E402, F401
from safeplan.envs import BatchedEmergencyEnv  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "env_throughput.json"
VEHICLE_COUNTS = (4, 20)
VECTOR_COPIES = (1, 16, 256)


def timed_steps(env, seconds: float, sample) -> float:
    """Env steps per second (CPU time) over ``seconds``, resetting when an episode ends."""
    env.reset(seed=0)
    steps = 0
    start = time.process_time()
    while time.process_time() - start < seconds:
        for _ in range(20):
            _, _, term, trunc, _ = env.step(sample())
            steps += 1
            if term or trunc:
                env.reset()
    return steps / (time.process_time() - start)


def safeplan_single(vehicles: int, seconds: float) -> float:
    # a file of 20 cars must fit the 886 m road: tighter gaps than the default
    env = gym.make(
        "safeplan/SuddenSlowdown-v0", n_cvs=vehicles - 1, gap=(10.0, 20.0), brake_decel=0.0
    )
    rng = np.random.default_rng(0)
    return timed_steps(
        env, seconds, lambda: rng.uniform([-0.05, 0, 0], [0.05, 1, 0.2]).astype(np.float32)
    )


def highway_single(vehicles: int, seconds: float) -> float | None:
    try:
        import highway_env  # noqa: F401
    except ImportError:
        return None
    config = {
        "vehicles_count": vehicles - 1,  # plus the controlled vehicle
        "simulation_frequency": 10,
        "policy_frequency": 10,
        "action": {"type": "ContinuousAction"},
        "duration": 30,
        "offscreen_rendering": True,
    }
    env = gym.make("highway-v0", config=config)
    env.action_space.seed(0)
    return timed_steps(env, seconds, env.action_space.sample)


def vector_rate(copies: int, seconds: float) -> float:
    env = BatchedEmergencyEnv(num_envs=copies, scenario="sudden-slowdown")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 0
    start = time.process_time()
    while time.process_time() - start < seconds:
        for _ in range(10):
            env.step(rng.uniform([-0.05, 0, 0], [0.05, 1, 0.2], size=(copies, env.n_avs, 3)))
        steps += 10
    return steps * copies * env.n_avs / (time.process_time() - start)


def _ratio(row: dict) -> str:
    return "n/a" if row["ratio"] is None else f"{row['ratio']:.1f}x"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    single = []
    for vehicles in VEHICLE_COUNTS:
        ours = safeplan_single(vehicles, args.seconds)
        theirs = highway_single(vehicles, args.seconds)
        single.append({
            "vehicles": vehicles,
            "safeplan_steps_per_s": ours,
            "highway_env_steps_per_s": theirs,
            "ratio": None if theirs is None else ours / theirs,
        })  # fmt: skip
    vector = [
        {"num_envs": n, "agent_steps_per_s": vector_rate(n, args.seconds)} for n in VECTOR_COPIES
    ]
    print("single env, env steps per CPU second (0.1 s per step, random actions)")
    print(f"{'vehicles':>8} {'safeplan':>10} {'highway-env':>12} {'ratio':>7}")
    for row in single:
        theirs = row["highway_env_steps_per_s"]
        print(
            f"{row['vehicles']:>8} {row['safeplan_steps_per_s']:>10,.0f} "
            f"{'n/a' if theirs is None else f'{theirs:,.0f}':>12} "
            f"{_ratio(row):>7}"
        )
    print("vector env (sudden-slowdown, 1 AV), agent steps per CPU second")
    for row in vector:
        print(f"{row['num_envs']:>8} copies {row['agent_steps_per_s']:>12,.0f}")
    meta = {"python": platform.python_version(), "numpy": np.__version__, "seconds_per_case": args.seconds,
            "clock": "process_time (CPU seconds; steadier than wall time on a shared machine)"}  # fmt: skip
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps({"meta": meta, "single": single, "vector": vector}, indent=2) + "\n"
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
