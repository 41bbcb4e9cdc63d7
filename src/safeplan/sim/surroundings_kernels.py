"""Compiled loops (numba) of the end-of-step surroundings: the front-to-back order,
each vehicle's leader, the gap, TTC, headway, DRAC and RSS distance to it (the
formulas of :mod:`safeplan.sim.metrics`), the off-road test and who sends and hears a
collision warning."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from safeplan.sim.metrics import capped_ratio_one, drac_one, rss_distance_one, sends_warning_one
from safeplan.sim.road import half_extent_y_one, lane_span_one
from safeplan.sim.state import NO_VEHICLE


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
    s, present, lane_width, n_lanes, road_length, road_width, ttc_cap, rss_consts,
    cw_decel, cw_ttc, crashed_broadcast, comm_range,
):  # fmt: skip
    """Refresh what ``step.refresh_surroundings`` keeps in the state ``s`` (its
    :class:`~safeplan.sim.state.StateArrays`, written in place) for the current
    positions and ``s.x_order``: leaders (:func:`leaders`), gap, TTC, headway, DRAC,
    RSS distance and violation (formulas of :mod:`safeplan.sim.metrics`, term by
    term), off-road flags and collision warnings (:func:`warnings_heard`).
    ``present``: ``SimState.present``; ``rss_consts``: ``metrics.rss_constants``."""
    x, y, vx, length = s.x_m, s.y_m, s.vx_mps, s.length_m
    num_envs, num_vehicles = x.shape
    order = s.x_order % num_vehicles  # slots, front to back
    width, heading = s.width_m, s.heading_rad
    half_y = np.empty((num_envs, num_vehicles))
    for e in range(num_envs):
        for v in range(num_vehicles):
            half_y[e, v] = half_extent_y_one(length[e, v], width[e, v], heading[e, v])
    leader, leader_flat = leaders(y, half_y, present, order, lane_width, n_lanes, NO_VEHICLE)
    s.leader[:, :] = leader
    s.leader_flat[:, :] = leader_flat
    ttc, headway, drac, gap_out = s.ttc_s, s.headway_s, s.drac_mps2, s.gap_m
    rss_distance_out, rss_violation = s.rss_distance_m, s.rss_violation
    off_road, sender, accel, crashed = s.off_road, s.cw_sender, s.accel_mps2, s.crashed
    for e in range(num_envs):
        for v in range(num_vehicles):
            w = leader_flat[e, v] - e * num_vehicles
            has = 1.0 if (leader[e, v] != NO_VEHICLE and present[e, w]) else 0.0
            gap = FREE_ROAD_GAP_M
            if has:
                gap = x[e, w] - x[e, v] - 0.5 * (length[e, w] + length[e, v])
            lead_vx = vx[e, w] * has
            closing = (vx[e, v] - lead_vx) * has
            gap_out[e, v] = min(gap, road_length)
            ttc[e, v] = capped_ratio_one(gap, closing, ttc_cap)
            headway[e, v] = capped_ratio_one(gap, vx[e, v], ttc_cap)
            drac[e, v] = drac_one(gap, closing)
            rss_distance = rss_distance_one(vx[e, v], lead_vx, rss_consts) * has
            rss_distance_out[e, v] = rss_distance
            rss_violation[e, v] = has > 0.0 and gap < rss_distance
            off_road[e, v] = False
            sender[e, v] = False
            if present[e, v]:
                off_road[e, v] = (y[e, v] - half_y[e, v] < 0.0) or (
                    y[e, v] + half_y[e, v] > road_width
                )
                sender[e, v] = sends_warning_one(
                    accel[e, v], ttc[e, v], crashed[e, v], cw_decel, cw_ttc,
                    crashed_broadcast,
                )  # fmt: skip
    received, range_m = warnings_heard(x, y, present, sender, order, comm_range)
    s.cw_received[:, :] = received
    s.cw_range_m[:, :] = range_m
