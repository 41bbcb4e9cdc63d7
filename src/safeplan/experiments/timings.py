"""The wall time and machine of each ``reproduce`` invocation, kept with the results
(``OUT/timings/invocations.json``): the report reads them, wherever it is rebuilt."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safeplan.errors import ConfigError


def record_invocation(out: Path, wall_s: float) -> None:
    """Add one invocation's wall time and machine to ``OUT/timings/invocations.json`` (a
    list), which the report reads: a grid resumed over several invocations took their
    sum, and a report rebuilt elsewhere still names the machines that ran it."""
    from safeplan.agents.cpu import machine_description

    path = out / "timings" / "invocations.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    records = read_invocations(out)
    import platform

    import torch

    machine = (
        f"{machine_description()}, Python {platform.python_version()}, torch {torch.__version__}"
    )
    records.append({"wall_s": round(wall_s, 1), "machine": machine})
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(records, indent=1) + "\n")
    tmp.replace(path)


def read_invocations(out: Path) -> list[dict[str, Any]]:
    """The invocations recorded in ``OUT/timings/invocations.json`` (none: [])."""
    path = out / "timings" / "invocations.json"
    try:
        records = json.loads(path.read_text()) if path.is_file() else []
    except (ValueError, UnicodeDecodeError):
        records = None
    if not (isinstance(records, list) and all(
        isinstance(r, dict) and isinstance(r.get("wall_s"), (int, float))
        and isinstance(r.get("machine"), str) for r in records
    )):  # fmt: skip
        raise ConfigError(
            f"{path}: damaged (not a list of wall times and machines); delete it to start anew"
        )
    return records
