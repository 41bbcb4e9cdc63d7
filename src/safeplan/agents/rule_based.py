"""Rule-based planners: the paper's staged braking, a careful human (IDM + MOBIL), and
the RSS safety shield over any policy. They act on the sensor view
(:mod:`safeplan.envs.sensors`); steering is a lane-keeping controller toward a lane
centre.
"""

from __future__ import annotations

import numpy as np

from safeplan.agents.policy import Policy, lane_keeping_steer, longitudinal_action
from safeplan.agents.safety import rss_proper_response
from safeplan.envs.sensors import SensorView
from safeplan.sim.dynamics import idm_accel
from safeplan.sim.params import GRAVITY_MPS2, IDMParams, RSSParams, VehicleParams

# Stages of the staged-braking planner (the paper's Figure 1)
NONE, WARNING, PARTIAL_1, PARTIAL_2, FULL = 0, 1, 2, 3, 4
STAGE_NAMES = ("none", "warning", "partial-brake-1", "partial-brake-2", "full-brake")


class StagedBraking(Policy):
    """Collision warning, partial brake 1, partial brake 2, full brake, each stage
    entered when TTC to the vehicle ahead falls below its threshold; a received CW
    enters at least the warning stage (throttle released). A braking stage holds while
    the AV still closes on the vehicle ahead (AEB latching), so braking does not
    release the moment it starts to work, and full braking holds the car at a
    standstill behind a vehicle that stands still. Outside emergencies the car keeps
    its lane and the speed of the reset, slowing for the vehicle ahead to keep a
    ``time_gap_s`` (a simple adaptive cruise control).

    Threshold sets:
    - ``stopping-time`` (default; the common AEB reference design, e.g. MathWorks'
      "Autonomous Emergency Braking with Sensor Fusion"): a stage is active when
      TTC < v / decel + 0.08 s with decelerations PB1 3.8, PB2 5.3, FB 9.8 m/s^2
      (capped at mu g); warning at TTC < v / 4.0 + 1.2 s (driver decel 4 m/s^2,
      reaction 1.2 s).
    - ``fixed-ttc``: warning 2.6 s, PB1 1.6 s at 40 % braking, FB 0.6 s (no PB2).
    """

    needs_view = True
    THRESHOLD_SETS = ("stopping-time", "fixed-ttc")
    time_gap_s = 2.0  # cruise: never faster than gap / time_gap
    standstill_mps = 0.5  # below this, behind a vehicle as slow, hold the brake

    def __init__(self, thresholds: str = "stopping-time", vehicle: VehicleParams | None = None):
        if thresholds not in self.THRESHOLD_SETS:
            raise ValueError(
                f"thresholds: must be one of {self.THRESHOLD_SETS}, got {thresholds!r}"
            )
        self.thresholds = thresholds
        self.name = "staged-braking" if thresholds == "stopping-time" else "staged-braking-ttc"
        self.vehicle = vehicle or VehicleParams()
        self.mu_g = self.vehicle.friction_mu * GRAVITY_MPS2
        self.stage: np.ndarray | None = None
        self.cruise_mps: np.ndarray | None = None

    def reset(self, obs, env_mask=None, view: SensorView | None = None) -> None:
        speed = view.vx_mps if view is not None else np.zeros(obs.shape[:-1])
        if self.stage is None or env_mask is None:
            self.stage = np.zeros(obs.shape[:-1], dtype=np.int64)
            self.cruise_mps = speed.astype(np.float64).copy()
        else:
            self.stage[env_mask] = NONE
            self.cruise_mps[env_mask] = speed[env_mask]

    def stages_for(self, view: SensorView) -> np.ndarray:
        """The stage the TTC alone calls for, (E, A)."""
        v = np.maximum(view.vx_mps, 0.0)
        ttc = np.where(view.has_leader, view.ttc_s, np.inf)
        if self.thresholds == "stopping-time":
            limits = [  # (stage, TTC threshold [s])
                (WARNING, v / 4.0 + 1.2),
                (PARTIAL_1, v / 3.8 + 0.08),
                (PARTIAL_2, v / 5.3 + 0.08),
                (FULL, v / min(9.8, self.mu_g) + 0.08),
            ]
        else:
            limits = [(WARNING, 2.6), (PARTIAL_1, 1.6), (FULL, 0.6)]
        stage = np.zeros(v.shape, dtype=np.int64)
        for level, limit in limits:
            stage = np.where(ttc < limit, level, stage)
        return stage

    def brake_of(self, stage: np.ndarray) -> np.ndarray:
        """Brake command [0, 1] of each stage."""
        if self.thresholds == "stopping-time":
            partial_1, partial_2 = 3.8 / self.mu_g, 5.3 / self.mu_g
        else:
            partial_1 = partial_2 = 0.4
        table = np.array([0.0, 0.0, partial_1, partial_2, 1.0])
        return table[stage]

    def act(self, obs: np.ndarray, view: SensorView | None = None) -> np.ndarray:
        assert view is not None, "staged-braking needs the sensor view"
        if self.stage is None:
            self.reset(obs, view=view)
        closing = view.has_leader & (view.vx_mps > view.leader_speed_mps + 1e-3)
        wanted = self.stages_for(view)
        latched = np.where(closing & (self.stage >= PARTIAL_1), self.stage, NONE)
        stopped_behind = (
            view.has_leader
            & (view.vx_mps < self.standstill_mps)
            & (view.leader_speed_mps < self.standstill_mps)
        )
        latched = np.where(stopped_behind & (self.stage >= PARTIAL_1), FULL, latched)
        stage = np.maximum(wanted, latched)
        stage = np.where(view.cw_received, np.maximum(stage, WARNING), stage)
        self.stage = stage
        # no emergency: the speed of the reset, or less to keep the time gap
        target = np.minimum(self.cruise_mps, np.maximum(view.gap_m, 0.0) / self.time_gap_s)
        cruise = longitudinal_action(1.0 * (target - view.vx_mps), self.vehicle)
        action = np.zeros((*obs.shape[:-1], 3))
        action[..., 0] = lane_keeping_steer(view.lateral_offset_m, view.heading_rad, self.vehicle)
        action[..., 1] = np.where(stage == NONE, cruise[..., 1], 0.0)
        action[..., 2] = np.where(
            stage >= PARTIAL_1, self.brake_of(stage), np.where(stage == NONE, cruise[..., 2], 0.0)
        )
        return action


class IDMMobil(Policy):
    """A careful human driver: IDM speed control toward a desired speed and MOBIL lane
    changes (Kesting, Treiber and Helbing, TRR 1999, 2007): change when
    ``a~_c - a_c + p (a~_n - a_n + a~_o - a_o) > a_thr`` and the new follower need
    not brake harder than ``b_safe``. Politeness p = 0.2, b_safe 4 m/s^2, a_thr 0.2 m/s^2.
    The desired speed is ``desired_speed_kmh``, or, when that is None, the speed the
    AV had at reset. A lane change, once begun, is followed through to the new lane's
    centre."""

    name = "idm-mobil"
    needs_view = True

    def __init__(
        self,
        politeness: float = 0.2,
        b_safe_mps2: float = 4.0,
        a_threshold_mps2: float = 0.2,
        desired_speed_kmh: float | None = None,
        idm: IDMParams | None = None,
        vehicle: VehicleParams | None = None,
    ):
        self.politeness = politeness
        self.b_safe = b_safe_mps2
        self.a_threshold = a_threshold_mps2
        self.desired_mps = None if desired_speed_kmh is None else desired_speed_kmh / 3.6
        self.idm = idm or IDMParams()
        self.vehicle = vehicle or VehicleParams()
        self.target_lane: np.ndarray | None = None
        self.v0: np.ndarray | None = None

    def reset(self, obs, env_mask=None, view: SensorView | None = None) -> None:
        speed = view.vx_mps if view is not None else np.full(obs.shape[:-1], 30.0)
        lane = view.lane if view is not None else np.zeros(obs.shape[:-1], dtype=np.int64)
        if self.desired_mps is not None:
            speed = np.full(np.shape(speed), self.desired_mps)
        if self.target_lane is None or env_mask is None:
            self.v0, self.target_lane = speed.astype(np.float64).copy(), lane.copy()
        else:
            self.v0[env_mask], self.target_lane[env_mask] = speed[env_mask], lane[env_mask]

    def _idm(self, v, gap, lead_v, v0):
        return idm_accel(np.maximum(v, 0.0), gap, v - lead_v, v0, self.idm)

    def lane_change_gain(self, view: SensorView, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(incentive [m/s^2], safe) of moving to the ``side`` lane, (E, A)."""
        new = getattr(view, side)
        v, v0 = view.vx_mps, self.v0
        length = self.vehicle.length_m
        own = view.own_lane
        a_c = self._idm(v, view.gap_m, view.leader_speed_mps, v0)
        a_c_new = self._idm(v, new.gap_ahead_m, new.speed_ahead_mps, v0)
        # the new follower: now behind the new lane's leader; after, behind the AV
        v_n = new.speed_behind_mps
        gap_n = new.gap_behind_m + length + new.gap_ahead_m
        a_n = np.where(new.has_behind, self._idm(v_n, gap_n, new.speed_ahead_mps, v0), 0.0)
        a_n_new = np.where(new.has_behind, self._idm(v_n, new.gap_behind_m, v, v0), 0.0)
        # the old follower: now behind the AV; after, behind the AV's leader
        v_o = own.speed_behind_mps
        a_o = np.where(own.has_behind, self._idm(v_o, own.gap_behind_m, v, v0), 0.0)
        gap_o = own.gap_behind_m + length + view.gap_m
        a_o_new = np.where(own.has_behind, self._idm(v_o, gap_o, view.leader_speed_mps, v0), 0.0)
        incentive = a_c_new - a_c + self.politeness * (a_n_new - a_n + a_o_new - a_o)
        safe = (
            new.exists
            & (a_n_new >= -self.b_safe)
            & (new.gap_ahead_m > 0.0)
            & (new.gap_behind_m > 0.0)
        )
        return incentive, safe

    def act(self, obs: np.ndarray, view: SensorView | None = None) -> np.ndarray:
        assert view is not None, "idm-mobil needs the sensor view"
        if self.target_lane is None:
            self.reset(obs, view=view)
        settled = (self.target_lane == view.lane) & (np.abs(view.lateral_offset_m) < 0.3)
        best = np.full(view.lane.shape, self.a_threshold)
        choice = self.target_lane.copy()
        for side, step in (("left", 1), ("right", -1)):
            gain, safe = self.lane_change_gain(view, side)
            better = settled & safe & (gain > best)
            choice = np.where(better, view.lane + step, choice)
            best = np.where(better, gain, best)
        self.target_lane = choice
        offset_to_target = (
            view.lateral_offset_m - (self.target_lane - view.lane) * view.lane_width_m
        )
        accel = self._idm(view.vx_mps, view.gap_m, view.leader_speed_mps, self.v0)
        action = longitudinal_action(accel, self.vehicle)
        action[..., 0] = lane_keeping_steer(offset_to_target, view.heading_rad, self.vehicle)
        return action


class RSSShield(Policy):
    """A formal safety layer over any policy: where the RSS safe longitudinal distance
    to the vehicle ahead is violated, the longitudinal command is replaced by the RSS
    proper response: throttle released, braking at least ``a_brake_min``, and harder
    (up to full braking) when that is what it takes to restore the distance within one
    decision step. ``last_intervened`` (E, A): where the last ``act`` responded.
    :class:`~safeplan.agents.safety.SafetyLayer` adds a speed and a lateral check."""

    needs_view = True
    last_intervened: np.ndarray | None = None

    def __init__(
        self,
        base: Policy,
        rss: RSSParams | None = None,
        vehicle: VehicleParams | None = None,
        dt_s: float = 0.1,
    ):
        self.base = base
        self.name = f"rss-shield:{base.name}"
        self.rss = rss or RSSParams()
        self.vehicle = vehicle or VehicleParams()
        self.dt_s = dt_s

    def reset(self, obs, env_mask=None, view: SensorView | None = None) -> None:
        self.base.reset(obs, env_mask, view=view)

    def act(self, obs: np.ndarray, view: SensorView | None = None) -> np.ndarray:
        assert view is not None, "rss-shield needs the sensor view"
        action = self.base.act(obs, view=view)
        self.last_intervened = view.rss_violation.copy()
        return rss_proper_response(action, view, self.rss, self.vehicle, self.dt_s)
