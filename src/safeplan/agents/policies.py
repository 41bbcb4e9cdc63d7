"""Policies by name, one batched interface: ``act(obs) -> actions`` with observations
(E, A, obs_dim) and actions (E, A, 3) = [steer, throttle, brake].

- ``no-op``: no throttle, no brake, wheel straight (the car coasts: no drag here).
- ``constant``: holds the speed it had at reset and the centre of its lane, with a
  proportional speed controller and a lane-keeping steering controller.
Both are floors that every other policy must beat.
"""

from __future__ import annotations

import numpy as np

from safeplan.envs.observation import EGO_FIELDS, SPEED_SCALE_MPS
from safeplan.errors import ConfigError
from safeplan.sim.params import GRAVITY_MPS2, VehicleParams

_EGO = {name: i for i, name in enumerate(EGO_FIELDS)}


class Policy:
    """Batched policy: ``reset(obs)`` at episode starts, ``act(obs)`` every step."""

    name = "policy"

    def reset(self, obs: np.ndarray, env_mask: np.ndarray | None = None) -> None:
        """New episodes began for the copies in ``env_mask`` (all when None)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class NoOpPolicy(Policy):
    name = "no-op"

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((*obs.shape[:-1], 3))


class ConstantPolicy(Policy):
    """Hold the initial speed and the lane centre."""

    name = "constant"
    speed_gain_per_s = 1.0  # accel command = gain * speed error [1/s]
    offset_gain_rad_per_m = 0.05  # steer = -gain * lateral offset - heading gain * heading
    heading_gain = 1.0

    def __init__(self, vehicle: VehicleParams | None = None, lane_width_m: float = 3.75):
        self.vehicle = vehicle or VehicleParams()
        self.lane_half_m = 0.5 * lane_width_m
        self.target_mps: np.ndarray | None = None

    def reset(self, obs: np.ndarray, env_mask: np.ndarray | None = None) -> None:
        speed = obs[..., _EGO["speed"]] * SPEED_SCALE_MPS
        if self.target_mps is None or env_mask is None:
            self.target_mps = speed.astype(np.float64)
        else:
            self.target_mps[env_mask] = speed[env_mask]

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.target_mps is None:
            self.reset(obs)
        speed = obs[..., _EGO["speed"]] * SPEED_SCALE_MPS
        accel = self.speed_gain_per_s * (self.target_mps - speed)
        max_brake = self.vehicle.friction_mu * GRAVITY_MPS2
        offset_m = obs[..., _EGO["lat_offset"]] * self.lane_half_m
        heading_rad = obs[..., _EGO["heading"]] * np.pi
        steer_rad = -self.offset_gain_rad_per_m * offset_m - self.heading_gain * heading_rad
        action = np.zeros((*obs.shape[:-1], 3))
        action[..., 0] = np.clip(steer_rad / np.radians(self.vehicle.max_steer_deg), -1.0, 1.0)
        action[..., 1] = np.clip(accel / self.vehicle.max_accel_mps2, 0.0, 1.0)
        action[..., 2] = np.clip(-accel / max_brake, 0.0, 1.0)
        return action


POLICIES = {"no-op": NoOpPolicy, "constant": ConstantPolicy}


def make_policy(name: str) -> Policy:
    if name not in POLICIES:
        raise ConfigError(f"unknown policy {name!r}; valid: {', '.join(POLICIES)}")
    return POLICIES[name]()
