"""Vehicle-steps per second of the batched simulator, single-threaded.

Cases (num_envs, num_vehicles) in {(1, 4), (64, 8), (1024, 8), (256, 64)} on the
sudden-slowdown scenario (n_avs = 1, the rest CVs), default sub-steps (2) and
collision checks on, AVs coasting (no-op). Prints a table and writes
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

from safeplan.sim import SimParams, Simulator  # noqa: E402

CASES = ((1, 4), (64, 8), (1024, 8), (256, 64))
RESULTS = Path(__file__).parent / "results" / "sim_throughput.json"


def measure(num_envs: int, num_vehicles: int, seconds: float) -> dict:
    params = SimParams()
    sim = Simulator(
        "sudden-slowdown", num_envs=num_envs, params=params, seed=0,
        n_cvs=num_vehicles - 1, n_avs=1, duration=1e3,
    )  # fmt: skip
    action = np.zeros((num_envs, 1, 3))
    steps, impacts = 0, 0
    # restart the episodes every 300 steps (30 s) so the mix of free driving,
    # braking and crashes stays like a real run
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            impacts += len(sim.step(action))
        steps += 50
        if steps % 300 == 0:
            sim.reset()
    elapsed = time.perf_counter() - start
    return {
        "num_envs": num_envs,
        "num_vehicles": num_vehicles,
        "substeps": params.substeps,
        "env_steps": steps * num_envs,
        "vehicle_steps_per_s": steps * num_envs * num_vehicles / elapsed,
        "step_ms": 1e3 * elapsed / steps,
        "impacts_seen": impacts,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per case")
    args = parser.parse_args()
    rows = [measure(e, v, args.seconds) for e, v in CASES]
    print(f"{'num_envs':>8} {'vehicles':>8} {'step ms':>9} {'vehicle-steps/s':>16}")
    for r in rows:
        print(
            f"{r['num_envs']:>8} {r['num_vehicles']:>8} {r['step_ms']:>9.3f} {r['vehicle_steps_per_s']:>16,.0f}"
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
