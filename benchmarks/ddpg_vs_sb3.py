"""safeplan's DDPG against Stable-Baselines3's DDPG with the same hyperparameters, side
by side in one run: env steps/s while training, and final evaluation return.

Same settings for both: actor and critic 400/300, learning rate 1e-3 (SB3 has one rate
for both), gamma 0.99, tau 0.005, Gaussian action noise 0.1 of the half-range, uniform
random actions for the first 100 steps, one gradient step per env step, replay 200k;
batch 32 and 256. Both run on 1 torch thread (equal conditions; safeplan's design is
one thread per process, seeds batched on it).

Rows: SB3 one seed at a time; SB3 seed 0 again with denormals flushed to zero (as
safeplan's updates run, ``safeplan.agents.cpu``; SB3 does not do it, so this row shows
how much of the gap is that one setting); safeplan one seed; safeplan 3 seeds at once
(the returns compared); safeplan 10 seeds at once (throughput over a shorter window),
on 1 thread and on 2 (both cores), and as two processes of 5 seeds side by side, one
thread each (both cores, the way ``reproduce``'s pool uses them). Beside them, the ceiling the matmuls alone put on
10 seeds: the update's multiply-adds at the speed of this machine's batched matmul of
that shape, 1 and 2 threads; no update can be faster than it.

    python benchmarks/ddpg_vs_sb3.py                  # -> benchmarks/results/ddpg_vs_sb3.json
    python benchmarks/ddpg_vs_sb3.py --steps 5000     # a shorter check
    python benchmarks/ddpg_vs_sb3.py --cases pendulum:32 --tag b32   # one case, own file
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import safeplan  # noqa: F401  (registers safeplan/ ids)
from report import header
from safeplan.agents.cpu import flushed_denormals
from safeplan.agents.ddpg import preset
from safeplan.agents.gym_trainer import GymTrainer
from update_step import bmm_seconds  # a sibling script: benchmarks/ is on sys.path

RESULTS = Path(__file__).parent / "results" / "ddpg_vs_sb3.json"
WARMUP = 100
EVAL_EPISODES = 10


def safeplan_config(batch: int):
    return preset("default", actor_lr=1e-3, critic_lr=1e-3, batch_size=batch, noise="gaussian",
                  noise_sigma=0.1, noise_sigma_steer=None, warmup_actions="uniform",
                  warmup_steps=WARMUP)  # fmt: skip


def run_safeplan(
    env_id: str, seeds: list[int], batch: int, steps: int, evaluate: bool, window: bool = False,
    threads: int = 1,
) -> dict:  # fmt: skip
    """``window``: time ``steps`` steps after the warm-up (a throughput window that
    would otherwise count the update-free warm-up steps)."""
    trainer = GymTrainer(env_id, seeds, safeplan_config(batch))
    torch.set_num_threads(threads)  # after the trainer, which sets its one thread
    if window:
        trainer.run(WARMUP)
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    trainer.run(steps)
    wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
    torch.set_num_threads(1)
    row = {"impl": "safeplan", "seeds_at_once": len(seeds), "batch": batch, "steps": steps,
           "env_steps_per_s": steps * len(seeds) / wall, "cpu_s": cpu, "wall_s": wall,
           "torch_threads": threads}  # fmt: skip
    if evaluate:
        returns = trainer.evaluate(EVAL_EPISODES).mean(axis=1)
        row["eval_return_per_seed"] = returns.tolist()
    return row


def run_sb3(env_id: str, seed: int, batch: int, steps: int, flush_denormals: bool = False) -> dict:
    from stable_baselines3 import DDPG
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.noise import NormalActionNoise

    from sb3_long2018 import silent_logger

    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    noise = NormalActionNoise(np.zeros(low.shape), 0.1 * (high - low) / 2)
    model = DDPG("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000,
                 learning_starts=WARMUP, batch_size=batch, tau=0.005, gamma=0.99,
                 train_freq=1, gradient_steps=1, action_noise=noise,
                 policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu")  # fmt: skip
    model.set_logger(silent_logger())
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    with flushed_denormals() if flush_denormals else contextlib.nullcontext():
        model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
    mean, _ = evaluate_policy(model, gym.make(env_id), n_eval_episodes=EVAL_EPISODES)
    return {"impl": "sb3", "seed": seed, "batch": batch, "steps": steps,
            "env_steps_per_s": steps / wall, "cpu_s": cpu, "wall_s": wall,
            "eval_return": float(mean), "torch_threads": torch.get_num_threads(),
            "denormals_flushed": flush_denormals}  # fmt: skip


def _window_run(args: tuple) -> dict:
    env_id, seeds, batch, steps = args
    torch.set_num_threads(1)
    return run_safeplan(env_id, seeds, batch, steps, evaluate=False, window=True)


def run_split(env_id: str, seeds: list[int], batch: int, steps: int, processes: int) -> dict:
    """The seeds as ``processes`` seed-batched groups trained side by side, one process
    and one thread each; env steps/s of all of them over the longest group's window
    (each group times its own window after its warm-up: the windows overlap but for
    the few seconds the processes take to start)."""
    groups = [[int(s) for s in g] for g in np.array_split(seeds, processes)]
    with ProcessPoolExecutor(processes, mp_context=get_context("spawn")) as pool:
        parts = list(pool.map(_window_run, [(env_id, g, batch, steps) for g in groups]))
    wall = max(part["wall_s"] for part in parts)
    return {"impl": "safeplan", "seeds_at_once": len(seeds), "processes": processes,
            "batch": batch, "steps": steps, "env_steps_per_s": steps * len(seeds) / wall,
            "wall_s": wall, "torch_threads": 1, "groups": parts}  # fmt: skip


def update_macs_per_sample(obs_dim: int, act_dim: int) -> int:
    """Multiply-adds of one DDPG update per batch sample, 400/300 networks: target actor
    and critic forward; critic forward and backward (weights and inputs, ~2 passes);
    actor forward, critic forward on its action and backward to the action (~2 passes),
    actor backward (~2 passes): 4 actor and 6 critic passes in all."""
    actor = obs_dim * 400 + 400 * 300 + 300 * act_dim
    critic = obs_dim * 400 + (400 + act_dim) * 300 + 300
    return 4 * actor + 6 * critic


def matmul_ceiling(env_id: str, seeds: int, batch: int, threads: int, sb3_rate: float) -> dict:
    """Env steps/s that 10 seeds could reach (one update per env step) if the update
    were nothing but its multiply-adds at the measured batched-matmul speed."""
    env = gym.make(env_id)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    per_matmul_s = bmm_seconds(seeds, batch, threads, clock=time.perf_counter)  # wall: 2 threads
    torch.set_num_threads(1)
    gflops = 2 * seeds * batch * 400 * 300 / per_matmul_s / 1e9
    update_s = 2 * seeds * batch * update_macs_per_sample(obs_dim, act_dim) / (gflops * 1e9)
    ceiling = seeds / update_s
    return {"impl": "matmul ceiling", "seeds_at_once": seeds, "batch": batch,
            "threads": threads, "matmul_gflops": gflops, "update_floor_ms": update_s * 1e3,
            "ceiling_env_steps_per_s": ceiling, "ceiling_speedup_vs_sb3": ceiling / sb3_rate}  # fmt: skip


def _shown(row: dict) -> dict:
    """Print a run's row as soon as it is done (a long benchmark shows its progress)."""
    print(json.dumps(row), flush=True)
    return row


def compare(env_id: str, steps: int, batches: list[int], throughput_steps: int) -> list[dict]:
    rows = []
    for batch in batches:
        sb3 = [_shown(run_sb3(env_id, seed, batch, steps)) for seed in range(3)]
        sb3_flushed = _shown(run_sb3(env_id, 0, batch, steps, flush_denormals=True))
        one = _shown(run_safeplan(env_id, [0], batch, steps, evaluate=False))
        three = _shown(run_safeplan(env_id, [0, 1, 2], batch, steps, evaluate=True))
        ten = _shown(
            run_safeplan(env_id, list(range(10)), batch, throughput_steps, False, window=True)
        )
        ten_two = _shown(  # both cores on the 10 seeds
            run_safeplan(env_id, list(range(10)), batch, throughput_steps, False, True, threads=2)
        )
        ten_split = _shown(run_split(env_id, list(range(10)), batch, throughput_steps, 2))
        sb3_rate = float(np.mean([r["env_steps_per_s"] for r in sb3]))
        ceilings = [_shown(matmul_ceiling(env_id, 10, batch, t, sb3_rate)) for t in (1, 2)]
        summary = {
            "env": env_id, "batch": batch, "steps": steps,
            "sb3_env_steps_per_s": sb3_rate,
            "sb3_eval_return_mean": float(np.mean([r["eval_return"] for r in sb3])),
            "safeplan_eval_return_mean": float(np.mean(three["eval_return_per_seed"])),
            "single_run_speedup_vs_sb3": one["env_steps_per_s"] / sb3_rate,
            "ten_seeds_speedup_vs_one_sb3_run": ten["env_steps_per_s"] / sb3_rate,
            "ten_seeds_two_threads_speedup_vs_one_sb3_run": ten_two["env_steps_per_s"] / sb3_rate,
            "ten_seeds_two_processes_speedup_vs_one_sb3_run": ten_split["env_steps_per_s"] / sb3_rate,
            "ten_seeds_matmul_ceiling_speedup_1_2_threads": [
                c["ceiling_speedup_vs_sb3"] for c in ceilings
            ],
            "sb3_flushed_env_steps_per_s": sb3_flushed["env_steps_per_s"],
            "single_run_speedup_vs_sb3_flushed": one["env_steps_per_s"]
            / sb3_flushed["env_steps_per_s"],
            "runs": [*sb3, sb3_flushed, one, three, ten, ten_two, ten_split, *ceilings],
        }  # fmt: skip
        print(json.dumps({k: v for k, v in summary.items() if k != "runs"}), flush=True)
        rows.append(summary)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="Pendulum training steps")
    parser.add_argument("--safeplan-steps", type=int, default=10_000,
                        help="SuddenSlowdown training steps")  # fmt: skip
    parser.add_argument("--throughput-steps", type=int, default=1_000,
                        help="steps of the 10-seed throughput window")  # fmt: skip
    parser.add_argument("--cases", nargs="+", default=["pendulum:32", "pendulum:256", "safeplan:256"],
                        help="ENV:BATCH, ENV pendulum or safeplan (SuddenSlowdown)")  # fmt: skip
    parser.add_argument("--tag", default="", help="results file suffix (for split runs)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for case in args.cases:
        env_name, _, batch = case.partition(":")
        env_id, steps = {"pendulum": ("Pendulum-v1", args.steps),
                         "safeplan": ("safeplan/SuddenSlowdown-v0", args.safeplan_steps)}[env_name]  # fmt: skip
        rows += compare(env_id, steps, [int(batch)], args.throughput_steps)
    path = RESULTS.with_name(f"ddpg_vs_sb3{'_' + args.tag if args.tag else ''}.json")
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps({**header("ddpg_vs_sb3"), "torch": torch.__version__,
                                "torch_threads": 1, "rows": rows}, indent=2) + "\n")  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
