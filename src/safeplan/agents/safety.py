"""The safety layer between a driver and the car: it checks each action against the
sensor view (:mod:`safeplan.envs.sensors`) and replaces what is unsafe, for a learned
planner in training and in deployment alike, and for the rules.

Checks, each on every AV and decision step:

- ``longitudinal``: the RSS proper response (Shalev-Shwartz et al. 2017). Where the
  RSS safe distance to the vehicle ahead is violated, the throttle is released and
  the car brakes at least ``a_brake_min``, harder when that is what it takes to
  restore the distance within one decision step.
- ``speed``: above the speed limit (120 km/h, the speed the reward pays up to) the
  throttle is released and the car brakes back toward it. The model car has no drag
  and no top speed, so nothing else stops an actor that has learned full throttle.
- ``lateral``: where the car's box, projected ``lateral_horizon_s`` ahead along the
  heading the commanded steer gives after one step, leaves the road or enters an
  adjacent lane whose gap is not acceptable, the steering is replaced by lane keeping
  toward the centre of the lane the car is in. A gap is acceptable when the vehicle
  ahead in that lane is at least ``min_gap_m`` away and not closer than ``min_ttc_s``
  in time to collision, and so is the vehicle behind (the gap-acceptance form of
  MOBIL's safety criterion, in time rather than in imposed deceleration, since the
  sensor view gives speeds and gaps). RSS's longitudinal distance is not used
  sideways: at 30 m/s it asks for more than 130 m and would forbid every lane change
  in traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safeplan.agents.policy import SPEED_GAIN_PER_S, Policy, lane_keeping_steer
from safeplan.envs.sensors import LaneView, SensorView
from safeplan.sim.dynamics import bicycle_yaw_rate
from safeplan.sim.metrics import rss_safe_distance
from safeplan.sim.params import RSSParams, VehicleParams, check_range
from safeplan.sim.scenarios import KMH

CHECKS = ("longitudinal", "speed", "lateral")
RSS_MARGIN = 1.5  # the distance is convex in speed: a linear estimate of the cut is short


@dataclass(frozen=True)
class SafetyParams:
    speed_limit_kmh: float = 120.0  # the reward's v_max
    lateral_horizon_s: float = 1.0  # how far ahead the lateral check projects the box
    edge_margin_m: float = 0.2  # kept between the box and the road's edge
    min_gap_m: float = 5.0  # bumper gap an adjacent lane must offer, ahead and behind
    min_ttc_s: float = 3.0  # ... and time to collision with either vehicle

    def __post_init__(self) -> None:
        check_range("safety", "speed_limit_kmh", self.speed_limit_kmh, 1.0, 400.0)
        check_range("safety", "lateral_horizon_s", self.lateral_horizon_s, 0.0, 10.0)
        check_range("safety", "edge_margin_m", self.edge_margin_m, 0.0, 5.0)
        check_range("safety", "min_gap_m", self.min_gap_m, 0.0, 200.0)
        check_range("safety", "min_ttc_s", self.min_ttc_s, 0.0, 60.0)


def rss_restoring_decel(view: SensorView, rss: RSSParams, dt_s: float) -> np.ndarray:
    """Deceleration [m/s^2] that brings the gap back to the RSS distance in one step
    (linearized in the rear speed, with a margin), at least a_brake_min."""
    v_r, v_f = np.maximum(view.vx_mps, 0.0), np.maximum(view.leader_speed_mps, 0.0)
    d_min = rss_safe_distance(v_r, v_f, rss)
    slope = rss.response_time_s + (v_r + rss.response_time_s * rss.accel_max_mps2) / (
        rss.brake_min_mps2
    )
    shortfall = d_min - view.gap_m - (v_f - v_r) * dt_s  # what the step must win back [m]
    speed_cut = RSS_MARGIN * np.maximum(shortfall, 0.0) / (slope + 0.5 * dt_s)
    return np.maximum(speed_cut / dt_s, rss.brake_min_mps2)


def rss_proper_response(
    action: np.ndarray, view: SensorView, rss: RSSParams, vehicle: VehicleParams, dt_s: float
) -> np.ndarray:
    """``action`` (E, A, 3) with the RSS proper response where the distance is violated."""
    action = np.array(action, dtype=np.float64)
    brake = np.minimum(rss_restoring_decel(view, rss, dt_s) / vehicle.max_brake_mps2, 1.0)
    unsafe = view.rss_violation
    action[..., 1] = np.where(unsafe, 0.0, action[..., 1])
    action[..., 2] = np.where(unsafe, np.maximum(action[..., 2], brake), action[..., 2])
    return action


def gap_acceptable(lane: LaneView, own_vx_mps: np.ndarray, params: SafetyParams) -> np.ndarray:
    """(E, A) bool: the lane exists and its vehicles ahead and behind leave room."""
    closing_ahead = np.maximum(own_vx_mps - lane.speed_ahead_mps, 0.0)  # [m/s]
    closing_behind = np.where(
        lane.has_behind, np.maximum(lane.speed_behind_mps - own_vx_mps, 0.0), 0.0
    )
    ahead_ok = (lane.gap_ahead_m >= params.min_gap_m) & (
        lane.gap_ahead_m >= params.min_ttc_s * closing_ahead
    )
    behind_ok = ~lane.has_behind | (
        (lane.gap_behind_m >= params.min_gap_m)
        & (lane.gap_behind_m >= params.min_ttc_s * closing_behind)
    )
    return lane.exists & ahead_ok & behind_ok


class SafetyLayer:
    """The three checks over a batch of actions; ``filter`` returns the safe action and
    which checks fired (intervened) for each AV."""

    def __init__(
        self,
        params: SafetyParams | None = None,
        rss: RSSParams | None = None,
        vehicle: VehicleParams | None = None,
        dt_s: float = 0.1,
    ):
        self.params = params or SafetyParams()
        self.rss = rss or RSSParams()
        self.vehicle = vehicle or VehicleParams()
        self.dt_s = dt_s

    def filter(
        self, action: np.ndarray, view: SensorView
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(safe action (E, A, 3), {check: (E, A) bool where it replaced the action})."""
        safe = rss_proper_response(action, view, self.rss, self.vehicle, self.dt_s)
        fired = {"longitudinal": view.rss_violation.copy()}
        limit_mps = self.params.speed_limit_kmh * KMH
        over = view.vx_mps > limit_mps
        slow_down = np.minimum(
            SPEED_GAIN_PER_S * (view.vx_mps - limit_mps) / self.vehicle.max_brake_mps2, 1.0
        )
        safe[..., 1] = np.where(over, 0.0, safe[..., 1])
        safe[..., 2] = np.where(over, np.maximum(safe[..., 2], slow_down), safe[..., 2])
        fired["speed"] = over
        drifting = self.lateral_unsafe(action[..., 0], view)
        keep_lane = lane_keeping_steer(view.lateral_offset_m, view.heading_rad, self.vehicle)
        safe[..., 0] = np.where(drifting, keep_lane, safe[..., 0])
        fired["lateral"] = drifting
        return safe, fired

    def lateral_unsafe(self, steer: np.ndarray, view: SensorView) -> np.ndarray:
        """(E, A) bool: the box, projected along the heading the commanded ``steer``
        gives after one step, leaves the road or enters an adjacent lane whose gap is
        not acceptable."""
        p, w, car = self.params, view.lane_width_m, self.vehicle
        half_width = 0.5 * car.width_m
        tan_steer = np.tan(np.asarray(steer, dtype=np.float64) * np.radians(car.max_steer_deg))
        yaw_rate = bicycle_yaw_rate(view.speed_mps, tan_steer, car.wheelbase_m, car.max_brake_mps2)
        heading = view.heading_rad + yaw_rate * self.dt_s
        lateral_mps = view.speed_mps * np.sin(heading)  # left positive
        # from the centre of the own lane, left positive [m]
        projected = view.lateral_offset_m + p.lateral_horizon_s * lateral_mps
        lanes_left = view.n_lanes - 1 - view.lane
        left_edge = (lanes_left + 0.5) * w - p.edge_margin_m
        right_edge = -(view.lane + 0.5) * w + p.edge_margin_m
        off_road = (projected + half_width > left_edge) | (projected - half_width < right_edge)
        into_left = (projected + half_width > 0.5 * w) & (lateral_mps > 0.0)
        into_right = (projected - half_width < -0.5 * w) & (lateral_mps < 0.0)
        blocked = (into_left & ~gap_acceptable(view.left, view.vx_mps, p)) | (
            into_right & ~gap_acceptable(view.right, view.vx_mps, p)
        )
        return off_road | blocked


class ShieldedPolicy(Policy):
    """Any policy with the safety layer between it and the car (``safety:NAME``; a run
    trained with ``shield=rss`` is deployed this way). ``last_intervened`` (E, A) says
    where the last ``act`` changed the action, ``last_fired`` by which check."""

    needs_view = True

    def __init__(self, base: Policy, layer: SafetyLayer | None = None, name: str | None = None):
        self.base, self.layer = base, layer or SafetyLayer()
        self.name = name or f"safety:{base.name}"
        self.last_fired: dict[str, np.ndarray] = {}
        self.last_intervened: np.ndarray | None = None

    def reset(self, obs, env_mask=None, view: SensorView | None = None) -> None:
        self.base.reset(obs, env_mask, view=view)

    def act(self, obs: np.ndarray, view: SensorView | None = None) -> np.ndarray:
        if view is None:
            raise ValueError(f"{self.name}: the safety layer needs the sensor view")
        action = self.base.act(obs, view=view)
        safe, self.last_fired = self.layer.filter(action, view)
        self.last_intervened = np.logical_or.reduce(list(self.last_fired.values()))
        return safe
