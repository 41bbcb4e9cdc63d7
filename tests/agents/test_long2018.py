"""The Long et al. 2018 PPO baseline: adapter, reward, two stages, checkpoints, policy."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from safeplan.agents import long2018, ppo
from safeplan.agents.checkpoint import CheckpointError, save_learner
from safeplan.agents.ddpg import SeedBatchedDDPG, preset
from safeplan.agents.long2018 import (
    Long2018Config,
    Long2018Policy,
    checkpoint_format,
    load_long2018,
    save_long2018,
)
from safeplan.agents.ppo import SeedBatchedLong2018, StageEnv, train_long2018
from safeplan.agents.trainer import episode_record
from safeplan.envs import BatchedEmergencyEnv, EnvConfig
from safeplan.envs.long2018_reward import Long2018Reward, LongStep, long2018_terms
from safeplan.errors import ConfigError
from safeplan.experiments.train import TrainSpec, run_training
from tests.agents.helpers import hostile_pickles

TINY = Long2018Config(rollout_steps=32, batch_size=16, n_epochs=2, hidden=(16, 16))
STAGE2 = {"scenario": "sudden-lane-change", "n_avs": 2, "n_cvs": 2}
EPISODES = 16


def stage2_env() -> EnvConfig:
    return EnvConfig.make(STAGE2["scenario"], n_avs=STAGE2["n_avs"], n_cvs=STAGE2["n_cvs"])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One tiny two-stage run through the run-folder writer, with every env it built."""
    built = []
    original = ppo._batched_env

    def recording(env_config, num_envs):
        built.append((env_config.scenario, dict(env_config.fields)))
        return original(env_config, num_envs)

    out = tmp_path_factory.mktemp("runs")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ppo, "_batched_env", recording)
        spec = TrainSpec(
            algo="long2018-ppo",
            scenario=STAGE2["scenario"],
            n_avs=STAGE2["n_avs"],
            episodes=EPISODES,
            seeds=(3,),
            envs_per_seed=2,
            fields={"n_cvs": STAGE2["n_cvs"]},
            ppo={"rollout_steps": 32, "batch_size": 16, "n_epochs": 2, "hidden": [16, 16]},
        )  # TINY
        assert spec.ppo_config() == TINY
        (folder,) = run_training(out, spec)
    return folder, built


def expected_columns() -> list[str]:
    env = BatchedEmergencyEnv(1, "sudden-slowdown")
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros((1, 1, 3)))
    row = episode_record(0, reward, info["reward_terms"], info, 0)
    return ["episode", *row, "long2018_return"]


# -- training and the run folder ---------------------------------------------------------
def test_tiny_run_writes_the_run_folder_with_the_ddpg_columns(run):
    folder, _ = run
    config = json.loads((folder / "config.json").read_text())
    assert config["algo"] == "long2018-ppo" and config["seed"] == 3
    assert config["scenario_fields"]["n_cvs"] == 2 and config["long2018"]["hidden"] == [16, 16]
    rows = list(csv.DictReader(open(folder / "progress.csv")))
    assert len(rows) == EPISODES
    assert list(rows[0]) == expected_columns()
    assert [int(r["episode"]) for r in rows] == list(range(EPISODES))
    steps = [int(r["env_step"]) for r in rows]
    assert steps == sorted(steps)
    # the env's reward and the PPO reward are different sums
    assert any(float(r["return"]) != float(r["long2018_return"]) for r in rows)
    assert checkpoint_format(folder / "final.pt") == "safeplan-ppo"


def test_two_stages_happen_stage_one_first(run):
    folder, built = run
    assert built == [
        ("sudden-slowdown", {"n_avs": 2, "n_cvs": 1}),
        ("sudden-lane-change", {"n_avs": 2, "n_cvs": 2}),
    ]
    stage1, stage2 = json.loads((folder / "config.json").read_text())["stages"]
    assert (stage1["stage"], stage1["scenario"], stage1["episodes"]) == (1, "sudden-slowdown", 4)
    assert (stage2["stage"], stage2["scenario"], stage2["episodes"]) == (
        2,
        "sudden-lane-change",
        12,
    )
    assert stage1["scenario_fields"]["n_cvs"] == 1
    assert stage1["learning_rate"] == TINY.learning_rate_stage1
    assert stage2["learning_rate"] == TINY.learning_rate_stage2
    optimizer = load_long2018(folder / "final.pt").optimizer
    assert optimizer["param_groups"][0]["lr"] == TINY.learning_rate_stage2  # applied
    # PPO updated in both stages
    assert 0 < stage1["ppo_epochs_so_far"] < stage2["ppo_epochs_so_far"]
    assert stage1["env_seeds"] == [3500, 3501] and stage2["env_seeds"] == [3000, 3001]
    rows = list(csv.DictReader(open(folder / "progress.csv")))
    first_stage = [int(r["env_step"]) for r in rows[:4]]
    second_stage = [int(r["env_step"]) for r in rows[4:]]
    assert max(first_stage) < stage1["env_steps"] <= min(second_stage)


def test_stage_plan_splits_the_budget():
    plan = long2018.stage_plan(stage2_env(), Long2018Config(stage1_fraction=0.3), 10, 0)
    assert [(s.number, s.episodes) for s in plan] == [(1, 3), (2, 7)]
    assert [
        s.number
        for s in long2018.stage_plan(stage2_env(), Long2018Config(stage1_fraction=0.0), 10, 0)
    ] == [2]
    tiny = long2018.stage_plan(stage2_env(), Long2018Config(stage1_fraction=0.1), 2, 0)
    assert [(s.number, s.episodes) for s in tiny] == [(1, 1), (2, 1)]


def test_same_seed_same_weights_other_seed_other_weights(run):
    folder, _ = run
    saved = load_long2018(folder / "final.pt").policy
    ((again, _),) = train_long2018(stage2_env(), [3], EPISODES, TINY, envs_per_seed=2)
    ((other, _),) = train_long2018(stage2_env(), [4], EPISODES, TINY, envs_per_seed=2)
    assert saved.keys() == again.policy.keys()
    assert all(torch.equal(saved[k], again.policy[k]) for k in saved)
    assert not all(torch.equal(saved[k], other.policy[k]) for k in saved)


def test_training_leaves_the_callers_global_generators_as_they_were():
    import random

    random.seed(11)
    np.random.seed(11)  # noqa: NPY002  (the caller's own legacy use)
    torch.manual_seed(11)
    train_long2018(stage2_env(), [3, 4], 2, TINY, envs_per_seed=1)
    draws = (random.random(), np.random.random(), torch.rand(1).item())  # noqa: NPY002
    random.seed(11)
    np.random.seed(11)  # noqa: NPY002
    torch.manual_seed(11)
    assert draws == (random.random(), np.random.random(), torch.rand(1).item())  # noqa: NPY002


# -- the policy and checkpoints ------------------------------------------------------------
def obs_batch(dim: int) -> np.ndarray:
    return np.random.default_rng(1).normal(size=(5, 2, dim)).astype(np.float32)


def test_save_load_gives_identical_actions(run, tmp_path):
    folder, _ = run
    policy = Long2018Policy.from_file(folder / "final.pt")
    assert policy.name == "long2018-ppo"
    resaved = save_long2018(tmp_path / "again.pt", load_long2018(folder / "final.pt"))
    obs = obs_batch(policy.obs_dim)
    assert np.array_equal(policy.act(obs), Long2018Policy.from_file(resaved).act(obs))
    with pytest.raises(ConfigError, match="trained on"):
        policy.act(obs[..., :10])


def test_training_and_acting_need_no_stable_baselines3(run):
    code = (
        "import sys; sys.modules['stable_baselines3'] = None  # any import of it fails\n"
        "import numpy as np\n"
        "from safeplan.agents.long2018 import Long2018Config, Long2018Policy\n"
        "from safeplan.agents.ppo import train_long2018\n"
        "from safeplan.envs import EnvConfig\n"
        "tiny = Long2018Config(rollout_steps=32, batch_size=16, n_epochs=1, hidden=(8,))\n"
        "train_long2018(EnvConfig.make('sudden-slowdown'), [0], 2, tiny)\n"
        f"policy = Long2018Policy.from_file({str(run[0] / 'final.pt')!r})\n"
        "print(policy.act(np.zeros((3, 2, policy.obs_dim), np.float32)).shape)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(3, 2, 3)"


def test_bad_files_are_refused_in_one_line(run, tmp_path):
    good = (run[0] / "final.pt").read_bytes()
    cases = {
        "truncated.pt": good[: len(good) // 2],
        "corrupt.pt": bytes(b ^ 0x5A for b in good[:4000]) + good[4000:],
        "text.pt": b"hello, this is not a checkpoint",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CheckpointError, match=name) as err:
            load_long2018(tmp_path / name)
        assert "\n" not in str(err.value)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match=r"foreign\.pt: not a safeplan checkpoint"):
        load_long2018(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="no such file"):
        load_long2018(tmp_path / "missing.pt")
    ddpg = SeedBatchedDDPG(preset("default", hidden=(8, 8)), 78, seeds=[0])
    save_learner(ddpg, tmp_path / "ddpg.pt")
    with pytest.raises(CheckpointError, match=r"ddpg\.pt: a safeplan-ddpg checkpoint"):
        load_long2018(tmp_path / "ddpg.pt")


def test_damaged_and_newer_checkpoints_are_named(run, tmp_path):
    payload = torch.load(run[0] / "final.pt", weights_only=True)
    payload["actor"] = {k: v[:1] for k, v in payload["actor"].items()}  # wrong shapes
    torch.save(payload, tmp_path / "shapes.pt")
    with pytest.raises(
        CheckpointError, match=r"shapes\.pt: declares an actor of widths .* but holds"
    ):
        load_long2018(tmp_path / "shapes.pt")
    payload = torch.load(run[0] / "final.pt", weights_only=True)
    payload["meta"] = "{not json"
    torch.save(payload, tmp_path / "meta.pt")
    with pytest.raises(CheckpointError, match=r"meta\.pt: damaged contents"):
        load_long2018(tmp_path / "meta.pt")
    payload = torch.load(run[0] / "final.pt", weights_only=True)
    payload["version"] = 99
    torch.save(payload, tmp_path / "newer.pt")
    with pytest.raises(CheckpointError, match="format version 99"):
        load_long2018(tmp_path / "newer.pt")


def test_a_pickle_whose_payload_writes_a_file_is_refused_and_writes_nothing(tmp_path):
    files, marker = hostile_pickles(tmp_path, "safeplan-ppo")
    for path in files:
        with pytest.raises(CheckpointError, match=path.name.replace(".", r"\.")):
            load_long2018(path)
        with pytest.raises(CheckpointError, match=path.name.replace(".", r"\.")):
            checkpoint_format(path)
    assert not marker.exists()


# -- reward ------------------------------------------------------------------------------
def test_reward_terms_on_a_hand_made_step():
    cfg = Long2018Reward()
    t = lambda *v: np.array([v])  # noqa: E731  one env, six AVs
    step = LongStep(
        dx_m=t(3.0, -1.0, 2.0, 5.0, 1.0, 4.0),
        steer_change=t(0.05, 0.0, 0.0, 0.0, -0.5, 0.9),
        crashed_now=t(False, False, True, False, False, False),
        off_road_now=t(False, False, False, False, True, False),
        arrived_now=t(False, False, False, True, False, False),
        active=t(True, True, True, True, True, False),
    )
    terms = long2018_terms(step, cfg, road_length_m=886.0)
    assert terms["progress"][0, 0] == pytest.approx(15.0 * 3.0 / 886.0)
    assert terms["progress"][0, 1] < 0  # losing ground costs
    assert terms["progress"][0, 3] == 0 and terms["arrival"][0, 3] == 15.0  # arrival replaces it
    assert terms["collision"][0].tolist() == [0, 0, -15.0, 0, 0, 0]
    assert terms["off_road"][0].tolist() == [0, 0, 0, 0, -15.0, 0]
    assert terms["steer"][0, 0] == 0  # a small change is free
    assert terms["steer"][0, 4] == pytest.approx(-0.1 * 0.5)
    assert all(value[0, 5] == 0 for value in terms.values())  # not in the episode


def test_collision_penalty_once_and_no_reward_after_an_av_finished():
    """Front AV drives into the braking leader, the rear one stops: the front AV's crash
    is paid once; then its sub-env gives reward 0, not live, until the copy restarts."""
    env_config = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=1, duration=8.0, gap=30.0)
    env = StageEnv(env_config, 1, [0], Long2018Reward())
    env.enter(0, 0)
    x = env.batched.av_positions_m()[0]
    front, rear = int(np.argmax(x)), int(np.argmin(x))
    action = np.zeros((1, 2, 3))  # (seeds, sub-envs, 3)
    action[0, front, 1] = 1.0  # full throttle
    action[0, rear, 2] = 1.0  # full brake
    rewards, dones, lives, restarted = [], [], [], None
    for k in range(200):
        _, reward, done, _ = (part[0] for part in env.step(action))
        rewards.append(reward.copy())
        dones.append(done.copy())
        lives.append(env.live[0].copy())
        if len(env.records[0]) == 1 and restarted is None:
            restarted = k + 1  # the next step is the autoreset step
        if restarted is not None and k == restarted:
            break
    rewards, dones, lives = np.array(rewards), np.array(dones), np.array(lives)
    crash = int(np.flatnonzero(dones[:, front])[0])
    assert rewards[crash, front] < -14.0  # -15 + a little progress
    assert (rewards[:, front] > -1.0).sum() == len(rewards) - 1  # paid once
    assert dones[:, front].sum() == 1 and dones[:, rear].sum() == 1
    assert (rewards[crash + 1 :, front] == 0).all() and not lives[crash + 1 :, front].any()
    assert lives[: crash + 1, front].all() and not lives[restarted, rear]
    assert env.batched.active.all()  # the autoreset step began the copy's next episode
    record = env.records[0][0]
    assert record["av_collided"] == 1
    assert record["long2018_return"] == pytest.approx(float(rewards[:restarted].sum()), abs=1e-4)


def test_minibatches_hold_the_live_entries_only_each_once():
    trainer = SeedBatchedLong2018(stage2_env(), [3], 4, TINY, envs_per_seed=1)
    live = np.array([1, 1, 1, 0, 0, 0, 1, 1, 0, 1], dtype=bool)
    batches = trainer._minibatch_order(trainer.runs[0], live)
    seen = np.concatenate(batches)
    assert sorted(seen.tolist()) == np.flatnonzero(live).tolist()
    assert [len(b) for b in batches] == [6]  # TINY's batch of 16 holds all six


# -- configuration -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"batch_size": 1}, "long2018.batch_size"),
        ({"stage1_fraction": 1.0}, "long2018.stage1_fraction"),
        ({"hidden": ()}, "long2018.hidden"),
        ({"gamma": 1.5}, "long2018.gamma"),
        ({"rollout_steps": 2.5}, "long2018.rollout_steps"),
        ({"stage1_scenario": "nope"}, "nope"),
        ({"reward": Long2018Reward}, "long2018.reward"),
    ],
)
def test_bad_config_is_one_line_naming_the_field(fields, named):
    with pytest.raises(ConfigError, match=named) as err:
        Long2018Config(**fields)
    assert "\n" not in str(err.value)


def test_bad_reward_weight_and_run_settings_are_named():
    with pytest.raises(ConfigError, match=r"long2018\.reward\.w_steer"):
        Long2018Reward(w_steer=-1.0)
    with pytest.raises(ConfigError, match=r"long2018\.envs_per_seed"):
        SeedBatchedLong2018(stage2_env(), [0], 4, TINY, envs_per_seed=0)
