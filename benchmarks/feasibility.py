"""Is the emergency task well posed? For every scenario, with 1 and 2 AVs and 2 CVs:
the strong rule reference arrives in most held-out episodes (arrival is a reachable
goal), while ``no-op`` collides in nearly all of them (the emergency is real). Also
the episode length the default was chosen by: the strong rule's arrival at several
time limits, on training seeds (never the held-out ones).

    python benchmarks/feasibility.py [--episodes 2000]

Writes benchmarks/results/feasibility.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from report import header  # noqa: E402
from safeplan.agents.policies import STRONG_RULE  # noqa: E402
from safeplan.experiments.evaluate import run_policy, summarize  # noqa: E402
from safeplan.seeds import EVAL_SEED  # noqa: E402
from safeplan.sim import SCENARIO_NAMES  # noqa: E402
from safeplan.sim.scenarios import DEFAULT_DURATION_S  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "feasibility.json"
N_CVS = 2
TRAINING_SEED = 0  # the duration sweep runs on training episodes
DURATIONS_S = (36.0, 40.0, 45.0, 50.0)
MOST, NEARLY_ALL = 0.8, 0.95  # what "most" and "nearly all" mean here


def rates(policy: str, scenario: str, episodes: int, seed: int, n_avs: int, **fields) -> dict:
    metrics = summarize(
        run_policy(policy, scenario, episodes, seed, n_avs=n_avs, n_cvs=N_CVS, **fields)
    )
    keys = ("arrival_rate", "success_rate", "collision_rate", "off_road_rate")
    return {k: [metrics[k]["value"], metrics[k]["low"], metrics[k]["high"]] for k in keys}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000, help="held-out episodes per row")
    parser.add_argument(
        "--sweep-episodes", type=int, default=400, help="training episodes per sweep point"
    )
    args = parser.parse_args()
    start = time.perf_counter()
    rows, sweep = [], []
    for scenario in SCENARIO_NAMES:
        for n_avs in (1, 2):
            strong = rates(STRONG_RULE, scenario, args.episodes, EVAL_SEED, n_avs)
            noop = rates("no-op", scenario, args.episodes, EVAL_SEED, n_avs)
            row = {
                "scenario": scenario, "n_avs": n_avs, STRONG_RULE: strong, "no-op": noop,
                "arrival_reachable": strong["arrival_rate"][0] >= MOST,
                "emergency_real": noop["collision_rate"][0] >= NEARLY_ALL,
            }  # fmt: skip
            rows.append(row)
            print(f"{scenario:20s} {n_avs} AV: {STRONG_RULE} arrives {strong['arrival_rate'][0]:.3f}, "
                  f"collides {strong['collision_rate'][0]:.4f}; no-op collides {noop['collision_rate'][0]:.3f}",
                  flush=True)  # fmt: skip
            for duration in DURATIONS_S:
                swept = rates(STRONG_RULE, scenario, args.sweep_episodes, TRAINING_SEED, n_avs,
                              duration=duration)  # fmt: skip
                sweep.append({"scenario": scenario, "n_avs": n_avs, "duration_s": duration,
                              "arrival_rate": swept["arrival_rate"]})  # fmt: skip
    result = {
        **header("feasibility"),
        "held_out": {
            "episodes": args.episodes,
            "first_seed": EVAL_SEED,
            "n_cvs": N_CVS,
            "duration_s": DEFAULT_DURATION_S,
        },
        "thresholds": {"most": MOST, "nearly_all": NEARLY_ALL},
        "rows": rows,
        "every_scenario_feasible": all(
            r["arrival_reachable"] and r["emergency_real"] for r in rows
        ),
        "duration_sweep": {
            "episodes": args.sweep_episodes,
            "first_seed": TRAINING_SEED,
            "rows": sweep,
        },
        "wall_s": round(time.perf_counter() - start, 1),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"every scenario feasible: {result['every_scenario_feasible']}; wrote {RESULTS}")


if __name__ == "__main__":
    main()
