"""The learned planner against the strong rule reference, on held-out episodes: the
target of the planner.

On ``mixed`` with 2 CVs, with 1 and with 2 AVs, the ``planner`` preset is trained on
10 seeds x 500 episodes (the paper's budget), and the same configuration without its
safety layer beside it. Both are evaluated on held-out episodes (seeds 100000+) beside
``rss-idm-mobil-120``, every seed on the same episodes. The target, each part tested
as a paired difference per episode (learned AV-episodes of all seeds minus the
rule's, an episode one cluster, 95% t interval over episodes):

- collisions: the upper bound of (learned - rule) is at most 0.005;
- success: the lower bound of (learned - rule) is above 0;
- arrival time (episodes where both arrive) and jerk: the upper bound is below 0;
- training failures (collision or off-road) per 50-episode block fall from the first
  block to the last, in every configuration: the upper bound of (last - first), a t
  interval across seeds, is below 0.

The planner trained on ``mixed`` is also read against the rule on each of the four
scenarios' held-out episodes (``every_scenario``), with the same paired tests.

    python benchmarks/planner_target.py [--seeds 0-9] [--episodes 500] [--eval-episodes 2000]
        [--configs planner,planner-no-safety-layer] [--out runs/planner_target]

Writes benchmarks/results/planner_target.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, fields
from functools import partial
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from report import header  # noqa: E402
from safeplan.agents.ddpg import DDPGConfig  # noqa: E402
from safeplan.agents.policies import STRONG_RULE, make_policy  # noqa: E402
from safeplan.agents.policy import Policy  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.experiments.evaluate import (  # noqa: E402
    Outcomes,
    clustered_mean,
    mean_ci,
    run_policy,
    seed_folders,
    summarize,
)
from safeplan.experiments.pool import process_pool  # noqa: E402
from safeplan.experiments.report import blocks, failures, read_progress  # noqa: E402
from safeplan.experiments.train import TrainSpec, parse_seeds, run_training  # noqa: E402
from safeplan.seeds import EVAL_SEED  # noqa: E402
from safeplan.sim import SCENARIO_NAMES  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "planner_target.json"
SCENARIO, N_CVS, BLOCK = "mixed", 2, 50
COLLISION_MARGIN = 0.005
# every setting of the safety layer at its default: none, and no comfort limit (a limit
# without a layer is refused)
NO_SAFETY_LAYER = {f.name: f.default for f in fields(DDPGConfig) if f.name.startswith("shield")}
# (name, preset overrides): the recommended configuration, and it without its safety layer
CONFIGURATIONS = (("planner", {}), ("planner-no-safety-layer", NO_SAFETY_LAYER))
SUMMARY = ("success_rate", "collision_rate", "off_road_rate", "arrival_rate", "time_of_arrival",
           "jerk", "interventions")  # fmt: skip


def train(name: str, overrides: dict, n_avs: int, args, out: Path) -> Path:
    spec = TrainSpec(
        scenario=SCENARIO, mode="cooperative", n_avs=n_avs, episodes=args.episodes,
        seeds=tuple(parse_seeds(args.seeds)), sharing="leader-follower",
        fields={"n_cvs": N_CVS}, preset="planner", ddpg=dict(overrides),
    )  # fmt: skip
    folder = out / f"{name}_{n_avs}av"
    run_training(folder, spec, resume=(folder / "train.json").is_file())
    return folder


def trained_config(folder: Path, seed: int) -> dict:
    """The DDPG settings a run folder was trained with (its seed's ``config.json``) that
    differ from ``DDPGConfig()``'s: a finished folder is reused as it is, so this says
    what it holds, and a setting added later needs no list to be kept up to date."""
    resolved = json.loads((folder / f"seed_{seed}" / "config.json").read_text())["ddpg"]
    defaults = json.loads(json.dumps(asdict(DDPGConfig())))  # tuples read back as lists
    return {k: v for k, v in resolved.items() if k not in defaults or v != defaults[k]}


def per_episode(values: np.ndarray) -> np.ndarray:
    """(E,) mean of each episode's entries (E, k)."""
    return np.asarray(values, dtype=np.float64).mean(axis=1)


def paired(learned: np.ndarray, rule: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Mean of the per-episode difference (learned - rule) with its 95% interval."""
    difference = learned - rule
    if mask is not None:
        difference = difference[mask]
    value, low, high = clustered_mean(difference) if difference.size else (math.nan,) * 3
    return {"value": value, "low": low, "high": high, "episodes": int(difference.size)}


def target_tests(learned: Outcomes, rule: Outcomes) -> dict:
    success = lambda o: o.arrived & ~o.failed  # noqa: E731
    both_arrive = learned.arrived.any(axis=1) & rule.arrived.any(axis=1)

    def arrival_time(o: Outcomes) -> np.ndarray:
        times = np.where(o.arrived, o.arrival_s, np.nan)
        with np.errstate(invalid="ignore"):
            return np.nanmean(np.where(o.arrived.any(axis=1)[:, None], times, 0.0), axis=1)

    tests = {
        "collision": paired(per_episode(learned.collided), per_episode(rule.collided)),
        "success": paired(per_episode(success(learned)), per_episode(success(rule))),
        "arrival_time_s": paired(arrival_time(learned), arrival_time(rule), both_arrive),
        "jerk": paired(per_episode(learned.jerk), per_episode(rule.jerk)),
    }
    tests["collision"]["holds"] = bool(tests["collision"]["high"] <= COLLISION_MARGIN)
    tests["success"]["holds"] = bool(tests["success"]["low"] > 0.0)
    for key in ("arrival_time_s", "jerk"):
        tests[key]["holds"] = bool(tests[key]["high"] < 0.0)
    return tests


def failures_fall(folder: Path, seeds: list[int], n_avs: int) -> dict:
    """(last - first) 50-episode block's failures per AV-episode, across seeds."""
    change = []
    for seed in seeds:
        rows = read_progress(folder / f"seed_{seed}")
        block = max(1, min(BLOCK, len(rows) // 2))  # a short run: two blocks
        per_block = blocks(rows, block, value=lambda r: failures(r, n_avs))
        change.append((per_block[-1] - per_block[0]) / (block * n_avs))
    value, low, high = mean_ci(np.array(change))
    return {
        "value": value,
        "low": low,
        "high": high,
        "seeds": len(change),
        "holds": bool(high < 0.0),
    }


def seed_runs(
    folder: Path, episodes: int, n_avs: int, scenario: str = SCENARIO, first_seed: int = EVAL_SEED,
    deploy: Callable[[str], Policy] = make_policy,
) -> list[Outcomes]:  # fmt: skip
    """Every seed of a run folder on the same episodes, in seed order, each seed's
    policy as ``deploy`` builds it from the seed's folder."""
    return [run_policy(deploy(str(seed)), scenario, episodes, first_seed, n_avs=n_avs, n_cvs=N_CVS)
            for seed in seed_folders(str(folder))]  # fmt: skip


def evaluate_group(folder: Path, episodes: int, n_avs: int, scenario: str = SCENARIO) -> Outcomes:
    """Every seed of a run folder on the same held-out episodes, pooled."""
    return Outcomes.pooled(seed_runs(folder, episodes, n_avs, scenario))


def every_scenario(folder: Path, episodes: int, n_avs: int) -> dict:
    """The planner, trained on ``mixed``, and the strong rule on each scenario's held-out
    episodes, with the paired tests of the target."""
    table = {}
    for scenario in SCENARIO_NAMES:
        rule = run_policy(STRONG_RULE, scenario, episodes, EVAL_SEED, n_avs=n_avs, n_cvs=N_CVS)
        learned = evaluate_group(folder, episodes, n_avs, scenario)
        table[scenario] = {
            STRONG_RULE: {k: v for k, v in summarize(rule).items() if k in SUMMARY},
            "planner": {k: v for k, v in summarize(learned).items() if k in SUMMARY},
            "against_rule": target_tests(learned, rule),
        }
    return table


def evaluate_row(n: int, configurations: list, folders: dict, args) -> dict:
    """The rule and every configuration on the held-out episodes with ``n`` AVs, and the
    planner on every scenario."""
    seeds = parse_seeds(args.seeds)
    rule = run_policy(STRONG_RULE, SCENARIO, args.eval_episodes, EVAL_SEED, n_avs=n, n_cvs=N_CVS)
    row = {"n_avs": n, STRONG_RULE: {k: v for k, v in summarize(rule).items() if k in SUMMARY}}
    for name, _ in configurations:
        learned = evaluate_group(folders[name, n], args.eval_episodes, n)
        row[name] = {
            "ddpg": trained_config(folders[name, n], seeds[0]),
            "held_out": {k: v for k, v in summarize(learned).items() if k in SUMMARY},
            "against_rule": target_tests(learned, rule),
            "training_failures_fall": failures_fall(folders[name, n], seeds, n),
        }
    row["every_scenario"] = every_scenario(folders["planner", n], args.eval_episodes, n)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=2000)
    parser.add_argument("--n-avs", default="1,2", help="AV counts, comma-separated")
    parser.add_argument("--out", default="runs/planner_target", help="run folders")
    parser.add_argument("--train-only", action="store_true", help="train, then stop")
    parser.add_argument(
        "--configs", default=",".join(name for name, _ in CONFIGURATIONS),
        help="the configurations to train (side by side, with --train-only) or to train "
             "and evaluate (the planner among them); the report lists them",
    )  # fmt: skip
    args = parser.parse_args()
    out = Path(args.out)
    start = time.perf_counter()
    counts = [int(n) for n in args.n_avs.split(",")]
    chosen = args.configs.split(",")
    known = [name for name, _ in CONFIGURATIONS]
    if not set(chosen) <= set(known) or (not args.train_only and "planner" not in chosen):
        parser.error(f"--configs: a subset of {', '.join(known)}, with planner unless --train-only")
    configurations = [(name, overrides) for name, overrides in CONFIGURATIONS if name in chosen]
    folders = {
        (name, n): train(name, overrides, n, args, out)
        for n in counts
        for name, overrides in configurations
    }
    if args.train_only:
        return
    with process_pool(len(counts)) as pool:  # one AV count per process; each is seeded
        one_count = partial(evaluate_row, configurations=configurations, folders=folders, args=args)
        rows = list(pool.map(one_count, counts))
    met = all(
        test["holds"] for row in rows for test in row["planner"]["against_rule"].values()
    ) and all(
        row[name]["training_failures_fall"]["holds"] for row in rows for name, _ in configurations
    )
    report = {
        **header("planner_target"),
        "held_out": {"scenario": SCENARIO, "n_cvs": N_CVS, "episodes": args.eval_episodes, "first_seed": EVAL_SEED},
        "collision_margin": COLLISION_MARGIN,
        "configurations": [name for name, _ in configurations],
        "rows": rows,
        "target_met": bool(met),
        "wall_s": round(time.perf_counter() - start, 1),
    }  # fmt: skip
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(jsonio.dumps(report, indent=2) + "\n")
    for row in rows:
        for name, _ in configurations:
            held = row[name]["held_out"]
            tests = " ".join(f"{k} {v['value']:+.3f} [{v['low']:+.3f}, {v['high']:+.3f}] {'ok' if v['holds'] else 'NO'}"
                             for k, v in row[name]["against_rule"].items())  # fmt: skip
            print(f"{row['n_avs']} AV {name:24s} success {held['success_rate']['value']:.3f} "
                  f"collision {held['collision_rate']['value']:.3f} | vs rule: {tests}")  # fmt: skip
    print(f"target met: {met}; wrote {RESULTS}")


if __name__ == "__main__":
    main()
