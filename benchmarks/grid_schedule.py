"""How long the full reproduction grid takes on W workers under a schedule, from the
task times a full run recorded (``OUT/timings``), without rerunning it.

Simulates the local backend: a process pool hands the next task in list order to
the first free worker; evaluation starts when training is done. Two schedules:

- ``as run``: the grid as the recorded run scheduled it (grid order, each
  configuration one task, the 1-AV group trained once per mode);
- ``now``: ``safeplan.experiments.reproduce.work_units`` (the 1-AV group trained once,
  each PPO seed its own unit, longest first); a PPO seed's time is its own record when
  there is one, else its group's time over its seeds.

The ``as run`` figure against the run's measured wall time checks the model. The
times are a run's own measurements, so the projection holds for a machine as fast as
the one that recorded them.

    python benchmarks/grid_schedule.py [--out results/paper] [--workers 2]
"""

from __future__ import annotations

import argparse
import heapq
import json
import re
from pathlib import Path

from safeplan.experiments.reproduce import Protocol, grid, work_units

RESULTS = Path(__file__).parent / "results" / "grid_schedule.json"


def recorded_times(out: Path) -> dict[str, float]:
    return {
        p.stem: float(json.loads(p.read_text())["wall_s"])
        for p in sorted((out / "timings").glob("*.json"))
    }


def measured_wall_s(out: Path) -> float | None:
    """The wall time the run's report states for its last invocation."""
    report = out / "report.md"
    if not report.is_file():
        return None
    found = re.search(r"this invocation: (\d+) s wall", report.read_text())
    return float(found.group(1)) if found else None


def list_schedule(costs: list[float], workers: int) -> float:
    """Makespan of tasks taken in order by the first free of ``workers``."""
    free_at = [0.0] * workers
    for cost in costs:
        start = heapq.heappop(free_at)
        heapq.heappush(free_at, start + cost)
    return max(free_at)


def unit_cost(unit, times: dict[str, float], seeds_per_group: int) -> float:
    if unit.key in times:
        return times[unit.key]
    if unit.part:  # a PPO seed recorded only as its whole group
        return times[unit.name] / seeds_per_group
    return times[unit.name]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/paper", help="a full run's output folder")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    out = Path(args.out)
    times = recorded_times(out)
    train, evaluate = grid(Protocol())
    eval_costs = [times[t.name] for t in evaluate]
    as_run = [times[t.name] for t in train if t.name in times]
    now = [unit_cost(u, times, Protocol().seeds) for u in work_units(train)]
    rows = {}
    for name, costs in (("as run", as_run), ("now", now)):
        training = list_schedule(costs, args.workers)
        total = training + list_schedule(eval_costs, args.workers)
        rows[name] = {"tasks": len(costs), "task_s": sum(costs) + sum(eval_costs),
                      "training_wall_s": training, "wall_s": total}  # fmt: skip
        print(f"{name}: {len(costs)} training tasks, {sum(costs):.0f} s of task time; "
              f"projected wall {total:.0f} s ({total / 60:.1f} min) on {args.workers} workers")  # fmt: skip
    measured = measured_wall_s(out)
    if measured is not None:
        print(f"measured wall of the recorded run: {measured:.0f} s ({measured / 60:.1f} min)")
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"source": str(out), "workers": args.workers,
                                   "measured_wall_s": measured, "schedules": rows}, indent=2) + "\n")  # fmt: skip
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
