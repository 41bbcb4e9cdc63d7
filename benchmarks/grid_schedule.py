"""How long the full reproduction grid takes on W workers under a task order, from the
task times a full run recorded (``OUT/timings``), without rerunning it.

Runs ``reproduce``'s own scheduler (``run_when_ready``: ready tasks start in list
order on the first free worker; an evaluation needs its AV count's training) on a
simulated clock, each task taking the time the run recorded for it. Two orders of the
training tasks:

- ``DDPG first``: the DDPG groups, then the PPO groups, more AVs first within each
  (the grid's earlier order);
- ``now``: ``safeplan.experiments.reproduce.work_units``.

The ``as run`` figure (the order the recorded run used) against its measured wall
time checks the model. The times are a run's own measurements, so a projection holds
for a machine as fast as the one that recorded them.

    python benchmarks/grid_schedule.py --out results/paper [--out OTHER_RUN ...]

The committed figures are one row per recorded run, named by the folder it was read
from (``source``); runs of earlier commits were read from their results folders as
they stood then (``git show``).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from safeplan.experiments.reproduce import (
    Protocol,
    evaluation_needs,
    grid,
    run_when_ready,
    work_units,
)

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


def ddpg_first(units: list) -> list:
    return sorted(units, key=lambda t: (t.kind != "ddpg", -t.args["n_avs"]))


def simulated_wall_s(order: list, evaluate: list, times: dict[str, float], workers: int) -> float:
    """The makespan of ``reproduce``'s scheduler with each task taking its recorded time."""
    needs = evaluation_needs(order, evaluate)
    clock = {"now": 0.0}
    finish_at: dict[int, float] = {}

    def start(task) -> int:
        handle = len(finish_at)
        finish_at[handle] = clock["now"] + times[task.key]
        return handle

    def wait_some(handles: list[int]) -> list[int]:
        clock["now"] = min(finish_at[h] for h in handles)
        return [h for h in handles if finish_at[h] <= clock["now"]]

    run_when_ready(order + evaluate, needs, workers, start, wait_some,
                   lambda handle: None, lambda pending, tasks: None)  # fmt: skip
    return clock["now"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", action="append", help="a full run's output folder (repeatable)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    train, evaluate = grid(Protocol())
    units = work_units(train)
    runs = []
    for out in map(Path, args.out or ["results/paper"]):
        times = recorded_times(out)
        measured = measured_wall_s(out)
        row = {"source": str(out), "task_s": sum(times.values()), "measured_wall_s": measured,
               "projected_wall_s": {}}  # fmt: skip
        print(f"{out}: {row['task_s']:.0f} s of task time; measured wall "
              + (f"{measured:.0f} s ({measured / 60:.1f} min)" if measured else "unknown"))  # fmt: skip
        for name, order in (("DDPG first", ddpg_first(units)), ("now", units)):
            wall = simulated_wall_s(order, evaluate, times, args.workers)
            row["projected_wall_s"][name] = wall
            print(f"  {name:10s} {[u.key for u in order]}: {wall:.0f} s ({wall / 60:.1f} min)")
        runs.append(row)
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({"workers": args.workers, "runs": runs}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
