"""One decision step of every env copy at once: ``step(state, av_action, params)``.

Order of operations inside one step (``params.substeps`` physics sub-steps of
``dt / substeps`` each, one by default; the leaders found at the end of the
previous step are kept through the step, their gaps re-measured every sub-step):

1. check and clip the AV actions, map them to steering angle and acceleration;
2. per sub-step: trigger scripted lane changes; CV accelerations (car following,
   overridden by scripted braking); AV accelerations from the action; clip to each
   vehicle's limits; crashed cars brake at ``crash_decel``; integrate (kinematic
   bicycle for AVs, scripted lateral profile for CVs, sliding for crashed cars);
   end lane changes; mark arrivals at the road's end; swept collision test over
   the sub-step's motion and plastic impacts for new contacts;
3. advance time, compute jerk, then refresh the surroundings: leaders, gap, TTC,
   headway, DRAC, RSS distance, off-road flags, collision warnings.

The state is updated in place (use ``state.copy()`` to keep the old one).
"""

from __future__ import annotations

import math

import numpy as np

from safeplan.sim import motion_kernels as kernels
from safeplan.sim.collisions import ImpactEvents, Pose, resolve_collisions
from safeplan.sim.dynamics import idm_constants, ovm_constants
from safeplan.sim.metrics import rss_constants
from safeplan.sim.neighbours import x_order
from safeplan.sim.params import GRAVITY_MPS2, SimParams
from safeplan.sim.state import SimState
from safeplan.sim.surroundings_kernels import surroundings

# the AV's actuator box, [steer, throttle, brake]: the one definition every layer uses
ACTION_LOW = np.array([-1.0, 0.0, 0.0])  # full lock right, no throttle, no brake
ACTION_HIGH = np.array([1.0, 1.0, 1.0])  # full lock left, full throttle, full brake


class InvalidActionError(ValueError):
    """An action array of the wrong shape, or holding NaN or infinity."""


def checked_av_action(av_action: np.ndarray, state: SimState) -> np.ndarray:
    """``(E, n_avs, 3)`` float array clipped to the action box; raises on NaN/inf."""
    action = np.asarray(av_action, dtype=np.float64)
    expected = (state.num_envs, state.n_avs, 3)
    if action.shape != expected:
        raise InvalidActionError(
            f"AV action must have shape (num_envs, n_avs, 3) = {expected} holding "
            f"[steer, throttle, brake]; got {action.shape}"
        )
    if not np.isfinite(action).all():
        bad = ~np.isfinite(action)
        env, av, slot = (int(v[0]) for v in np.nonzero(bad))
        name = ("steer", "throttle", "brake")[slot]
        raise InvalidActionError(
            f"AV action is not finite: env {env}, AV {av}, {name} = {action[env, av, slot]}"
        )
    return np.minimum(np.maximum(action, ACTION_LOW), ACTION_HIGH)  # np.clip costs more


def step(state: SimState, av_action: np.ndarray, params: SimParams) -> ImpactEvents:
    """Advance every env copy by ``params.dt_s``; returns this step's impacts."""
    return advance(state, checked_av_action(av_action, state), params)


def advance(state: SimState, action: np.ndarray, params: SimParams) -> ImpactEvents:
    """:func:`step` for an action already checked and clipped as by
    :func:`checked_av_action` (for callers that check it themselves)."""
    if params.cv_model == "ovm":
        cf_model, cf_constants = kernels.CF_OVM, ovm_constants(params.ovm)
    else:
        cf_model, cf_constants = kernels.CF_IDM, idm_constants(params.idm)
    max_steer_rad = math.radians(params.vehicle.max_steer_deg)
    mu_g = params.vehicle.friction_mu * GRAVITY_MPS2
    h = params.substep_s
    accel_before = state.accel_mps2.copy()
    leader_has = np.empty(state.x_m.shape, dtype=bool)  # set on the first sub-step
    events = []
    for k in range(params.substeps):
        t_start = state.time_s + k * h
        t_end = state.time_s + (k + 1) * h
        before = Pose.of(state)
        kernels.substep(
            state.arrays, action, leader_has, k == 0, t_start, t_end, h,
            cf_model, cf_constants, max_steer_rad, params.crash_decel_mps2, mu_g,
            params.road.length_m,
        )  # fmt: skip
        events.append(resolve_collisions(state, t_end, before))
    # written into the state's own arrays: the kernels' view (state.arrays) holds them
    state.time_s += params.dt_s
    np.subtract(state.accel_mps2, accel_before, out=state.jerk_mps3)
    state.jerk_mps3 /= params.dt_s
    refresh_surroundings(state, params, state.x_order)  # sorted by the collision test
    return ImpactEvents.concatenate(events)


def refresh_surroundings(state: SimState, params: SimParams, order: np.ndarray | None = None):
    """Leaders, surrogate safety measures, RSS, off-road flags and collision warnings
    for the current positions (called at the end of every step and after reset).
    ``order``: ``x_order(state)`` if already computed for these positions.

    One compiled pass (:func:`safeplan.sim.surroundings_kernels.surroundings`) with the formulas of
    :mod:`safeplan.sim.metrics`. Without a leader the gap is FREE_ROAD_GAP_M and the
    closing speed 0, so the capped measures come out as "no conflict"."""
    if order is None:
        order = x_order(state)
    if order is not state.x_order:
        state.x_order[...] = order
    road, rss, v2v = params.road, params.rss, params.v2v
    rss_consts = tuple(float(c) for c in rss_constants(rss))
    surroundings(
        state.arrays, state.present, road.lane_width_m, road.n_lanes, road.length_m, road.width_m,
        params.ttc_cap_s, rss_consts, v2v.cw_decel_threshold_mps2, v2v.cw_ttc_threshold_s,
        v2v.crashed_broadcast, v2v.comm_range_m,
    )  # fmt: skip
