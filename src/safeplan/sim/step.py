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

from dataclasses import dataclass

import numpy as np

from safeplan.sim.collisions import ImpactEvents, Pose, resolve_collisions
from safeplan.sim.dynamics import bicycle_yaw_rate, idm_accel, ovm_accel, travel_distance
from safeplan.sim.manoeuvres import (
    apply_braking,
    finish_lane_changes,
    lane_change_lateral,
    lane_changing,
    pause_slow_lane_changes,
    trigger_lane_changes,
)
from safeplan.sim.metrics import (
    deceleration_to_avoid_crash,
    rss_safe_distance,
    time_headway,
    time_to_collision,
)
from safeplan.sim.neighbours import (
    box_half_extent_y,
    collision_warnings,
    leaders_with_flat,
    x_order,
)
from safeplan.sim.params import SimParams
from safeplan.sim.road import outside_road
from safeplan.sim.state import NO_VEHICLE, SimState

ACTION_LOW = np.array([-1.0, 0.0, 0.0])  # steer, throttle, brake
ACTION_HIGH = np.array([1.0, 1.0, 1.0])
FREE_ROAD_GAP_M = 1.0e6  # gap used for car following when there is no leader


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
    bad = ~np.isfinite(action)
    if bad.any():
        env, av, slot = (int(v[0]) for v in np.nonzero(bad))
        name = ("steer", "throttle", "brake")[slot]
        raise InvalidActionError(
            f"AV action is not finite: env {env}, AV {av}, {name} = {action[env, av, slot]}"
        )
    return np.clip(action, ACTION_LOW, ACTION_HIGH)


@dataclass
class LeaderLink:
    """Each vehicle's leader as flat indices into (E, V) arrays, fixed for one step."""

    flat: np.ndarray  # (E, V) flat index of the leader (own index where none)
    has: np.ndarray  # (E, V) bool
    half_lengths_m: np.ndarray  # (L_leader + L_own) / 2
    leader_length_m: np.ndarray

    @staticmethod
    def of(state: SimState) -> LeaderLink:
        """From ``state.leader_flat`` (kept by :func:`refresh_surroundings`)."""
        flat = state.leader_flat
        has = (state.leader != NO_VEHICLE) & state.present.ravel()[flat]
        lead_len = state.length_m.ravel()[flat]
        return LeaderLink(flat, has, 0.5 * (lead_len + state.length_m), lead_len)

    def gap_m(self, state: SimState) -> np.ndarray:
        """Bumper-to-bumper gap along x (FREE_ROAD_GAP_M where no leader)."""
        gap = state.x_m.ravel()[self.flat] - state.x_m - self.half_lengths_m
        return np.where(self.has, gap, FREE_ROAD_GAP_M)

    def leader_vx(self, state: SimState) -> np.ndarray:
        return state.vx_mps.ravel()[self.flat] * self.has


def car_following_accel(state: SimState, link: LeaderLink, params: SimParams) -> np.ndarray:
    """(E, V) car-following acceleration of every slot by the CV model [m/s^2]."""
    gap = link.gap_m(state)
    if state.cruise.any():
        gap = np.where(state.cruise, FREE_ROAD_GAP_M, gap)
    vx = state.vx_mps
    if params.cv_model == "ovm":
        headway = gap + link.leader_length_m  # front to front
        return ovm_accel(vx, headway, state.desired_speed_mps, params.ovm)
    closing = (vx - link.leader_vx(state)) * (link.has & ~state.cruise)
    return idm_accel(vx, gap, closing, state.desired_speed_mps, params.idm)


def step(state: SimState, av_action: np.ndarray, params: SimParams) -> ImpactEvents:
    """Advance every env copy by ``params.dt_s``; returns this step's impacts."""
    action = checked_av_action(av_action, state)
    av = slice(state.num_vehicles - state.n_avs, state.num_vehicles)
    steer_rad = action[..., 0] * np.radians(params.vehicle.max_steer_deg)
    av_accel = (
        action[..., 1] * state.max_accel_mps2[:, av] - action[..., 2] * state.max_brake_mps2[:, av]
    )
    h = params.substep_s
    accel_before = state.accel_mps2.copy()
    link = LeaderLink.of(state)
    events = []
    for k in range(params.substeps):
        t_start = state.time_s + k * h
        t_end = state.time_s + (k + 1) * h
        before = Pose.of(state)
        trigger_lane_changes(state, t_start)
        accel = car_following_accel(state, link, params)
        apply_braking(state, accel, t_start, h)
        accel[:, av] = av_accel
        accel = np.minimum(np.maximum(accel, -state.max_brake_mps2), state.max_accel_mps2)
        if state.crashed.any():
            accel[state.crashed] = -params.crash_decel_mps2
        _integrate(state, accel, steer_rad, av, h, t_end, params)
        finish_lane_changes(state, t_end)
        _mark_arrivals(state, t_end, params)
        events.append(resolve_collisions(state, t_end, before))
    state.time_s = state.time_s + params.dt_s
    state.jerk_mps3 = (state.accel_mps2 - accel_before) / params.dt_s
    refresh_surroundings(state, params, state.x_order)  # sorted by the collision test
    return ImpactEvents.concatenate(events)


def _integrate(state, accel, steer_rad, av: slice, h: float, t_end, params: SimParams) -> None:
    """Move every present vehicle over one sub-step of ``h`` seconds.

    Default path (a CV keeping its lane): along x at its along-road speed. Then the
    few that differ are overwritten: AV columns (bicycle), crashed cars (sliding
    along their course), CVs changing lanes (scripted lateral profile)."""
    present = state.present
    free_cv = ~state.is_av & ~state.crashed
    base_speed = np.where(free_cv, state.vx_mps, state.speed_mps)
    accel = accel * present  # absent vehicles neither move nor change speed
    new_speed, distance = travel_distance(base_speed, accel, h)
    distance *= present
    # moving wrecks slide along their velocity as it was before this sub-step; read it
    # now, before the AV update below overwrites the AV columns of vx and vy
    sliding = np.flatnonzero(state.crashed & (base_speed > 0.0))
    slide_dir = _unit_velocity(state, sliding, base_speed)
    x_old, y_old = state.x_m, state.y_m  # replaced (not modified) below
    state.accel_mps2 = (new_speed - base_speed) / h
    state.x_m = x_old + distance
    state.speed_mps = new_speed
    state.vx_mps = new_speed.copy()
    state.yaw_rate_radps = np.zeros_like(new_speed)
    state.lateral_accel_mps2 = np.zeros_like(new_speed)

    if state.n_avs:
        _move_avs(state, av, steer_rad, new_speed[:, av], distance[:, av], x_old, y_old, h, params)
    if sliding.size:
        _slide(state, sliding, slide_dir, new_speed, distance, x_old, y_old)
    changing = lane_changing(state, t_end, margin_s=h)
    if changing.size:
        changing = changing[pause_slow_lane_changes(state, changing, h)]
        _change_lane(state, changing, t_end)


def _move_avs(state, av, steer_rad, speed, distance, x_old, y_old, h, params) -> None:
    """Kinematic bicycle for the AV columns, midpoint heading over the sub-step."""
    alive = ~state.crashed[:, av] & state.present[:, av]
    heading = state.heading_rad[:, av]
    yaw_rate = bicycle_yaw_rate(
        speed, steer_rad, state.wheelbase_m[:, av], params.vehicle.friction_mu
    )
    yaw_rate = yaw_rate * alive
    mid = heading + 0.5 * yaw_rate * h
    new_heading = heading + yaw_rate * h
    cos_h, sin_h = np.cos(new_heading), np.sin(new_heading)
    state.x_m[:, av] = x_old[:, av] + distance * np.cos(mid)
    state.y_m[:, av] = y_old[:, av] + distance * np.sin(mid)
    state.heading_rad[:, av] = new_heading
    state.course_rad[:, av] = np.where(alive, new_heading, state.course_rad[:, av])
    state.vx_mps[:, av] = speed * cos_h
    state.vy_mps[:, av] = speed * sin_h
    state.yaw_rate_radps[:, av] = yaw_rate
    state.lateral_accel_mps2[:, av] = speed * yaw_rate


def _unit_velocity(state, flat: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direction of motion (ux, uy) of the vehicles at flat indices (speed > 0)."""
    moving = speed.ravel()[flat]
    return state.vx_mps.ravel()[flat] / moving, state.vy_mps.ravel()[flat] / moving


def _slide(state, flat, direction, new_speed, distance, x_old, y_old) -> None:
    """Crashed cars move along their course (set by the impact) as they brake."""
    ux, uy = direction
    dist = distance.ravel()[flat]
    speed = new_speed.ravel()[flat]
    np.put(state.x_m, flat, x_old.ravel()[flat] + dist * ux)
    np.put(state.y_m, flat, y_old.ravel()[flat] + dist * uy)
    np.put(state.vx_mps, flat, speed * ux)
    np.put(state.vy_mps, flat, speed * uy)
    np.put(state.yaw_rate_radps, flat, 0.0)
    np.put(state.lateral_accel_mps2, flat, 0.0)


def _change_lane(state, flat, t_end) -> None:
    """CVs in a scripted lane change: y from the profile, heading along the motion."""
    y, vy, ay = lane_change_lateral(state, flat, t_end)
    vx = state.vx_mps.ravel()[flat]
    heading = np.arctan2(vy, vx)
    np.put(state.y_m, flat, y)
    np.put(state.vy_mps, flat, vy)
    np.put(state.speed_mps, flat, np.sqrt(vx * vx + vy * vy))
    np.put(state.heading_rad, flat, heading)
    np.put(state.course_rad, flat, heading)
    np.put(state.lateral_accel_mps2, flat, ay)


def _mark_arrivals(state: SimState, t_end: np.ndarray, params: SimParams) -> None:
    done = state.present & (state.x_m + 0.5 * state.length_m >= params.road.length_m)
    if done.any():
        state.arrived |= done
        state.arrival_time_s = np.where(done, t_end[:, None], state.arrival_time_s)


def refresh_surroundings(state: SimState, params: SimParams, order: np.ndarray | None = None):
    """Leaders, surrogate safety measures, RSS, off-road flags and collision warnings
    for the current positions (called at the end of every step and after reset).
    ``order``: ``x_order(state)`` if already computed for these positions."""
    if order is None:
        order = x_order(state)
    state.x_order = order
    half_y = box_half_extent_y(state)
    state.leader, state.leader_flat = leaders_with_flat(state, params.road, order, half_y)
    link = LeaderLink.of(state)
    has = link.has
    gap = link.gap_m(state)
    vx = state.vx_mps
    lead_vx = link.leader_vx(state)
    # Without a leader the gap is FREE_ROAD_GAP_M and the closing speed 0, so the
    # capped measures below come out as "no conflict" with no masking.
    closing = (vx - lead_vx) * has
    cap = params.ttc_cap_s
    state.gap_m = np.minimum(gap, params.road.length_m)
    state.ttc_s = time_to_collision(gap, closing, cap)
    state.headway_s = time_headway(gap, vx, cap)
    state.drac_mps2 = deceleration_to_avoid_crash(gap, closing)
    rss = rss_safe_distance(vx, lead_vx, params.rss) * has
    state.rss_distance_m = rss
    state.rss_violation = has & (gap < rss)
    state.off_road = state.present & outside_road(state.y_m, half_y, params.road)
    state.cw_sender, state.cw_received, state.cw_range_m = collision_warnings(
        state, params.v2v, order
    )
