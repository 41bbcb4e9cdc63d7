"""The evaluation table of every baseline on the four scenarios with 1 and 2 AVs,
200 episodes each (the same held-out seeds for every policy), and the wall time.
Writes benchmarks/results/baselines.md.

    python benchmarks/baselines.py [--episodes 200]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from safeplan.experiments.evaluate import evaluate, format_markdown  # noqa: E402
from safeplan.sim import SCENARIO_NAMES  # noqa: E402

POLICIES = (
    "no-op", "constant", "staged-braking", "staged-braking-ttc", "idm-mobil",
    "rss-shield:constant", "rss-shield:staged-braking", "rss-shield:idm-mobil",
)  # fmt: skip
RESULTS = Path(__file__).parent / "results" / "baselines.md"
SEED = 10_000  # held-out episode seeds, away from any training seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    start = time.perf_counter()
    sections = []
    for n_avs in (1, 2):
        for scenario in SCENARIO_NAMES:
            result = evaluate(list(POLICIES), scenario, args.episodes, SEED, n_avs=n_avs)
            table = format_markdown(result).replace(
                f"**{scenario}**", f"**{scenario}, {n_avs} AV{'s' * (n_avs > 1)}**"
            )
            sections.append(table)
            print(table, end="\n\n", flush=True)
    wall = time.perf_counter() - start
    header = [
        "# Baselines on the emergency scenarios",
        "",
        f"Every policy on the same {args.episodes} episodes per scenario (seeds {SEED}..{SEED + args.episodes - 1}),",
        "2 CVs and 1 or 2 AVs, default scenario fields. Rates and means with 95% confidence",
        "intervals (Wilson for rates, Student t for means, bootstrap for min TTC).",
        "Metric definitions: `src/safeplan/experiments/evaluate.py`.",
        "",
        f"Wall time: {wall:.0f} s on {platform.machine()} ({os.cpu_count()} cores), one process, one thread.",
        "Command: `python benchmarks/baselines.py`.",
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(header) + "\n" + "\n\n".join(sections) + "\n")
    print(f"wall time {wall:.0f} s; wrote {RESULTS}")


if __name__ == "__main__":
    main()
