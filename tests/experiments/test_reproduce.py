"""`safeplan reproduce` on a micro protocol: every output, resume, same numbers for any
worker count, clear errors."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from safeplan.agents.ddpg import PRESETS
from safeplan.agents.long2018 import load_long2018
from safeplan.agents.policies import STRONG_RULE
from safeplan.errors import ConfigError
from safeplan.experiments.report import blocks, bootstrap_ci, episodes_to_zero, reward_curves
from safeplan.experiments.reproduce import (
    BASELINES,
    Protocol,
    Task,
    grid,
    load_protocol,
    reproduce,
    task_progress,
    work_units,
)

MICRO = dict(
    seeds=2, episodes=4, eval_episodes=6, envs_per_seed=1, ppo=False, planner=False,
    ddpg={"hidden": [32, 32], "warmup_steps": 50, "batch_size": 16},
)  # fmt: skip


def quiet(_text: str) -> None:
    pass


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    reproduce(out, Protocol.quick(**MICRO), workers=1, log=quiet)
    return out


def test_every_output_is_written(micro_run):
    out = micro_run
    for name in ("fig5_rewards.png", "fig6_collisions.png", "claims.md", "claims.json",
                 "evaluation.md", "report.md", "episode_cooperative.gif",
                 "episode_competitive.gif"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    # with one AV the modes coincide: one 1-AV group stands for both
    trained = ["ddpg_cooperative_1av", "ddpg_cooperative_2av", "ddpg_competitive_2av"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(trained)
    for name in trained:
        folder = out / "runs" / name
        assert (folder / "done.json").is_file()
        for seed in (0, 1):
            assert (folder / f"seed_{seed}" / "final.pt").is_file()
            assert any((folder / f"seed_{seed}" / "tb").iterdir())
    claims = json.loads((out / "claims.json").read_text())
    keys = {c["claim"] for c in claims}
    # mode comparisons on the 2-AV groups only; reward in return units, held out too
    assert {"competitive-collisions:2av", "cooperative-reward:2av",
            "cooperative-reward-held-out:2av", "zero-collisions-sooner:2av",
            "scales:cooperative", "scales:competitive"} <= keys  # fmt: skip
    assert not any(k.endswith(":1av") for k in keys)
    assert sum(k.startswith("failures-fall:") for k in keys) == 3
    # the paper's scheme trains the grid
    for name in trained:
        assert (
            json.loads((out / "runs" / name / "train.json").read_text())["sharing"]
            == "leader-follower"
        )
    table = (out / "evaluation.md").read_text()
    for name in ("DDPG cooperative, 2 AV (leader-follower, the paper's scheme), pooled over 2 seeds",
                 "DDPG cooperative, 2 AV (leader-follower, the paper's scheme), mean over 2 seeds",
                 "DDPG cooperative = competitive, 1 AV", "| success | failure | arrival |",
                 "| rss-idm-mobil-120 |", "| full-stop |", "staged-braking", "no-op"):  # fmt: skip
        assert name in table
    # every task's time is recorded and listed in the report, with the invocation's wall
    timed = {p.stem for p in (out / "timings").glob("*.json")}
    assert timed == set(trained) | {"1av", "2av", "invocations"}
    report = (out / "report.md").read_text()
    for line in ("DDPG competitive, 2 AV (leader-follower, the paper's scheme): ",
                 "DDPG cooperative = competitive, 1 AV (leader-follower, the paper's scheme): ",
                 "evaluation, 1 AV: ", "the modes coincide", "(one invocation)"):  # fmt: skip
        assert line in report
    assert "not recorded" not in report
    import torch

    from safeplan.agents.cpu import cpu_model

    # the machine line names what decides the rounding: the CPU and torch's kernels
    assert f"{cpu_model()} (torch kernels: {torch.backends.cpu.get_cpu_capability()})" in report


def test_rerun_skips_finished_work_and_other_workers_give_the_same_numbers(
    micro_run, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    out = Path("again")  # relative, as `make demo` gives it
    shutil.copytree(micro_run / "runs", out / "runs")  # training done, evaluation not
    shutil.copy(micro_run / "protocol.json", out / "protocol.json")
    lines = []
    reproduce(out, Protocol.quick(**MICRO), workers=2, gifs=False, log=lines.append)
    assert "training: 3/3 done already, 0 to run" in lines
    assert (out / "claims.json").read_text() == (micro_run / "claims.json").read_text()
    for n in (1, 2):
        ours = json.loads((out / "evaluation" / f"{n}av.json").read_text())
        theirs = json.loads((micro_run / "evaluation" / f"{n}av.json").read_text())
        assert ours == theirs


def test_report_only_recomputes_the_claims_from_the_kept_files_alone(micro_run, tmp_path):
    """What results/paper commits (protocol, timings, evaluation, each run's train.json,
    config.json and progress.csv: no weights) is enough for the claims, byte for byte."""
    kept = tmp_path / "kept"
    for pattern in ("protocol.json", "timings/*.json", "evaluation/*.json", "runs/*/train.json",
                    "runs/*/done.json", "runs/*/seed_*/config.json", "runs/*/seed_*/progress.csv",
                    "episode_*.gif"):  # fmt: skip
        for file in micro_run.glob(pattern):
            target = kept / file.relative_to(micro_run)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(file, target)
    assert not list(kept.rglob("*.pt"))
    assert_report_only_rebuilds(kept, micro_run)
    assert (kept / "fig5_rewards.png").stat().st_size > 0


def assert_report_only_rebuilds(folder: Path, reference: Path) -> None:
    """``reproduce --report-only`` on ``folder`` writes the claims, tables and report
    of ``reference`` byte for byte."""
    out = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "reproduce", "--report-only", "--out", str(folder)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    for name in ("claims.json", "claims.md", "evaluation.md", "report.md"):
        assert (folder / name).read_bytes() == (reference / name).read_bytes(), name


def test_report_only_on_a_folder_without_a_protocol_is_one_line(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "reproduce", "--report-only", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "protocol.json" in out.stderr


def test_two_workers_train_the_same_weights_as_one(micro_run, tmp_path):
    import torch

    from safeplan.agents.checkpoint import load_learner

    # the same task (cooperative, 2 AVs) beside another in a pool of two workers
    protocol = Protocol.quick(
        **{**MICRO, "eval_episodes": 2, "n_avs": (1, 2), "modes": ("cooperative",)}
    )
    reproduce(tmp_path, protocol, workers=2, gifs=False, log=quiet)
    for n in (1, 2):
        path = f"runs/ddpg_cooperative_{n}av/seed_1/final.pt"
        ours = load_learner(tmp_path / path).actor.parameters()
        theirs = load_learner(micro_run / path).actor.parameters()
        assert all(torch.equal(a, b) for a, b in zip(ours, theirs, strict=True))


def test_another_protocol_in_the_same_folder_is_refused(micro_run):
    with pytest.raises(ConfigError, match="another protocol"):
        reproduce(micro_run, Protocol.quick(**{**MICRO, "episodes": 5}), workers=1, log=quiet)


def test_status_shows_a_ppo_groups_slowest_seed(tmp_path):
    units = work_units(grid(Protocol.quick(seeds=2))[0])
    ppo = next(t for t in units if t.kind == "long2018-ppo")
    assert task_progress(ppo, tmp_path) is None  # queued
    (tmp_path / "timings").mkdir()
    (tmp_path / "timings" / f"{ppo.key}.started").touch()
    assert task_progress(ppo, tmp_path) == f"{ppo.name} started"  # no rollout done yet
    folder = tmp_path / "runs" / ppo.name
    for seed, episodes in ((0, 7), (1, 50)):
        (folder / f"seed_{seed}").mkdir(parents=True)
        rows = "".join(f"{k},0\n" for k in range(episodes))
        (folder / f"seed_{seed}" / "progress.csv").write_text("episode,env_step\n" + rows)
    assert task_progress(ppo, tmp_path) == f"{ppo.name} ep 7/50"


def test_grid_is_modes_by_avs_plus_ppo_and_evaluates_on_held_out_seeds():
    train, evaluate = grid(Protocol())
    names = [t.name for t in train]
    assert names == ["ddpg_cooperative_1av", "ddpg_competitive_1av", "planner_1av", "long2018-ppo_1av",
                     "ddpg_cooperative_2av", "ddpg_competitive_2av", "planner_2av",
                     "long2018-ppo_2av"]  # fmt: skip
    assert all(t.args["seeds"] == list(range(10)) and t.args["episodes"] == 500 for t in train)
    # one AV: competitive reads the cooperative runs; every other configuration its own
    assert [t.runs for t in train] == [names[0], names[0], *names[2:]]
    # the planner: its preset, cooperative, the paper's sharing; the paper rows' preset
    planners = [t for t in train if t.is_planner]
    assert [t.name for t in planners] == ["planner_1av", "planner_2av"]
    assert all(t.args["preset"] == "planner" and t.args["mode"] == "cooperative"
               and t.args["ddpg"] == {} for t in planners)  # fmt: skip
    assert all(
        t.args["preset"] == "default" for t in train if t.kind == "ddpg" and not t.is_planner
    )
    # the paper's rows on the planner's preset stay the paper's rows
    paper_rows = [t for t in grid(Protocol(preset="planner"))[0] if t.kind == "ddpg"]
    assert [t.name for t in paper_rows if not t.is_planner] == names[:2] + names[4:6]
    # training env copies are seeded 1000 * seed + copy: all below the held-out seeds
    assert all(e.args["seed"] > 1000 * 9 + 4 for e in evaluate)
    # each runs folder once (evaluate expands it to its seeds), then every baseline
    baselines = list(BASELINES)
    assert evaluate[0].args["policies"] == [
        "runs/ddpg_cooperative_1av",
        "runs/planner_1av",
        "runs/long2018-ppo_1av",
        *baselines,
    ]
    assert evaluate[1].args["policies"] == [
        "runs/ddpg_cooperative_2av", "runs/ddpg_competitive_2av", "runs/planner_2av",
        "runs/long2018-ppo_2av", *baselines,
    ]  # fmt: skip
    assert STRONG_RULE in baselines and "full-stop" in baselines
    assert all(e.args["episodes"] >= 2000 for e in evaluate)  # 200 cannot tell 0 from 0.005
    assert all(t.args["sharing"] == "leader-follower" for t in train if t.kind == "ddpg")


def test_work_units_run_more_avs_first_the_planner_then_ddpg_first_one_per_group():
    units = work_units(grid(Protocol(seeds=3))[0])
    assert [u.key for u in units] == [
        "planner_2av", "ddpg_cooperative_2av", "ddpg_competitive_2av", "long2018-ppo_2av",
        "planner_1av", "ddpg_cooperative_1av", "long2018-ppo_1av",
    ]  # fmt: skip
    assert all(u.args["seeds"] == [0, 1, 2] for u in units)
    assert all(isinstance(u, Task) and u.runs == u.name for u in units)


def test_ray_backend_without_ray_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(ConfigError, match="pip install"):
        reproduce(tmp_path, Protocol.quick(**MICRO), workers=1, backend="ray", log=quiet)


def test_claim_statistics_on_known_data():
    rows = [{"av_collisions": float(c)} for c in [1, 1, 0, 1, 0, 0, 0, 0]]
    np.testing.assert_array_equal(blocks(rows, 2), [2, 1, 0, 0])
    assert episodes_to_zero(rows, 2) == 4.0  # collisions stop after the second block
    assert episodes_to_zero(rows[:4], 2) == 4.0  # the last block has one: the budget
    late = [{"av_collisions": float(c)} for c in [0, 0, 1, 0, 0, 0]]
    assert episodes_to_zero(late, 2) == 4.0  # a collision-free first block does not count
    assert episodes_to_zero(late[:2], 2) == 0.0  # never a collision
    value, low, high = bootstrap_ci(lambda a: float(a.mean()), np.array([1.0, 2.0, 3.0]))
    assert value == 2.0 and 1.0 <= low < 2.0 < high <= 3.0


def test_reward_curves_run_to_the_second_longest_seed():
    def seed(n_episodes, steps_each, ret):
        return [{"env_step": steps_each * (e + 1) - 1, "return": ret} for e in range(n_episodes)]

    runs = [seed(10, 5, 1.0), seed(10, 10, 2.0), seed(10, 20, 3.0)]  # ends 50, 100, 200 steps
    steps, curves = reward_curves(runs, envs_per_seed=2, block=2)
    assert steps[-1] == 200  # the second-longest seed's end: 100 decision steps x 2 copies
    np.testing.assert_array_equal(np.isnan(curves[0]), steps > 100)  # the first ends at 100
    assert not np.isnan(curves[1:]).any()
    np.testing.assert_allclose(curves[2], 3.0)


def test_cli_quick_help_and_bad_backend(tmp_path):
    done = subprocess.run([sys.executable, "-m", "safeplan.cli", "reproduce", "--backend", "slurm",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2 and "local or ray" in done.stderr


@pytest.mark.slow
def test_ray_backend_gives_the_same_weights_and_progress(micro_run, tmp_path):
    pytest.importorskip("ray")  # a test dependency: installed by `make test`
    import torch

    from safeplan.agents.checkpoint import load_learner

    protocol = Protocol.quick(
        **{**MICRO, "eval_episodes": 2, "n_avs": (2,), "modes": ("competitive",)}
    )
    reproduce(tmp_path, protocol, workers=2, backend="ray", gifs=False, log=quiet)
    path = "runs/ddpg_competitive_2av/seed_0/final.pt"
    ours = load_learner(tmp_path / path).actor.parameters()
    theirs = load_learner(micro_run / path).actor.parameters()
    assert all(torch.equal(a, b) for a, b in zip(ours, theirs, strict=True))
    for seed in (0, 1):
        csv_path = f"runs/ddpg_competitive_2av/seed_{seed}/progress.csv"
        assert (tmp_path / csv_path).read_text() == (micro_run / csv_path).read_text()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers die with it on Linux")
def test_killing_the_runner_mid_grid_loses_and_recomputes_nothing_finished(tmp_path):
    import os
    import signal
    import time

    from tests.experiments.processes import live_processes_in_group

    out = tmp_path / "grid"
    args = [sys.executable, "-m", "safeplan.cli", "reproduce", "--quick", "--no-ppo", "--no-planner", "--no-gifs",
            "--seeds", "2", "--episodes", "4", "--eval-episodes", "4", "--envs-per-seed", "1",
            "--workers", "1", "--ddpg", "hidden=32,32", "--ddpg", "warmup_steps=50",
            "--ddpg", "batch_size=16", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )  # its own group: the runner and its worker
    deadline = time.time() + 240
    while not list(out.glob("runs/*/done.json")) and time.time() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)  # the runner alone
    proc.wait()
    # its pool worker dies with it a moment later (pool.py), and until then it can still
    # finish a run: look at the folder only once the worker is gone (the test failed once
    # on a loaded machine, and this race is the one we found)
    deadline = time.time() + 30
    while live_processes_in_group(proc.pid) and time.time() < deadline:
        time.sleep(0.05)
    assert not live_processes_in_group(proc.pid), "the pool worker outlived its runner"
    finished = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/**/final.pt")}
    finished_runs = [p.parent for p in out.glob("runs/*/done.json")]
    assert finished_runs and not (out / "claims.json").exists()
    again = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"training: {len(finished_runs)}/3 done already" in again.stderr
    for path, mtime in finished.items():
        if path.parent.parent in finished_runs:
            assert path.stat().st_mtime_ns == mtime, f"{path} was recomputed"
    assert json.loads((out / "claims.json").read_text())


def test_one_worker_reports_the_tasks_still_to_run(monkeypatch, tmp_path):
    import safeplan.experiments.reproduce as reproduce_module

    ran, reported = [], []
    monkeypatch.setattr(reproduce_module, "run_task", lambda task, out: ran.append(task))
    tasks = ["a", "b", "c"]
    reproduce_module.run_local(tasks, tmp_path, 1, lambda pending, all_tasks: reported.append(
        len(all_tasks) - len(pending)))  # fmt: skip
    assert ran == tasks
    assert reported == [1, 2, 3]  # done counts after each task, not "all done" at once


def test_an_evaluation_of_other_policies_is_redone(micro_run, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(micro_run, out)
    lines = []
    reproduce(out, Protocol.quick(**MICRO), workers=1, gifs=False, log=lines.append)
    assert "evaluation: 2/2 done already, 0 to run" in lines
    # retrained policies (here: two seeds' files swapped) make the 2-AV evaluation stale
    run = out / "runs" / "ddpg_cooperative_2av"
    a, b = run / "seed_0" / "final.pt", run / "seed_1" / "final.pt"
    a_bytes = a.read_bytes()
    a.write_bytes(b.read_bytes())
    b.write_bytes(a_bytes)
    lines.clear()
    reproduce(out, Protocol.quick(**MICRO), workers=1, gifs=False, log=lines.append)
    assert "evaluation: 1/2 done already, 1 to run" in lines
    redone = json.loads((out / "evaluation" / "2av.json").read_text())
    before = json.loads((micro_run / "evaluation" / "2av.json").read_text())
    seeds = [f"runs/ddpg_cooperative_2av/seed_{s}" for s in (0, 1)]
    assert redone["policies"][seeds[0]] == before["policies"][seeds[1]]


def test_one_av_trains_the_same_weights_in_every_mode(tmp_path):
    """Why the grid trains the 1-AV group once: the modes coincide with one AV."""
    import torch

    from safeplan.agents.checkpoint import load_learner
    from safeplan.experiments.train import TrainSpec, run_training

    folders = {}
    for mode in ("cooperative", "competitive"):
        spec = TrainSpec(scenario="mixed", mode=mode, n_avs=1, episodes=3, seeds=(0,),
                         envs_per_seed=2, fields={"n_cvs": 2}, ddpg=MICRO["ddpg"])  # fmt: skip
        folders[mode] = run_training(tmp_path / mode, spec)[0]
    ours, theirs = (load_learner(folders[m] / "final.pt") for m in ("cooperative", "competitive"))
    for a, b in zip(ours.actor.parameters(), theirs.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    rows = [(folders[m] / "progress.csv").read_text() for m in folders]
    assert rows[0] == rows[1] and rows[0].count("\n") > 3


def test_records_of_other_runs_do_not_count_as_this_runs_time(micro_run, tmp_path):
    """A clean clone holds the committed results' timings but no run folders: a fresh
    run replaces those records instead of adding to them, and ignores stale ones."""
    out = tmp_path / "fresh"
    shutil.copytree(micro_run / "timings", out / "timings")
    shutil.copy(micro_run / "protocol.json", out / "protocol.json")
    for path in (out / "timings").glob("*.json"):
        if path.name != "invocations.json":  # a list of records; kept as committed
            path.write_text(json.dumps({"wall_s": 99999.0}))
    for stale in ("ddpg_competitive_1av", "long2018-ppo_1av"):  # the former schedule's
        (out / "timings" / f"{stale}.json").write_text(json.dumps({"wall_s": 99999.0}))
    (out / "timings" / "ddpg_competitive_2av.started").touch()  # left by another run
    statuses = []
    reproduce(out, Protocol.quick(**MICRO), workers=1, gifs=False, log=statuses.append)
    # after the first unit, the other training units and both evaluations are queued,
    # not "started" by the stale marker
    assert (
        next(line for line in statuses if line.startswith("  1/5 done")) == "  1/5 done; 4 queued"
    )
    import re

    report = (out / "report.md").read_text()
    times = [float(t) for t in re.findall(r"^  - [^\n]*: (\d+) s", report, flags=re.MULTILINE)]
    assert len(times) == 5 and max(times) < 9999  # 3 DDPG groups (no PPO here), 2 evaluations
    assert "ddpg_competitive_1" not in report
    assert "DDPG cooperative = competitive, 1 AV (leader-follower, the paper's scheme): " in report


def test_an_interrupted_ppo_group_trains_again_to_the_same_bits_and_a_finished_one_is_kept(
    tmp_path,
):
    """A PPO task stopped before its group ended (train.json, no done.json, no
    checkpoint yet) trains the whole group again, as a DDPG task does: the seed that
    had finished gets the same weights, the other its folder."""
    from safeplan.experiments.reproduce import run_task

    (task,) = [u for u in work_units(grid(Protocol.quick(seeds=2, episodes=1, n_avs=(1,),
                                                         envs_per_seed=1))[0])
               if u.kind == "long2018-ppo"]  # fmt: skip
    run_task(task, str(tmp_path))
    folder = tmp_path / "runs" / task.name
    kept = load_long2018(folder / "seed_0" / "final.pt").policy
    (folder / "done.json").unlink()  # as if killed before seed 1 finished
    shutil.rmtree(folder / "seed_1")
    run_task(task, str(tmp_path))
    again = load_long2018(folder / "seed_0" / "final.pt").policy
    assert all(torch.equal(again[k], kept[k]) for k in kept)
    config = json.loads((folder / "seed_1" / "config.json").read_text())
    assert config["seeds_trained_together"] == [0, 1] and (folder / "seed_1" / "final.pt").is_file()
    assert (folder / "done.json").is_file()
    stamp = (folder / "done.json").stat().st_mtime_ns
    run_task(task, str(tmp_path))  # finished: left as it is
    assert (folder / "done.json").stat().st_mtime_ns == stamp


def test_a_task_starts_as_soon_as_what_it_needs_is_done():
    """The 2-AV evaluation starts when the 2-AV training ends, beside the 1-AV
    training still running, not after it; nothing starts before what it needs."""
    from safeplan.experiments.reproduce import run_when_ready

    train_2av, train_1av = Task("ddpg", "t2", {}), Task("ddpg", "t1", {})
    eval_2av, eval_1av = Task("evaluate", "2av", {}), Task("evaluate", "1av", {})
    needs = {"2av": {"t2"}, "1av": {"t1"}}

    def schedule(tasks, limit):
        events, running = [], []

        def start(task):
            events.append(f"start {task.key}")
            running.append(task.key)
            return task.key

        def wait_some(handles):  # tasks finish in the order they started
            events.append(f"end {running[0]}")
            return [running.pop(0)]

        run_when_ready(tasks, needs, limit, start, wait_some, lambda handle: None,
                       lambda pending, all_tasks: None)  # fmt: skip
        return events

    assert schedule([train_2av, train_1av, eval_2av, eval_1av], 2) == [
        "start t2", "start t1", "end t2", "start 2av", "end t1", "start 1av", "end 2av",
        "end 1av",
    ]  # fmt: skip
    assert schedule([train_2av, eval_2av, train_1av, eval_1av], 1) == [
        "start t2", "end t2", "start 2av", "end 2av", "start t1", "end t1", "start 1av",
        "end 1av",
    ]  # fmt: skip
    # an evaluation listed first still waits for its training
    assert schedule([eval_2av, train_2av], 2)[:3] == ["start t2", "end t2", "start 2av"]


def test_an_evaluation_runs_on_one_thread_whichever_worker_it_lands_in(tmp_path, monkeypatch):
    """A fresh pool worker has torch's default of a thread per core; every task, an
    evaluation too, runs on one, so two side by side do not oversubscribe the cores."""
    import torch

    from safeplan.experiments import evaluate as evaluate_module
    from safeplan.experiments.reproduce import run_task

    class Stop(Exception):
        pass

    seen = []

    def record_threads(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise Stop

    monkeypatch.setattr(evaluate_module, "evaluate", record_threads)
    task = grid(Protocol(seeds=1))[1][0]
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(Stop):
            run_task(task, str(tmp_path))
    finally:
        torch.set_num_threads(before)
    assert seen == [1]


def test_the_committed_results_recompute_byte_for_byte(tmp_path):
    """results/paper keeps what the claims and tables are computed from (no weights):
    --report-only on a copy gives the committed claims, tables and report again."""
    committed = Path(__file__).resolve().parents[2] / "results" / "paper"
    copy = tmp_path / "paper"
    shutil.copytree(committed, copy)
    assert_report_only_rebuilds(copy, committed)


def test_the_planner_rows_train_beside_the_paper_rows_without_entering_the_claims(tmp_path):
    out = tmp_path / "paper"
    protocol = Protocol.quick(**{**MICRO, "planner": True, "n_avs": (1,), "episodes": 2})
    reproduce(out, protocol, workers=1, log=quiet)
    train = json.loads((out / "runs" / "planner_1av" / "train.json").read_text())
    assert train["preset"] == "planner" and train["mode"] == "cooperative"
    config = json.loads((out / "runs" / "planner_1av" / "seed_0" / "config.json").read_text())
    assert config["ddpg"]["shield"] == PRESETS["planner"].shield == "rss-barrier"
    assert config["ddpg"]["hidden"] == [400, 300]
    table = (out / "evaluation.md").read_text()
    assert "planner (--preset planner, cooperative), 1 AV, pooled over 2 seeds" in table
    assert "| shield |" in table  # the planner is deployed with its layer
    claims = json.loads((out / "claims.json").read_text())
    assert not any("planner" in c["claim"] for c in claims)
    assert (out / "episode_planner.gif").stat().st_size > 0
    assert "learned planner" in (out / "report.md").read_text()
    old = json.loads((out / "protocol.json").read_text())
    del old["planner"]  # a folder from before the planner's rows reads as having none
    (out / "protocol.json").write_text(json.dumps(old))
    assert not load_protocol(out).planner
