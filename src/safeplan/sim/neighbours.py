"""Who is ahead of whom, and who can talk to whom.

Both searches walk the vehicles of each env from the front (largest x) to the back,
in one sort per step shared with the collision broad phase: a vehicle's leader is
the nearest vehicle ahead whose box shares a lane with its box, a collision warning
reaches a vehicle from the nearest sender ahead of it. One pass per env with a
running "last seen" per lane (compiled loops, :mod:`safeplan.sim.surroundings_kernels`): cost
O(V log V) per env, no pairs.
"""

from __future__ import annotations

import numpy as np
from numba import vectorize

from safeplan.sim import surroundings_kernels as kernels
from safeplan.sim.metrics import sends_warning_one
from safeplan.sim.params import RoadParams, V2VParams
from safeplan.sim.road import half_extent_y, lane_span_arrays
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
    low, high = (a.astype(np.int8) for a in lane_span_arrays(state.y_m, half, road))
    absent = ~state.present
    low[absent] = road.n_lanes
    high[absent] = -1
    return low, high


def x_order(state: SimState) -> np.ndarray:
    """(E, V) flat indices of the vehicles of each env from the front (largest x) to
    the back; absent vehicles last."""
    return kernels.front_to_back(state.x_m, state.present, FAR_X_M)[0]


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
    flat_order = x_order(state) if order is None else order
    half = box_half_extent_y(state) if half_y is None else half_y
    return kernels.leaders(
        state.y_m, half, state.present, flat_order % state.num_vehicles,
        road.lane_width_m, road.n_lanes, NO_VEHICLE,
    )  # fmt: skip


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


@vectorize(["boolean(float64, float64, boolean, float64, float64, boolean)"], cache=True)
def _sends_warning(accel, ttc, crashed, decel_threshold, ttc_threshold, crashed_broadcast):
    return sends_warning_one(accel, ttc, crashed, decel_threshold, ttc_threshold, crashed_broadcast)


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
    num_vehicles = state.num_vehicles
    present = state.present
    sender = _sends_warning(
        state.accel_mps2, state.ttc_s, state.crashed, v2v.cw_decel_threshold_mps2,
        v2v.cw_ttc_threshold_s, v2v.crashed_broadcast,
    )  # fmt: skip
    sender &= present
    if not sender.any():
        return sender, np.zeros_like(sender), np.zeros_like(state.x_m)
    flat_order = x_order(state) if order is None else order
    received, range_m = kernels.warnings_heard(
        state.x_m, state.y_m, present, sender, flat_order % num_vehicles, v2v.comm_range_m
    )
    return sender, received, range_m
