"""Does DDPG learn on sudden-slowdown with 1 AV? For each preset asked (default:
``default`` and ``paper``, one after the other in one run), trains S seeds at once
(seed-batched), then evaluates each seed's final actor, the no-op floor and the
staged-braking planner on the same held-out episodes. Prints wall time, episodes
trained, collision, off-road and arrival rates; writes
benchmarks/results/learning_curve.json.

    python benchmarks/learning_curve.py [--presets default paper] [--seeds 3] [--episodes 500]
        [--envs-per-seed 4] [--set batch_size=64 ...] [--tag NAME]
        # --set overrides preset settings; NAME: writes learning_curve_NAME.json

The issue's protocol is 500 training episodes per seed (the default); ``--env-steps``
sets a budget in vectorized env steps instead.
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

import numpy as np  # noqa: E402

from safeplan.agents.ddpg import SeedBatchedDDPG, preset  # noqa: E402
from safeplan.agents.policies import LearnedPolicy  # noqa: E402
from safeplan.agents.trainer import train  # noqa: E402
from safeplan.envs import EnvConfig  # noqa: E402
from safeplan.experiments.evaluate import run_policy  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "learning_curve.json"
HELD_OUT_SEED = 10_000
EVAL_EPISODES = 200


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=500, help="training episodes per seed")
    parser.add_argument("--env-steps", type=int, default=None, help="a step budget instead")
    parser.add_argument("--envs-per-seed", type=int, default=4)
    parser.add_argument("--presets", nargs="+", default=["default", "paper"])
    parser.add_argument("--tag", default="", help="results file suffix (for variant runs)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override preset settings, e.g. batch_size=64")  # fmt: skip
    args = parser.parse_args()
    args.overrides = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    floors = {name: run_policy(name, "sudden-slowdown", EVAL_EPISODES, HELD_OUT_SEED)
              for name in ("no-op", "staged-braking")}  # fmt: skip
    results = {}
    for name in args.presets:
        results[name] = learn(args, name, floors)
    meta = {
        "seeds": args.seeds, "episodes": args.episodes, "envs_per_seed": args.envs_per_seed,
        "overrides": args.overrides,
        "machine": platform.machine(), "eval_episodes": EVAL_EPISODES,
        "held_out_seeds": f"{HELD_OUT_SEED}..{HELD_OUT_SEED + EVAL_EPISODES - 1}",
        **{f"{k}_eval_collision_rate": float(v.collided.mean()) for k, v in floors.items()},
    }  # fmt: skip
    path = RESULTS.with_name(f"learning_curve{'_' + args.tag if args.tag else ''}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"meta": meta, "presets": results}, indent=2) + "\n")


def learn(args, preset_name: str, floors) -> dict:
    env = EnvConfig.make("sudden-slowdown")
    seeds = list(range(args.seeds))
    if args.env_steps:
        budget = {"env_steps": args.env_steps, "episodes": None}
        budget_text = f"{args.env_steps} env steps"
    else:
        budget = {"env_steps": 0, "episodes": args.episodes}
        budget_text = f"{args.episodes} episodes"
    start = time.perf_counter()
    learner, log = train(
        env,
        seeds,
        config=preset(preset_name, **args.overrides),
        envs_per_seed=args.envs_per_seed,
        **budget,
    )
    wall = time.perf_counter() - start
    noop_rate = float(floors["no-op"].collided.mean())
    # the same actors before training (initial weights come from the seed): sigmoid
    # outputs of 0.5 for throttle and brake already brake, so an untrained actor
    # collides far less than no-op; learning has to beat this, not only no-op
    untrained = SeedBatchedDDPG(learner.config, learner.obs_dim, seeds)
    rows = []
    for slot, seed in enumerate(seeds):
        final = log.final[slot] if log.final[slot] is not None else learner.single(slot)
        out = run_policy(LearnedPolicy(final, 0), "sudden-slowdown", EVAL_EPISODES, HELD_OUT_SEED)
        start_out = run_policy(
            LearnedPolicy(untrained, slot), "sudden-slowdown", EVAL_EPISODES, HELD_OUT_SEED
        )
        collisions = (
            log.collisions[slot][: args.episodes] if not args.env_steps else log.collisions[slot]
        )
        rows.append({
            "seed": seed,
            "episodes_trained": len(collisions),
            "train_collision_rate_first_50": float(np.mean(collisions[:50])),
            "train_collision_rate_last_50": float(np.mean(collisions[-50:])),
            "eval_collision_rate": float(out.collided.mean()),
            "eval_off_road_rate": float(out.off_road.mean()),
            "eval_arrival_rate": float(np.isfinite(out.arrival_s).mean()),
            "collision_reduction_vs_noop": 1.0 - float(out.collided.mean()) / max(noop_rate, 1e-9),
            "untrained_eval_collision_rate": float(start_out.collided.mean()),
            "untrained_eval_off_road_rate": float(start_out.off_road.mean()),
        })  # fmt: skip
    for row in rows:
        print(
            f"{preset_name} seed {row['seed']}: {row['episodes_trained']} episodes; train collisions first/last 50: "
            f"{row['train_collision_rate_first_50']:.2f}/{row['train_collision_rate_last_50']:.2f}; "
            f"eval collision rate {row['eval_collision_rate']:.2f} (no-op {noop_rate:.2f}, "
            f"{100 * row['collision_reduction_vs_noop']:.0f}% fewer), off-road {row['eval_off_road_rate']:.2f}, "
            f"arrived {row['eval_arrival_rate']:.2f}; untrained actor: collision "
            f"{row['untrained_eval_collision_rate']:.2f}, off-road {row['untrained_eval_off_road_rate']:.2f}"
        )
    print(
        f"{preset_name}: wall time {wall:.0f} s for {args.seeds} seeds x {budget_text} "
        f"({args.envs_per_seed} envs per seed), one process", flush=True,
    )  # fmt: skip
    return {"budget": budget_text, "wall_s": wall, "seeds": rows}


if __name__ == "__main__":
    main()
