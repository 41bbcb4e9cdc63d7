"""Rule-based planners on hand-built situations with known answers."""

import numpy as np
import pytest

from safeplan.agents import IDMMobil, Policy, RSSShield, StagedBraking, make_policy
from safeplan.agents.rule_based import FULL, NONE, PARTIAL_1, PARTIAL_2, WARNING
from safeplan.envs.sensors import sense
from safeplan.sim import RoadParams, SimParams
from safeplan.sim.params import GRAVITY_MPS2
from tests.envs.helpers import core_with


def drive(core, policy, steps: int):
    """Run ``policy`` for up to ``steps``; returns the sensor views seen."""
    obs = core.observe()
    policy.reset(obs, view=sense(core.state, core.config.params))
    views = []
    for _ in range(steps):
        view = sense(core.state, core.config.params)
        views.append(view)
        obs, _, term, trunc, _ = core.step(policy.act(obs, view=view))
        if term.all() or trunc.all():
            break
    return views


def test_staged_braking_enters_each_stage_at_its_stopping_time_threshold():
    planner = StagedBraking("stopping-time")
    v = 25.0
    mu_g = 0.8 * GRAVITY_MPS2
    limits = {
        WARNING: v / 4.0 + 1.2,
        PARTIAL_1: v / 3.8 + 0.08,
        PARTIAL_2: v / 5.3 + 0.08,
        FULL: v / mu_g + 0.08,
    }
    for stage, limit in limits.items():
        for ttc, expect_at_least in ((limit + 0.01, False), (limit - 0.01, True)):
            gap = ttc * 10.0  # closing at 10 m/s
            core = core_with([100.0 + gap + 4.8, 100.0], [v - 10.0, v])
            view = sense(core.state, core.config.params)
            assert view.ttc_s[0, 0] == pytest.approx(ttc)
            got = planner.stages_for(view)[0, 0]
            assert (got >= stage) == expect_at_least, (stage, ttc, got)
    assert planner.brake_of(np.array([NONE, WARNING, PARTIAL_1, PARTIAL_2, FULL])) == pytest.approx(
        [0.0, 0.0, 3.8 / mu_g, 5.3 / mu_g, 1.0]
    )


def test_staged_braking_fixed_ttc_thresholds():
    planner = StagedBraking("fixed-ttc")
    for ttc, stage in ((2.7, NONE), (2.5, WARNING), (1.5, PARTIAL_1), (0.5, FULL)):
        core = core_with([100.0 + ttc * 10.0 + 4.8, 100.0], [15.0, 25.0])
        assert planner.stages_for(sense(core.state, core.config.params))[0, 0] == stage
    assert planner.brake_of(np.array([PARTIAL_1]))[0] == 0.4


def test_staged_braking_avoids_a_stationary_car_from_50_kmh():
    core = core_with([200.0, 100.0], [0.0, 50 / 3.6])  # stopped car 95 m ahead
    drive(core, make_policy("staged-braking"), 300)
    state = core.state
    assert state.impact_count[0] == 0
    assert state.speed_mps[0, 1] < 0.01
    assert 0.0 < state.gap_m[0, 1] < 40.0  # it stopped behind the car, and stays stopped


def test_staged_braking_brakes_on_a_received_warning_stage():
    core = core_with([150.0, 100.0], [20.0, 20.0])
    core.state.cw_received[0, 1] = True
    planner = StagedBraking()
    obs = core.observe()
    action = planner.act(obs, view=sense(core.state, core.config.params))
    assert planner.stage[0, 0] == WARNING and action[0, 0, 1] == 0.0  # throttle released


def test_idm_stops_behind_a_stopped_car():
    # one lane, so MOBIL cannot simply go round it
    one_lane = SimParams(road=RoadParams(n_lanes=1))
    core = core_with([300.0, 100.0], [0.0, 30.0], lanes=[0, 0], params=one_lane)
    drive(core, IDMMobil(), 400)
    assert core.state.impact_count[0] == 0
    assert core.state.speed_mps[0, 1] < 0.01
    assert core.state.gap_m[0, 1] > 0.5


def test_mobil_changes_lane_when_the_gain_is_worth_it():
    # a slow car 40 m ahead in lane 1, lane 2 free: change to the left
    core = core_with([140.0, 100.0], [15.0, 28.0], lanes=[1, 1])
    drive(core, IDMMobil(), 80)
    assert core.state.impact_count[0] == 0
    assert round((core.state.y_m[0, 1] - 1.875) / 3.75) in (0, 2)  # left or right of lane 1


def test_mobil_does_not_change_into_an_unsafe_gap():
    # same, but fast cars close behind in both neighbouring lanes make it unsafe
    core = core_with(
        [140.0, 96.0, 96.0, 100.0], [15.0, 35.0, 35.0, 28.0], lanes=[1, 0, 2, 1]
    )  # the followers are 0 m apart bumper to bumper... 4.8 m behind the AV centre
    planner = IDMMobil()
    obs = core.observe()
    view = sense(core.state, core.config.params)
    planner.reset(obs, view=view)
    for side in ("left", "right"):
        _gain, safe = planner.lane_change_gain(view, side)
        assert not safe[0, 0], side
    planner.act(obs, view=view)
    assert planner.target_lane[0, 0] == 1


def test_mobil_needs_more_than_the_threshold():
    # equal lanes, nothing ahead anywhere: no incentive, no change
    core = core_with([600.0, 100.0], [28.0, 28.0], lanes=[3, 1])
    planner = IDMMobil()
    drive(core, planner, 30)
    assert planner.target_lane[0, 0] == 1


class FullThrottle(Policy):
    """A reckless base policy: always full throttle, straight."""

    def act(self, obs, view=None):
        action = np.zeros((*obs.shape[:-1], 3))
        action[..., 1] = 1.0
        return action


def longest_run(flags: np.ndarray) -> int:
    edges = np.diff(np.r_[0, flags.astype(int), 0])
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max(initial=0))


def test_rss_shield_never_lets_a_violation_last_more_than_a_step():
    # a reckless AV closing on a slower car from a safe distance; the front car keeps
    # its speed, so braking at b_min can always restore the RSS distance
    core = core_with([300.0, 100.0], [20.0, 24.0])
    assert not sense(core.state, core.config.params).rss_violation[0, 0]
    shielded = drive(core, RSSShield(FullThrottle()), 290)
    violations = np.array([v.rss_violation[0, 0] for v in shielded])
    assert violations.any()  # the reckless base did push into the RSS distance
    assert longest_run(violations) <= 1
    assert core.state.impact_count[0] == 0
    # without the shield the same base stays in violation and crashes
    bare = core_with([300.0, 100.0], [20.0, 24.0])
    unshielded = drive(bare, FullThrottle(), 290)
    assert longest_run(np.array([v.rss_violation[0, 0] for v in unshielded])) > 10


def test_shield_overrides_only_the_longitudinal_command():
    core = core_with([130.0, 100.0], [10.0, 30.0])
    view = sense(core.state, core.config.params)
    assert view.rss_violation[0, 0]
    base = make_policy("constant")
    shield = RSSShield(make_policy("constant"))
    obs = core.observe()
    base.reset(obs)
    shield.reset(obs, view=view)
    raw, safe = base.act(obs), shield.act(obs, view=view)
    assert safe[0, 0, 0] == raw[0, 0, 0] and safe[0, 0, 1] == 0.0
    assert safe[0, 0, 2] >= 4.0 / (0.8 * GRAVITY_MPS2)
