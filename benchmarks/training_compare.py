"""A candidate run's training against a reference run of the same seeds: for each
seed, the mean of some ``progress.csv`` columns over a range of training episodes,
and the candidate's difference paired by seed (mean across seeds, 95% t interval).

Training episodes carry the exploration noise and are the learner's own, so this is
a screen: it can stop a candidate that trails the reference early, on the episodes
both runs have reached. Whether a change is kept is read on validation episodes
(``planner_check.py``).

    python benchmarks/training_compare.py --candidate RUN --against RUN
        --episodes FIRST-LAST [--results FILE]

Writes benchmarks/results/training_compare.json, or ``--results``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from report import header
from safeplan.experiments import jsonio
from safeplan.experiments.evaluate import mean_ci
from safeplan.experiments.report import read_progress

RESULTS = Path(__file__).parent / "results" / "training_compare.json"
COLUMNS = ("success_rate", "arrival_rate", "failure_rate", "shield_lateral", "shield_longitudinal")


def parse_range(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    """``FIRST-LAST`` (episode indices, both included) as a pair."""
    try:
        first, last = (int(part) for part in text.split("-"))
    except ValueError:
        parser.error(f"--episodes {text}: must be FIRST-LAST, e.g. 100-160")
    if not 0 <= first <= last:
        parser.error(f"--episodes {text}: FIRST must be at least 0 and at most LAST")
    return first, last


def seed_means(folder: Path, first: int, last: int) -> dict[str, float]:
    """The mean of each of COLUMNS over episodes first..last of one seed's run."""
    rows = [r for r in read_progress(folder) if first <= r["episode"] <= last]
    if not rows or rows[-1]["episode"] < last:
        raise SystemExit(f"{folder}: has not reached training episode {last}")
    return {c: float(np.mean([r[c] for r in rows])) for c in COLUMNS if c in rows[0]}


def run_means(run: str, first: int, last: int) -> dict[int, dict[str, float]]:
    """Each seed's ``seed_means`` (a run still training counts: its progress.csv)."""
    folders = [p.parent for p in Path(run).glob("seed_*/progress.csv")]
    if not folders:
        raise SystemExit(f"{run}: no seed_K/progress.csv in it")
    return {int(f.name.removeprefix("seed_")): seed_means(f, first, last) for f in folders}


def settings_that_differ(candidate: str, against: str) -> dict[str, list]:
    """The DDPG settings (each run's first seed's config.json) in which the runs differ:
    {name: [candidate's, reference's]}, a setting one run predates as None."""
    ddpg = [json.loads(next(Path(run).glob("seed_*/config.json")).read_text())["ddpg"]
            for run in (candidate, against)]  # fmt: skip
    names = sorted(set(ddpg[0]) | set(ddpg[1]))
    return {k: [ddpg[0].get(k), ddpg[1].get(k)] for k in names if ddpg[0].get(k) != ddpg[1].get(k)}


def compare(candidate: dict, against: dict) -> dict:
    """Per column: both runs' means across the shared seeds and the paired difference."""
    seeds = sorted(set(candidate) & set(against))
    table = {}
    for column in candidate[seeds[0]]:
        mine = np.array([candidate[s][column] for s in seeds])
        theirs = np.array([against[s][column] for s in seeds])
        value, low, high = mean_ci(mine - theirs)
        table[column] = {"candidate": float(mine.mean()), "against": float(theirs.mean()),
                         "difference": {"value": value, "low": low, "high": high}}  # fmt: skip
    return {"seeds": seeds, "columns": table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidate", required=True, help="a multi-seed run folder")
    parser.add_argument("--against", required=True, help="a multi-seed run folder")
    parser.add_argument("--episodes", required=True, help="FIRST-LAST training episodes")
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    first, last = parse_range(parser, args.episodes)
    candidate = run_means(args.candidate, first, last)
    against = run_means(args.against, first, last)
    report = {
        **header("training_compare"),
        "candidate": args.candidate,
        "against": args.against,
        "settings_that_differ": settings_that_differ(args.candidate, args.against),
        "episodes": [first, last],
        **compare(candidate, against),
        "success_by_seed": {
            "candidate": [candidate[s]["success_rate"] for s in sorted(candidate)],
            "against": [against[s]["success_rate"] for s in sorted(against)],
        },
    }
    results = Path(args.results) if args.results else RESULTS
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    for column, row in report["columns"].items():
        d = row["difference"]
        print(f"{column}: {row['candidate']:.3f} against {row['against']:.3f}, "
              f"difference {d['value']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]")  # fmt: skip
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
