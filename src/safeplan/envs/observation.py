"""What an AV observes: its own state and the K nearest vehicles within V2V range.

One float32 vector per AV, every entry scaled to roughly [-1, 1] (and clipped to
[-10, 10], the observation space's bounds). Layout
(``obs_dim = len(EGO_FIELDS) + K * len(NEIGHBOUR_FIELDS)``, K = 8 by default):

Ego (14):
  speed        speed / SPEED_SCALE
  heading      heading / pi, wrapped to [-1, 1) (0: along the road)
  lat_offset   offset from the centre of the current lane / (lane width / 2)
  lane         lane index / (n_lanes - 1) (0: rightmost)
  steer, throttle, brake   the last action
  cw           1 if a collision warning is received
  cw_range     distance to its sender / V2V range (0: none)
  progress     x / road length
  edge_right   distance from the box to the right road edge / road width
  edge_left    distance from the box to the left road edge / road width
  accel        longitudinal acceleration / ACCEL_SCALE
  time_left    (time limit - time) / time limit
Neighbour slot k (8 each), nearest first, for vehicles within the V2V range; an
empty slot is all zeros:
  present      1
  dx, dy       relative position (other - ego) / V2V range
  dvx, dvy     relative velocity / SPEED_SCALE
  heading      the other's heading / pi
  accel        the other's acceleration / ACCEL_SCALE
  crashed      1 if it has crashed (a wreck is an obstacle)
"""

from __future__ import annotations

import numpy as np

from safeplan.envs.spaces import OBS_BOUND
from safeplan.sim import SimParams, SimState
from safeplan.sim.kernels import EGO_SIZE, NEIGHBOUR_SIZE, observe_avs

SPEED_SCALE_MPS = 40.0
ACCEL_SCALE_MPS2 = 10.0

EGO_FIELDS = (
    "speed", "heading", "lat_offset", "lane", "steer", "throttle", "brake", "cw",
    "cw_range", "progress", "edge_right", "edge_left", "accel", "time_left",
)  # fmt: skip
NEIGHBOUR_FIELDS = ("present", "dx", "dy", "dvx", "dvy", "heading", "accel", "crashed")
assert (len(EGO_FIELDS), len(NEIGHBOUR_FIELDS)) == (EGO_SIZE, NEIGHBOUR_SIZE)  # the kernel's


def obs_dim(neighbours: int) -> int:
    return len(EGO_FIELDS) + neighbours * len(NEIGHBOUR_FIELDS)


def observe(
    state: SimState, params: SimParams, last_action: np.ndarray, neighbours: int
) -> np.ndarray:
    """(E, A, obs_dim) float32 observations of every AV (A = n_avs), by one compiled
    loop over the env copies (:func:`safeplan.sim.kernels.observe_avs`)."""
    road = params.road
    return observe_avs(
        state.x_m, state.y_m, state.vx_mps, state.vy_mps, state.speed_mps,
        state.heading_rad, state.accel_mps2, state.length_m, state.width_m,
        state.present, state.crashed, state.cw_received, state.cw_range_m, state.time_s,
        state.time_limit_s, np.ascontiguousarray(last_action, dtype=np.float64),
        state.n_avs, int(neighbours), road.lane_width_m, road.n_lanes, road.length_m,
        road.width_m, params.v2v.comm_range_m, SPEED_SCALE_MPS, ACCEL_SCALE_MPS2, OBS_BOUND,
    )  # fmt: skip
