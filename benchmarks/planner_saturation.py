"""Where the planner's actors sit on their squash: the output layer's pre-activation
(z, before tanh) of each shipped planner actor on the first state of validation
episodes (seeds 50000+, never the held-out ones), beside the seed's success over its
last 50 training episodes (its progress.csv).

tanh'(z) = 1 - tanh(z)^2 is below 1e-3 past |z| = 3.8: an actor whose acceleration
pre-activation sits beyond that on every state brakes (or accelerates) fully whatever
it sees, and the critic's gradient can hardly move it back.

    python benchmarks/planner_saturation.py [--episodes 64] [--run FOLDER --results FILE]

``--run`` reads another 1-AV run folder (its seeds' actor.pt or final.pt). Writes
benchmarks/results/planner_saturation.json (or ``--results``).
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from report import header  # noqa: E402
from safeplan.agents.checkpoint import load_learner_with_layout  # noqa: E402
from safeplan.agents.policies import weights_file  # noqa: E402
from safeplan.envs.observation import learner_observation  # noqa: E402
from safeplan.envs.vector_env import BatchedEmergencyEnv  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.seeds import VALIDATION_SEED  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "paper" / "runs" / "planner_1av"
RESULTS = Path(__file__).parent / "results" / "planner_saturation.json"
SCENARIO, N_CVS = "mixed", 2
SATURATED = 3.8  # |z| past which tanh's slope is below 1e-3


def training_success(progress: Path, last: int = 50) -> float:
    rows = list(csv.DictReader(progress.open()))[-last:]
    won = [float(r["arrived"]) > 0 and float(r["av_collided"]) == 0 for r in rows]
    return sum(won) / len(won)


@torch.no_grad()
def preactivations(learner, obs: np.ndarray) -> np.ndarray:
    """(episodes, 3) output-layer pre-activations of the learner's actor on these
    observations."""
    batch = np.repeat(obs[None], learner.num_seeds, axis=0)
    return learner.actor.forward_cached(learner.network_input(batch)).z[0].numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--run", default=str(SHIPPED), help="a 1-AV run folder")
    parser.add_argument("--results", default=str(RESULTS))
    args = parser.parse_args()
    run = Path(args.run).resolve()
    env = BatchedEmergencyEnv(num_envs=args.episodes, scenario=SCENARIO, n_avs=1, n_cvs=N_CVS)
    obs, _ = env.reset(seed=[VALIDATION_SEED + e for e in range(args.episodes)])
    view = env.sensor_view()
    seeds = []
    for folder in sorted(run.glob("seed_*"), key=lambda p: int(p.name[5:])):
        learner, _ = load_learner_with_layout(weights_file(folder), actor_only=True)
        # the one AV's observation at each episode's start, as the learner takes it in
        first_states = learner_observation(obs, view, learner.config.observation)[:, 0]
        z = preactivations(learner, first_states)
        accel, steer = z[:, 1], z[:, 0]
        seeds.append({
            "seed": int(folder.name[5:]),
            "training_success_last_50": training_success(folder / "progress.csv"),
            "accel_preactivation": {"mean": float(accel.mean()), "min": float(accel.min()),
                                    "max": float(accel.max())},
            "steer_preactivation_mean": float(steer.mean()),
            "accel_saturated_share": float((np.abs(accel) > SATURATED).mean()),
        })  # fmt: skip
    report = {
        **header("planner_saturation"),
        "actors": str(run.relative_to(ROOT)) if run.is_relative_to(ROOT) else str(run),
        "validation": {
            "scenario": SCENARIO,
            "n_cvs": N_CVS,
            "episodes": args.episodes,
            "first_seed": VALIDATION_SEED,
        },
        "saturated_beyond": SATURATED,
        "seeds": seeds,
    }
    Path(args.results).write_text(jsonio.dumps(report, indent=2) + "\n")
    for row in seeds:
        a = row["accel_preactivation"]
        print(f"seed {row['seed']}: training success {row['training_success_last_50']:.2f}, "
              f"accel z {a['mean']:+.1f} [{a['min']:+.1f}, {a['max']:+.1f}], "
              f"saturated on {row['accel_saturated_share']:.2f} of first states")  # fmt: skip
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
