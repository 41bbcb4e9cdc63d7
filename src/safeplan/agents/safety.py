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

The two longitudinal checks come in two forms (``SafetyParams.longitudinal``):

- ``reactive``: as above, they act once the distance is violated or the limit passed.
  An actor that drives at its margins then chatters across them: full throttle into
  the RSS distance, a brake of 4 m/s^2 or more on the next step, throttle again once
  it is restored. Each crossing is a change of about 7 m/s^2 in a 0.1 s step.
- ``barrier``: besides, the commanded acceleration is capped before a margin is
  crossed, so that each margin ``h`` shrinks no faster than ``barrier_rate_per_s * h``
  (a control barrier function, Ames et al. 2017, with the leader holding its speed).
  For the speed margin, ``h = limit - speed`` and the cap is the cruise controller's
  command toward the limit; for the RSS margin, ``h = gap - RSS distance`` and the cap
  is ``(rate * h + v_leader - v) / (dRSS/dv)``. A car pressed against either margin
  settles onto it along a first-order curve (time constant 1 s at the default rate)
  instead of crossing it; a check fires where its cap binds or, as before, where the
  margin is already crossed (a cut-in, a leader braking harder than assumed).

A comfort limit may come first (``SafetyParams.command_jerk_mps3``, 0: none): the
driver's commanded acceleration moves away from coasting (0 m/s^2), to brake or to
accelerate harder, by at most ``command_jerk_mps3 * dt`` a step from the car's
acceleration now, and back toward coasting by at most ``command_release_mps3 * dt``
(0: as fast as the other way). A brake released as slowly as it is applied keeps the
car braking for seconds after the reason is gone, so the release has a rate of its
own. The checks above act on the limited command and their braking is never limited.
The limit is not a safety check: it does not count as an intervention. A learner
may have it in deployment only (``ddpg.shield_jerk_deployed_only``, read by
``shield_layer``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from safeplan.agents.policy import (
    SPEED_GAIN_PER_S,
    Policy,
    commanded_accel,
    lane_keeping_steer,
    longitudinal_action,
)
from safeplan.envs.sensors import LaneView, SensorView
from safeplan.errors import ConfigError
from safeplan.sim.dynamics import bicycle_yaw_rate
from safeplan.sim.metrics import rss_safe_distance
from safeplan.sim.params import RSSParams, VehicleParams, check_choice, check_range
from safeplan.sim.scenarios import KMH

CHECKS = ("longitudinal", "speed", "lateral")
LONGITUDINAL_FORMS = ("reactive", "barrier")
RSS_MARGIN = 1.5  # the distance is convex in speed: a linear estimate of the cut is short


@dataclass(frozen=True)
class SafetyParams:
    speed_limit_kmh: float = 120.0  # the reward's v_max
    lateral_horizon_s: float = 1.0  # how far ahead the lateral check projects the box
    edge_margin_m: float = 0.2  # kept between the box and the road's edge
    min_gap_m: float = 5.0  # bumper gap an adjacent lane must offer, ahead and behind
    min_ttc_s: float = 3.0  # ... and time to collision with either vehicle
    longitudinal: str = "reactive"  # or "barrier"; the module's docstring
    barrier_rate_per_s: float = SPEED_GAIN_PER_S  # how fast a margin may shrink, per s
    command_jerk_mps3: float = 0.0  # the comfort limit on the driver's command; 0: none
    command_release_mps3: float = 0.0  # ... back toward coasting; 0: command_jerk_mps3

    def __post_init__(self) -> None:
        check_choice("safety", "longitudinal", self.longitudinal, LONGITUDINAL_FORMS)
        check_range("safety", "barrier_rate_per_s", self.barrier_rate_per_s, 0.01, 100.0)
        check_range("safety", "command_jerk_mps3", self.command_jerk_mps3, 0.0, 1000.0)
        check_range("safety", "command_release_mps3", self.command_release_mps3, 0.0, 1000.0)
        if self.command_release_mps3 > 0.0 and self.command_jerk_mps3 == 0.0:
            raise ConfigError(
                "safety.command_release_mps3: a rate of the comfort limit; set command_jerk_mps3 too"
            )
        check_range("safety", "speed_limit_kmh", self.speed_limit_kmh, 1.0, 400.0)
        check_range("safety", "lateral_horizon_s", self.lateral_horizon_s, 0.0, 10.0)
        check_range("safety", "edge_margin_m", self.edge_margin_m, 0.0, 5.0)
        check_range("safety", "min_gap_m", self.min_gap_m, 0.0, 200.0)
        check_range("safety", "min_ttc_s", self.min_ttc_s, 0.0, 60.0)

    @property
    def speed_limit_mps(self) -> float:
        return self.speed_limit_kmh * KMH


def rss_speeds(view: SensorView) -> tuple[np.ndarray, np.ndarray]:
    """(rear, leader) along-road speeds [m/s] as RSS reads them: never backwards."""
    return np.maximum(view.vx_mps, 0.0), np.maximum(view.leader_speed_mps, 0.0)


def rss_distance_slope_s(v_rear_mps: np.ndarray, rss: RSSParams) -> np.ndarray:
    """How the RSS safe distance grows with the rear car's speed, d d_min / d v_r [s]."""
    return rss.response_time_s + (v_rear_mps + rss.response_time_s * rss.accel_max_mps2) / (
        rss.brake_min_mps2
    )


def rss_restoring_decel(view: SensorView, rss: RSSParams, dt_s: float) -> np.ndarray:
    """Deceleration [m/s^2] that brings the gap back to the RSS distance in one step
    (linearized in the rear speed, with a margin), at least a_brake_min."""
    v_r, v_f = rss_speeds(view)
    d_min = rss_safe_distance(v_r, v_f, rss)
    slope = rss_distance_slope_s(v_r, rss)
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
        if self.params.command_jerk_mps3 > 0.0:
            action = self.limit_jerk(action, view)
        safe = rss_proper_response(action, view, self.rss, self.vehicle, self.dt_s)
        fired = {"longitudinal": view.rss_violation.copy()}
        fired["speed"] = self.brake_back(safe, view)
        if self.params.longitudinal == "barrier":
            rss_binds, speed_binds = self.cap_by_barriers(safe, view)
            fired["longitudinal"] |= rss_binds
            fired["speed"] |= speed_binds
        drifting = self.lateral_unsafe(action[..., 0], view)
        keep_lane = lane_keeping_steer(view.lateral_offset_m, view.heading_rad, self.vehicle)
        safe[..., 0] = np.where(drifting, keep_lane, safe[..., 0])
        fired["lateral"] = drifting
        return safe, fired

    def limit_jerk(self, action: np.ndarray, view: SensorView) -> np.ndarray:
        """``action`` with its commanded acceleration moved from the car's acceleration
        now by at most the comfort limit's steps; the steer passes unchanged."""
        p, now = self.params, view.accel_mps2
        away_mps2 = p.command_jerk_mps3 * self.dt_s
        back_mps2 = (p.command_release_mps3 or p.command_jerk_mps3) * self.dt_s
        # braking (now < 0): up by the release step, but never past coasting unless the
        # away step reaches further; accelerating (now > 0): the mirror image
        low = np.where(now > 0.0, np.minimum(now - away_mps2, np.maximum(now - back_mps2, 0.0)),
                       now - away_mps2)  # fmt: skip
        high = np.where(now < 0.0, np.maximum(now + away_mps2, np.minimum(now + back_mps2, 0.0)),
                        now + away_mps2)  # fmt: skip
        limited = np.clip(commanded_accel(action, self.vehicle), low, high)
        action = np.array(action, dtype=np.float64)
        action[..., 1:] = longitudinal_action(limited, self.vehicle)[..., 1:]
        return action

    def brake_back(self, action: np.ndarray, view: SensorView) -> np.ndarray:
        """Above the limit, release the throttle of ``action`` and brake back toward
        the limit, in place; (E, A) bool where the car was over it."""
        limit_mps = self.params.speed_limit_mps
        over = view.vx_mps > limit_mps
        slow_down = np.minimum(
            SPEED_GAIN_PER_S * (view.vx_mps - limit_mps) / self.vehicle.max_brake_mps2, 1.0
        )
        action[..., 1] = np.where(over, 0.0, action[..., 1])
        action[..., 2] = np.where(over, np.maximum(action[..., 2], slow_down), action[..., 2])
        return over

    def cap_by_barriers(
        self, action: np.ndarray, view: SensorView
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cap the acceleration ``action`` commands so that neither the RSS margin nor
        the speed margin shrinks faster than the barrier rate, in place; (E, A) bool
        where each cap bound: (RSS, speed)."""
        rate, car = self.params.barrier_rate_per_s, self.vehicle
        v_r, v_f = rss_speeds(view)
        rss_margin_m = view.gap_m - rss_safe_distance(v_r, v_f, self.rss)
        rss_cap = (rate * rss_margin_m + v_f - v_r) / rss_distance_slope_s(v_r, self.rss)
        rss_cap = np.where(view.has_leader, rss_cap, np.inf)
        speed_cap = rate * (self.params.speed_limit_mps - view.vx_mps)
        accel = commanded_accel(action, car)
        # what the car can do at all: a cap beyond full braking binds only as full braking
        floor = -car.max_brake_mps2
        rss_binds = accel > np.maximum(rss_cap, floor)
        speed_binds = accel > np.maximum(speed_cap, floor)
        capped = longitudinal_action(np.minimum(accel, np.minimum(rss_cap, speed_cap)), car)
        binds = rss_binds | speed_binds
        action[..., 1:] = np.where(binds[..., None], capped[..., 1:], action[..., 1:])
        return rss_binds, speed_binds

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


# a learner's ``shield`` other than "none": the layer it is trained and deployed with
SHIELD_FORMS = {"rss": "reactive", "rss-barrier": "barrier"}


class ShieldSettings(Protocol):
    """What of a learner's configuration (``ddpg.DDPGConfig``) sets its layer."""

    shield: str
    shield_jerk_mps3: float
    shield_release_mps3: float
    shield_jerk_deployed_only: bool


def shield_layer(
    config: ShieldSettings,
    vehicle: VehicleParams | None = None,
    dt_s: float = 0.1,
    *,
    deployed: bool,
) -> SafetyLayer:
    """The safety layer a learner with ``config`` (its ``shield``, not "none", and its
    comfort limit) is trained under (``deployed`` false) or deployed under (true): the
    same layer, but for a comfort limit that applies in deployment only."""
    limited = deployed or not config.shield_jerk_deployed_only
    params = SafetyParams(
        longitudinal=SHIELD_FORMS[config.shield],
        command_jerk_mps3=config.shield_jerk_mps3 if limited else 0.0,
        command_release_mps3=config.shield_release_mps3 if limited else 0.0,
    )
    return SafetyLayer(params, vehicle=vehicle, dt_s=dt_s)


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

    def with_layer(self, **changes) -> ShieldedPolicy:
        """The same driver under its layer with some of the layer's ``SafetyParams``
        changed (e.g. a comfort limit on a run trained without one)."""
        layer = SafetyLayer(replace(self.layer.params, **changes), self.layer.rss,
                            self.layer.vehicle, self.layer.dt_s)  # fmt: skip
        return ShieldedPolicy(self.base, layer, self.name)

    def reset(self, obs, env_mask=None, view: SensorView | None = None) -> None:
        self.base.reset(obs, env_mask, view=view)

    def act(self, obs: np.ndarray, view: SensorView | None = None) -> np.ndarray:
        if view is None:
            raise ValueError(f"{self.name}: the safety layer needs the sensor view")
        action = self.base.act(obs, view=view)
        safe, self.last_fired = self.layer.filter(action, view)
        self.last_intervened = np.logical_or.reduce(list(self.last_fired.values()))
        return safe
