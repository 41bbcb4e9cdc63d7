"""Linux process states read from /proc, for the tests that kill a runner."""

from pathlib import Path


def stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state, ppid, pgrp, ...);
    None once the process is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _running(fields: list[str] | None) -> bool:
    """Not gone and not a zombie (a reparented zombie may never be reaped here)."""
    return fields is not None and fields[0] != "Z"


def is_alive(pid: int) -> bool:
    return _running(stat_fields(pid))


def live_processes_in_group(pgid: int) -> list[int]:
    """Pids of the running processes of process group ``pgid``."""
    live = []
    for entry in Path("/proc").glob("[0-9]*"):
        fields = stat_fields(int(entry.name))
        if _running(fields) and int(fields[2]) == pgid:
            live.append(int(entry.name))
    return live
