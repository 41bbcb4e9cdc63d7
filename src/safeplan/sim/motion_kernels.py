"""Compiled loops (numba) of one physics sub-step: scripted lane changes, car
following (the scalar OVM / IDM of :mod:`safeplan.sim.dynamics`), the AVs' kinematic
bicycle with its yaw-rate bound, sliding wrecks and arrivals.

Everything transcendental is libm's, through numba (the steering's ``tan``, the
lane-change heading's ``atan2``); NumPy's own versions differ in the last bit, so
this build and a NumPy one agree to rounding, not bit for bit (docs/decisions.md).
Compiled on first use and cached next to this file (``cache=True``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from safeplan.sim.dynamics import bicycle_yaw_rate_one, idm_accel_one, ovm_accel_one
from safeplan.sim.manoeuvres import LC_MIN_SPEED_MPS
from safeplan.sim.state import NEVER_S, NO_VEHICLE
from safeplan.sim.surroundings_kernels import FREE_ROAD_GAP_M

CF_OVM, CF_IDM = 0, 1  # car-following models
PI_SQUARED = math.pi**2


@njit(cache=True)
def trigger_lane_changes(s, time_s):
    """Start the scripted lane changes whose trigger fired by ``time_s`` (E,): the
    bumper gap along x to the reference vehicle fell to the trigger gap, or the
    latest start time came (:mod:`safeplan.sim.manoeuvres`). Reads positions only;
    ``s``: the state's :class:`~safeplan.sim.state.StateArrays`."""
    x, length, lc_start_s, lc_has_script = s.x_m, s.length_m, s.lc_start_s, s.lc_has_script
    num_envs, num_vehicles = x.shape
    for e in range(num_envs):
        t = time_s[e]
        for v in range(num_vehicles):
            if not (lc_has_script[e, v] and lc_start_s[e, v] >= NEVER_S):
                continue
            if s.crashed[e, v] or not s.valid[e, v] or s.arrived[e, v]:
                continue
            ref = s.lc_trigger_ref[e, v]
            has_ref = ref != NO_VEHICLE
            r = ref if has_ref else 0
            gap = abs(x[e, r] - x[e, v]) - 0.5 * (length[e, r] + length[e, v])
            if (has_ref and gap <= s.lc_trigger_gap_m[e, v]) or t >= s.lc_latest_s[e, v]:
                lc_start_s[e, v] = t


@njit(cache=True)
def car_following(s, leader_has, first_substep, model, constants):
    """(E, V) car-following acceleration of every slot by the CV model (``model``
    CF_OVM or CF_IDM with its :mod:`safeplan.sim.dynamics` constants) [m/s^2].

    The leader (``s.leader``) is kept through the step; on its first sub-step
    ``leader_has`` (E, V) is set to whether that leader is present (and reused on the
    later sub-steps). Without a leader, or while cruising through a lane change, the
    gap is FREE_ROAD_GAP_M and the closing speed 0."""
    x, vx, length, desired_speed = s.x_m, s.vx_mps, s.length_m, s.desired_speed_mps
    cruise, valid, arrived, leader = s.cruise, s.valid, s.arrived, s.leader
    num_envs, num_vehicles = x.shape
    accel = np.empty((num_envs, num_vehicles))
    for e in range(num_envs):
        for v in range(num_vehicles):
            ahead = leader[e, v]
            lead = v if ahead == NO_VEHICLE else ahead  # own slot: no leader
            if first_substep:
                leader_has[e, v] = ahead != NO_VEHICLE and valid[e, lead] and not arrived[e, lead]
            has = leader_has[e, v]
            gap = FREE_ROAD_GAP_M
            if has and not cruise[e, v]:
                gap = x[e, lead] - x[e, v] - 0.5 * (length[e, lead] + length[e, v])
            if model == CF_OVM:
                headway = gap + length[e, lead]  # front to front
                accel[e, v] = ovm_accel_one(vx[e, v], headway, desired_speed[e, v], constants)
            else:
                closing = 0.0
                if has and not cruise[e, v]:
                    closing = vx[e, v] - vx[e, lead]
                accel[e, v] = idm_accel_one(vx[e, v], gap, closing, desired_speed[e, v], constants)
    return accel


# the motion divides only by validated positive sizes and times, or where guarded:
# NumPy's error model drops the zero-division checks (measured: 1.5x at 256 copies)
@njit(cache=True, error_model="numpy")
def substep(
    s, av_action, leader_has, first_substep, t_start, t_end, h,
    cf_model, cf_constants, max_steer_rad, crash_decel, mu_g, road_length,
):  # fmt: skip
    """One physics sub-step of ``h`` seconds for every vehicle of ``s`` (the state's
    :class:`~safeplan.sim.state.StateArrays`, updated in place), in one call:
    :func:`trigger_lane_changes`, then :func:`car_following` from the positions at
    its start (``leader_has`` is set on the first sub-step), then the move. ``t_start``
    and ``t_end`` (E,) bound the sub-step.

    Per vehicle, in the order of ``step.py``'s module doc: scripted braking
    overrides car following; AVs take the acceleration of their action
    ``[steer, throttle, brake]`` (E, A, 3), ``throttle * max_accel - brake *
    max_brake``; limits; crashed cars brake at ``crash_decel``. Then the move: along
    x at the along-road speed (CVs keeping their lane); the kinematic bicycle with
    midpoint heading (AVs, steering angle ``steer * max_steer_rad``, yaw rate bounded
    by friction ``mu_g / max(v, 1)``); crashed cars slide along their velocity as it
    was before the sub-step; CVs in a lane change follow the scripted lateral profile
    (paused below LC_MIN_SPEED_MPS), heading along their velocity. Then lane changes
    that ended release cruise and start cut-in braking; arrivals are marked."""
    trigger_lane_changes(s, t_start)
    following = car_following(s, leader_has, first_substep, cf_model, cf_constants)
    x, vx, speed, heading, course = s.x_m, s.vx_mps, s.speed_mps, s.heading_rad, s.course_rad
    valid, arrived, crashed, length = s.valid, s.arrived, s.crashed, s.length_m
    desired_speed, braking, cruise = s.desired_speed_mps, s.braking, s.cruise
    brake_time_s, brake_decel, brake_to_speed = (
        s.brake_time_s, s.brake_decel_mps2, s.brake_to_speed_mps
    )  # fmt: skip
    lc_has_script, lc_start_s, lc_duration_s = s.lc_has_script, s.lc_start_s, s.lc_duration_s
    max_accel, max_brake = s.max_accel_mps2, s.max_brake_mps2
    num_envs, num_vehicles = x.shape
    first_av = num_vehicles - av_action.shape[1]
    for e in range(num_envs):
        for v in range(num_vehicles):
            present = valid[e, v] and not arrived[e, v]
            a = following[e, v]
            # scripted braking; its target speed becomes the desired speed
            due = t_start[e] >= brake_time_s[e, v] and not crashed[e, v] and present
            active = due and speed[e, v] > brake_to_speed[e, v] + 1e-9
            if due:
                desired_speed[e, v] = min(desired_speed[e, v], brake_to_speed[e, v])
            braking[e, v] = active
            if active:
                a = max(-brake_decel[e, v], (brake_to_speed[e, v] - speed[e, v]) / h)
            tan_steer = 0.0
            if v >= first_av:
                act = av_action[e, v - first_av]
                a = act[1] * max_accel[e, v] - act[2] * max_brake[e, v]
                tan_steer = math.tan(act[0] * max_steer_rad)
            a = min(max(a, -max_brake[e, v]), max_accel[e, v])
            if crashed[e, v]:
                a = -crash_decel
            move = a * (1.0 if present else 0.0)
            _move_one(s, e, v, move, present, v >= first_av, tan_steer, h, mu_g)
            changing = (
                lc_has_script[e, v]
                and lc_start_s[e, v] < NEVER_S
                and not crashed[e, v]
                and present
                and t_end[e] < lc_start_s[e, v] + lc_duration_s[e, v] + h
            )
            if changing:
                if vx[e, v] < LC_MIN_SPEED_MPS:
                    lc_start_s[e, v] = lc_start_s[e, v] + h  # hold it: nearly at rest
                    # held, it moves along the road only: no lateral speed, heading along x
                    s.vy_mps[e, v] = 0.0
                    heading[e, v] = course[e, v] = 0.0
                else:
                    _change_lane(s, e, v, t_end[e])
                    heading[e, v] = course[e, v] = math.atan2(s.vy_mps[e, v], vx[e, v])
            if lc_has_script[e, v]:
                if t_end[e] >= lc_start_s[e, v] + lc_duration_s[e, v]:
                    cruise[e, v] = False
                    if s.brake_after_lane_change[e, v] and brake_time_s[e, v] >= NEVER_S:
                        brake_time_s[e, v] = t_end[e]
            if present and x[e, v] + 0.5 * length[e, v] >= road_length:
                arrived[e, v] = True
                s.arrival_time_s[e, v] = t_end[e]


@njit(cache=True, inline="always", error_model="numpy")
def _move_one(s, e, v, a, present, is_av_column, tan_steer, h, mu_g):
    """Integrate one vehicle over the sub-step at constant acceleration ``a``,
    stopping at zero speed, never reversing (exact for piecewise-constant
    acceleration: ``v^2 / 2|a|`` when it stops within the sub-step).

    AVs: kinematic bicycle at the bounded yaw rate of
    :func:`~safeplan.sim.dynamics.bicycle_yaw_rate_one`, integrated at the midpoint
    heading."""
    x, y, vx, vy, speed = s.x_m, s.y_m, s.vx_mps, s.vy_mps, s.speed_mps
    heading, course, crashed = s.heading_rad, s.course_rad, s.crashed
    yaw_rate, lateral_accel = s.yaw_rate_radps, s.lateral_accel_mps2
    free_cv = not s.is_av[e, v] and not crashed[e, v]
    base = vx[e, v] if free_cv else speed[e, v]
    new = base + a * h
    if new < 0.0:
        distance = base * base / (2.0 * -a)
    else:
        distance = 0.5 * (base + max(new, 0.0)) * h
    new_speed = max(new, 0.0)
    distance = distance * (1.0 if present else 0.0)
    sliding = crashed[e, v] and base > 0.0
    ux = uy = 0.0
    if sliding:  # along the velocity as it was before this sub-step
        ux = vx[e, v] / base
        uy = vy[e, v] / base
    x_old = x[e, v]
    y_old = y[e, v]
    s.accel_mps2[e, v] = (new_speed - base) / h
    x[e, v] = x_old + distance
    speed[e, v] = new_speed
    vx[e, v] = new_speed
    yaw_rate[e, v] = 0.0
    lateral_accel[e, v] = 0.0
    if is_av_column:
        alive = not crashed[e, v] and present
        turn = bicycle_yaw_rate_one(new_speed, tan_steer, s.wheelbase_m[e, v], mu_g) * (
            1.0 if alive else 0.0
        )
        mid = heading[e, v] + 0.5 * turn * h
        new_heading = heading[e, v] + turn * h
        x[e, v] = x_old + distance * math.cos(mid)
        y[e, v] = y_old + distance * math.sin(mid)
        heading[e, v] = new_heading
        if alive:
            course[e, v] = new_heading
        vx[e, v] = new_speed * math.cos(new_heading)
        vy[e, v] = new_speed * math.sin(new_heading)
        yaw_rate[e, v] = turn
        lateral_accel[e, v] = new_speed * turn
    if sliding:
        x[e, v] = x_old + distance * ux
        y[e, v] = y_old + distance * uy
        vx[e, v] = new_speed * ux
        vy[e, v] = new_speed * uy
        yaw_rate[e, v] = 0.0
        lateral_accel[e, v] = 0.0


@njit(cache=True, inline="always")
def _change_lane(s, e, v, t):
    """A CV in a scripted lane change at time ``t``: y from the smooth profile
    ``s(tau) = (1 - cos(pi tau)) / 2``, tau the elapsed fraction of the duration: zero
    lateral speed at both ends, peak ``pi/2`` lane widths per duration."""
    duration = s.lc_duration_s[e, v]
    tau = min(max((t - s.lc_start_s[e, v]) / duration, 0.0), 1.0)
    frac = 0.5 * (1.0 - math.cos(math.pi * tau))
    dfrac = 0.5 * math.pi * math.sin(math.pi * tau)
    start_y = s.lc_from_y_m[e, v]
    span = s.lc_to_y_m[e, v] - start_y
    lateral_speed, lateral = 0.0, 0.0
    if tau < 1.0:
        lateral_speed = span * dfrac / duration
        lateral = span * 0.5 * PI_SQUARED * math.cos(math.pi * tau) / (duration * duration)
    along = s.vx_mps[e, v]
    s.y_m[e, v] = start_y + span * frac
    s.vy_mps[e, v] = lateral_speed
    s.speed_mps[e, v] = math.sqrt(along * along + lateral_speed * lateral_speed)
    s.lateral_accel_mps2[e, v] = lateral
