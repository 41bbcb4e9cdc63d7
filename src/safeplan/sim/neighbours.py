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
    top = float(road.n_lanes - 1)

    def lane_of(y_m: np.ndarray) -> np.ndarray:
        # truncation after clipping to [0, top] is the floor, clipped
        return np.minimum(np.maximum(y_m / road.lane_width_m, 0.0), top).astype(np.int8)

    low = lane_of(state.y_m - half + 1e-6)
    high = lane_of(state.y_m + half - 1e-6)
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


def nearest_marked_ahead(marked: np.ndarray, num_vehicles: int) -> np.ndarray:
    """For each slot of the flattened front-to-back order (envs one after another,
    ``num_vehicles`` slots each), the flat slot of the nearest ``marked`` slot strictly
    in front of it in the same env; -1 where there is none.

    One running maximum over the whole flattened array (a long contiguous loop, far
    cheaper than E short rows): a maximum that reaches into an earlier env lies below
    this env's first slot and is read as none."""
    size = marked.size
    env_start = np.repeat(np.arange(0, size, num_vehicles), num_vehicles)
    last_seen = np.maximum.accumulate(np.where(marked, np.arange(size), -1))
    ahead = np.empty(size, dtype=np.intp)
    ahead[:1] = -1
    ahead[1:] = last_seen[:-1]
    return np.where(ahead >= env_start, ahead, -1)


def find_leaders(
    state: SimState,
    road: RoadParams,
    order: np.ndarray | None = None,
    half_y: np.ndarray | None = None,
) -> np.ndarray:
    """(E, V) int: index of the nearest present vehicle ahead (larger x) whose box
    shares a lane with this one's box; NO_VEHICLE where there is none."""
    return leaders_with_flat(state, road, order, half_y)[0]


def leaders_with_flat(
    state: SimState,
    road: RoadParams,
    order: np.ndarray | None = None,
    half_y: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`find_leaders` and the same leaders as flat indices into (E, V) arrays
    (a vehicle's own flat index where it has none), both (E, V).

    Per lane: among the vehicles touching the lane in front-to-back order, each one's
    nearest ahead in that lane is the previous of them; a vehicle's leader is the
    nearest of those over the lanes its own box touches. Cost O(n_lanes V) per env
    after the sort."""
    num_envs, num_vehicles = state.x_m.shape
    flat_order = (x_order(state) if order is None else order).ravel()
    low, high = lane_span(state, road, half_y)
    low_s, high_s = low.ravel()[flat_order], high.ravel()[flat_order]
    env_start = np.repeat(np.arange(0, flat_order.size, num_vehicles), num_vehicles)
    nearest = np.full(flat_order.size, -1)  # flat slot of the leader in the sorted order
    for lane in range(int(max(low_s.min(initial=0), 0)), int(high_s.max(initial=-1)) + 1):
        # the slots touching this lane, front to back; each one's nearest in the lane
        # ahead is the previous of them, unless that one belongs to an earlier env
        slots = np.flatnonzero((low_s <= lane) & (lane <= high_s))
        ahead = np.empty_like(slots)
        ahead[:1] = -1
        ahead[1:] = slots[:-1]
        ahead[ahead < env_start[slots]] = -1
        nearest[slots] = np.maximum(nearest[slots], ahead)
    # flat_order holds flat vehicle indices; slot k's env starts at env_start[k]
    has = nearest >= 0
    leader_flat_s = np.where(has, flat_order[nearest], flat_order)
    leader, leader_flat = np.empty(flat_order.size, dtype=np.int64), np.empty_like(flat_order)
    leader[flat_order] = np.where(has, leader_flat_s - env_start, NO_VEHICLE)
    leader_flat[flat_order] = leader_flat_s
    shape = (num_envs, num_vehicles)
    return leader.reshape(shape), leader_flat.reshape(shape)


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
    flat_order = (x_order(state) if order is None else order).ravel()
    sender_slot = nearest_marked_ahead(sender.ravel()[flat_order], num_vehicles)
    # back from sorted slots to vehicles: each vehicle's nearest sender (own index: none)
    nearest_sender = np.empty_like(flat_order)
    nearest_sender[flat_order] = np.where(
        sender_slot >= 0, flat_order[np.maximum(sender_slot, 0)], flat_order
    )
    x, y = state.x_m.ravel(), state.y_m.ravel()
    dx = x[nearest_sender] - x
    dy = y[nearest_sender] - y
    dist = np.sqrt(dx * dx + dy * dy)
    # own index (no sender) gives dx = 0: not heard
    hears = (dx > 0.0) & (dist <= v2v.comm_range_m) & present.ravel()
    received = hears.reshape(num_envs, num_vehicles)
    range_m = np.where(hears, dist, 0.0).reshape(num_envs, num_vehicles)
    return sender, received, range_m
