"""The safety layer: each check fires where it should and leaves the action alone
elsewhere; in training the buffer stores the executed action; a run trained with it
is deployed with it."""

import numpy as np
import pytest

from safeplan.agents.ddpg import preset
from safeplan.agents.policies import make_policy
from safeplan.agents.rule_based import RSSShield
from safeplan.agents.safety import SafetyLayer, SafetyParams, ShieldedPolicy
from safeplan.agents.trainer import Trainer
from safeplan.envs import EnvConfig
from safeplan.envs.sensors import NO_GAP_M, LaneView, SensorView
from safeplan.errors import ConfigError
from safeplan.sim.scenarios import KMH

ONE = (1, 1)  # one env copy, one AV


def free_lane(exists=True, **fields) -> LaneView:
    lane = dict(exists=exists, gap_ahead_m=NO_GAP_M, speed_ahead_mps=30.0, gap_behind_m=NO_GAP_M,
                speed_behind_mps=0.0, has_behind=False)  # fmt: skip
    lane.update(fields)
    return LaneView(**{k: np.full(ONE, v) for k, v in lane.items()})


def view(
    lane=1, offset_m=0.0, heading_deg=0.0, speed_mps=30.0, left=None, right=None, **fields
) -> SensorView:
    base = dict(speed_mps=speed_mps, vx_mps=speed_mps, lane=lane, lateral_offset_m=offset_m,
                heading_rad=np.radians(heading_deg), accel_mps2=0.0, gap_m=NO_GAP_M, leader_speed_mps=speed_mps,
                has_leader=False, ttc_s=np.inf, rss_violation=False, cw_received=False)  # fmt: skip
    base.update(fields)
    arrays = {k: np.full(ONE, v) for k, v in base.items()}
    return SensorView(**arrays, own_lane=free_lane(), left=left or free_lane(lane < 3),
                      right=right or free_lane(lane > 0), lane_width_m=3.75, n_lanes=4)  # fmt: skip


DRIVE = np.array([[[0.01, 0.5, 0.0]]])  # a little left, half throttle


def test_a_safe_action_passes_unchanged():
    safe, fired = SafetyLayer().filter(DRIVE, view())
    np.testing.assert_array_equal(safe, DRIVE)
    assert not any(hit.any() for hit in fired.values())


def test_the_longitudinal_check_is_the_rss_shields_proper_response():
    unsafe = view(has_leader=True, gap_m=10.0, leader_speed_mps=20.0, rss_violation=True)
    safe, fired = SafetyLayer().filter(DRIVE, unsafe)
    shield = RSSShield(make_policy("no-op"))
    shield.base.act = lambda obs, view=None: DRIVE.copy()
    np.testing.assert_array_equal(safe[..., 1:], shield.act(np.zeros((1, 1, 4)), unsafe)[..., 1:])
    assert fired["longitudinal"].all() and safe[0, 0, 1] == 0.0 and safe[0, 0, 2] > 0.0


def test_above_the_speed_limit_the_throttle_is_released_and_the_car_brakes():
    fast = view(speed_mps=130 * KMH)
    safe, fired = SafetyLayer().filter(DRIVE, fast)
    assert fired["speed"].all() and safe[0, 0, 1] == 0.0 and safe[0, 0, 2] > 0.0
    _, fired = SafetyLayer().filter(DRIVE, view(speed_mps=119 * KMH))
    assert not fired["speed"].any()


@pytest.mark.parametrize(("lane", "heading_deg"), [(3, 3.0), (0, -3.0)])
def test_heading_off_the_road_steers_back_into_the_lane(lane, heading_deg):
    drifting = view(lane=lane, offset_m=np.sign(heading_deg) * 0.5, heading_deg=heading_deg)
    safe, fired = SafetyLayer().filter(DRIVE, drifting)
    assert fired["lateral"].all()
    assert np.sign(safe[0, 0, 0]) == -np.sign(heading_deg)  # back toward the lane centre


def test_a_lane_change_into_a_closing_gap_is_refused_and_into_a_free_one_allowed():
    changing = dict(lane=1, offset_m=0.8, heading_deg=2.0)
    closing = free_lane(has_behind=True, gap_behind_m=20.0, speed_behind_mps=40.0)  # TTC 2 s
    safe, fired = SafetyLayer().filter(DRIVE, view(**changing, left=closing))
    assert fired["lateral"].all() and safe[0, 0, 0] < 0.0
    _, fired = SafetyLayer().filter(DRIVE, view(**changing))
    assert not fired["lateral"].any()
    far_enough = free_lane(has_behind=True, gap_behind_m=40.0, speed_behind_mps=40.0)  # TTC 4 s
    _, fired = SafetyLayer().filter(DRIVE, view(**changing, left=far_enough))
    assert not fired["lateral"].any()


BARRIER = SafetyLayer(SafetyParams(longitudinal="barrier"))
FULL_THROTTLE = np.array([[[0.0, 1.0, 0.0]]])


def commanded(action) -> float:
    from safeplan.agents.policy import commanded_accel

    return float(commanded_accel(action, BARRIER.vehicle)[0, 0])


def test_the_barrier_caps_the_command_toward_the_speed_limit_before_it_is_reached():
    limit = 120 * KMH
    safe, fired = BARRIER.filter(FULL_THROTTLE, view(speed_mps=limit - 1.0))
    assert fired["speed"].all() and commanded(safe) == pytest.approx(1.0)  # 1 /s x 1 m/s
    _, fired = SafetyLayer().filter(FULL_THROTTLE, view(speed_mps=limit - 1.0))
    assert not fired["speed"].any()  # the reactive check waits until the limit is passed
    safe, fired = BARRIER.filter(FULL_THROTTLE, view(speed_mps=limit - 10.0))
    np.testing.assert_array_equal(safe, FULL_THROTTLE)  # far below it: no cap binds
    assert not any(hit.any() for hit in fired.values())


def test_the_barrier_holds_the_car_at_the_rss_distance_behind_a_leader_at_its_speed():
    from safeplan.sim.metrics import rss_safe_distance

    d_min = float(rss_safe_distance(30.0, 30.0, BARRIER.rss))
    at_margin = view(has_leader=True, gap_m=d_min, leader_speed_mps=30.0)
    safe, fired = BARRIER.filter(FULL_THROTTLE, at_margin)
    assert fired["longitudinal"].all() and commanded(safe) == pytest.approx(0.0, abs=1e-9)
    roomy = view(has_leader=True, gap_m=d_min + 40.0, leader_speed_mps=30.0)
    safe, fired = BARRIER.filter(FULL_THROTTLE, roomy)
    assert not fired["longitudinal"].any() and commanded(safe) == pytest.approx(3.0)
    closing = view(has_leader=True, gap_m=d_min + 40.0, leader_speed_mps=20.0)
    safe, fired = BARRIER.filter(FULL_THROTTLE, closing)
    assert fired["longitudinal"].all() and commanded(safe) < 0.0  # brakes before the margin


def test_the_barrier_only_ever_lowers_the_commanded_acceleration():
    rng = np.random.default_rng(0)
    for _ in range(200):
        action = np.array([[[0.0, *rng.uniform(0.0, 1.0, 2)]]])
        action[0, 0, 1 + rng.integers(2)] = 0.0  # throttle or brake, as the heads give
        scene = view(speed_mps=rng.uniform(0.0, 40.0), has_leader=True,
                     gap_m=rng.uniform(0.0, 150.0), leader_speed_mps=rng.uniform(0.0, 40.0))  # fmt: skip
        reactive, _ = SafetyLayer().filter(action, scene)
        capped, fired = BARRIER.filter(action, scene)
        assert commanded(capped) <= commanded(reactive) + 1e-12
        assert (commanded(capped) < commanded(reactive) - 1e-12) <= bool(
            fired["longitudinal"].any() or fired["speed"].any()
        )


def test_a_full_throttle_driver_under_the_barrier_neither_crashes_nor_chatters():
    """Behind a car that brakes hard, full throttle under the reactive layer crosses
    the RSS distance again and again; under the barrier it stays out, with a fraction
    of the jerk."""
    from safeplan.agents.policy import Policy
    from safeplan.experiments.evaluate import run_policy

    class FullThrottle(Policy):
        def act(self, obs, view=None):
            return np.broadcast_to(FULL_THROTTLE, (*obs.shape[:2], 3)).copy()

    def full_throttle(layer):
        policy = ShieldedPolicy(FullThrottle(), layer)
        return run_policy(policy, "sudden-slowdown", 20, 50000, n_avs=1, n_cvs=2)

    reactive, barrier = full_throttle(SafetyLayer()), full_throttle(BARRIER)
    assert not barrier.collided.any()
    assert barrier.rss_violation_s.mean() < 0.5 * reactive.rss_violation_s.mean()
    assert barrier.jerk.mean() < 0.5 * reactive.jerk.mean()


def test_the_comfort_limit_keeps_the_drivers_command_near_the_cars_acceleration():
    layer = SafetyLayer(SafetyParams(longitudinal="barrier", command_jerk_mps3=3.0))
    step_mps2 = 3.0 * layer.dt_s
    for accel_now in (-2.0, 0.0, 1.5):
        safe, fired = layer.filter(FULL_THROTTLE, view(accel_mps2=accel_now))
        assert commanded(safe) == pytest.approx(accel_now + step_mps2)
        assert not any(hit.any() for hit in fired.values())  # comfort, not an intervention
    full_brake = np.array([[[0.0, 0.0, 1.0]]])
    safe, _ = layer.filter(full_brake, view(accel_mps2=1.0))
    assert commanded(safe) == pytest.approx(1.0 - step_mps2)


def test_the_comfort_limit_releases_at_its_own_rate_and_only_back_to_coasting():
    params = SafetyParams(longitudinal="barrier", command_jerk_mps3=3.0, command_release_mps3=10.0)
    layer = SafetyLayer(params)
    full_brake = np.array([[[0.0, 0.0, 1.0]]])
    # braking released by 1.0 m/s^2 a step, to coasting, and only then built up by 0.3
    for accel_now, expected in ((-5.0, -4.0), (-0.5, 0.0), (-0.1, 0.2)):
        safe, _ = layer.filter(FULL_THROTTLE, view(accel_mps2=accel_now))
        assert commanded(safe) == pytest.approx(expected)
    for accel_now, expected in ((2.5, 1.5), (0.5, 0.0), (0.1, -0.2)):  # the mirror image
        safe, _ = layer.filter(full_brake, view(accel_mps2=accel_now))
        assert commanded(safe) == pytest.approx(expected)


def test_the_comfort_limit_never_limits_the_checks_braking():
    layer = SafetyLayer(SafetyParams(longitudinal="barrier", command_jerk_mps3=1.0))
    closing = view(speed_mps=30.0, has_leader=True, gap_m=20.0, leader_speed_mps=15.0,
                   rss_violation=True, accel_mps2=1.0)  # fmt: skip
    safe, fired = layer.filter(FULL_THROTTLE, closing)
    assert fired["longitudinal"].all()
    assert commanded(safe) <= -layer.rss.brake_min_mps2  # far past 1.0 - 0.1 m/s^2


def test_bad_safety_parameters_are_refused():
    with pytest.raises(ConfigError, match=r"safety\.min_ttc_s"):
        SafetyParams(min_ttc_s=-1.0)
    with pytest.raises(ConfigError, match=r"ddpg\.shield"):
        preset("default", shield="rss-shield")
    with pytest.raises(ConfigError, match=r"safety\.longitudinal"):
        SafetyParams(longitudinal="proactive")
    with pytest.raises(ConfigError, match=r"safety\.command_jerk_mps3"):
        SafetyParams(command_jerk_mps3=-1.0)
    with pytest.raises(ConfigError, match=r"ddpg\.shield_jerk_mps3: a limit of the safety layer"):
        preset("default", shield_jerk_mps3=3.0)
    with pytest.raises(ConfigError, match=r"ddpg\.shield_release_mps3: a rate of the comfort"):
        preset("default", shield="rss", shield_release_mps3=3.0)
    with pytest.raises(ConfigError, match=r"ddpg\.shield_jerk_deployed_only: says where"):
        preset("default", shield="rss", shield_jerk_deployed_only=True)
    with pytest.raises(
        ConfigError, match=r"ddpg\.shield_jerk_deployed_only: must be true or false"
    ):
        preset("default", shield="rss", shield_jerk_mps3=1.0, shield_jerk_deployed_only="yes")
    with pytest.raises(ConfigError, match=r"safety\.command_release_mps3: a rate of the comfort"):
        SafetyParams(command_release_mps3=3.0)
    with pytest.raises(ConfigError, match="safety:NAME"):
        make_policy("safety:")


def shielded_trainer(**ddpg) -> Trainer:
    env = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=2)
    config = preset("default", hidden=(16, 16), batch_size=8, warmup_steps=5, buffer_size=500,
                    shield="rss", **ddpg)  # fmt: skip
    return Trainer(env, [0], config, envs_per_seed=2, env_steps=40)


def test_in_training_the_buffer_stores_the_action_the_car_executed():
    trainer = shielded_trainer()
    hard_left = np.zeros((2, 2, 3))
    hard_left[..., 0] = 1.0  # 45 deg of wheel: within a few steps the box heads off the lane
    trainer._actions = lambda: hard_left.copy()
    for _ in range(10):
        trainer.step()
    stored = trainer.replay.action[0, : trainer.replay.size[0]]
    replaced = stored[:, 0] != 1.0
    assert len(stored) == 40 and replaced.any()
    assert replaced.sum() == trainer.shield_fired["lateral"].sum()  # one stored row per AV step


def test_a_comfort_limit_for_deployment_only_is_not_in_the_training_layer():
    trainer = shielded_trainer(shield_jerk_mps3=2.0, shield_release_mps3=5.0,
                               shield_jerk_deployed_only=True)  # fmt: skip
    assert trainer.safety.params.command_jerk_mps3 == 0.0
    assert trainer.safety.params.command_release_mps3 == 0.0
    assert shielded_trainer(shield_jerk_mps3=2.0).safety.params.command_jerk_mps3 == 2.0


@pytest.mark.parametrize(
    ("shield", "form", "jerk_mps3", "deployed_only"),
    [("rss", "reactive", 0.0, False), ("rss-barrier", "barrier", 0.0, False),
     ("rss-barrier", "barrier", 2.0, False), ("rss-barrier", "barrier", 2.0, True)],
)  # fmt: skip
def test_a_shielded_run_logs_its_interventions_and_is_deployed_with_its_layer(
    tmp_path, shield, form, jerk_mps3, deployed_only
):
    from safeplan.experiments.evaluate import evaluate, format_text
    from safeplan.experiments.train import TrainSpec, run_training

    spec = TrainSpec(scenario="sudden-slowdown", n_avs=1, episodes=2, seeds=(0,),
                     ddpg={"shield": shield, "shield_jerk_mps3": jerk_mps3, "hidden": (16, 16),
                           "shield_release_mps3": 2.5 * jerk_mps3, "warmup_steps": 5,
                           "shield_jerk_deployed_only": deployed_only})  # fmt: skip
    run_training(tmp_path / "run", spec)
    header = (tmp_path / "run" / "seed_0" / "progress.csv").read_text().splitlines()[0]
    assert "shield_longitudinal" in header and "shield_lateral" in header
    policy = make_policy(str(tmp_path / "run" / "seed_0"))
    assert isinstance(policy, ShieldedPolicy) and policy.name.endswith("+safety")
    assert policy.layer.params.longitudinal == form
    assert policy.layer.params.command_jerk_mps3 == jerk_mps3
    assert policy.layer.params.command_release_mps3 == 2.5 * jerk_mps3
    result = evaluate([str(tmp_path / "run"), "idm-mobil"], "sudden-slowdown", 20, 50000, n_avs=1)
    group = result["groups"][str(tmp_path / "run")]
    assert 0.0 <= group["pooled"]["interventions"]["value"] <= 1.0
    assert "interventions" not in result["policies"]["idm-mobil"]
    assert " shield " in format_text(result).splitlines()[1] + " "


def test_the_planner_observation_reads_gaps_and_closing_speeds_lane_by_lane():
    from safeplan.envs.observation import LANE_FEATURES_SIZE, LANE_FIELDS, lane_features

    ahead = dict(has_leader=True, gap_m=20.0, leader_speed_mps=20.0)  # closing at 10 m/s
    block = lane_features(view(lane=3, **ahead))[0, 0]
    assert block.shape == (LANE_FEATURES_SIZE,)
    own, left, right = (block[i * len(LANE_FIELDS) : (i + 1) * len(LANE_FIELDS)] for i in range(3))
    assert own[0] == 1.0 and own[1] == pytest.approx(0.1) and own[3] == pytest.approx(0.5)
    assert not left.any()  # lane 3 of 4 has no lane to its left
    assert right[0] == 1.0 and right[1] == pytest.approx(1.0) and right[3] == 0.0  # free


def test_a_planner_observation_policy_is_given_the_sensor_view(tmp_path):
    from safeplan.experiments.evaluate import run_policy
    from safeplan.experiments.train import TrainSpec, run_training

    spec = TrainSpec(scenario="sudden-slowdown", n_avs=1, episodes=1, seeds=(0,),
                     ddpg={"observation": "planner-v1", "hidden": (16, 16), "warmup_steps": 5})  # fmt: skip
    run_training(tmp_path / "run", spec)
    policy = make_policy(str(tmp_path / "run" / "seed_0"))
    assert policy.needs_view and policy.learner.obs_dim == 78 + 22
    out = run_policy(policy, "sudden-slowdown", 5, 50000, n_avs=1)
    assert out.collided.shape == (5, 1)


def test_with_layer_changes_the_layer_and_keeps_the_driver():
    policy = make_policy("safety:idm-mobil")
    limited = policy.with_layer(command_jerk_mps3=1.0, command_release_mps3=5.0)
    assert limited.base is policy.base and limited.name == policy.name
    assert (limited.layer.params.command_jerk_mps3, limited.layer.params.command_release_mps3) == (
        1.0,
        5.0,
    )
    assert policy.layer.params.command_jerk_mps3 == 0.0  # the original is left as it was
    with pytest.raises(ConfigError, match=r"safety\.command_release_mps3"):
        policy.with_layer(command_release_mps3=5.0)
