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

The planner's observation (``OBSERVATIONS``: "planner-v1") appends, per AV, what its
sensors see lane by lane (:func:`lane_features`, from :mod:`safeplan.envs.sensors`):
for the own lane, then the left and the right one, 7 each,
  exists             1 if the road has the lane
  gap_ahead          bumper gap to the vehicle ahead / SENSOR_RANGE (1: none seen)
  closing_ahead      own speed minus its speed / SPEED_SCALE
  inv_ttc_ahead      closing speed / gap [1/s], 0 when opening, at most INV_TTC_MAX
  gap_behind, closing_behind, inv_ttc_behind   the same for the vehicle behind
and ``rss_violation`` (1 where the RSS distance to the leader is violated): 22 floats.
The own lane's vehicle ahead is the simulator's leader.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from safeplan.envs.sensors import SENSOR_RANGE_M, SensorView
from safeplan.envs.spaces import OBS_BOUND
from safeplan.sim import SimParams, SimState
from safeplan.sim.road import half_extent_y_one, lane_index_one

SPEED_SCALE_MPS = 40.0
ACCEL_SCALE_MPS2 = 10.0

EGO_FIELDS = (
    "speed", "heading", "lat_offset", "lane", "steer", "throttle", "brake", "cw",
    "cw_range", "progress", "edge_right", "edge_left", "accel", "time_left",
)  # fmt: skip
NEIGHBOUR_FIELDS = ("present", "dx", "dy", "dvx", "dvy", "heading", "accel", "crashed")
EGO_SIZE = 14  # safeplan.envs.observation.EGO_FIELDS
NEIGHBOUR_SIZE = 8  # safeplan.envs.observation.NEIGHBOUR_FIELDS
assert (len(EGO_FIELDS), len(NEIGHBOUR_FIELDS)) == (EGO_SIZE, NEIGHBOUR_SIZE)  # the kernel's


def obs_dim(neighbours: int) -> int:
    return len(EGO_FIELDS) + neighbours * len(NEIGHBOUR_FIELDS)


# what a learner observes: the env's observation ("paper", the paper's), or that with
# the lane-resolved block of lane_features appended; checkpoints record which
OBSERVATIONS = ("paper", "planner-v1")
LANE_FIELDS = ("exists", "gap_ahead", "closing_ahead", "inv_ttc_ahead", "gap_behind",
               "closing_behind", "inv_ttc_behind")  # fmt: skip
LANE_FEATURES_SIZE = 3 * len(LANE_FIELDS) + 1
INV_TTC_MAX_PER_S = 5.0  # a TTC of 0.2 s or less reads as the same emergency


def learner_obs_dim(neighbours: int, observation: str) -> int:
    """Floats per AV that a learner with ``observation`` takes in."""
    return obs_dim(neighbours) + (LANE_FEATURES_SIZE if observation == "planner-v1" else 0)


def learner_observation(
    env_obs: np.ndarray, view: SensorView | None, observation: str
) -> np.ndarray:
    """What a learner with ``observation`` takes in: the env's observation (E, A, D),
    and with "planner-v1" the lane-resolved block of the sensor ``view`` appended."""
    if observation == "paper":
        return env_obs
    if view is None:
        raise ValueError(f"the {observation} observation needs the sensor view")
    return np.concatenate([env_obs, lane_features(view)], axis=-1)


def _inverse_ttc(gap_m: np.ndarray, closing_mps: np.ndarray) -> np.ndarray:
    rate = np.maximum(closing_mps, 0.0) / np.maximum(gap_m, 0.1)
    return np.minimum(rate, INV_TTC_MAX_PER_S)


def lane_features(view: SensorView) -> np.ndarray:
    """(E, A, LANE_FEATURES_SIZE) float32: the planner's lane-resolved block."""
    own = view.own_lane
    lanes = [  # (exists, gap ahead, its speed, gap behind, its speed, seen behind)
        (np.ones_like(view.has_leader), view.gap_m, view.leader_speed_mps,
         own.gap_behind_m, own.speed_behind_mps, own.has_behind),
        *((lane.exists, lane.gap_ahead_m, lane.speed_ahead_mps, lane.gap_behind_m,
           lane.speed_behind_mps, lane.has_behind) for lane in (view.left, view.right)),
    ]  # fmt: skip
    columns = []
    for exists, gap_ahead, speed_ahead, gap_behind, speed_behind, seen_behind in lanes:
        closing_ahead = view.vx_mps - speed_ahead
        closing_behind = np.where(seen_behind, speed_behind - view.vx_mps, 0.0)
        columns += [
            exists.astype(np.float64),
            np.where(exists, gap_ahead / SENSOR_RANGE_M, 0.0),
            np.where(exists, closing_ahead / SPEED_SCALE_MPS, 0.0),
            np.where(exists, _inverse_ttc(gap_ahead, closing_ahead), 0.0),
            np.where(exists, gap_behind / SENSOR_RANGE_M, 0.0),
            np.where(exists, closing_behind / SPEED_SCALE_MPS, 0.0),
            np.where(exists, _inverse_ttc(gap_behind, closing_behind), 0.0),
        ]
    columns.append(view.rss_violation.astype(np.float64))
    block = np.stack(columns, axis=-1)
    return np.clip(block, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def observe(
    state: SimState, params: SimParams, last_action: np.ndarray, neighbours: int
) -> np.ndarray:
    """(E, A, obs_dim) float32 observations of every AV (A = n_avs), by one compiled
    loop over the env copies (:func:`observe_avs` below)."""
    road = params.road
    return observe_avs(
        state.arrays, state.present, np.ascontiguousarray(last_action, dtype=np.float64),
        int(neighbours),
        road.lane_width_m, road.n_lanes, road.length_m, road.width_m, params.v2v.comm_range_m,
    )  # fmt: skip


# -- the observation kernel: every AV's observation of every env copy, compiled ------


@njit(cache=True)
def _wrapped_over_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi), over pi (Python's float modulo, as NumPy's)."""
    return ((angle_rad + math.pi) % (2.0 * math.pi) - math.pi) / math.pi


@njit(cache=True)
def observe_avs(
    s, present, last_action, neighbours, lane_width, n_lanes, road_length, road_width,
    comm_range,
):  # fmt: skip
    """(E, A, obs_dim) float32 observations of the AVs (the last A columns of the
    state ``s``, its :class:`~safeplan.sim.state.StateArrays`; ``present``: ``SimState.present``; ``last_action`` (E, A,
    3)); the layout and scales are documented at the top of this module.

    Neighbours: the ``neighbours`` nearest present vehicles within ``comm_range``
    (centre to centre), nearest first, ties by index (a stable sort's order); empty
    slots are zeros. Every value is clipped to [-OBS_BOUND, OBS_BOUND]."""
    x, y, vx, vy, heading, accel = s.x_m, s.y_m, s.vx_mps, s.vy_mps, s.heading_rad, s.accel_mps2
    crashed = s.crashed
    n_avs = last_action.shape[1]
    speed_scale, accel_scale, bound = SPEED_SCALE_MPS, ACCEL_SCALE_MPS2, OBS_BOUND
    num_envs, num_vehicles = x.shape
    out = np.zeros((num_envs, n_avs, EGO_SIZE + NEIGHBOUR_SIZE * neighbours), np.float32)
    take = min(neighbours, num_vehicles - 1)
    ego = np.empty(EGO_SIZE)
    slot = np.empty(NEIGHBOUR_SIZE)
    best_key = np.empty(max(take, 1))
    best_idx = np.empty(max(take, 1), np.int64)
    comm2 = comm_range * comm_range
    for e in range(num_envs):
        limit = s.time_limit_s[e]
        time_left = min(max((limit - s.time_s[e]) / limit, 0.0), 1.0)
        for a in range(n_avs):
            v = num_vehicles - n_avs + a
            half_y = half_extent_y_one(s.length_m[e, v], s.width_m[e, v], heading[e, v])
            lane = lane_index_one(y[e, v], lane_width, n_lanes)
            ego[0] = s.speed_mps[e, v] / speed_scale
            ego[1] = _wrapped_over_pi(heading[e, v])
            ego[2] = (y[e, v] - (lane + 0.5) * lane_width) / (0.5 * lane_width)
            ego[3] = lane / max(n_lanes - 1, 1)
            ego[4] = last_action[e, a, 0]
            ego[5] = last_action[e, a, 1]
            ego[6] = last_action[e, a, 2]
            ego[7] = 1.0 if s.cw_received[e, v] else 0.0
            ego[8] = s.cw_range_m[e, v] / comm_range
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
