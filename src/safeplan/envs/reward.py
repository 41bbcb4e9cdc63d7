"""The multi-objective reward: a weighted sum of named terms, per AV and step.

Terms (each reported, weighted, in
``info["reward_terms"]``; they add up to the AV's own reward):

- ``progress``   ``w_progress * [min(vx, v_max) - max(vx - v_max, 0)] / v_max``: speed
  toward the road's end, paid up to ``v_max`` (120 km/h) and charged beyond it.
- ``collision``  ``-w_collision * (1 + delta_v / delta_v_ref)`` on the step the AV is
  in an impact: scaled by its severity.
- ``too_close``  ``-w_too_close * max(1 - TTC / ttc_threshold, 1 - headway /
  headway_threshold, 0)`` to the leader.
- ``comfort``    ``-w_comfort * (|jerk| / jerk_ref + |lateral accel| / lat_accel_ref)``.
- ``lane``       ``-w_lane * |offset from the lane centre| / (lane width / 2)``.
- ``off_road``   ``-w_off_road`` on the step the AV leaves the road.
- ``arrival``    ``+w_arrival`` on the step the AV reaches the road's end.

Modes combine the AVs' own rewards ``r_i``:

- ``cooperative``: ``R_i = r_i + sum of r_j over the other AVs j within the V2V range
  of i`` (a shared team objective among the AVs that can talk);
- ``competitive``: ``R_i = r_i + c_i``, where ``c_i`` is zero-sum among the AVs in
  the episode at the start of the step: when AV i arrives while m of those others do
  not arrive on that step, ``c_i = +w_rank * m / (n - 1)`` and each of those m gets
  ``-w_rank / (n - 1)`` (AVs that ended earlier neither gain nor pay);
- ``selfish``: ``R_i = r_i`` (beyond the paper: independent objectives).
With one AV the three modes coincide.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from safeplan.errors import ConfigError
from safeplan.sim.params import GRAVITY_MPS2, check_range
from safeplan.sim.scenarios import KMH

REWARD_TERMS = ("progress", "collision", "too_close", "comfort", "lane", "off_road", "arrival")
MODES = ("cooperative", "competitive", "selfish")


@dataclass(frozen=True)
class RewardConfig:
    """Weights (per step) and thresholds of the reward terms.

    The weights obey the ordering rule of :func:`episode_bounds` (derived in
    docs/decisions.md, "The reward's order matches safety"): an AV episode with a
    collision or off the road earns less than any collision-free, on-road episode of
    the same scenario, and a collision costs at least as much as leaving the road.
    Driving the whole 886 m road collects at most about +27 of progress and +10 on
    arrival; the shaping penalties cost at most about 22 over a 45 s episode; leaving
    the road costs 70 and a collision 80 or more (scaled by its delta-v)."""

    w_progress: float = 0.1
    w_collision: float = 80.0
    w_too_close: float = 0.02
    w_comfort: float = 0.002
    w_lane: float = 0.005
    w_off_road: float = 70.0
    w_arrival: float = 10.0
    w_rank: float = 5.0  # competitive mode's zero-sum arrival term
    v_max_mps: float = 120 * KMH
    delta_v_ref_mps: float = 10.0
    ttc_threshold_s: float = 2.0
    headway_threshold_s: float = 0.5
    jerk_ref_mps3: float = 10.0
    lat_accel_ref_mps2: float = 0.8 * GRAVITY_MPS2

    def __post_init__(self) -> None:
        for name in ("w_progress", "w_collision", "w_too_close", "w_comfort", "w_lane",
                     "w_off_road", "w_arrival", "w_rank"):  # fmt: skip
            check_range("reward", name, getattr(self, name), 0.0, 1e6)
        check_range("reward", "v_max_mps", self.v_max_mps, 1.0, 100.0)
        for name in ("delta_v_ref_mps", "ttc_threshold_s", "headway_threshold_s",
                     "jerk_ref_mps3", "lat_accel_ref_mps2"):  # fmt: skip
            check_range("reward", name, getattr(self, name), 1e-3, 1e6)


def reward_config(overrides: dict[str, Any], option: str = "--reward") -> RewardConfig:
    """The default RewardConfig with ``overrides`` (FIELD: number); an unknown field or
    a value that is not a number is a one-line error naming ``option``."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{option}: must be FIELD=VALUE settings, got {overrides!r}")
    known = [f.name for f in dataclasses.fields(RewardConfig)]
    for name, value in overrides.items():
        if name not in known:
            raise ConfigError(f"{option} {name}: unknown reward field; valid: {', '.join(known)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{option} {name}: must be a number, got {value!r}")
    return RewardConfig(**{k: float(v) for k, v in overrides.items()})


@dataclass(frozen=True)
class EpisodeBounds:
    """Bounds of one AV's own episode return (the sum of its weighted terms)."""

    best_failed: float  # most an episode with a collision or off the road can earn
    worst_clean: float  # least a collision-free, on-road episode can earn
    collision_minus_off_road: float  # least a collision costs beyond leaving the road

    @property
    def margin(self) -> float:
        """> 0: every clean episode out-earns every failed one."""
        return self.worst_clean - self.best_failed


def episode_bounds(
    cfg: RewardConfig, road_length_m: float, duration_s: float, dt_s: float, vehicle,
    competitive: bool = False,
) -> EpisodeBounds:  # fmt: skip
    """Bounds of one AV's episode return from the terms' own bounds:

    - progress is paid at most ``vx / v_max`` a step, so over an episode at most
      ``w_progress`` times the distance driven (at most the road plus one step at
      ``v_max``) over ``v_max dt``, and never below 0 (speeds stay under 2 v_max);
    - the arrival bonus comes once; a failed episode is granted it too (an impact on
      the arrival step);
    - each shaping term costs at most its weight a step: closeness <= 1, the lane
      offset <= half a lane on the road, |jerk| <= (full throttle + full braking) / dt
      and the lateral acceleration <= mu g;
    - collision and off-road cost at least their weights, once;
    - competitive mode: the zero-sum term lies in [-w_rank, +w_rank] over an episode.
    """
    steps = math.ceil(duration_s / dt_s)
    progress_max = cfg.w_progress * (road_length_m + cfg.v_max_mps * dt_s) / (cfg.v_max_mps * dt_s)
    jerk_max = (vehicle.max_accel_mps2 + vehicle.max_brake_mps2) / dt_s
    per_step = (
        cfg.w_too_close
        + cfg.w_comfort
        * (jerk_max / cfg.jerk_ref_mps3 + vehicle.max_brake_mps2 / cfg.lat_accel_ref_mps2)
        + cfg.w_lane
    )
    rank = cfg.w_rank if competitive else 0.0
    cheapest_failure = min(cfg.w_collision, cfg.w_off_road)
    return EpisodeBounds(
        best_failed=progress_max + cfg.w_arrival + rank - cheapest_failure,
        worst_clean=-steps * per_step - rank,
        collision_minus_off_road=cfg.w_collision - cfg.w_off_road,
    )


# the order of RewardConfig's values in ``config_array`` (what the kernel reads)
_KERNEL_FIELDS = (
    "w_progress", "w_collision", "w_too_close", "w_comfort", "w_lane", "w_off_road",
    "w_arrival", "v_max_mps", "delta_v_ref_mps", "ttc_threshold_s", "headway_threshold_s",
    "jerk_ref_mps3", "lat_accel_ref_mps2",
)  # fmt: skip
(W_PROGRESS, W_COLLISION, W_TOO_CLOSE, W_COMFORT, W_LANE, W_OFF_ROAD, W_ARRIVAL, V_MAX,
 DELTA_V_REF, TTC_THRESHOLD, HEADWAY_THRESHOLD, JERK_REF, LAT_ACCEL_REF) = range(13)  # fmt: skip


def config_array(cfg: RewardConfig) -> np.ndarray:
    """``cfg``'s weights and thresholds as the float64 array :func:`weighted_terms` reads."""
    return np.array([getattr(cfg, name) for name in _KERNEL_FIELDS], dtype=np.float64)


@njit(cache=True)
def weighted_terms(
    out, vx_mps, crashed_now, delta_v_mps, ttc_s, headway_s, jerk_mps3,
    lateral_accel_mps2, lane_offset_ratio, off_road_now, arrived_now, active, cfg,
) -> None:  # fmt: skip
    """One AV's weighted terms, in REWARD_TERMS order, into ``out`` (7,); all zero when
    the AV was no longer in the episode (``active`` False). ``lane_offset_ratio`` is
    |offset from the lane centre| / (lane width / 2); ``cfg`` is :func:`config_array`."""
    v_max = cfg[V_MAX]
    speed_paid = min(vx_mps, v_max) - max(vx_mps - v_max, 0.0)
    severity = 1.0 + delta_v_mps / cfg[DELTA_V_REF]
    closeness = max(
        max(1.0 - ttc_s / cfg[TTC_THRESHOLD], 1.0 - headway_s / cfg[HEADWAY_THRESHOLD]), 0.0
    )
    discomfort = abs(jerk_mps3) / cfg[JERK_REF] + abs(lateral_accel_mps2) / cfg[LAT_ACCEL_REF]
    in_episode = 1.0 if active else 0.0
    out[0] = cfg[W_PROGRESS] * speed_paid / v_max * in_episode
    out[1] = -cfg[W_COLLISION] * severity * (1.0 if crashed_now else 0.0) * in_episode
    out[2] = -cfg[W_TOO_CLOSE] * closeness * in_episode
    out[3] = -cfg[W_COMFORT] * discomfort * in_episode
    out[4] = -cfg[W_LANE] * lane_offset_ratio * in_episode
    out[5] = -cfg[W_OFF_ROAD] * (1.0 if off_road_now else 0.0) * in_episode
    out[6] = cfg[W_ARRIVAL] * (1.0 if arrived_now else 0.0) * in_episode


def combine(
    mode: str,
    own: np.ndarray,
    in_range: np.ndarray | None,
    arrived_now: np.ndarray,
    in_episode: np.ndarray,
    cfg: RewardConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """(reward, shared part) per AV, (E, A), for the mode.

    ``in_range`` (E, A, A): AV pairs within V2V range (diagonal False; needed by
    ``cooperative`` only); ``in_episode`` (E, A): AVs in the episode at the start of
    the step."""
    n_avs = own.shape[-1]
    if mode == "selfish" or n_avs == 1:
        return own, np.zeros_like(own)
    if mode == "cooperative":
        shared = np.einsum("eij,ej->ei", in_range.astype(own.dtype), own)
        return own + shared, shared
    # competitive: zero-sum arrival order among the AVs in the episode
    per = cfg.w_rank / (n_avs - 1)
    behind = in_episode & ~arrived_now
    gain = per * arrived_now * behind.sum(axis=1, keepdims=True)
    loss = per * behind * arrived_now.sum(axis=1, keepdims=True)
    shared = gain - loss
    return own + shared, shared
