"""Bad input is refused in one line naming the problem, before anything is written:
DDPG settings, training specs, CLI options that would be ignored or shadowed, damaged
run files, foreign checkpoints, a protocol that cannot run."""

import json

import numpy as np
import pytest
import torch

from safeplan.agents.checkpoint import CheckpointError, load_learner_with_layout, save_learner
from safeplan.agents.ddpg import SeedBatchedDDPG, preset
from safeplan.agents.policies import LearnedPolicy
from safeplan.cli import main
from safeplan.errors import ConfigError
from safeplan.experiments.reproduce import Protocol, reproduce
from safeplan.experiments.train import TrainSpec, load_spec, run_training


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"td3": "false"}, "ddpg.td3: must be true or false"),
        ({"hidden": 400}, "ddpg.hidden: must be two layer widths"),
        ({"hidden": (0, 0)}, "ddpg.hidden: must be in"),
        ({"batch_size": 2.5}, "ddpg.batch_size: must be a whole number"),
        ({"warmup_steps": "many"}, "ddpg.warmup_steps: must be a whole number"),
        ({"policy_delay": 1.5}, "ddpg.policy_delay: must be a whole number"),
        ({"target_noise": -1.0}, "ddpg.target_noise: must be in"),
    ],
)
def test_bad_ddpg_settings_are_refused(override, message):
    with pytest.raises(ConfigError, match=message):
        preset("default", **override)


def test_whole_floats_are_taken_as_ints():
    config = preset("default", batch_size=64.0, hidden=(32.0, 16))
    assert config.batch_size == 64 and isinstance(config.batch_size, int)
    assert config.hidden == (32, 16)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"ddpg": {"td3": True}}, "--ddpg td3: give it as --td3"),
        ({"fields": {"n_avs": 2}}, "--set n_avs: give it as --n-avs"),
        ({"seeds": (100,)}, "--seeds: need distinct whole numbers in"),
        ({"seeds": (1, 1)}, "--seeds: need distinct"),
        ({"envs_per_seed": 1000}, "--envs-per-seed: must be a whole number in"),
        ({"ddpg": {"batch_size": 2.5}}, "ddpg.batch_size"),
        ({"seeds": (0, 1), "workers": 3}, r"--workers: must be a whole number in \[1, 2\]"),
        ({"threads": 0}, r"--threads: must be a whole number in \[1, 256\]"),
        ({"threads": 1.5}, r"--threads: must be a whole number"),
    ],
)
def test_bad_training_specs_are_refused(spec, message):
    with pytest.raises(ConfigError, match=message):
        TrainSpec(**spec)


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--resume", "RUN", "--episodes", "3"],  # would be ignored
        ["train", "--seed", "1", "--seeds", "0-1"],  # which one?
        ["train", "--seeds", "5-2"],
        ["train", "--algo", "long2018-ppo", "--share-every", "5"],  # DDPG only
        ["train", "--algo", "long2018-ppo", "--seeds", "0-1", "--workers", "2"],  # DDPG only
        ["train", "--seeds", "0-1", "--workers", "3"],  # more processes than seeds
        ["train", "--algo", "long2018-ppo", "--threads", "2"],  # DDPG only
        ["train", "--threads", "0"],
        ["train", "--algo", "long2018-ppo", "--resume", "RUN"],  # train.json says the algo
        ["train", "--algo", "long2018-ppo", "--seed", "100"],  # would train on held-out seeds
        ["train", "--algo", "long2018-ppo", "--set", "n_avs=2"],  # shadows --n-avs
        ["train", "--ddpg", "batch_size=16", "--ddpg", "batch_size=32"],  # given twice
        ["evaluate", "--policy", "no-op", "--set", "seed=3"],  # shadows --seed
    ],
)
def test_cli_refuses_in_one_line_and_writes_nothing(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--out", "x"] if argv[0] == "train" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("safeplan: error: ") and "\n" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "damage", [{"fields": []}, {"seeds": "ab"}, {"seeds": [0, "x"]}, {"ddpg": {"hidden": 3}}]
)
def test_a_damaged_train_json_is_refused_on_resume(tmp_path, damage):
    (tmp_path / "train.json").write_text(json.dumps({**TrainSpec().to_json(), **damage}))
    with pytest.raises(ConfigError, match=r"train\.json is damaged"):
        load_spec(tmp_path)


def test_a_wrong_ppo_train_json_is_refused_on_resume(tmp_path):
    ppo = "long2018-ppo"
    with pytest.raises(ConfigError, match="long2018: unknown setting 'reward'"):
        TrainSpec(algo=ppo, ppo={"reward": 1.0})
    with pytest.raises(ConfigError, match="--algo long2018-ppo: --preset applies to ddpg only"):
        TrainSpec(algo=ppo, preset="planner")
    with pytest.raises(ConfigError, match="ppo: settings of --algo long2018-ppo"):
        TrainSpec(ppo={"n_epochs": 2})
    good = TrainSpec(algo=ppo, ppo={"rollout_steps": 64, "hidden": [32, 16]}).to_json()
    assert good["algo"] == ppo and "preset" not in good and "ppo" not in TrainSpec().to_json()
    for damage, message in (({"seeds": "ab"}, "seeds a list"), ({"episodes": 0}, "--episodes"),
                            ({"ppo": {"n_epochs": 0}}, "n_epochs"), ({"x": 1}, "unknown keys")):  # fmt: skip
        (tmp_path / "train.json").write_text(json.dumps({**good, **damage}))
        with pytest.raises(ConfigError, match=rf"train\.json is damaged \(.*{message}"):
            load_spec(tmp_path)
    (tmp_path / "train.json").write_text(json.dumps(good))
    assert load_spec(tmp_path) == TrainSpec(algo=ppo, ppo={"rollout_steps": 64, "hidden": [32, 16]})


def _learner(obs_dim=78, act_dim=3, squash="driving"):
    cfg = preset("default", hidden=(8, 8), batch_size=4, buffer_size=8)
    return SeedBatchedDDPG(cfg, obs_dim, [0], act_dim, squash)


def test_a_checkpoint_with_a_damaged_config_is_refused(tmp_path):
    path = save_learner(_learner(), tmp_path / "a.pt")
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta"])
    meta["config"] = [1, 2]
    payload["meta"] = json.dumps(meta)
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="damaged contents"):
        load_learner_with_layout(path)


def test_a_learner_of_another_task_cannot_drive():
    with pytest.raises(ConfigError, match="not the driving action"):
        LearnedPolicy(_learner(obs_dim=3, act_dim=1, squash="symmetric"))
    policy = LearnedPolicy(_learner(obs_dim=30))
    with pytest.raises(ConfigError, match="observations have 78 floats"):
        policy.act(np.zeros((1, 1, 78), dtype=np.float32))


def test_a_bad_protocol_fails_before_its_folder_is_pinned(tmp_path):
    with pytest.raises(ConfigError, match="unknown preset"):
        Protocol.quick(preset="nope")
    with pytest.raises(ConfigError, match=r"ddpg\.batch_size"):
        Protocol.quick(ddpg={"batch_size": 2.5})
    with pytest.raises(ConfigError, match=r"reproduce\.seeds"):
        Protocol(seeds=101)  # seed 100 would train on held-out episodes
    with pytest.raises(ConfigError, match=r"reproduce\.workers"):
        reproduce(tmp_path, Protocol.quick(), workers=0)
    assert list(tmp_path.iterdir()) == []


def test_evaluate_json_is_strict_json(capsys):
    assert main(["evaluate", "--policy", "no-op", "--episodes", "2", "--json"]) == 0
    text = capsys.readouterr().out

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    result = json.loads(text, parse_constant=refuse)
    assert result["policies"]["no-op"]["time_of_arrival"]["value"] is None  # nobody arrives


@pytest.mark.parametrize("algo", ["ddpg", "long2018-ppo"])
def test_a_finished_seed_is_not_overwritten(tmp_path, algo):
    (tmp_path / "seed_0").mkdir()
    (tmp_path / "seed_0" / "final.pt").write_bytes(b"finished")
    with pytest.raises(ConfigError, match="holds finished runs"):
        run_training(tmp_path, TrainSpec(algo=algo, episodes=1, envs_per_seed=1))
    assert (tmp_path / "seed_0" / "final.pt").read_bytes() == b"finished"


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ([5.0, 0.0, 0.0], r"steer = 5.0 not in \[-1, 1\]"),
        ([0.0, -3.0, 0.0], r"throttle = -3.0 not in \[0, 1\]"),
        ([0.0, 0.0], "action must have 3 values"),
    ],
)
def test_envs_refuse_actions_outside_their_space(action, message):
    import gymnasium as gym

    import safeplan
    from safeplan.sim import InvalidActionError

    env = gym.make("safeplan/SuddenSlowdown-v0")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=message):
        env.step(np.array(action))
    parallel = safeplan.parallel_env(n_avs=2)
    parallel.reset(seed=0)
    with pytest.raises(InvalidActionError, match=message):
        parallel.step({agent: np.array(action) for agent in parallel.agents})
    env.step(env.action_space.high)  # the box's corners are inside


def test_field_words_none_true_false():
    from safeplan.cli import parse_field

    assert parse_field("noise_sigma_steer=none") == ("noise_sigma_steer", None)
    assert parse_field("x=True") == ("x", True) and parse_field("x=false") == ("x", False)
    assert preset("default", noise_sigma_steer=None).noise_scale[0] == 0.2  # steer: noise_sigma


def test_machine_outputs_are_strict_json_read_back_as_nan():
    from safeplan.experiments import jsonio
    from safeplan.experiments.evaluate import format_cell

    text = jsonio.dumps({"value": float("nan"), "low": np.float64(1.5), "high": float("inf")})
    assert json.loads(text) == {"value": None, "low": 1.5, "high": None}
    assert np.isnan(jsonio.number(None)) and jsonio.number(2) == 2.0
    assert format_cell(json.loads(text), "{:.2f}") == "-"
    assert format_cell({"value": 0.5, "low": None, "high": None}, "{:.2f}") == "0.50 [nan, nan]"


@pytest.mark.parametrize("value", ["3", float("nan"), float("inf"), True, 2.5, None])
def test_whole_refuses_what_is_not_a_whole_number(value):
    from safeplan.sim.params import whole

    with pytest.raises(ConfigError, match=r"x\.n: must be a whole number"):
        whole("x", "n", value)
    assert whole("x", "n", 4.0) == 4 and whole("x", "n", np.int64(3)) == 3
