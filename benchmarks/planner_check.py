"""A candidate planner configuration read with the target's tests, on validation
episodes: how a change to the ``planner`` preset is decided without the held-out ones.

Two finished run folders (``--candidate``, and ``--against``: usually the preset's
shipped actors, ``results/paper/runs/planner_1av``) and the strong rule reference drive
the same validation episodes of ``mixed`` with 2 CVs (seeds 50000+, apart from training
and held-out ones). The report holds, as ``planner_target.py`` does on held-out
episodes:

- each run against the rule: the target's paired tests (collision, success, arrival
  time, jerk; learned AV-episodes of all seeds minus the rule's, an episode one
  cluster, 95% t interval over episodes) and whether its training failures fall;
- the candidate against the other run, with the same paired tests.

    python benchmarks/planner_check.py --candidate RUN --against RUN [--n-avs 1] [--episodes 2000]
        [--candidate-comfort J,R] [--results FILE]

``--candidate-comfort J,R`` deploys the candidate with the layer's comfort limit
(``ddpg.shield_jerk_deployed_only``): a run trained without the limit is read as the
configuration that adds it at deployment.

Writes benchmarks/results/planner_check.json (planner_check_2av.json with --n-avs 2).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

from planner_target import (
    N_CVS,
    SCENARIO,
    SUMMARY,
    failures_fall,
    seed_runs,
    target_tests,
    trained_config,
)
from report import header, validation_record
from safeplan.agents.policies import STRONG_RULE, make_policy
from safeplan.agents.safety import ShieldedPolicy
from safeplan.experiments import jsonio
from safeplan.experiments.evaluate import Outcomes, run_policy, seed_folders, summarize
from safeplan.seeds import VALIDATION_SEED

RESULTS = Path(__file__).parent / "results" / "planner_check.json"


def seeds_of(folder: Path) -> list[int]:
    return json.loads((folder / "train.json").read_text())["seeds"]


def with_comfort(comfort: dict) -> Callable[[str], ShieldedPolicy]:
    """Builds a seed's policy as deployed, with the layer's comfort limit ``comfort``
    (``parse_comfort``'s) set."""

    def deploy(seed_folder: str) -> ShieldedPolicy:
        policy = make_policy(seed_folder)
        if not isinstance(policy, ShieldedPolicy):
            raise SystemExit(f"{seed_folder}: no safety layer to set a comfort limit on")
        return policy.with_layer(
            command_jerk_mps3=comfort["jerk"], command_release_mps3=comfort["release"]
        )

    return deploy


def parse_comfort(parser: argparse.ArgumentParser, option: str, text: str | None) -> dict | None:
    """``J,R`` -> {"jerk": J, "release": R} in m/s^3 (as the reports record it), None if
    not given; anything else is a usage error."""
    if not text:
        return None
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 2:
        parser.error(f"{option}: give J,R in m/s^3, got {text!r}")
    return {"jerk": values[0], "release": values[1]}


def read_run(
    folder: Path, runs: list[Outcomes], rule: Outcomes, n_avs: int, comfort: dict | None = None
) -> dict:
    seeds, outcomes = seeds_of(folder), Outcomes.pooled(runs)
    return {
        "folder": str(folder),
        "seeds": seeds,
        "ddpg": trained_config(folder, seeds[0]),
        # a comfort limit set at deployment (--candidate-comfort), none if None
        "deployed_comfort_mps3": comfort,
        "validation": {k: v for k, v in summarize(outcomes).items() if k in SUMMARY},
        "success_by_seed": [summarize(run)["success_rate"]["value"] for run in runs],
        "against_rule": target_tests(outcomes, rule),
        "training_failures_fall": failures_fall(folder, seeds, n_avs),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidate", required=True, help="run folder of the candidate")
    parser.add_argument("--against", required=True, help="run folder it is read against")
    parser.add_argument("--n-avs", type=int, default=1)
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument(
        "--candidate-comfort",
        metavar="J,R",
        help="deploy the candidate with the layer's comfort limit J m/s^3, releasing at R "
        "(as ddpg.shield_jerk_deployed_only does, on a run trained without it)",
    )
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    comfort = parse_comfort(parser, "--candidate-comfort", args.candidate_comfort)
    folders = {"candidate": Path(args.candidate), "against": Path(args.against)}
    for role, folder in folders.items():
        if seed_folders(str(folder)) is None or not (folder / "train.json").is_file():
            parser.error(f"--{role} {folder}: not a finished multi-seed run folder")
    start = time.perf_counter()
    rule = run_policy(STRONG_RULE, SCENARIO, args.episodes, VALIDATION_SEED, n_avs=args.n_avs,
                      n_cvs=N_CVS)  # fmt: skip
    deploy = {
        "candidate": with_comfort(comfort) if comfort else make_policy,
        "against": make_policy,
    }
    runs = {
        role: seed_runs(folder, args.episodes, args.n_avs, first_seed=VALIDATION_SEED,
                        deploy=deploy[role])
        for role, folder in folders.items()
    }  # fmt: skip
    outcomes = {role: Outcomes.pooled(by_seed) for role, by_seed in runs.items()}
    report = {
        **header("planner_check"),
        "validation": validation_record(SCENARIO, args.n_avs, N_CVS, args.episodes),
        STRONG_RULE: {k: v for k, v in summarize(rule).items() if k in SUMMARY},
        **{role: read_run(folders[role], runs[role], rule, args.n_avs,
                          comfort if role == "candidate" else None) for role in folders},
        "candidate_against": target_tests(outcomes["candidate"], outcomes["against"]),
        "wall_s": round(time.perf_counter() - start, 1),
    }  # fmt: skip
    default = (
        RESULTS if args.n_avs == 1 else RESULTS.with_name(f"planner_check_{args.n_avs}av.json")
    )
    results = Path(args.results) if args.results else default
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    for role in folders:
        print(role, describe(report[role]["against_rule"]), "vs rule")
        print("  success by seed", " ".join(f"{v:.3f}" for v in report[role]["success_by_seed"]))
    print("candidate", describe(report["candidate_against"]), "vs against")
    print(f"wrote {results}")


def describe(tests: dict) -> str:
    return " ".join(
        f"{k} {v['value']:+.3f} [{v['low']:+.3f}, {v['high']:+.3f}]{'' if v['holds'] else ' NO'}"
        for k, v in tests.items()
    )


if __name__ == "__main__":
    main()
