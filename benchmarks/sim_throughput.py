"""Vehicle-steps per second of the batched simulator, single-threaded.

Cases (num_envs, num_vehicles) in {(1, 4), (64, 8), (1024, 8), (256, 64)} on the
sudden-slowdown scenario (n_avs = 1, the rest CVs), default physics (one sub-step
per 0.1 s with the swept collision test) and collision checks on, AVs coasting
(no-op), so every episode has the emergency and its pile-up. Each case times whole
30 s episodes from a fresh reset. Prints a table and writes
benchmarks/results/sim_throughput.json.

    python benchmarks/sim_throughput.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

# single-threaded: set before NumPy loads its BLAS
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from safeplan.sim import RoadParams, SimParams, Simulator  # noqa: E402

CASES = ((1, 4), (64, 8), (1024, 8), (256, 64))
EPISODE_STEPS = 300  # 30 s: free driving, the emergency, the pile-up and its aftermath
RESULTS = Path(__file__).parent / "results" / "sim_throughput.json"


def measure(num_envs: int, num_vehicles: int, seconds: float, substeps: int = 1) -> dict:
    """Episodes of EPISODE_STEPS steps from a fresh reset, timed one by one until
    ``seconds`` have passed (at least 3); reports the median and the best episode."""
    # 64 cars at the default 30-50 m gaps need a longer road than the default 886 m
    road = RoadParams(length_m=5000.0) if num_vehicles > 16 else RoadParams()
    params = SimParams(substeps=substeps, road=road)
    sim = Simulator(
        "sudden-slowdown", num_envs=num_envs, params=params, seed=0,
        n_cvs=num_vehicles - 1, n_avs=1, duration=1e3,
    )  # fmt: skip
    action = np.zeros((num_envs, 1, 3))
    wall_rates, cpu_rates, impacts = [], [], 0
    start = time.perf_counter()
    while len(wall_rates) < 3 or time.perf_counter() - start < seconds:
        sim.reset()
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(EPISODE_STEPS):
            impacts += len(sim.step(action))
        work = EPISODE_STEPS * num_envs * num_vehicles
        wall_rates.append(work / (time.perf_counter() - wall))
        cpu_rates.append(work / (time.process_time() - cpu))
    median_wall = float(np.median(wall_rates))
    return {
        "num_envs": num_envs,
        "num_vehicles": num_vehicles,
        "substeps": params.substeps,
        "episodes_timed": len(wall_rates),
        "vehicle_steps_per_s": median_wall,
        "best_vehicle_steps_per_s": float(max(wall_rates)),
        "cpu_vehicle_steps_per_s": float(np.median(cpu_rates)),
        "step_ms": 1e3 * num_envs * num_vehicles / median_wall,
        "impacts_seen": impacts,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per case")
    args = parser.parse_args()
    rows = [measure(e, v, args.seconds) for e, v in CASES]
    # the same physics integrated in two sub-steps per decision step, for comparison
    rows.append(measure(1024, 8, args.seconds, substeps=2))
    print("vehicle-steps/s: median over 30 s episodes of wall time, best episode, and per")
    print("CPU second (steadier on a shared machine)")
    print(
        f"{'num_envs':>8} {'vehicles':>8} {'substeps':>8} {'step ms':>9} {'wall':>12} {'best':>12} {'cpu':>12}"
    )
    for r in rows:
        print(
            f"{r['num_envs']:>8} {r['num_vehicles']:>8} {r['substeps']:>8} {r['step_ms']:>9.3f} "
            f"{r['vehicle_steps_per_s']:>12,.0f} {r['best_vehicle_steps_per_s']:>12,.0f} "
            f"{r['cpu_vehicle_steps_per_s']:>12,.0f}"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "seconds_per_case": args.seconds,
    }
    RESULTS.write_text(json.dumps({"meta": meta, "cases": rows}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
