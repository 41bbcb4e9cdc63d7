"""Compiled loops (numba) for the per-vehicle work of a step: the motion of a
sub-step, the collision test, the end-of-step surroundings and the AVs' observations.
In NumPy each was a call per stage (and per sort offset), which on one env copy of a
few vehicles was most of the cost. Each kernel loops over the env copies itself, so
the single env and the batched env run the same code and give the same numbers.

Everything transcendental is libm's, through numba: the car-following models are
the scalar functions of :mod:`safeplan.sim.dynamics` (``tanh``, powers), the
steering's ``tan`` and the lane-change heading's ``atan2`` are computed here. NumPy's
own versions of these differ from libm's in the last bit, so the numbers of this
build and of a NumPy build agree to rounding, not bit for bit (docs/decisions.md).

Compiled on first use and cached next to this file (``cache=True``), so later
processes load the machine code instead of compiling it again.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from safeplan.sim.dynamics import idm_accel_one, ovm_accel_one
from safeplan.sim.geometry import box_pair_overlaps
from safeplan.sim.manoeuvres import LC_MIN_SPEED_MPS
from safeplan.sim.metrics import capped_ratio_one, drac_one, rss_distance_one, sends_warning_one
from safeplan.sim.road import lane_index_one, lane_span_one
from safeplan.sim.state import NEVER_S, NO_VEHICLE

CF_OVM, CF_IDM = 0, 1  # car-following models
MAX_SWEEP_SAMPLES = 4096  # per pair and step: 0.9 km of relative motion at 0.45 m spacing


@njit(cache=True)
def _overlap_at(e, i, j, frac, x1, y1, h1, x0, y0, h0, length, width) -> bool:
    """SAT for vehicles i, j of env e at fraction ``frac`` of the move from (x0, y0, h0)."""
    xi = x0[e, i] + frac * (x1[e, i] - x0[e, i])
    yi = y0[e, i] + frac * (y1[e, i] - y0[e, i])
    hi = h0[e, i] + frac * (h1[e, i] - h0[e, i])
    xj = x0[e, j] + frac * (x1[e, j] - x0[e, j])
    yj = y0[e, j] + frac * (y1[e, j] - y0[e, j])
    hj = h0[e, j] + frac * (h1[e, j] - h0[e, j])
    return box_pair_overlaps(
        xi, yi, hi, length[e, i], width[e, i], xj, yj, hj, length[e, j], width[e, j]
    )


@njit(cache=True)
def _grown(buffer: np.ndarray, used: int) -> np.ndarray:
    bigger = np.empty((2 * buffer.shape[0], buffer.shape[1]), dtype=buffer.dtype)
    bigger[:used] = buffer[:used]
    return bigger


@njit(cache=True)
def broad_phase(x, y, present, reach_of, moving, order):
    """Candidate pairs: present vehicles of one env, at least one of them moving, whose
    x distance is within the sum of their reaches and whose centres are within it too.

    ``order`` (E, V): each env's vehicle indices front to back, absent ones last.
    Returns rows (offset in that order, env, slot of the front one, i, j) with i < j,
    sorted by (offset, env, slot): the order in which an offset-by-offset search over
    every env at once finds them, which the impact rounds depend on."""
    num_envs, num_vehicles = x.shape
    reach = 0.0
    for e in range(num_envs):
        for v in range(num_vehicles):
            reach = max(reach, reach_of[e, v])
    reach *= 2.0
    found = np.empty((4 * num_envs * num_vehicles + 16, 5), dtype=np.int64)
    count = 0
    for e in range(num_envs):
        for p in range(num_vehicles):
            a = order[e, p]
            if not present[e, a]:
                break  # absent vehicles sort last
            for q in range(p + 1, num_vehicles):
                b = order[e, q]
                if not present[e, b]:
                    break
                dx = x[e, a] - x[e, b]  # >= 0: sorted front to back
                if dx > reach:
                    break  # every later one is farther still
                if not (moving[e, a] or moving[e, b]) or dx > reach_of[e, a] + reach_of[e, b]:
                    continue
                i, j = min(a, b), max(a, b)
                dxc = x[e, j] - x[e, i]
                dyc = y[e, j] - y[e, i]
                both = reach_of[e, i] + reach_of[e, j]
                if dxc * dxc + dyc * dyc > both * both:
                    continue
                if count == found.shape[0]:
                    found = _grown(found, count)
                found[count, 0] = q - p
                found[count, 1] = e
                found[count, 2] = p
                found[count, 3] = i
                found[count, 4] = j
                count += 1
    found = found[:count]
    # by offset, then env, then slot (each key below the next's stride)
    key = (found[:, 0] * num_envs + found[:, 1]) * num_vehicles + found[:, 2]
    return found[np.argsort(key, kind="mergesort")]


@njit(cache=True)
def swept_overlaps(pairs, x1, y1, h1, x0, y0, h0, length, width):
    """For candidate pairs (rows ``(.., e, .., i, j)`` of :func:`broad_phase`): whether
    the boxes touch at the end of the move from (x0, y0, h0) to (x1, y1, h1) or at any
    of the samples along it, and whether they touch at the end.

    Samples: enough that no corner moves relative to the other box by more than half
    the narrower width between two of them (translation plus each box's rotation
    about its centre), at most MAX_SWEEP_SAMPLES."""
    n = pairs.shape[0]
    hit = np.zeros(n, dtype=np.bool_)
    at_end = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        e, i, j = pairs[k, 1], pairs[k, 3], pairs[k, 4]
        if _overlap_at(e, i, j, 1.0, x1, y1, h1, x0, y0, h0, length, width):
            hit[k] = at_end[k] = True
            continue
        rel_x = (x1[e, j] - x0[e, j]) - (x1[e, i] - x0[e, i])
        rel_y = (y1[e, j] - y0[e, j]) - (y1[e, i] - y0[e, i])
        corner_i = 0.5 * math.sqrt(length[e, i] * length[e, i] + width[e, i] * width[e, i])
        corner_j = 0.5 * math.sqrt(length[e, j] * length[e, j] + width[e, j] * width[e, j])
        sweep = (
            math.sqrt(rel_x * rel_x + rel_y * rel_y)
            + abs(h1[e, i] - h0[e, i]) * corner_i
            + abs(h1[e, j] - h0[e, j]) * corner_j
        )
        narrow = 0.5 * min(width[e, i], width[e, j])
        samples = min(max(math.ceil(sweep / narrow), 1), MAX_SWEEP_SAMPLES)
        for s in range(1, samples):
            if _overlap_at(e, i, j, s / samples, x1, y1, h1, x0, y0, h0, length, width):
                hit[k] = True
                break
    return hit, at_end


@njit(cache=True)
def candidates(x, y, heading, x0, y0, h0, length, width, present, order, everyone_moved):
    """Which boxes moved from (x0, y0, h0) to (x, y, heading), and the
    :func:`broad_phase` rows of that move (reach: bounding radius plus the distance
    moved along x and y). ``everyone_moved``: count every box as moved (a fresh
    state, tested where it stands: pass its pose as the start)."""
    num_envs, num_vehicles = x.shape
    moving = np.empty((num_envs, num_vehicles), np.bool_)
    reach_of = np.empty((num_envs, num_vehicles))
    for e in range(num_envs):
        for v in range(num_vehicles):
            moving[e, v] = everyone_moved or (
                x[e, v] != x0[e, v] or y[e, v] != y0[e, v] or heading[e, v] != h0[e, v]
            )
            radius = 0.5 * math.sqrt(length[e, v] * length[e, v] + width[e, v] * width[e, v])
            reach_of[e, v] = radius + abs(x[e, v] - x0[e, v]) + abs(y[e, v] - y0[e, v])
    return broad_phase(x, y, present, reach_of, moving, order), moving


@njit(cache=True)
def new_contacts(
    x, y, heading, x0, y0, h0, length, width, present, order, in_contact, everyone_moved
):
    """The collision test of one move (:func:`candidates`, :func:`swept_overlaps`),
    with the contact memory ``in_contact`` (E, V, V) updated in place: pairs in which a
    box moved are forgotten, then those touching at the end are set. Returns the new
    contacts (touching during the move, not in contact before) as rows (env, i, j),
    i < j, in :func:`broad_phase` order."""
    num_envs, num_vehicles = x.shape
    pairs, moving = candidates(
        x, y, heading, x0, y0, h0, length, width, present, order, everyone_moved
    )
    hit, at_end = swept_overlaps(pairs, x, y, heading, x0, y0, h0, length, width)
    new = np.zeros(pairs.shape[0], np.bool_)
    for k in range(pairs.shape[0]):
        if hit[k]:
            new[k] = not in_contact[pairs[k, 1], pairs[k, 3], pairs[k, 4]]
    for e in range(num_envs):
        for a in range(num_vehicles):
            if moving[e, a]:
                for b in range(num_vehicles):
                    in_contact[e, a, b] = False
                    in_contact[e, b, a] = False
    for k in range(pairs.shape[0]):
        if at_end[k]:
            e, i, j = pairs[k, 1], pairs[k, 3], pairs[k, 4]
            in_contact[e, i, j] = True
            in_contact[e, j, i] = True
    rows = pairs[new]
    out = np.empty((rows.shape[0], 3), np.int64)
    out[:, 0] = rows[:, 1]
    out[:, 1] = rows[:, 3]
    out[:, 2] = rows[:, 4]
    return out


# -- observation --------------------------------------------------------------------
EGO_SIZE = 14  # safeplan.envs.observation.EGO_FIELDS
NEIGHBOUR_SIZE = 8  # safeplan.envs.observation.NEIGHBOUR_FIELDS


@njit(cache=True)
def _wrapped_over_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi), over pi (Python's float modulo, as NumPy's)."""
    return ((angle_rad + math.pi) % (2.0 * math.pi) - math.pi) / math.pi


@njit(cache=True)
def _half_extent_y(length: float, width: float, heading: float) -> float:
    """Half the box's extent across the road [m]; no trigonometry when aligned."""
    if heading == 0.0:
        return 0.5 * width
    return 0.5 * (abs(length * math.sin(heading)) + abs(width * math.cos(heading)))


@njit(cache=True)
def observe_avs(
    x, y, vx, vy, speed, heading, accel, length, width, present, crashed,
    cw_received, cw_range, time_s, time_limit_s, last_action, n_avs, neighbours,
    lane_width, n_lanes, road_length, road_width, comm_range, speed_scale, accel_scale,
    bound,
):  # fmt: skip
    """(E, A, obs_dim) float32 observations of the AVs (the last ``n_avs`` columns);
    the layout and scales are documented in :mod:`safeplan.envs.observation`.

    Neighbours: the ``neighbours`` nearest present vehicles within ``comm_range``
    (centre to centre), nearest first, ties by index (a stable sort's order); empty
    slots are zeros. Every value is clipped to [-bound, bound]."""
    num_envs, num_vehicles = x.shape
    out = np.zeros((num_envs, n_avs, EGO_SIZE + NEIGHBOUR_SIZE * neighbours), np.float32)
    take = min(neighbours, num_vehicles - 1)
    ego = np.empty(EGO_SIZE)
    slot = np.empty(NEIGHBOUR_SIZE)
    best_key = np.empty(max(take, 1))
    best_idx = np.empty(max(take, 1), np.int64)
    comm2 = comm_range * comm_range
    for e in range(num_envs):
        limit = time_limit_s[e]
        time_left = min(max((limit - time_s[e]) / limit, 0.0), 1.0)
        for a in range(n_avs):
            v = num_vehicles - n_avs + a
            half_y = _half_extent_y(length[e, v], width[e, v], heading[e, v])
            lane = lane_index_one(y[e, v], lane_width, n_lanes)
            ego[0] = speed[e, v] / speed_scale
            ego[1] = _wrapped_over_pi(heading[e, v])
            ego[2] = (y[e, v] - (lane + 0.5) * lane_width) / (0.5 * lane_width)
            ego[3] = lane / max(n_lanes - 1, 1)
            ego[4] = last_action[e, a, 0]
            ego[5] = last_action[e, a, 1]
            ego[6] = last_action[e, a, 2]
            ego[7] = 1.0 if cw_received[e, v] else 0.0
            ego[8] = cw_range[e, v] / comm_range
            ego[9] = x[e, v] / road_length
            ego[10] = (y[e, v] - half_y) / road_width
            ego[11] = (road_width - y[e, v] - half_y) / road_width
            ego[12] = accel[e, v] / accel_scale
            ego[13] = time_left
            for f in range(EGO_SIZE):
                out[e, a, f] = min(max(ego[f], -bound), bound)
            if take == 0:
                continue
            # the `take` smallest keys (squared distance, inf when not visible), stable
            count = 0
            for w in range(num_vehicles):
                dx = x[e, w] - x[e, v]
                dy = y[e, w] - y[e, v]
                dist2 = dx * dx + dy * dy
                key = dist2 if (present[e, w] and dist2 <= comm2 and w != v) else np.inf
                if count == take and not key < best_key[take - 1]:
                    continue
                pos = min(count, take - 1)
                while pos > 0 and best_key[pos - 1] > key:  # shift the larger ones back
                    best_key[pos] = best_key[pos - 1]
                    best_idx[pos] = best_idx[pos - 1]
                    pos -= 1
                best_key[pos] = key
                best_idx[pos] = w
                count = min(count + 1, take)
            for k in range(take):
                w = best_idx[k]
                seen = 1.0 if best_key[k] < np.inf else 0.0
                slot[0] = 1.0
                slot[1] = (x[e, w] - x[e, v]) / comm_range
                slot[2] = (y[e, w] - y[e, v]) / comm_range
                slot[3] = (vx[e, w] - vx[e, v]) / speed_scale
                slot[4] = (vy[e, w] - vy[e, v]) / speed_scale
                slot[5] = _wrapped_over_pi(heading[e, w])
                slot[6] = accel[e, w] / accel_scale
                slot[7] = 1.0 if crashed[e, w] else 0.0
                base = EGO_SIZE + NEIGHBOUR_SIZE * k
                for f in range(NEIGHBOUR_SIZE):
                    # times seen (0 or 1), as the NumPy version: an empty slot may hold -0.0
                    out[e, a, base + f] = min(max(slot[f] * seen, -bound), bound)
    return out


# -- who is ahead of whom -----------------------------------------------------------
@njit(cache=True)
def front_to_back(x, present, far_x):
    """Each env's vehicle slots sorted by x from the front (largest x), absent ones
    (sorted as at ``-far_x``) last; ties keep slot order (a stable sort). Returns
    (flat indices into (E, V) arrays, slots), both (E, V) int64."""
    n_envs, n_vehicles = x.shape
    flat = np.empty((n_envs, n_vehicles), dtype=np.int64)
    slots = np.empty((n_envs, n_vehicles), dtype=np.int64)
    key = np.empty(n_vehicles)
    for e in range(n_envs):
        for v in range(n_vehicles):
            key[v] = -x[e, v] if present[e, v] else far_x
        order = np.argsort(key, kind="mergesort")
        for k in range(n_vehicles):
            slots[e, k] = order[k]
            flat[e, k] = order[k] + e * n_vehicles
    return flat, slots


@njit(cache=True)
def leaders(y, half_y, present, order, lane_width, n_lanes, no_vehicle):
    """Each vehicle's leader: the nearest present vehicle ahead (earlier in ``order``,
    each env's vehicles front to back) whose box shares a lane with its box. A box
    exactly on a lane line does not occupy the next lane. Returns (leader index or
    ``no_vehicle``, leader as a flat index into (E, V) arrays or the own flat index)."""
    num_envs, num_vehicles = y.shape
    leader = np.full((num_envs, num_vehicles), no_vehicle, np.int64)
    leader_flat = np.empty((num_envs, num_vehicles), np.int64)
    last_in_lane = np.empty(n_lanes, np.int64)  # slot of the last vehicle seen per lane
    for e in range(num_envs):
        last_in_lane[:] = -1
        for p in range(num_vehicles):
            v = order[e, p]
            leader_flat[e, v] = e * num_vehicles + v
            if not present[e, v]:
                continue  # touches no lane
            low, high = lane_span_one(y[e, v], half_y[e, v], lane_width, n_lanes)
            nearest = -1
            for lane in range(low, high + 1):
                nearest = max(nearest, last_in_lane[lane])
                last_in_lane[lane] = p
            if nearest >= 0:
                ahead = order[e, nearest]
                leader[e, v] = ahead
                leader_flat[e, v] = e * num_vehicles + ahead
    return leader, leader_flat


@njit(cache=True)
def warnings_heard(x, y, present, sender, order, comm_range):
    """Who receives a collision warning, and from how far: a present vehicle hears the
    nearest sender ahead of it along the road (earlier in ``order``) when that one is
    strictly ahead in x and within ``comm_range`` centre to centre."""
    num_envs, num_vehicles = x.shape
    received = np.zeros((num_envs, num_vehicles), np.bool_)
    range_m = np.zeros((num_envs, num_vehicles))
    for e in range(num_envs):
        nearest = -1  # the last sender seen, front to back
        for p in range(num_vehicles):
            v = order[e, p]
            if nearest >= 0 and present[e, v]:
                dx = x[e, nearest] - x[e, v]
                dy = y[e, nearest] - y[e, v]
                dist = math.sqrt(dx * dx + dy * dy)
                if dx > 0.0 and dist <= comm_range:
                    received[e, v] = True
                    range_m[e, v] = dist
            if sender[e, v]:
                nearest = v
    return received, range_m


# -- surroundings: leaders, surrogate safety measures, RSS, off-road, warnings --------
FREE_ROAD_GAP_M = 1.0e6  # gap used for car following when there is no leader


@njit(cache=True)
def surroundings(
    x, y, vx, accel, ttc_out, length, width, heading, present, crashed, order,
    lane_width, n_lanes, road_length, road_width, no_vehicle, ttc_cap, rss_consts,
    cw_decel, cw_ttc, crashed_broadcast, comm_range,
):  # fmt: skip
    """What ``step.refresh_surroundings`` stores, for the current positions: leaders
    (:func:`leaders`), gap, TTC, headway, DRAC, RSS distance and violation (formulas
    of :mod:`safeplan.sim.metrics`, term by term), off-road flags and collision
    warnings (:func:`warnings_heard`). ``ttc_out`` receives the TTC (the warnings read
    it). ``rss_consts``: ``metrics.rss_constants``."""
    num_envs, num_vehicles = x.shape
    half_y = np.empty((num_envs, num_vehicles))
    for e in range(num_envs):
        for v in range(num_vehicles):
            half_y[e, v] = _half_extent_y(length[e, v], width[e, v], heading[e, v])
    leader, leader_flat = leaders(y, half_y, present, order, lane_width, n_lanes, no_vehicle)
    gap_out = np.empty((num_envs, num_vehicles))
    headway = np.empty((num_envs, num_vehicles))
    drac = np.empty((num_envs, num_vehicles))
    rss_distance = np.empty((num_envs, num_vehicles))
    rss_violation = np.zeros((num_envs, num_vehicles), np.bool_)
    off_road = np.zeros((num_envs, num_vehicles), np.bool_)
    sender = np.zeros((num_envs, num_vehicles), np.bool_)
    for e in range(num_envs):
        for v in range(num_vehicles):
            w = leader_flat[e, v] - e * num_vehicles
            has = 1.0 if (leader[e, v] != no_vehicle and present[e, w]) else 0.0
            gap = FREE_ROAD_GAP_M
            if has:
                gap = x[e, w] - x[e, v] - 0.5 * (length[e, w] + length[e, v])
            lead_vx = vx[e, w] * has
            closing = (vx[e, v] - lead_vx) * has
            gap_out[e, v] = min(gap, road_length)
            ttc_out[e, v] = capped_ratio_one(gap, closing, ttc_cap)
            headway[e, v] = capped_ratio_one(gap, vx[e, v], ttc_cap)
            drac[e, v] = drac_one(gap, closing)
            rss_distance[e, v] = rss_distance_one(vx[e, v], lead_vx, rss_consts) * has
            rss_violation[e, v] = has > 0.0 and gap < rss_distance[e, v]
            if present[e, v]:
                off_road[e, v] = (y[e, v] - half_y[e, v] < 0.0) or (
                    y[e, v] + half_y[e, v] > road_width
                )
                sender[e, v] = sends_warning_one(
                    accel[e, v], ttc_out[e, v], crashed[e, v], cw_decel, cw_ttc, crashed_broadcast
                )
    received, range_m = warnings_heard(x, y, present, sender, order, comm_range)
    return (
        leader, leader_flat, gap_out, headway, drac, rss_distance, rss_violation, off_road,
        sender, received, range_m,
    )  # fmt: skip


# -- motion over one sub-step ---------------------------------------------------------
PI_SQUARED = math.pi**2
MIN_SPEED_FOR_YAW_MPS = 1.0  # below this the yaw-rate bound uses this speed


@njit(cache=True)
def trigger_lane_changes(
    x, length, valid, arrived, crashed, lc_has_script, lc_start_s, lc_trigger_ref,
    lc_trigger_gap_m, lc_latest_s, time_s,
):  # fmt: skip
    """Start the scripted lane changes whose trigger fired by ``time_s`` (E,): the
    bumper gap along x to the reference vehicle fell to the trigger gap, or the
    latest start time came (:mod:`safeplan.sim.manoeuvres`). Reads positions only."""
    num_envs, num_vehicles = x.shape
    for e in range(num_envs):
        t = time_s[e]
        for v in range(num_vehicles):
            if not (lc_has_script[e, v] and lc_start_s[e, v] >= NEVER_S):
                continue
            if crashed[e, v] or not valid[e, v] or arrived[e, v]:
                continue
            ref = lc_trigger_ref[e, v]
            has_ref = ref != NO_VEHICLE
            r = ref if has_ref else 0
            gap = abs(x[e, r] - x[e, v]) - 0.5 * (length[e, r] + length[e, v])
            if (has_ref and gap <= lc_trigger_gap_m[e, v]) or t >= lc_latest_s[e, v]:
                lc_start_s[e, v] = t


@njit(cache=True)
def car_following(
    x, vx, length, desired_speed, cruise, valid, arrived, leader, leader_has, first_substep,
    model, constants,
):  # fmt: skip
    """(E, V) car-following acceleration of every slot by the CV model (``model``
    CF_OVM or CF_IDM with its :mod:`safeplan.sim.dynamics` constants) [m/s^2].

    ``leader`` is kept through the step; on its first sub-step ``leader_has`` (E, V)
    is set to whether that leader is present (and reused on the later sub-steps).
    Without a leader, or while cruising through a lane change, the gap is
    FREE_ROAD_GAP_M and the closing speed 0."""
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
    # kinematic state, updated in place
    x, y, vx, vy, speed, heading, course, accel_out, yaw_rate, lateral_accel,
    # flags and scripts (desired speed, braking, lane-change start, cruise, brake
    # time and arrivals are updated in place)
    valid, arrived, arrival_time_s, crashed, is_av, desired_speed, braking,
    brake_time_s, brake_decel, brake_to_speed, brake_after_lane_change,
    lc_has_script, lc_start_s, lc_duration_s, lc_from_y_m, lc_to_y_m, lc_trigger_ref,
    lc_trigger_gap_m, lc_latest_s, cruise,
    # vehicle limits and sizes
    max_accel, max_brake, wheelbase, length,
    # car following (``leader_has`` is set on the first sub-step, see car_following)
    leader, leader_has, first_substep, cf_model, cf_constants,
    # this sub-step
    av_action, max_steer_rad, t_start, t_end, h, crash_decel, mu_g, road_length,
):  # fmt: skip
    """One physics sub-step of ``h`` seconds for every vehicle, in one call:
    :func:`trigger_lane_changes`, then :func:`car_following` from the positions at
    its start, then the move.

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
    trigger_lane_changes(
        x, length, valid, arrived, crashed, lc_has_script, lc_start_s, lc_trigger_ref,
        lc_trigger_gap_m, lc_latest_s, t_start,
    )  # fmt: skip
    following = car_following(
        x, vx, length, desired_speed, cruise, valid, arrived, leader, leader_has,
        first_substep, cf_model, cf_constants,
    )  # fmt: skip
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
            _move_one(
                e, v, a * (1.0 if present else 0.0), present, v >= first_av, tan_steer,
                x, y, vx, vy, speed, heading, course, accel_out, yaw_rate, lateral_accel,
                crashed, is_av, wheelbase, h, mu_g,
            )  # fmt: skip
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
                else:
                    _change_lane(
                        e, v, t_end[e], y, vx, vy, speed, lateral_accel,
                        lc_start_s, lc_duration_s, lc_from_y_m, lc_to_y_m,
                    )  # fmt: skip
                    heading[e, v] = course[e, v] = math.atan2(vy[e, v], vx[e, v])
            if lc_has_script[e, v]:
                if t_end[e] >= lc_start_s[e, v] + lc_duration_s[e, v]:
                    cruise[e, v] = False
                    if brake_after_lane_change[e, v] and brake_time_s[e, v] >= NEVER_S:
                        brake_time_s[e, v] = t_end[e]
            if present and x[e, v] + 0.5 * length[e, v] >= road_length:
                arrived[e, v] = True
                arrival_time_s[e, v] = t_end[e]


@njit(cache=True, inline="always", error_model="numpy")
def _move_one(
    e, v, a, present, is_av_column, tan_steer, x, y, vx, vy, speed, heading, course,
    accel_out, yaw_rate, lateral_accel, crashed, is_av, wheelbase, h, mu_g,
):  # fmt: skip
    """Integrate one vehicle over the sub-step at constant acceleration ``a``,
    stopping at zero speed, never reversing (exact for piecewise-constant
    acceleration: ``v^2 / 2|a|`` when it stops within the sub-step).

    AVs: kinematic bicycle, yaw rate ``v tan(delta) / L`` bounded so that the lateral
    acceleration ``v * yaw_rate`` stays within ``mu g`` (bound computed at
    ``max(v, MIN_SPEED_FOR_YAW_MPS)``; Rajamani, *Vehicle Dynamics and
    Control*, 2.2), integrated at the midpoint heading."""
    free_cv = not is_av[e, v] and not crashed[e, v]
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
    accel_out[e, v] = (new_speed - base) / h
    x[e, v] = x_old + distance
    speed[e, v] = new_speed
    vx[e, v] = new_speed
    yaw_rate[e, v] = 0.0
    lateral_accel[e, v] = 0.0
    if is_av_column:
        alive = not crashed[e, v] and present
        raw = new_speed * tan_steer / wheelbase[e, v]
        bound = mu_g / max(new_speed, MIN_SPEED_FOR_YAW_MPS)
        turn = min(max(raw, -bound), bound) * (1.0 if alive else 0.0)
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
def _change_lane(
    e, v, t, y, vx, vy, speed, lateral_accel,
    lc_start_s, lc_duration_s, lc_from_y_m, lc_to_y_m,
):  # fmt: skip
    """A CV in a scripted lane change at time ``t``: y from the smooth profile
    ``s(tau) = (1 - cos(pi tau)) / 2``, tau the elapsed fraction of the duration: zero
    lateral speed at both ends, peak ``pi/2`` lane widths per duration."""
    duration = lc_duration_s[e, v]
    tau = min(max((t - lc_start_s[e, v]) / duration, 0.0), 1.0)
    frac = 0.5 * (1.0 - math.cos(math.pi * tau))
    dfrac = 0.5 * math.pi * math.sin(math.pi * tau)
    start_y = lc_from_y_m[e, v]
    span = lc_to_y_m[e, v] - start_y
    lateral_speed, lateral = 0.0, 0.0
    if tau < 1.0:
        lateral_speed = span * dfrac / duration
        lateral = span * 0.5 * PI_SQUARED * math.cos(math.pi * tau) / (duration * duration)
    along = vx[e, v]
    y[e, v] = start_y + span * frac
    vy[e, v] = lateral_speed
    speed[e, v] = math.sqrt(along * along + lateral_speed * lateral_speed)
    lateral_accel[e, v] = lateral
