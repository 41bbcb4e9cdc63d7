"""The floor policies do what their names say."""

import numpy as np
import pytest

from safeplan.agents import ConstantPolicy, NoOpPolicy, make_policy
from safeplan.envs import BatchedEmergencyEnv
from safeplan.errors import ConfigError


def test_no_op_is_all_zeros():
    obs = np.zeros((4, 2, 78), dtype=np.float32)
    assert np.array_equal(NoOpPolicy().act(obs), np.zeros((4, 2, 3)))


def test_constant_holds_speed_and_lane_on_a_free_road():
    env = BatchedEmergencyEnv(
        num_envs=8, scenario="sudden-slowdown", brake_decel=0.0, gap=(60.0, 80.0)
    )
    obs, _ = env.reset(seed=0)
    start_speed = env.core.state.speed_mps[:, -1].copy()
    start_y = env.core.state.y_m[:, -1].copy()
    # knock every AV a little off the lane centre, then let the controller recover
    env.core.state.y_m[:, -1] += 0.8
    policy = ConstantPolicy()
    policy.reset(obs)
    for _ in range(150):
        obs, _, term, _, _ = env.step(policy.act(obs))
        assert not term.any()
    state = env.core.state
    assert np.allclose(state.speed_mps[:, -1], start_speed, atol=0.2)
    assert np.allclose(state.y_m[:, -1], start_y, atol=0.05)
    assert np.all(np.abs(state.heading_rad[:, -1]) < 0.01)


def test_unknown_policy_lists_the_known_ones():
    with pytest.raises(
        ConfigError,
        match=r"unknown policy .teleport.; valid: no-op, constant, full-stop, staged-braking",
    ):
        make_policy("teleport")


def test_rule_parameters_in_the_name_set_the_rule_and_bad_ones_are_named():
    from safeplan.agents.policies import make_policy

    policy = make_policy("idm-mobil@desired_speed_kmh=90,politeness=0.5")
    assert policy.desired_mps == pytest.approx(25.0) and policy.politeness == 0.5
    assert policy.name == "idm-mobil@desired_speed_kmh=90,politeness=0.5"
    strong = make_policy("rss-idm-mobil-120")
    assert strong.name == "rss-idm-mobil-120" and strong.base.desired_mps == pytest.approx(
        120 / 3.6
    )
    for bad, says in (("idm-mobil@speed=3", "no parameter 'speed'"),
                      ("idm-mobil@politeness=2", "politeness must be"),
                      ("no-op@x=1", "takes no parameters"), ("x" * 2000, "at most")):  # fmt: skip
        with pytest.raises(ConfigError, match=says):
            make_policy(bad)
