"""AV actions: clipped to the box, NaN and infinity refused with a clear message."""

import numpy as np
import pytest

from safeplan.sim import InvalidActionError, SimParams
from tests.sim.helpers import line_up, run


def test_nan_action_raises_naming_env_av_and_slot():
    params = SimParams()
    state = line_up([100.0, 50.0], [20.0, 20.0], n_avs=2, params=params)
    action = np.zeros((1, 2, 3))
    action[0, 1, 2] = np.nan
    before = state.copy()
    with pytest.raises(InvalidActionError, match="env 0, AV 1, brake = nan"):
        run(state, params, steps=1, action=action)
    assert np.array_equal(state.x_m, before.x_m)  # nothing moved


def test_infinite_action_raises():
    params = SimParams()
    state = line_up([100.0], [20.0], n_avs=1, params=params)
    with pytest.raises(InvalidActionError, match="steer = inf"):
        run(state, params, steps=1, action=[[[np.inf, 0.0, 0.0]]])


def test_wrong_shape_raises():
    params = SimParams()
    state = line_up([100.0], [20.0], n_avs=1, params=params)
    with pytest.raises(InvalidActionError, match=r"\(num_envs, n_avs, 3\) = \(1, 1, 3\)"):
        run(state, params, steps=1, action=np.zeros((1, 3)))


def test_out_of_box_actions_are_clipped():
    params = SimParams()
    clipped = line_up([100.0], [20.0], n_avs=1, params=params)
    inside = clipped.copy()
    run(clipped, params, steps=5, action=[[[7.0, 3.0, -2.0]]])
    run(inside, params, steps=5, action=[[[1.0, 1.0, 0.0]]])
    assert np.array_equal(clipped.x_m, inside.x_m)
    assert np.array_equal(clipped.heading_rad, inside.heading_rad)


def test_steering_off_the_road_is_detected():
    params = SimParams()
    state = line_up([100.0], [20.0], lanes=[0], n_avs=1, params=params)
    run(state, params, steps=30, action=[[[-1.0, 0.0, 0.0]]])  # hard right from lane 0
    assert state.off_road[0, 0]
    assert state.y_m[0, 0] < 1.875
