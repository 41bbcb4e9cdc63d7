"""What a compiled kernel's call costs with 20 array arguments passed three ways:
flat (as the simulator's kernels take them), as one named tuple (numba types it in
Python at every call), and as one structref built beforehand (numba reads its type
from the instance). The kernel reads two of the arrays, so the figure is the call.

    python benchmarks/kernel_arguments.py [--calls 200000]
                                          # -> benchmarks/results/kernel_arguments.json
"""

from __future__ import annotations

import argparse
import json
import time
from collections import namedtuple
from pathlib import Path

import numpy as np
from numba import njit, types
from numba.experimental import structref

from report import header

RESULTS = Path(__file__).parent / "results" / "kernel_arguments.json"
N_ARRAYS = 20
NAMES = [f"a{k}" for k in range(N_ARRAYS)]


@structref.register
class ArraysType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


class Arrays(structref.StructRefProxy):
    """20 arrays under names, one typed argument."""


structref.define_proxy(Arrays, ArraysType, NAMES)
Named = namedtuple("Named", NAMES)


def _flat_kernel():
    """A kernel of 20 positional arrays (written out, as a real one is)."""
    source = f"def flat({', '.join(NAMES)}):\n    return a0[0] + a19[0]\n"
    scope: dict = {}
    exec(source, scope)  # a fixed string: the 20 parameters spelled out
    return njit(scope["flat"])


@njit
def via_named(t):
    return t.a0[0] + t.a19[0]


@njit
def via_structref(s):
    return s.a0[0] + s.a19[0]


def cost_us(kernel, args, calls: int) -> float:
    kernel(*args)  # compiled before timing
    start = time.perf_counter()
    for _ in range(calls):
        kernel(*args)
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000)
    args = parser.parse_args()
    arrays = [np.zeros(16) for _ in NAMES]
    ways = {
        "flat": (_flat_kernel(), arrays),
        "named_tuple": (via_named, [Named(*arrays)]),
        "structref_built_once": (via_structref, [Arrays(*arrays)]),
    }
    rounds = {name: [] for name in ways}
    for _ in range(3):  # interleaved, so a noisy moment hits every way alike
        for name, (kernel, call_args) in ways.items():
            rounds[name].append(cost_us(kernel, call_args, args.calls))
    best = {name: min(times) for name, times in rounds.items()}
    result = {
        **header("kernel_arguments"),
        "arrays": N_ARRAYS,
        "us_per_call": best,
        "relative_to_flat": {name: best[name] / best["flat"] for name in best},
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    for name, value in best.items():
        print(f"{name:22s} {value:.2f} us a call")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
