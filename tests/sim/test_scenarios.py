"""The emergency scenarios do what they say."""

import numpy as np
import pytest

from safeplan.errors import ConfigError
from safeplan.sim import SCENARIO_NAMES, RoadParams, SimParams, Simulator
from safeplan.sim.road import lane_index
from safeplan.sim.state import NEVER_S


def coast(sim: Simulator, steps: int) -> list:
    """Step with AVs doing nothing (no throttle, no brake, straight)."""
    action = np.zeros((sim.num_envs, sim.state.n_avs, 3))
    return [sim.step(action) for _ in range(steps)]


def test_hard_braking_leader_causes_chain_collisions():
    sim = Simulator("sudden-slowdown", num_envs=20, seed=3, n_cvs=5, n_avs=1, brake_decel=7.5)
    coast(sim, 300)
    impacts = sim.state.impact_count
    assert (impacts > 1).mean() >= 0.8  # a pile-up, not one crash
    assert sim.state.crashed[:, -1].all()  # and the coasting AV is in it


def test_no_collision_when_the_leader_does_not_brake():
    sim = Simulator("sudden-slowdown", num_envs=20, seed=3, n_cvs=5, n_avs=1, brake_decel=0.0)
    coast(sim, 300)
    assert sim.state.impact_count.sum() == 0


def test_platoon_starts_steady_and_leader_brakes_on_time():
    sim = Simulator("sudden-slowdown", num_envs=4, seed=0, n_cvs=3, brake_time=2.0, speed=25.0)
    state = sim.state
    assert np.allclose(state.speed_mps, 25.0)
    assert np.all(state.gap_m[:, 1:] >= 30.0) and np.all(state.gap_m[:, 1:] <= 50.0)
    coast(sim, 19)  # 1.9 s: nothing has happened yet
    assert np.allclose(state.speed_mps, 25.0, atol=1e-6)
    coast(sim, 3)
    assert np.all(state.speed_mps[:, 0] < 25.0)
    assert np.all(state.cw_sender[:, 0])  # the braking leader warns those behind


def test_cut_in_starts_at_the_given_gap_and_ends_in_the_av_lane():
    sim = Simulator(
        "sudden-lane-change", num_envs=8, seed=1, cut_in_gap=15.0, cut_in_time=3.0,
        cut_in_duration=2.0, speed=24.0, cut_in_speed=20.0, brake_decel=0.0,
    )  # fmt: skip
    state = sim.state
    av, cutter = state.num_vehicles - 1, 0
    av_lane = lane_index(state.y_m[:, av], sim.params.road)
    av_lane_y = state.y_m[:, av].copy()
    assert np.all(lane_index(state.y_m[:, cutter], sim.params.road) != av_lane)
    started_gap = np.full(8, np.nan)
    for _ in range(55):  # the cut-in starts by 3 s and lasts 2 s
        waiting = state.lc_start_s[:, cutter] >= NEVER_S
        gap = state.x_m[:, cutter] - state.x_m[:, av] - state.length_m[:, av]
        coast(sim, 1)
        now = waiting & (state.lc_start_s[:, cutter] < NEVER_S)
        started_gap[now] = gap[now]
    # the trigger fires on the first sub-step at or below the gap: within one step of travel
    assert np.all(started_gap <= 15.0 + 1e-9)
    assert np.all(started_gap > 15.0 - 4.0 * 0.1 - 1e-9)  # closing at 4 m/s
    assert not state.crashed.any()
    assert np.allclose(state.y_m[:, cutter], av_lane_y)  # on the AV lane's centre line


def test_cut_in_then_brake_makes_the_coasting_av_crash():
    sim = Simulator("sudden-lane-change", num_envs=20, seed=2)
    coast(sim, 200)
    assert sim.state.crashed[:, -1].mean() > 0.8


def test_stalled_vehicle_is_revealed_late_and_hit_by_a_coasting_av():
    sim = Simulator("stalled-vehicle", num_envs=10, seed=4)
    state = sim.state
    assert np.all(state.speed_mps[:, 0] == 0.0)
    assert np.all(state.leader[:, -1] == 1)  # the AV sees the swerving leader, not the car
    coast(sim, 300)
    swerver_lane = lane_index(state.y_m[:, 1], sim.params.road)
    assert np.all(swerver_lane != lane_index(state.y_m[:, 0], sim.params.road))
    assert not state.crashed[:, 1].any()  # the leader got away
    assert state.crashed[:, -1].all()  # the AV did not


def test_mixed_draws_both_kinds_and_is_reproducible():
    a = Simulator("mixed", num_envs=40, seed=7)
    b = Simulator("mixed", num_envs=40, seed=7)
    kinds = {SCENARIO_NAMES[k] for k in a.state.kind}
    assert kinds == {"sudden-slowdown", "sudden-lane-change"}
    assert np.array_equal(a.state.x_m, b.state.x_m)


def test_cv_count_range_uses_the_validity_mask():
    sim = Simulator("sudden-slowdown", num_envs=30, seed=0, n_cvs=(1, 4), n_avs=2)
    state = sim.state
    assert state.num_vehicles == 6
    counts = state.valid[:, :4].sum(axis=1)
    assert set(counts.tolist()) == {1, 2, 3, 4}
    assert state.valid[:, 4:].all()
    coast(sim, 50)
    assert np.all(state.x_m[~state.valid] == 0.0)  # invalid slots never move


@pytest.mark.parametrize("name", ["sudden-slowdown", "sudden-lane-change", "stalled-vehicle"])
def test_sixty_four_vehicles_per_env_work(name):
    long_road = SimParams(road=RoadParams(length_m=5000.0))  # 64 cars at 30-50 m gaps
    sim = Simulator(name, num_envs=3, seed=0, params=long_road, n_cvs=60, n_avs=4)
    coast(sim, 50)
    state = sim.state
    assert state.num_vehicles == 64
    assert np.isfinite(state.x_m).all()
    # a long platoon in one lane: every vehicle behind the front one has a leader
    assert (state.leader[:, 1:] >= 0).mean() > 0.9


def test_reset_of_some_envs_keeps_the_others():
    sim = Simulator("sudden-slowdown", num_envs=4, seed=0)
    coast(sim, 30)
    kept = sim.state.copy()
    mask = np.array([True, False, True, False])
    sim.reset(env_mask=mask)
    assert np.all(sim.state.time_s[mask] == 0.0)
    assert np.array_equal(sim.state.x_m[~mask], kept.x_m[~mask])
    assert np.array_equal(sim.state.time_s[~mask], kept.time_s[~mask])


def test_same_seed_same_episode():
    runs = []
    for _ in range(2):
        sim = Simulator("mixed", num_envs=6, seed=11)
        coast(sim, 100)
        runs.append(sim.state.copy())
    assert np.array_equal(runs[0].x_m, runs[1].x_m)
    assert np.array_equal(runs[0].delta_v_mps, runs[1].delta_v_mps)


def test_a_platoon_longer_than_the_road_is_an_error():
    with pytest.raises(ConfigError, match=r"do not fit on the 886.0 m road"):
        Simulator("sudden-slowdown", n_cvs=60, n_avs=4)


def test_a_slow_car_does_not_turn_sideways_to_change_lanes():
    sim = Simulator(
        "sudden-lane-change", num_envs=4, seed=0, cut_in_speed=0.5, cut_in_time=0.0,
        cut_in_duration=5.0, brake_decel=0.0,
    )  # fmt: skip
    coast(sim, 30)
    assert np.all(np.abs(sim.state.heading_rad[:, 0]) < np.radians(1.0))
