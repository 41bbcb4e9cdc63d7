"""Cost of one DDPG update (the CPU cost that matters), change by change.

Measures, side by side in one run (CPU and wall ms per update, median of repeats):
- the bare matmul floor (one 400x300 matmul at the batch size, x the update's MACs);
- autograd's backward (the first build) against the hand-written backward passes
  (what safeplan uses, ``agents/networks.py``), both with fused Adam;
- with the hand-written backward: foreach Adam, and Adam with neither (the
  per-parameter loop) instead of fused; 2 threads instead of 1;
- ``torch.compile`` of the autograd path's networks (when it compiles here);
at batch 32 (paper preset) and 128 (default preset), for 1 and 10 seeds.

The batches are random, so no denormal floats arise; what flushing them saves in real
training shows in benchmarks/ddpg_vs_sb3.py.

    python benchmarks/update_step.py            # -> benchmarks/results/update_step.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from report import header
from safeplan.agents.cpu import flushed_denormals
from safeplan.agents.ddpg import SeedBatchedDDPG, preset

OBS_DIM = 78
RESULTS = Path(__file__).parent / "results" / "update_step.json"


def fake_batch(seeds: int, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "obs": rng.standard_normal((seeds, batch, OBS_DIM)).astype(np.float32),
        "action": rng.random((seeds, batch, 3)).astype(np.float32),
        "reward": rng.standard_normal((seeds, batch)).astype(np.float32),
        "next_obs": rng.standard_normal((seeds, batch, OBS_DIM)).astype(np.float32),
        "terminal": np.zeros((seeds, batch), dtype=np.float32),
    }


def ms_per_update(
    learner: SeedBatchedDDPG, batch: dict, updates: int, autograd: bool, repeats: int = 5
) -> dict[str, float]:
    """CPU and wall milliseconds per update (medians over repeats)."""
    step = (lambda: autograd_update(learner, batch)) if autograd else lambda: learner.update(batch)
    for _ in range(3):
        step()  # warm caches (and compile)
    cpu, wall = [], []
    for _ in range(repeats):
        start_cpu, start_wall = time.process_time(), time.perf_counter()
        for _ in range(updates):
            step()
        cpu.append((time.process_time() - start_cpu) / updates * 1e3)
        wall.append((time.perf_counter() - start_wall) / updates * 1e3)
    return {"cpu_ms": float(np.median(cpu)), "wall_ms": float(np.median(wall))}


def bmm_seconds(seeds: int, batch: int, threads: int, clock=time.process_time) -> float:
    """Time of one (seeds, batch, 400) x (seeds, 400, 300) batched matmul on ``clock``."""
    torch.set_num_threads(threads)
    x = torch.randn(seeds, batch, 400)
    w = torch.randn(seeds, 400, 300)
    for _ in range(10):
        torch.bmm(x, w)
    start = clock()
    n = 200
    for _ in range(n):
        torch.bmm(x, w)
    return (clock() - start) / n


def matmul_floor_ms(seeds: int, batch: int, threads: int) -> float:
    """The update's multiply-adds at the speed of one 400x300 batched matmul."""
    per_matmul = bmm_seconds(seeds, batch, threads)
    macs_matmul = 400 * 300
    # per sample: target actor + target critic forward, critic fwd+bwd (3x), actor fwd+bwd
    # through the critic (3x actor + 3x critic): about 11 network passes of ~152k MACs
    macs_update = 11 * (OBS_DIM * 400 + 403 * 300)
    return per_matmul * macs_update / macs_matmul * 1e3  # CPU ms


def autograd_update(learner: SeedBatchedDDPG, batch: dict[str, np.ndarray]) -> None:
    """The update as first built: the same losses, gradients by autograd."""
    cfg = learner.config
    obs, action, reward, next_obs, terminal = (
        torch.as_tensor(batch[k]) for k in ("obs", "action", "reward", "next_obs", "terminal")
    )
    with flushed_denormals():
        with torch.no_grad():
            target = reward + cfg.gamma * (1.0 - terminal) * learner._target_q(next_obs)
        q = learner.critic(obs, action)
        learner.critic_opt.zero_grad(set_to_none=True)
        ((q - target) ** 2).mean(dim=-1).sum().backward()
        learner.critic_opt.step()
        actor_loss = -learner.critic(obs, learner.actor(obs))[0].mean(dim=-1)
        learner.actor_opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward()
        learner.actor_opt.step()
        learner._soft_update()


def make(seeds: int, batch: int, adam: str, compiled: bool) -> SeedBatchedDDPG:
    learner = SeedBatchedDDPG(preset("default", batch_size=batch), OBS_DIM, list(range(seeds)))
    flags = {"fused": {"fused": True}, "foreach": {"foreach": True}, "loop": {"foreach": False}}[
        adam
    ]
    cfg = learner.config
    learner.actor_opt = torch.optim.Adam(learner.actor.parameters(), lr=cfg.actor_lr, **flags)
    learner.critic_opt = torch.optim.Adam(learner.critic.parameters(), lr=cfg.critic_lr, **flags)
    if compiled:
        learner.actor = torch.compile(learner.actor)
        learner.critic = torch.compile(learner.critic)
    return learner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=40, help="updates per timing repeat")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile row")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for seeds in (1, 10):
        for batch in (32, 128):
            data = fake_batch(seeds, batch, rng)
            # (label, Adam, threads, torch.compile, autograd backward)
            variants = [("autograd, fused Adam, 1 thread", "fused", 1, False, True),
                        ("hand-written backward, fused Adam, 1 thread", "fused", 1, False, False),
                        ("hand-written backward, foreach Adam, 1 thread", "foreach", 1, False, False),
                        ("hand-written backward, plain Adam loop, 1 thread", "loop", 1, False, False),
                        ("hand-written backward, fused Adam, 2 threads", "fused", 2, False, False)]  # fmt: skip
            if not args.no_compile:
                variants.append(("torch.compile, autograd, fused Adam, 1 thread",
                                 "fused", 1, True, True))  # fmt: skip
            floor = matmul_floor_ms(seeds, batch, 1)
            row = {"seeds": seeds, "batch": batch, "matmul_floor_ms": floor}
            for label, adam, threads, compiled, autograd in variants:
                torch.set_num_threads(threads)
                try:
                    learner = make(seeds, batch, adam, compiled)
                    ms = ms_per_update(learner, data, args.updates, autograd)
                except Exception as err:  # torch.compile needs a C++ toolchain; report why not
                    row[label] = f"failed: {type(err).__name__}"
                    continue
                row[label] = ms  # CPU time counts both threads; wall shows what they gain
            torch.set_num_threads(1)
            rows.append(row)
            print(json.dumps(row))
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps({**header("update_step"), "torch": torch.__version__,
                                   "unit": "ms per update (all seeds): CPU and wall", "rows": rows}, indent=2) + "\n")  # fmt: skip
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
