"""What a real car's sensors would tell a rule-based planner, per AV, as (E, A) arrays.

Rule-based policies (staged braking, IDM + MOBIL, the RSS shield) act on this view
besides the observation: the gap and speed of the vehicle ahead in the own lane (the
simulator's leader: the nearest vehicle ahead whose box shares a lane with the AV's
box), and the nearest vehicles ahead and behind in each adjacent lane (a radar's
view). Beyond ``SENSOR_RANGE_M`` nothing is seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safeplan.sim import SimParams, SimState
from safeplan.sim.road import lane_center_y, lane_index, lateral_offset

SENSOR_RANGE_M = 200.0
NO_GAP_M = SENSOR_RANGE_M  # gap reported when nothing is seen


@dataclass
class LaneView:
    """One adjacent lane (left or right), (E, A) arrays."""

    exists: np.ndarray  # bool: the road has this lane
    gap_ahead_m: np.ndarray  # bumper gap to the nearest vehicle ahead in it
    speed_ahead_mps: np.ndarray  # its along-road speed (own speed when none)
    gap_behind_m: np.ndarray  # bumper gap to the nearest vehicle behind in it
    speed_behind_mps: np.ndarray  # its along-road speed (0 when none)
    has_behind: np.ndarray  # bool


@dataclass
class SensorView:
    """Per AV, (E, A) arrays."""

    speed_mps: np.ndarray
    vx_mps: np.ndarray
    lane: np.ndarray  # int
    lateral_offset_m: np.ndarray  # from the own lane's centre, left positive
    heading_rad: np.ndarray
    accel_mps2: np.ndarray  # the car's acceleration now, along its heading
    gap_m: np.ndarray  # bumper gap to the leader (NO_GAP_M: none seen)
    leader_speed_mps: np.ndarray  # along-road speed of the leader (own speed: none)
    has_leader: np.ndarray
    ttc_s: np.ndarray
    rss_violation: np.ndarray
    cw_received: np.ndarray
    own_lane: LaneView  # the own lane: for the follower behind the AV
    left: LaneView
    right: LaneView
    lane_width_m: float
    n_lanes: int


def sense(state: SimState, params: SimParams) -> SensorView:
    """What the AVs' sensors read now. A snapshot: the state's arrays are written in
    place at every step, so the view holds copies, never slices of them."""
    av = slice(state.num_vehicles - state.n_avs, state.num_vehicles)
    road = params.road
    y = state.y_m[:, av]
    lane = lane_index(y, road)
    vx = state.vx_mps[:, av].copy()
    has = (state.leader[:, av] >= 0) & (state.gap_m[:, av] < SENSOR_RANGE_M)
    lead = np.maximum(state.leader[:, av], 0)
    lead_vx = np.take_along_axis(state.vx_mps, lead, axis=1)
    return SensorView(
        speed_mps=state.speed_mps[:, av].copy(),
        vx_mps=vx,
        lane=lane,
        lateral_offset_m=lateral_offset(y, road),
        heading_rad=state.heading_rad[:, av].copy(),
        accel_mps2=state.accel_mps2[:, av].copy(),
        gap_m=np.where(has, state.gap_m[:, av], NO_GAP_M),
        leader_speed_mps=np.where(has, lead_vx, vx),
        has_leader=has,
        ttc_s=state.ttc_s[:, av].copy(),
        rss_violation=state.rss_violation[:, av].copy(),
        cw_received=state.cw_received[:, av].copy(),
        own_lane=_lane_view(state, params, av, lane),
        left=_lane_view(state, params, av, lane + 1),
        right=_lane_view(state, params, av, lane - 1),
        lane_width_m=road.lane_width_m,
        n_lanes=road.n_lanes,
    )


def _lane_view(state: SimState, params: SimParams, av: slice, target: np.ndarray) -> LaneView:
    """Nearest vehicles ahead and behind each AV among those touching lane ``target``."""
    road = params.road
    exists = (target >= 0) & (target < road.n_lanes)
    centre = lane_center_y(np.clip(target, 0, road.n_lanes - 1), road)  # (E, A)
    half_y = 0.5 * state.width_m  # a vehicle touches the lane if its box reaches into it
    lane_half = 0.5 * road.lane_width_m
    # (E, A, V): vehicle v against AV a's target lane
    touches = np.abs(state.y_m[:, None, :] - centre[..., None]) < lane_half + half_y[:, None, :]
    touches &= state.present[:, None, :]
    own = np.arange(av.start, av.stop)
    touches[:, np.arange(av.stop - av.start), own] = False
    dx = state.x_m[:, None, :] - state.x_m[:, av, None]
    half_lengths = 0.5 * (state.length_m[:, None, :] + state.length_m[:, av, None])
    ahead = touches & (dx >= 0.0)
    behind = touches & (dx < 0.0)
    gap_ahead = np.where(ahead, dx - half_lengths, np.inf)
    gap_behind = np.where(behind, -dx - half_lengths, np.inf)
    i_ahead = np.argmin(gap_ahead, axis=-1)[..., None]
    i_behind = np.argmin(gap_behind, axis=-1)[..., None]
    g_ahead = np.take_along_axis(gap_ahead, i_ahead, axis=-1)[..., 0]
    g_behind = np.take_along_axis(gap_behind, i_behind, axis=-1)[..., 0]
    vx_all = np.broadcast_to(state.vx_mps[:, None, :], dx.shape)
    own_vx = state.vx_mps[:, av]
    seen_ahead = exists & (g_ahead < SENSOR_RANGE_M)
    seen_behind = exists & (g_behind < SENSOR_RANGE_M)
    return LaneView(
        exists=exists,
        gap_ahead_m=np.where(seen_ahead, g_ahead, NO_GAP_M),
        speed_ahead_mps=np.where(
            seen_ahead, np.take_along_axis(vx_all, i_ahead, -1)[..., 0], own_vx
        ),
        gap_behind_m=np.where(seen_behind, g_behind, NO_GAP_M),
        speed_behind_mps=np.where(
            seen_behind, np.take_along_axis(vx_all, i_behind, -1)[..., 0], 0.0
        ),
        has_behind=seen_behind,
    )
