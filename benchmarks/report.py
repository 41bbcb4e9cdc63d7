"""What every benchmark's result file opens with: which benchmark, when, on what
machine, and the command that ran it (as typed, from the project root); and how the
planner benchmarks name the validation episodes they read."""

from __future__ import annotations

import datetime
import shlex
import sys
from pathlib import Path

from safeplan.agents.cpu import machine_description
from safeplan.seeds import VALIDATION_SEED

ROOT = Path(__file__).resolve().parents[1]


def command_line() -> str:
    """``python benchmarks/NAME.py ARGS``: this process's command, its script named
    from the project root."""
    script = Path(sys.argv[0]).resolve()
    shown = script.relative_to(ROOT) if script.is_relative_to(ROOT) else script
    return shlex.join(["python", str(shown), *sys.argv[1:]])


def header(benchmark: str) -> dict:
    return {
        "benchmark": benchmark,
        "date": datetime.date.today().isoformat(),
        "machine": machine_description(),
        "command": command_line(),
    }


def validation_record(scenario: str, n_avs: int, n_cvs: int, episodes: int) -> dict:
    """The validation episodes a planner benchmark read (seeds VALIDATION_SEED on)."""
    return {"scenario": scenario, "n_avs": n_avs, "n_cvs": n_cvs, "episodes": episodes,
            "first_seed": VALIDATION_SEED}  # fmt: skip
