"""How safeplan sets up the CPU for torch work, in one place for every learner."""

from __future__ import annotations

import ctypes
import os
import platform
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 32 * 2**20  # glibc's largest; blocks below it come from the heap
KEPT_FREE_BYTES = 256 * 2**20  # freed heap kept for reuse before it goes back to the OS


MAX_THREADS = 256


def configure_cpu(threads: int = 1) -> None:
    """``threads`` torch threads (default one) and freed memory kept for reuse
    (:func:`keep_freed_memory`).

    Why one by default: ``reproduce`` runs one task per core, and there a second
    thread per task only contends. A process alone on an idle machine can use more:
    ``safeplan train --threads 2`` (benchmarks/train_workers.py)."""
    torch.set_num_threads(threads)
    keep_freed_memory()


def keep_freed_memory() -> bool:
    """Let glibc keep freed memory for reuse instead of handing it back to the OS.

    Why: an update allocates and frees the same few-hundred-KB tensors every step.
    With glibc's defaults some of them are mmap-ed or trimmed off the heap when freed,
    so the next step touches fresh pages: about 220 page faults per 10-seed step and
    0.5-1.2 ms of kernel time; with these settings 3, and steps 1.07x faster
    (benchmarks/allocator.py). PyTorch's CPU tuning guide suggests jemalloc or
    tcmalloc for the same reason; these two settings get the effect without a
    preloaded library. They hold for the whole process (a trainer's), which then
    keeps up to ``KEPT_FREE_BYTES`` of freed heap. Returns
    whether they were applied (False off glibc)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    mmap_ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    trim_ok = mallopt(_M_TRIM_THRESHOLD, KEPT_FREE_BYTES)
    return bool(mmap_ok and trim_ok)


def denormals_flushed() -> bool:
    """Whether this thread flushes denormal floats to zero now (then the smallest
    normal double, halved, comes out as 0)."""
    return sys.float_info.min * 0.5 == 0.0


@contextmanager
def flushed_denormals() -> Iterator[None]:
    """Flush denormal floats to zero inside the block; the thread's setting is
    restored after it.

    Why: Adam's second moments of tiny gradients decay into denormal floats (below
    1.2e-38 in float32), which x86 CPUs process far slower than normal ones; in a
    Pendulum DDPG run the optimizer step took 0.9 ms with them and 0.1 ms without,
    and the whole run was 1.8x faster (benchmarks/ddpg_vs_sb3.py). Only numbers below
    1.2e-38 change, which no weight or loss needs. Scoped, not set for the process:
    the setting is global state of the thread and would change every later float
    computation of the user's program.
    """
    before = denormals_flushed()
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(before)


def machine_description() -> str:
    """The OS, the CPU model, the vector instructions torch's kernels use and the core
    count: what decides a run's float rounding. Another CPU can round the batched
    matmuls otherwise (MKL picks its kernels by CPU), and a training run, chaotic over
    500 episodes, then diverges into other episodes (docs/decisions.md)."""
    capability = torch.backends.cpu.get_cpu_capability()
    return (
        f"{platform.platform()}, {cpu_model()} (torch kernels: {capability}), "
        f"{os.cpu_count()} CPU cores"
    )


def cpu_model() -> str:
    """The CPU's model name as the OS reports it (Linux: /proc/cpuinfo)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"
