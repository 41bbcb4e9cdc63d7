"""Who is ahead of whom, and who can talk to whom.

Both searches walk the vehicles of each env from the front (largest x) to the back,
in one sort per step shared with the collision broad phase: a vehicle's leader is
the nearest vehicle ahead whose box shares a lane with its box, a collision warning
reaches a vehicle from the nearest sender ahead of it; both are cumulative maxima
of positions along that order. Cost O(V log V) per env, no pairs.
"""

from __future__ import annotations

import numpy as np

from safeplan.sim.params import RoadParams, V2VParams
from safeplan.sim.road import half_extent_y
from safeplan.sim.state import NO_VEHICLE, SimState

FAR_X_M = 1.0e12  # where absent vehicles sort: beyond everything


def box_half_extent_y(state: SimState) -> np.ndarray:
    """(E, V) half extent of each box across the road [m]; trigonometry only for the
    few boxes not aligned with the road."""
    half = 0.5 * state.width_m
    turned = np.flatnonzero(state.heading_rad)
    if turned.size:
        np.put(
            half,
            turned,
            half_extent_y(
                state.length_m.ravel()[turned],
                state.width_m.ravel()[turned],
                state.heading_rad.ravel()[turned],
            ),
        )
    return half


def lane_span(
    state: SimState, road: RoadParams, half_y: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) lane indices touched by each box, (E, V) int8 each; a box exactly
    on a lane line does not occupy the next lane. Absent vehicles touch no lane.
    ``half_y``: :func:`box_half_extent_y` if already computed."""
    half = box_half_extent_y(state) if half_y is None else half_y
    top = road.n_lanes - 1
    low = np.clip(np.floor((state.y_m - half + 1e-6) / road.lane_width_m), 0, top).astype(np.int8)
    high = np.clip(np.floor((state.y_m + half - 1e-6) / road.lane_width_m), 0, top).astype(np.int8)
    absent = ~state.present
    low[absent] = road.n_lanes
    high[absent] = -1
    return low, high


def x_order(state: SimState) -> np.ndarray:
    """(E, V) flat indices of the vehicles of each env from the front (largest x) to
    the back; absent vehicles last."""
    num_envs, num_vehicles = state.x_m.shape
    key = np.where(state.present, -state.x_m, FAR_X_M)
    order = np.argsort(key, axis=1)
    return order + num_vehicles * np.arange(num_envs)[:, None]


def find_leaders(
    state: SimState,
    road: RoadParams,
    order: np.ndarray | None = None,
    half_y: np.ndarray | None = None,
) -> np.ndarray:
    """(E, V) int: index of the nearest present vehicle ahead (larger x) whose box
    shares a lane with this one's box; NO_VEHICLE where there is none.

    Per lane: walking from the front, the last vehicle seen touching the lane is a
    cumulative maximum of positions; a vehicle's leader is the nearest of those
    over the lanes its own box touches. Cost O(n_lanes V) per env after the sort."""
    num_envs, num_vehicles = state.x_m.shape
    order = x_order(state) if order is None else order
    low, high = lane_span(state, road, half_y)
    low_s, high_s = low.ravel()[order], high.ravel()[order]
    positions = np.arange(num_vehicles, dtype=np.int16)
    none = np.int16(-1)
    nearest = np.full((num_envs, num_vehicles), none, dtype=np.int16)  # position in order
    for lane in range(int(max(low_s.min(initial=0), 0)), int(high_s.max(initial=-1)) + 1):
        touches = (low_s <= lane) & (lane <= high_s)
        if not touches.any():
            continue
        seen = np.maximum.accumulate(np.where(touches, positions, none), axis=1)
        # the nearest in front of k is the last one seen up to k - 1
        np.maximum(nearest[:, 1:], seen[:, :-1], out=nearest[:, 1:], where=touches[:, 1:])
    rows = num_vehicles * np.arange(num_envs)[:, None]
    leader_s = np.where(
        nearest >= 0, order.ravel()[np.maximum(nearest, 0) + rows] - rows, NO_VEHICLE
    )
    leader = np.empty(num_envs * num_vehicles, dtype=np.int64)
    leader[order.ravel()] = leader_s.ravel()
    return leader.reshape(num_envs, num_vehicles)


def neighbour_table(state: SimState, range_m: float) -> np.ndarray:
    """(E, V, V) bool: pairs of distinct present vehicles whose centres are within
    ``range_m`` of each other (the V2V communication graph)."""
    dx = state.x_m[:, :, None] - state.x_m[:, None, :]
    dy = state.y_m[:, :, None] - state.y_m[:, None, :]
    within = dx * dx + dy * dy <= range_m * range_m
    present = state.present
    within &= present[:, :, None] & present[:, None, :]
    idx = np.arange(state.num_vehicles)
    within[:, idx, idx] = False
    return within


def collision_warnings(
    state: SimState, v2v: V2VParams, order: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Who broadcasts a collision warning, who receives one and from how far.

    A present vehicle broadcasts when it brakes harder than the threshold, when its
    TTC to its leader is below the threshold, or when it has crashed. A present
    vehicle receives the warning of the nearest sender ahead of it along the road
    (larger x) when that sender is within the communication range (centre to
    centre). Returns (sender, received, range_m), each (E, V); range_m is the
    distance to that sender (0 where none).
    """
    num_envs, num_vehicles = state.x_m.shape
    present = state.present
    sender = (state.accel_mps2 < -v2v.cw_decel_threshold_mps2) | (
        state.ttc_s < v2v.cw_ttc_threshold_s
    )
    if v2v.crashed_broadcast:
        sender |= state.crashed
    sender &= present
    if not sender.any():
        return sender, np.zeros_like(sender), np.zeros_like(state.x_m)
    order = x_order(state) if order is None else order
    positions = np.arange(num_vehicles)
    # nearest sender strictly in front in the front-to-back order: cumulative max
    seen = np.maximum.accumulate(np.where(sender.ravel()[order], positions, -1), axis=1)
    next_pos = np.empty_like(seen)
    next_pos[:, 0] = -1
    next_pos[:, 1:] = seen[:, :-1]
    has = next_pos >= 0
    rows = num_vehicles * np.arange(num_envs)[:, None]
    sender_flat = order.ravel()[np.maximum(next_pos, 0) + rows]
    x_s, y_s = state.x_m.ravel()[order], state.y_m.ravel()[order]
    dx = state.x_m.ravel()[sender_flat] - x_s
    dy = state.y_m.ravel()[sender_flat] - y_s
    dist = np.sqrt(dx * dx + dy * dy)
    hears = has & (dx > 0.0) & (dist <= v2v.comm_range_m) & present.ravel()[order]
    received = np.empty(num_envs * num_vehicles, dtype=bool)
    received[order.ravel()] = hears.ravel()
    range_m = np.empty(num_envs * num_vehicles)
    range_m[order.ravel()] = np.where(hears, dist, 0.0).ravel()
    return sender, received.reshape(num_envs, num_vehicles), range_m.reshape(num_envs, num_vehicles)
