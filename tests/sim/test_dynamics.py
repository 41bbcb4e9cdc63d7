"""Closed-form checks of the vehicle models."""

import numpy as np
import pytest

from safeplan.sim import RoadParams, SimParams
from safeplan.sim.dynamics import (
    idm_accel,
    ovm_equilibrium_headway,
    ovm_optimal_velocity,
)
from safeplan.sim.params import GRAVITY_MPS2
from tests.sim.helpers import line_up, run

LONG_ROAD = RoadParams(length_m=100_000.0)  # nobody reaches the end (and leaves)


def test_ovm_matches_bando_calibration_at_bando_free_speed():
    params = SimParams()
    v_inf = params.ovm.v_inf_mps  # desired speed = Bando's V(inf): no scaling
    h = np.array([10.0, 25.0, 40.0, 80.0])
    expected = 16.8 * (np.tanh(0.086 * (h - 25.0)) + 0.913)
    assert np.allclose(ovm_optimal_velocity(h, v_inf, params.ovm), np.maximum(expected, 0.0))


def test_ovm_scaled_so_that_free_road_speed_is_desired_speed():
    params = SimParams()
    assert ovm_optimal_velocity(np.array(1e6), 30.0, params.ovm) == pytest.approx(30.0)


@pytest.mark.parametrize("model", ["ovm", "idm"])
def test_free_road_speed_converges_to_desired(model):
    params = SimParams(cv_model=model, road=LONG_ROAD)
    state = line_up([100.0], [15.0], desired_mps=[30.0], params=params)
    run(state, params, steps=600)  # 60 s
    assert state.speed_mps[0, 0] == pytest.approx(30.0, abs=0.05)


def test_ovm_follower_settles_at_equilibrium_headway():
    params = SimParams(road=LONG_ROAD)
    # leader cruises at 25 m/s; follower wants 30 m/s, so it settles where V(h) = 25
    state = line_up([300.0, 200.0], [25.0, 25.0], desired_mps=[25.0, 30.0], params=params)
    run(state, params, steps=1200)
    headway = state.x_m[0, 0] - state.x_m[0, 1]
    expected = ovm_equilibrium_headway(25.0, 30.0, params.ovm)
    assert state.speed_mps[0, 1] == pytest.approx(25.0, abs=0.01)
    assert headway == pytest.approx(expected, abs=0.1)


def test_full_brake_stopping_distance_is_v2_over_2_mu_g():
    params = SimParams()
    v0 = 30.0
    state = line_up([100.0], [v0], n_avs=1, params=params)
    run(state, params, steps=100, action=[[[0.0, 0.0, 1.0]]])
    distance = state.x_m[0, 0] - 100.0
    expected = v0**2 / (2 * params.vehicle.friction_mu * GRAVITY_MPS2)
    assert state.speed_mps[0, 0] == 0.0
    assert distance == pytest.approx(expected, abs=0.01)


def test_a_braking_car_stops_within_the_step_without_reversing():
    params = SimParams(road=LONG_ROAD)
    state = line_up([100.0], [0.4], n_avs=1, params=params)
    run(state, params, steps=1, action=[[[0.0, 0.0, 1.0]]])  # full brake: mu g
    decel = params.vehicle.friction_mu * GRAVITY_MPS2  # stops after 0.05 s of the 0.1 s
    assert state.speed_mps[0, 0] == 0.0
    # v^2 / 2a (1.0 cm), not v dt - a dt^2 / 2 (0.08 cm)
    assert state.x_m[0, 0] - 100.0 == pytest.approx(0.4**2 / (2 * decel), rel=1e-9)


def test_idm_follower_stops_behind_a_stopping_leader_without_contact():
    params = SimParams(cv_model="idm")
    state = line_up([240.0, 200.0], [25.0, 25.0], desired_mps=[25.0, 25.0], params=params)
    state.brake_time_s[0, 0] = 1.0
    state.brake_decel_mps2[0, 0] = 6.0
    impacts = run(state, params, steps=300)
    gap = state.x_m[0, 0] - state.x_m[0, 1] - state.length_m[0, 0]
    assert impacts == 0
    assert state.speed_mps[0].max() < 1e-6
    assert gap > 0.5


def test_idm_desired_speed_zero_does_not_creep():
    params = SimParams()
    a = idm_accel(np.array([0.0]), np.array([1e6]), np.array([0.0]), np.array([0.0]), params.idm)
    assert a[0] <= 0.0


def test_accelerations_respect_vehicle_limits():
    params = SimParams()
    state = line_up([100.0], [20.0], n_avs=1, params=params)
    run(state, params, steps=1, action=[[[0.0, 1.0, 0.0]]])
    assert state.accel_mps2[0, 0] == pytest.approx(params.vehicle.max_accel_mps2)
    run(state, params, steps=1, action=[[[0.0, 0.0, 1.0]]])
    assert state.accel_mps2[0, 0] == pytest.approx(-params.vehicle.max_brake_mps2)


def test_full_lock_at_speed_keeps_lateral_accel_within_friction():
    params = SimParams()
    state = line_up([100.0], [30.0], n_avs=1, params=params)
    run(state, params, steps=3, action=[[[1.0, 0.0, 0.0]]])
    mu_g = params.vehicle.friction_mu * GRAVITY_MPS2
    assert 0 < state.lateral_accel_mps2[0, 0] <= mu_g + 1e-9
    # and the heading changed by at most the friction-limited yaw over 0.3 s
    assert state.heading_rad[0, 0] <= mu_g / 30.0 * 0.3 + 1e-9
    assert state.heading_rad[0, 0] > 0.0


def test_low_speed_full_lock_follows_the_bicycle_geometry():
    params = SimParams()
    state = line_up([100.0], [5.0], n_avs=1, params=params)
    run(state, params, steps=1, action=[[[0.5, 0.0, 0.0]]])
    expected = 5.0 * np.tan(np.radians(22.5)) / params.vehicle.wheelbase_m  # below the bound
    assert state.yaw_rate_radps[0, 0] == pytest.approx(expected)
