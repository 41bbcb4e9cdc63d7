"""Leaders, collision warnings and the safety metrics on hand-built situations."""

import numpy as np
import pytest

from safeplan.sim import NO_VEHICLE, SimParams, refresh_surroundings, step
from safeplan.sim.metrics import (
    deceleration_to_avoid_crash,
    injury_risk_mais3,
    rss_safe_distance,
    time_to_collision,
)
from safeplan.sim.neighbours import neighbour_table
from safeplan.sim.road import is_off_road, lane_center_y, lane_index, lateral_offset
from tests.sim.helpers import line_up, run


def test_lane_index_and_offset():
    road = SimParams().road
    y = np.array([0.1, 1.875, 3.76, 14.9, -1.0, 16.0])
    assert lane_index(y, road).tolist() == [0, 0, 1, 3, 0, 3]
    assert lateral_offset(np.array([1.875, 2.0, 5.0]), road) == pytest.approx([0.0, 0.125, -0.625])
    assert lane_center_y(2, road) == pytest.approx(9.375)


def test_off_road_is_any_part_outside():
    road = SimParams().road
    on = is_off_road(np.array([0.91, 14.09]), 4.8, 1.8, 0.0, road)
    off = is_off_road(np.array([0.89, 14.11]), 4.8, 1.8, 0.0, road)
    assert not on.any() and off.all()


def test_leader_is_nearest_ahead_in_a_shared_lane():
    # 0: ahead in lane 1, 1: further ahead in lane 1, 2: ahead in lane 2, 3: the ego in lane 1
    state = line_up([150.0, 300.0, 120.0, 100.0], [20.0] * 4, lanes=[1, 1, 2, 1])
    assert state.leader[0].tolist() == [1, NO_VEHICLE, NO_VEHICLE, 0]
    assert state.gap_m[0, 3] == pytest.approx(50.0 - 4.8)


def test_a_car_straddling_two_lanes_leads_both():
    params = SimParams()
    state = line_up([150.0, 100.0, 100.0], [20.0] * 3, lanes=[1, 1, 2], params=params)
    state.y_m[0, 0] = 2 * params.road.lane_width_m  # on the line between lanes 1 and 2
    refresh_surroundings(state, params)
    assert state.leader[0, 1] == 0 and state.leader[0, 2] == 0


def test_ttc_headway_drac_for_a_closing_pair():
    params = SimParams()
    state = line_up([150.0, 100.0], [20.0, 30.0], params=params)
    gap = 50.0 - 4.8
    assert state.ttc_s[0, 1] == pytest.approx(gap / 10.0)
    assert state.headway_s[0, 1] == pytest.approx(gap / 30.0)
    assert state.drac_mps2[0, 1] == pytest.approx(100.0 / (2 * gap))
    assert state.ttc_s[0, 0] == params.ttc_cap_s  # no leader
    assert time_to_collision(np.array([10.0]), np.array([-1.0]), 100.0)[0] == 100.0
    assert deceleration_to_avoid_crash(np.array([10.0]), np.array([-1.0]))[0] == 0.0


def test_rss_distance_closed_form_and_violation():
    rss = SimParams().rss
    v_r, v_f = 30.0, 20.0
    expected = v_r * 1.0 + 0.5 * 3.5 + (v_r + 3.5) ** 2 / (2 * 4.0) - v_f**2 / (2 * 8.0)
    assert rss_safe_distance(np.array(v_r), np.array(v_f), rss) == pytest.approx(expected)
    assert rss_safe_distance(np.array(0.0), np.array(40.0), rss) == 0.0
    state = line_up([150.0, 100.0], [v_f, v_r])
    assert state.rss_distance_m[0, 1] == pytest.approx(expected)
    assert state.rss_violation[0, 1]  # 45 m < 160 m
    assert not state.rss_violation[0, 0]


def test_injury_risk_is_the_malliaris_logistic():
    dv_mph = np.array([0.0, 10.0, 30.6, 50.0])
    expected = 1.0 / (1.0 + np.exp(-(-5.450 + 0.178 * dv_mph)))
    assert injury_risk_mais3(dv_mph / 2.2369362920544) == pytest.approx(expected)
    assert injury_risk_mais3(np.array(30.618 / 2.2369362920544)) == pytest.approx(0.5, abs=1e-3)


def test_hard_braking_warns_only_vehicles_behind_within_range():
    params = SimParams()
    # 0 brakes hard; 1 is 50 m behind, 2 is 120 m behind (out of range), 3 is ahead
    state = line_up([200.0, 150.0, 80.0, 260.0], [25.0] * 4, desired_mps=[25.0] * 4, params=params)
    state.brake_time_s[0, 0] = 0.0
    state.brake_decel_mps2[0, 0] = 6.0
    run(state, params, steps=1)
    assert state.cw_sender[0].tolist() == [True, False, False, False]
    assert state.cw_received[0].tolist() == [False, True, False, False]
    assert state.cw_range_m[0, 1] == pytest.approx(state.x_m[0, 0] - state.x_m[0, 1])
    assert state.cw_range_m[0, 2] == 0.0


def test_low_ttc_broadcasts_and_the_nearest_sender_is_reported():
    params = SimParams()
    # 1 closes on 0 fast (TTC < 2.6 s): 1 warns 2 behind it
    state = line_up([130.0, 110.0, 60.0], [10.0, 30.0, 30.0], params=params)
    assert state.cw_sender[0].tolist() == [False, True, False]
    assert state.cw_received[0].tolist() == [False, False, True]
    assert state.cw_range_m[0, 2] == pytest.approx(50.0)


def test_neighbour_table_is_symmetric_and_within_range():
    state = line_up([0.0, 50.0, 100.0, 181.0], [20.0] * 4, lanes=[0, 1, 2, 3])
    table = neighbour_table(state, 80.0)[0]
    assert np.array_equal(table, table.T)
    assert table[0, 1] and table[1, 2] and not table[0, 2] and not table[2, 3]
    assert not table.diagonal().any()


def test_crash_records_delta_v_and_injury_risk_and_leaves_an_obstacle():
    params = SimParams()
    # an AV at 30 m/s runs into a stopped car of equal mass: delta-v 15 m/s each
    state = line_up([120.0, 100.0], [0.0, 30.0], n_avs=1, params=params)
    events = [step(state, np.zeros((1, 1, 3)), params) for _ in range(20)]
    first = next(e for e in events if len(e))
    assert first.closing_speed_mps[0] == pytest.approx(30.0)
    assert first.delta_v_a_mps[0] == pytest.approx(15.0)
    assert state.crashed[0].all()
    assert state.delta_v_mps[0] == pytest.approx([15.0, 15.0])
    assert state.injury_risk[0] == pytest.approx(injury_risk_mais3(np.array([15.0, 15.0])))
    assert state.impact_count[0] == 1
    run(state, params, steps=50)
    assert np.all(state.speed_mps[0] == 0.0)  # both brake to a stop and stay
    assert state.valid[0].all()
