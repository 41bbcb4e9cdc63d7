"""The process pool ``reproduce`` and a split ``safeplan train`` run their tasks in."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

PR_SET_PDEATHSIG = 1  # linux/prctl.h: the signal a process gets when its parent dies


def process_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes (no torch state is forked) that die with the
    process that made them.

    Why: a pool worker killed with its runner would otherwise go on training into the
    run folder, beside the workers of the rerun that resumes it."""
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=get_context("spawn"),
        initializer=die_with_parent, initargs=(os.getpid(),),
    )  # fmt: skip


def die_with_parent(parent_pid: int) -> None:
    """In a pool worker: be killed when ``parent_pid`` dies (Linux; elsewhere the
    worker outlives a killed parent until its task ends)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        prctl = ctypes.CDLL("libc.so.6").prctl
    except (OSError, AttributeError):
        return
    prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the signal was asked for
        os._exit(1)
