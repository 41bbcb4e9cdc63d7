"""`safeplan train` end to end in a subprocess on a tiny budget, then `evaluate` on the run."""

import csv
import json
import subprocess
import sys

import pytest


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "safeplan.cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow
def test_train_writes_a_folder_per_seed_and_evaluate_reads_it(tmp_path):
    out = tmp_path / "runs"
    done = run("train", "--episodes", "3", "--seeds", "0-1", "--envs-per-seed", "2", "--out", str(out),
               "--set", "n_cvs=2")  # fmt: skip
    assert done.returncode == 0, done.stderr
    for seed in (0, 1):
        folder = out / f"seed_{seed}"
        config = json.loads((folder / "config.json").read_text())
        assert config["seed"] == seed and config["preset"] == "default"
        assert config["scenario_fields"]["n_cvs"] == 2
        rows = list(csv.DictReader(open(folder / "progress.csv")))
        assert len(rows) == 3
        assert {
            "return",
            "reward_progress",
            "collisions",
            "chain_collisions",
            "mean_delta_v",
            "min_ttc",
            "arrived",
        } <= set(rows[0])
        assert (folder / "final.pt").stat().st_size > 0
    evaluated = run(
        "evaluate",
        "--policy",
        str(out / "seed_1"),
        "--policy",
        "no-op",
        "--episodes",
        "4",
        "--json",
    )
    assert evaluated.returncode == 0, evaluated.stderr
    result = json.loads(evaluated.stdout)
    assert set(result["policies"]) == {str(out / "seed_1"), "no-op"}


def test_bad_checkpoint_path_is_one_line(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    done = run("evaluate", "--policy", str(bad), "--episodes", "2")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "bad.pt" in done.stderr


TINY_DDPG = ("--ddpg", "hidden=32,32", "--ddpg", "batch_size=16", "--ddpg", "warmup_steps=50")


def actor_weights(path):
    from safeplan.agents.checkpoint import load_learner

    return [p.detach() for p in load_learner(path).actor.parameters()]


@pytest.mark.slow
def test_training_killed_at_any_moment_resumes_to_the_same_weights(tmp_path):
    import os
    import signal
    import time

    # enough episodes that a kill 0.2 s after the first checkpoint lands before the end
    # on a fast machine (these AVs leave the road within 2 s: an episode is a few steps)
    args = ["train", "--episodes", "30", "--seeds", "0-1", "--envs-per-seed", "1", "--n-avs", "2",
            "--sharing", "leader-follower", "--checkpoint-every", "1", "--set", "n_cvs=2", *TINY_DDPG]  # fmt: skip
    whole = run(*args, "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "safeplan.cli", *args, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 120
    while not (out / "checkpoints" / "LATEST").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)  # somewhere past the first checkpoint, maybe inside the next
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "done.json").exists(), "the run finished before it could be killed"
    resumed = run("train", "--resume", str(out))
    assert resumed.returncode == 0, resumed.stderr
    for seed in (0, 1):
        for a, b in zip(actor_weights(tmp_path / "whole" / f"seed_{seed}" / "final.pt"),
                        actor_weights(out / f"seed_{seed}" / "final.pt"), strict=True):  # fmt: skip
            assert (a == b).all()
        ours = (out / f"seed_{seed}" / "progress.csv").read_text()
        assert ours == (tmp_path / "whole" / f"seed_{seed}" / "progress.csv").read_text()
    again = run("train", "--resume", str(out))  # a finished run is left as it is
    assert again.returncode == 0 and "wrote" in again.stdout


def test_tensorboard_has_sb3_names_and_safety_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "tb"
    done = run("train", "--episodes", "3", "--envs-per-seed", "1", "--out", str(out),
               "--set", "n_cvs=1", *TINY_DDPG[:4], "--ddpg", "warmup_steps=5")  # fmt: skip
    assert done.returncode == 0, done.stderr
    events = EventAccumulator(str(out / "seed_0" / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"rollout/ep_rew_mean", "train/actor_loss", "train/critic_loss", "time/fps",
            "safety/collisions", "safety/chain_collisions", "safety/min_ttc"} <= tags  # fmt: skip
    assert len(events.Scalars("rollout/ep_rew_mean")) == 3


@pytest.mark.slow
def test_an_existing_run_is_not_overwritten_and_resume_needs_a_run(tmp_path):
    out = tmp_path / "r"
    assert (
        run(
            "train", "--episodes", "1", "--envs-per-seed", "1", "--out", str(out), *TINY_DDPG
        ).returncode
        == 0
    )
    again = run("train", "--episodes", "1", "--out", str(out))
    assert again.returncode == 2 and "--resume" in again.stderr
    missing = run("train", "--resume", str(tmp_path / "nothing"))
    assert missing.returncode == 2 and "train.json" in missing.stderr


@pytest.mark.slow
def test_long2018_ppo_trains_from_the_cli_and_evaluates_by_path(tmp_path):
    out = tmp_path / "ppo"
    done = run("train", "--algo", "long2018-ppo", "--episodes", "3", "--envs-per-seed", "2",
               "--n-avs", "2", "--set", "n_cvs=1", "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    config = json.loads((out / "seed_0" / "config.json").read_text())
    assert config["algo"] == "long2018-ppo" and len(config["stages"]) == 2
    assert len(list(csv.DictReader(open(out / "seed_0" / "progress.csv")))) == 3
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "seed_0" / "tb"))
    events.Reload()  # the run layer's scalars (3 episodes end before PPO's first update)
    assert {"rollout/ep_rew_mean", "safety/collisions"} <= set(events.Tags()["scalars"])
    assert (out / "done.json").is_file()
    evaluated = run("evaluate", "--policy", str(out / "seed_0"), "--episodes", "2",
                    "--set", "n_avs=2", "--json")  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr
    refused = run("train", "--algo", "long2018-ppo", "--td3", "--out", str(tmp_path / "x"))
    assert refused.returncode == 2 and "--td3" in refused.stderr


SMALL_PPO = {"rollout_steps": 64, "batch_size": 16, "n_epochs": 2, "hidden": [32, 16]}


def test_a_ppo_group_killed_after_a_checkpoint_resumes_from_the_cli_as_uninterrupted(
    tmp_path, capsys
):
    """`safeplan train --algo long2018-ppo` writes train.json and checkpoints; killed right
    after its first checkpoint, `safeplan train --resume` (reading the PPO settings from
    train.json) ends with the uninterrupted run's progress files and policies."""
    from safeplan.cli import main
    from safeplan.experiments.train import TrainSpec, run_training
    from tests.agents.helpers import assert_same_ppo_runs, killed_after_first_checkpoint

    spec = TrainSpec(algo="long2018-ppo", n_avs=2, episodes=12, seeds=(0, 3), envs_per_seed=2,
                     checkpoint_every=2, fields={"n_cvs": 1}, ppo=SMALL_PPO)  # fmt: skip
    whole = run_training(tmp_path / "whole", spec)

    out = tmp_path / "killed"
    with killed_after_first_checkpoint():
        run_training(out, spec)
    assert json.loads((out / "train.json").read_text())["algo"] == "long2018-ppo"
    assert (out / "checkpoints" / "LATEST").is_file() and not list(out.glob("seed_*/final.pt"))
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert not (out / "checkpoints").exists()
    assert_same_ppo_runs(whole, [out / f"seed_{seed}" for seed in (0, 3)])
    finals = {f: f.stat().st_mtime_ns for f in out.glob("seed_*/final.pt")}
    assert main(["train", "--resume", str(out)]) == 0  # a finished run is left as it is
    assert {f: f.stat().st_mtime_ns for f in out.glob("seed_*/final.pt")} == finals
    assert main(["train", "--algo", "long2018-ppo", "--out", str(out)]) == 2  # not overwritten


@pytest.mark.slow
def test_seeds_split_over_processes_train_as_one_group_and_resume_when_killed(tmp_path):
    """``--workers 2``: the seeds in two processes, a part folder each; every seed's run
    equals the one-group run to batched-matmul rounding; the whole job killed after a
    checkpoint resumes to the uninterrupted split run's bits. (The runs whose start-up
    is not under test run in this process: each process imports torch, seconds here.)"""
    import dataclasses
    import os
    import signal
    import time

    import pytest

    from safeplan.experiments.train import TrainSpec, run_training

    # enough episodes after the first checkpoint that the kill lands before the end
    # (these AVs leave the road within 2 s, so an episode is a few steps)
    args = ["train", "--episodes", "40", "--seeds", "0-2", "--envs-per-seed", "1",
            "--checkpoint-every", "1", "--set", "n_cvs=1", *TINY_DDPG]  # fmt: skip
    spec = TrainSpec(episodes=40, seeds=(0, 1, 2), envs_per_seed=1, checkpoint_every=1,
                     fields={"n_cvs": 1}, ddpg={"hidden": (32, 32), "batch_size": 16,
                                                "warmup_steps": 50})  # fmt: skip
    run_training(tmp_path / "split", dataclasses.replace(spec, workers=2))
    run_training(tmp_path / "one", spec)
    parts = [json.loads((tmp_path / "split" / "parts" / f"part_{k}" / "train.json").read_text())
             for k in (0, 1)]  # fmt: skip
    assert [p["seeds"] for p in parts] == [[0, 1], [2]]
    assert (tmp_path / "split" / "done.json").is_file()
    for seed in (0, 1, 2):
        a, b = (list(csv.DictReader(open(tmp_path / run_ / f"seed_{seed}" / "progress.csv")))
                for run_ in ("split", "one"))  # fmt: skip
        assert len(a) == len(b) == 40
        for row_a, row_b in zip(a, b, strict=True):
            assert float(row_a["return"]) == pytest.approx(float(row_b["return"]), rel=1e-4)
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "safeplan.cli", *args, "--workers", "2",
                             "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    latest = out / "parts" / "part_0" / "checkpoints" / "LATEST"
    deadline = time.time() + 120
    while not latest.exists() and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the runner and its workers, as a job is killed
    proc.wait()
    assert not (out / "done.json").exists(), "the run finished before it could be killed"
    run_training(out, TrainSpec(), resume=True)
    for seed in (0, 1, 2):
        for a, b in zip(actor_weights(tmp_path / "split" / f"seed_{seed}" / "final.pt"),
                        actor_weights(out / f"seed_{seed}" / "final.pt"), strict=True):  # fmt: skip
            assert (a == b).all()
        ours = (out / f"seed_{seed}" / "progress.csv").read_text()
        assert ours == (tmp_path / "split" / f"seed_{seed}" / "progress.csv").read_text()


@pytest.mark.slow
def test_two_threads_train_the_same_weights_twice_and_train_json_keeps_the_count(tmp_path):
    import torch

    from safeplan.experiments.train import TrainSpec, load_spec, run_training

    # 20 and 31 env steps, updates from step 5 on: the threaded matmuls are exercised
    spec = TrainSpec(episodes=2, seeds=(0, 1), envs_per_seed=1, threads=2,
                     ddpg={"batch_size": 16, "warmup_steps": 5})  # fmt: skip
    before = torch.get_num_threads()
    try:
        for name in ("a", "b"):
            run_training(tmp_path / name, spec)
            assert torch.get_num_threads() == 2  # the trainer set it
    finally:
        torch.set_num_threads(before)
    assert load_spec(tmp_path / "a").threads == 2  # what --resume goes on with
    for seed in (0, 1):
        for a, b in zip(actor_weights(tmp_path / "a" / f"seed_{seed}" / "final.pt"),
                        actor_weights(tmp_path / "b" / f"seed_{seed}" / "final.pt"), strict=True):  # fmt: skip
            assert torch.equal(a, b)


def test_train_keeps_reward_overrides_in_train_json_and_refuses_bad_ones(tmp_path):
    out = tmp_path / "run"
    done = run("train", "--episodes", "1", "--envs-per-seed", "1", "--ddpg", "hidden=16,16",
               "--reward", "w_collision=100", "--no-progress", "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "train.json").read_text())["reward"] == {"w_collision": 100}
    config = json.loads((out / "seed_0" / "config.json").read_text())
    assert config["reward"]["w_collision"] == 100.0  # the resolved reward
    for bad in ("w_colision=1", "w_off_road=-3"):
        refused = run("train", "--episodes", "1", "--reward", bad, "--out", str(tmp_path / bad))
        assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
        assert "reward" in refused.stderr and not (tmp_path / bad).exists()
