"""Where the planner's jerk comes from: a run folder's actors (by default the shipped
planner's) on validation episodes (seeds 50000+, never the held-out ones), as deployed
and under the safety layer's comfort limit (agents/safety.py; the layer's checks still
brake at once), under each of the two forms of the layer's longitudinal checks. A limit
of J m/s^3 moves the actor's command from the car's acceleration by at most J * 0.1 s
a step, and back toward coasting by at most R * 0.1 s with ``--release R`` (by default
R = J).

If the limit cuts jerk, the jerk is the actor's: its command cycles between braking
and full throttle at a high gain around its cruising speed. What is left under a
tight limit comes from the safety layer's own interventions; the speed check's share
of it shows in the barrier rows, where the car settles onto the RSS distance and the
speed limit instead of chattering across them.

    python benchmarks/planner_jerk.py [--episodes 300] [--limits 10,3] [--release R]
        [--n-avs 1] [--forms reactive,barrier] [--run FOLDER --results FILE]

Writes benchmarks/results/planner_jerk.json (planner_jerk_2av.json with --n-avs 2).
``--run`` reads another run folder's actors (with ``--n-avs`` its AV count), and
``--results`` writes elsewhere.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from report import header  # noqa: E402
from safeplan.agents.policies import STRONG_RULE, make_policy  # noqa: E402
from safeplan.agents.safety import (  # noqa: E402
    CHECKS,
    LONGITUDINAL_FORMS,
    ShieldedPolicy,
)
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.experiments.evaluate import Outcomes, run_policy, seed_folders, summarize  # noqa: E402
from safeplan.seeds import VALIDATION_SEED  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "paper" / "runs"  # planner_1av, planner_2av
RESULTS = Path(__file__).parent / "results"  # planner_jerk.json, planner_jerk_2av.json
SCENARIO, N_CVS = "mixed", 2
METRICS = ("success_rate", "collision_rate", "time_of_arrival", "jerk", "interventions")


def variant(
    seed_folder: Path, longitudinal: str, limit_mps3: float | None, release_mps3: float = 0.0
) -> ShieldedPolicy:
    """The learned actor under the safety layer with ``longitudinal`` and, unless
    ``limit_mps3`` is None, the layer's comfort limit on its command (releasing at
    ``release_mps3``, 0: as fast as it builds up)."""
    deployed = make_policy(str(seed_folder))  # the learned actor under its safety layer
    return deployed.with_layer(
        longitudinal=longitudinal,
        command_jerk_mps3=limit_mps3 or 0.0,
        command_release_mps3=release_mps3 if limit_mps3 else 0.0,
    )


class Switching:
    """For each check of the layer: the share of the AV steps on which it switched on or
    off (acted on this step and not the one before, or the reverse), and those steps'
    share of the summed |jerk|, pooled over the policies it watches (``run_policy``'s
    ``on_step``, one policy at a time)."""

    def __init__(self) -> None:
        self.switched_steps = dict.fromkeys(CHECKS, 0.0)
        self.switched_jerk = dict.fromkeys(CHECKS, 0.0)
        self.total_steps = self.total_jerk = 0.0
        self.policy: ShieldedPolicy | None = None
        self.before: dict | None = None  # each check's firing on the step before

    def watch(self, policy: ShieldedPolicy) -> Switching:
        self.policy, self.before = policy, None
        return self

    def __call__(self, active: np.ndarray, info: dict) -> None:
        fired = {name: self.policy.last_fired[name].copy() for name in CHECKS}
        jerk = np.where(active, np.abs(info["jerk"]), 0.0)
        self.total_steps += active.sum()
        self.total_jerk += jerk.sum()
        if self.before is not None:
            for name in CHECKS:
                switched = active & (fired[name] != self.before[name])
                self.switched_steps[name] += switched.sum()
                self.switched_jerk[name] += jerk[switched].sum()
        self.before = fired

    def shares(self) -> dict:
        return {name: {"steps": self.switched_steps[name] / self.total_steps,
                       "jerk": self.switched_jerk[name] / self.total_jerk} for name in CHECKS}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--limits", default="10,3", help="comfort limits [m/s^3], comma-separated")
    parser.add_argument(
        "--release", type=float, default=0.0, help="their release rate [m/s^3]; 0: the limit's"
    )
    parser.add_argument(
        "--n-avs",
        type=int,
        choices=(1, 2),
        default=1,
        help="the shipped planner_1av or planner_2av, or the AV count of --run",
    )
    parser.add_argument(
        "--forms",
        default=",".join(LONGITUDINAL_FORMS),
        help="the layer's longitudinal forms to read, comma-separated (default: all)",
    )
    parser.add_argument("--run", help="a run folder (default: the shipped planner's)")
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    start = time.perf_counter()
    folder = Path(args.run) if args.run else SHIPPED / f"planner_{args.n_avs}av"
    seeds = seed_folders(str(folder))
    if seeds is None:
        parser.error(f"--run {folder}: not a multi-seed run folder")
    forms = args.forms.split(",")
    unknown = sorted(set(forms) - set(LONGITUDINAL_FORMS))
    if unknown:
        parser.error(
            f"--forms: unknown form {unknown[0]!r}; valid: {', '.join(LONGITUDINAL_FORMS)}"
        )
    rows, switching = [], {}
    limits = (None, *(float(x) for x in args.limits.split(",")))
    for longitudinal, limit in itertools.product(forms, limits):
        counter = Switching()  # read on the actor's own command: the rows with no limit
        runs = []
        for seed_folder in seeds:
            policy = variant(seed_folder, longitudinal, limit, args.release)
            on_step = counter.watch(policy) if limit is None else None
            runs.append(run_policy(policy, SCENARIO, args.episodes, VALIDATION_SEED,
                                   on_step=on_step, n_avs=args.n_avs, n_cvs=N_CVS))  # fmt: skip
        if limit is None:
            switching[longitudinal] = counter.shares()
            print(f"{longitudinal}: switching " + ", ".join(
                f"{k} steps {v['steps']:.3f} jerk {v['jerk']:.3f}" for k, v in switching[longitudinal].items()))  # fmt: skip
        summary = summarize(Outcomes.pooled(runs))
        rows.append({"longitudinal": longitudinal, "command_jerk_mps3": limit,
                     "command_release_mps3": (args.release or limit) if limit else None,
                     **{k: summary[k] for k in METRICS}})  # fmt: skip
        print(
            f"{longitudinal}, limit {limit}: "
            + ", ".join(f"{k} {summary[k]['value']:.3f}" for k in METRICS)
        )
    rule = summarize(run_policy(STRONG_RULE, SCENARIO, args.episodes, VALIDATION_SEED,
                                n_avs=args.n_avs, n_cvs=N_CVS))  # fmt: skip
    report = {
        **header("planner_jerk"),
        "policies": str(folder.resolve().relative_to(ROOT) if folder.resolve().is_relative_to(ROOT) else folder),
        "validation": {"scenario": SCENARIO, "n_avs": args.n_avs, "n_cvs": N_CVS,
                       "episodes": args.episodes, "first_seed": VALIDATION_SEED, "seeds": len(seeds)},
        "rows": rows,
        # the actor's own command, each form of the layer: per check, the share of AV
        # steps on which it switched on or off, and their share of the summed |jerk|
        "switching": switching,
        STRONG_RULE: {k: rule[k] for k in METRICS if k in rule},
        "wall_s": round(time.perf_counter() - start, 1),
    }  # fmt: skip
    name = "planner_jerk.json" if args.n_avs == 1 else f"planner_jerk_{args.n_avs}av.json"
    results = Path(args.results) if args.results else RESULTS / name
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
