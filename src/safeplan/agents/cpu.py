"""How safeplan sets up the CPU for torch work, in one place for every learner."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

import torch


def configure_cpu() -> None:
    """One torch thread: the batched matmuls of these small networks do not split
    well, and on 2 cores a second thread only contends (benchmarks/update_step.py)."""
    torch.set_num_threads(1)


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
