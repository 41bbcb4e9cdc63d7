"""Conformance with Gymnasium and PettingZoo, on every registered id."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import safeplan
from safeplan.envs import ENV_IDS, INFO_KEYS, EmergencyVectorEnv, obs_dim
from safeplan.errors import ConfigError


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning about the env fails the test
        check_env(env.unwrapped)
    assert env.observation_space.shape == (obs_dim(8),)
    assert env.action_space.low.tolist() == [-1.0, 0.0, 0.0]


def test_make_forwards_fields_and_rejects_unknown_ones():
    env = gym.make("safeplan/SuddenSlowdown-v0", n_cvs=4, gap=(20.0, 25.0))
    env.reset(seed=0)
    assert env.unwrapped.core.state.num_vehicles == 5
    with pytest.raises(ConfigError, match="unknown field 'gapp'"):
        gym.make("safeplan/SuddenSlowdown-v0", gapp=3)
    with pytest.raises(ConfigError, match="EmergencyEnv drives one AV"):
        gym.make("safeplan/SuddenSlowdown-v0", n_avs=2)


def test_info_has_every_documented_key():
    env = gym.make("safeplan/Mixed-v0")
    env.reset(seed=3)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(INFO_KEYS) <= set(info)
    assert {"progress", "collision", "too_close", "comfort", "lane", "off_road", "arrival"} <= set(
        info["reward_terms"]
    )


def test_human_mode_does_not_fail_without_a_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = gym.make("safeplan/StalledVehicle-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env.render() is None
    env.close()


def test_vector_entry_point_is_the_native_vector_env():
    envs = gym.make_vec(
        "safeplan/SuddenLaneChange-v0", num_envs=3, vectorization_mode="vector_entry_point"
    )
    assert isinstance(envs, EmergencyVectorEnv)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, obs_dim(8)) and obs.dtype == np.float32
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (3,)
    assert info["delta_v"].shape == (3,) and info["_delta_v"].all()


def test_parallel_api_and_seed():
    parallel_api_test(safeplan.parallel_env("sudden-slowdown", n_avs=2), num_cycles=400)
    parallel_seed_test(lambda: safeplan.parallel_env("mixed", n_avs=3, mode="competitive"))


def test_parallel_spaces_cached_and_finished_agents_stay_out():
    env = safeplan.parallel_env("sudden-slowdown", n_avs=3, mode="cooperative", brake_decel=7.5)
    assert env.observation_space("av_1") is env.observation_space("av_1")
    assert env.action_space("av_0") is env.action_space("av_0")
    env.reset(seed=1)
    assert env.agents == ["av_0", "av_1", "av_2"]
    gone: set[str] = set()
    for _ in range(400):
        if not env.agents:
            break
        actions = {a: np.zeros(3, dtype=np.float32) for a in env.agents}  # coast into the pile-up
        _, _, term, trunc, _ = env.step(actions)
        finished = {a for a in term if term[a] or trunc[a]}
        assert not (set(env.agents) & (finished | gone))
        gone |= finished
    assert gone == {"av_0", "av_1", "av_2"}
    with pytest.raises(ConfigError, match="not in the episode"):
        env.step({"av_0": np.zeros(3)})
    env.reset(seed=1)
    assert env.agents == ["av_0", "av_1", "av_2"]


def test_parallel_step_needs_an_action_for_every_live_agent():
    env = safeplan.parallel_env("sudden-slowdown", n_avs=2)
    env.reset(seed=0)
    with pytest.raises(ConfigError, match=r"no action for agents in the episode: \['av_1'\]"):
        env.step({"av_0": np.zeros(3)})


@pytest.mark.parametrize(
    ("slot", "value", "message"),
    [
        (2, np.nan, r"AV action is not finite: env 1, AV 0, brake = nan"),
        (0, np.inf, r"action outside the box at \(1, 0\): steer = inf not in \[-1, 1\]"),
        (1, 1.5, r"action outside the box at \(1, 0\): throttle = 1.5 not in \[0, 1\]"),
    ],
)
def test_bad_actions_are_refused_naming_the_value_and_change_nothing(slot, value, message):
    env = safeplan.envs.BatchedEmergencyEnv(num_envs=3)
    env.reset(seed=0)
    before = env.core.state.copy()
    actions = np.zeros((3, 1, 3), dtype=np.float32)
    actions[1, 0, slot] = value
    with pytest.raises(safeplan.sim.InvalidActionError, match=message):
        env.step(actions)
    assert np.array_equal(env.core.state.x_m, before.x_m)
    assert np.array_equal(env.core.state.time_s, before.time_s)
    env.step(np.zeros((3, 1, 3), dtype=np.float32))  # the env still works


def test_the_core_clips_and_stops_finished_avs_without_the_box_check():
    # the learners' noisy actions go to the core directly: clipped there, not refused
    core = safeplan.envs.EmergencyCore(safeplan.envs.EnvConfig.make(), num_envs=2, seed=0)
    core.active[1, 0] = False  # copy 1's AV has finished: its car brakes straight
    core.step(np.array([[[3.0, 2.0, -1.0]], [[0.5, 1.0, 0.0]]]))
    assert core.last_action.tolist() == [[[1.0, 1.0, 0.0]], [[0.0, 0.0, 0.0]]]
    assert core.state.accel_mps2[1, -1] < 0.0
    with pytest.raises(safeplan.sim.InvalidActionError, match="env 0, AV 0, throttle = inf"):
        core.step(np.array([[[0.0, np.inf, 0.0]], [[0.0, 0.0, 0.0]]]))


def test_reset_copies_restarts_those_copies_as_a_fresh_env_would_and_leaves_the_rest():
    from safeplan.envs import BatchedEmergencyEnv

    def env():
        return BatchedEmergencyEnv(num_envs=3, scenario="mixed", n_avs=2, n_cvs=2)

    rng = np.random.default_rng(0)
    actions = [rng.uniform([-0.2, 0, 0], [0.2, 1, 1], (3, 2, 3)) for _ in range(40)]
    fresh = env()
    fresh_obs = [fresh.reset(seed=[7, 8, 9])[0]]
    for a in actions:
        fresh_obs.append(fresh.step(a)[0])
    reused, other = env(), env()
    reused.reset(seed=[1, 2, 3])
    other.reset(seed=[1, 2, 3])
    for a in actions[:25]:  # run into the episodes (and autoresets) first
        reused.step(a)
        other.step(a)
    mask = np.array([False, True, True])
    obs = [reused.reset_copies(mask, [7, 8, 9])]
    for a in actions:
        obs.append(reused.step(a)[0])
    untouched = [other.step(a)[0] for a in actions]
    for ours, theirs, kept, old in zip(obs[1:], fresh_obs[1:], obs[1:], untouched, strict=True):
        np.testing.assert_array_equal(ours[1:], theirs[1:])  # the restarted copies
        np.testing.assert_array_equal(kept[0], old[0])  # copy 0 went on as it was
    np.testing.assert_array_equal(obs[0][1:], fresh_obs[0][1:])
