"""The batched policy interface every driver implements, and the two controllers the
rule-based drivers share: lane keeping (steer) and an acceleration turned into
throttle and brake. Registry and named policies: :mod:`safeplan.agents.policies`."""

from __future__ import annotations

import math

import numpy as np

from safeplan.envs.observation import EGO_FIELDS
from safeplan.sim.params import VehicleParams

EGO_INDEX = {name: i for i, name in enumerate(EGO_FIELDS)}
OFFSET_GAIN_RAD_PER_M = 0.05  # lane keeping: steer angle per metre off the target line
HEADING_GAIN = 1.0  # ... and per radian of heading
SPEED_GAIN_PER_S = 1.0  # cruise control: accel command per m/s of speed error


def lane_keeping_steer(
    offset_m: np.ndarray, heading_rad: np.ndarray, vehicle: VehicleParams
) -> np.ndarray:
    """Steer command in [-1, 1] bringing the car back to its target line (offset 0);
    NumPy arrays or torch tensors (the lane-keeping actor head's controller part)."""
    angle = -OFFSET_GAIN_RAD_PER_M * offset_m - HEADING_GAIN * heading_rad
    return (angle / math.radians(vehicle.max_steer_deg)).clip(-1.0, 1.0)


def commanded_accel(action: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """(...) acceleration [m/s^2] that the throttle and brake of ``action`` (..., 3)
    command, as the car's dynamics read them (before the car's own limits)."""
    return action[..., 1] * vehicle.max_accel_mps2 - action[..., 2] * vehicle.max_brake_mps2


def longitudinal_action(accel_mps2: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """(..., 3) action with throttle / brake realizing ``accel_mps2`` within limits."""
    action = np.zeros((*np.shape(accel_mps2), 3))
    action[..., 1] = np.clip(accel_mps2 / vehicle.max_accel_mps2, 0.0, 1.0)
    action[..., 2] = np.clip(-accel_mps2 / vehicle.max_brake_mps2, 0.0, 1.0)
    return action


class Policy:
    """Batched policy: ``reset`` at episode starts, ``act`` every step."""

    name = "policy"
    needs_view = False  # True: act() needs the sensor view

    def reset(self, obs: np.ndarray, env_mask: np.ndarray | None = None, view=None) -> None:
        """New episodes began for the copies in ``env_mask`` (all when None)."""

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        raise NotImplementedError
