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
from safeplan.sim.neighbours import box_half_extent_y
from safeplan.sim.road import lane_index, lateral_offset

SPEED_SCALE_MPS = 40.0
ACCEL_SCALE_MPS2 = 10.0

EGO_FIELDS = (
    "speed", "heading", "lat_offset", "lane", "steer", "throttle", "brake", "cw",
    "cw_range", "progress", "edge_right", "edge_left", "accel", "time_left",
)  # fmt: skip
NEIGHBOUR_FIELDS = ("present", "dx", "dy", "dvx", "dvy", "heading", "accel", "crashed")


def obs_dim(neighbours: int) -> int:
    return len(EGO_FIELDS) + neighbours * len(NEIGHBOUR_FIELDS)


def observe(
    state: SimState, params: SimParams, last_action: np.ndarray, neighbours: int
) -> np.ndarray:
    """(E, A, obs_dim) float32 observations of every AV (A = n_avs)."""
    n_avs = state.n_avs
    av = slice(state.num_vehicles - n_avs, state.num_vehicles)
    ego = _ego(state, params, last_action, av)
    near = _neighbours(state, params, av, neighbours)
    obs = np.concatenate([ego, near], axis=-1)
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Angle in [-pi, pi)."""
    return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi


def _ego(state: SimState, params: SimParams, last_action, av: slice) -> np.ndarray:
    road = params.road
    y = state.y_m[:, av]
    half_y = box_half_extent_y(state)[:, av]
    limit = state.time_limit_s[:, None]
    fields = [
        state.speed_mps[:, av] / SPEED_SCALE_MPS,
        _wrap(state.heading_rad[:, av]) / np.pi,
        lateral_offset(y, road) / (0.5 * road.lane_width_m),
        lane_index(y, road) / max(road.n_lanes - 1, 1),
        last_action[..., 0],
        last_action[..., 1],
        last_action[..., 2],
        state.cw_received[:, av].astype(np.float64),
        state.cw_range_m[:, av] / params.v2v.comm_range_m,
        state.x_m[:, av] / road.length_m,
        (y - half_y) / road.width_m,
        (road.width_m - y - half_y) / road.width_m,
        state.accel_mps2[:, av] / ACCEL_SCALE_MPS2,
        np.clip((limit - state.time_s[:, None]) / limit, 0.0, 1.0) * np.ones_like(y),
    ]
    return np.stack(fields, axis=-1)


def _neighbours(state: SimState, params: SimParams, av: slice, k: int) -> np.ndarray:
    num_envs, num_vehicles = state.x_m.shape
    n_avs = av.stop - av.start
    out = np.zeros((num_envs, n_avs, k, len(NEIGHBOUR_FIELDS)))
    if k == 0 or num_vehicles < 2:
        return out.reshape(num_envs, n_avs, -1)
    comm = params.v2v.comm_range_m
    dx = state.x_m[:, None, :] - state.x_m[:, av, None]  # (E, A, V)
    dy = state.y_m[:, None, :] - state.y_m[:, av, None]
    dist2 = dx * dx + dy * dy
    visible = state.present[:, None, :] & (dist2 <= comm * comm)
    visible[:, np.arange(n_avs), np.arange(av.start, av.stop)] = False  # not itself
    key = np.where(visible, dist2, np.inf)
    take = min(k, num_vehicles - 1)
    nearest = np.argsort(key, axis=-1, kind="stable")[..., :take]  # (E, A, take)
    flat = nearest + num_vehicles * np.arange(num_envs)[:, None, None]  # into (E, V) arrays
    per_agent = num_vehicles * np.arange(num_envs * n_avs).reshape(num_envs, n_avs, 1)
    seen = visible.reshape(-1)[nearest + per_agent]  # into (E, A, V)

    def pick(arr: np.ndarray) -> np.ndarray:
        return arr.reshape(-1)[flat]

    x_av, y_av = state.x_m[:, av, None], state.y_m[:, av, None]
    vx_av, vy_av = state.vx_mps[:, av, None], state.vy_mps[:, av, None]
    slots = [
        np.ones(flat.shape),
        (pick(state.x_m) - x_av) / comm,
        (pick(state.y_m) - y_av) / comm,
        (pick(state.vx_mps) - vx_av) / SPEED_SCALE_MPS,
        (pick(state.vy_mps) - vy_av) / SPEED_SCALE_MPS,
        _wrap(pick(state.heading_rad)) / np.pi,
        pick(state.accel_mps2) / ACCEL_SCALE_MPS2,
        pick(state.crashed).astype(np.float64),
    ]
    out[:, :, :take] = np.stack(slots, axis=-1) * seen[..., None]
    return out.reshape(num_envs, n_avs, -1)
