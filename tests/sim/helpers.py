"""Hand-built simulator states for tests with known answers."""

from __future__ import annotations

import numpy as np

from safeplan.sim import SimParams, SimState, empty_state, refresh_surroundings
from safeplan.sim.road import lane_center_y


def line_up(
    x_m: list[float],
    speed_mps: list[float],
    lanes: list[int] | None = None,
    n_avs: int = 0,
    desired_mps: list[float] | None = None,
    params: SimParams | None = None,
) -> SimState:
    """One env; vehicles at the given x (centres) and speeds, on lane centres, heading
    along the road. The last ``n_avs`` are AVs. Surroundings refreshed."""
    params = params or SimParams()
    n = len(x_m)
    state = empty_state(1, n, n_avs, params)
    lanes = lanes if lanes is not None else [1] * n
    state.x_m[0] = x_m
    state.y_m[0] = lane_center_y(np.asarray(lanes), params.road)
    state.speed_mps[0] = speed_mps
    state.vx_mps[0] = speed_mps
    state.desired_speed_mps[0] = desired_mps if desired_mps is not None else speed_mps
    refresh_surroundings(state, params)
    return state


def run(state: SimState, params: SimParams, steps: int, action=None):
    """Step ``steps`` times with a fixed AV action; returns all impact events' count."""
    from safeplan.sim import step

    act = np.zeros((state.num_envs, state.n_avs, 3)) if action is None else np.asarray(action)
    impacts = 0
    for _ in range(steps):
        impacts += len(step(state, act, params))
    return impacts
