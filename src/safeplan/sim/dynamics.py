"""Vehicle models: car following for CVs (OVM, IDM), the kinematic bicycle for AVs,
and the lane-change profile of scripted CVs. Pure functions over arrays."""

from __future__ import annotations

import numpy as np

from safeplan.sim.params import GRAVITY_MPS2, IDMParams, OVMParams

MIN_SPEED_FOR_YAW_MPS = 1.0  # below this the yaw-rate bound uses this speed


def ovm_optimal_velocity(
    headway_m: np.ndarray, desired_speed_mps: np.ndarray, ovm: OVMParams
) -> np.ndarray:
    """Bando et al. (1995) optimal velocity, scaled per vehicle, clipped at 0 [m/s].

    ``V(h) = (v0 / V_B(inf)) * 16.8 [tanh(0.086 (h - 25)) + 0.913]`` with ``h`` the
    front-to-front headway [m] and ``v0`` the vehicle's desired speed, so that
    ``V(inf) = v0``. Bando's V is slightly negative for tiny headways; a car does
    not reverse, so it is clipped at 0.
    """
    bando = ovm.v_scale_mps * (
        np.tanh(ovm.curvature_per_m * (headway_m - ovm.headway_offset_m)) + ovm.tanh_offset
    )
    return np.maximum(bando * (desired_speed_mps / ovm.v_inf_mps), 0.0)


def ovm_equilibrium_headway(speed_mps: float, desired_speed_mps: float, ovm: OVMParams) -> float:
    """The headway [m] at which ``V(h) = speed``: the inverse of the scaled V."""
    ratio = speed_mps * ovm.v_inf_mps / (desired_speed_mps * ovm.v_scale_mps) - ovm.tanh_offset
    return float(ovm.headway_offset_m + np.arctanh(ratio) / ovm.curvature_per_m)


def ovm_accel(
    speed_mps: np.ndarray,
    headway_m: np.ndarray,
    desired_speed_mps: np.ndarray,
    ovm: OVMParams,
) -> np.ndarray:
    """OVM acceleration ``a (V(h) - v)`` [m/s^2] (Bando et al. 1995, eq. 1)."""
    target = ovm_optimal_velocity(headway_m, desired_speed_mps, ovm)
    return ovm.sensitivity_per_s * (target - speed_mps)


def idm_accel(
    speed_mps: np.ndarray,
    gap_m: np.ndarray,
    closing_speed_mps: np.ndarray,
    desired_speed_mps: np.ndarray,
    idm: IDMParams,
) -> np.ndarray:
    """IDM acceleration [m/s^2], Treiber, Hennecke and Helbing (2000):

    ``a [1 - (v / v0)^delta - (s*(v, dv) / s)^2]`` with the desired gap
    ``s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))``, ``s`` the bumper-to-bumper gap
    and ``dv = v - v_leader`` the closing speed. A vehicle whose desired speed is 0
    brakes to a stop (at its braking limit, after clipping) and never creeps forward.
    """
    v0 = np.maximum(desired_speed_mps, 1e-6)
    free = 1.0 - (speed_mps / v0) ** idm.delta
    free = np.where(desired_speed_mps > 1e-6, free, np.where(speed_mps > 0.0, -1e6, 0.0))
    desired_gap = idm.min_gap_m + np.maximum(
        0.0,
        speed_mps * idm.time_headway_s
        + speed_mps
        * closing_speed_mps
        / (2.0 * np.sqrt(idm.max_accel_mps2 * idm.comfort_decel_mps2)),
    )
    interaction = (desired_gap / np.maximum(gap_m, 1e-3)) ** 2
    return idm.max_accel_mps2 * (free - interaction)


def max_yaw_rate(speed_mps: np.ndarray, friction_mu: float) -> np.ndarray:
    """Largest yaw rate [rad/s] keeping lateral acceleration ``v * yaw_rate <= mu g``."""
    return friction_mu * GRAVITY_MPS2 / np.maximum(speed_mps, MIN_SPEED_FOR_YAW_MPS)


def bicycle_yaw_rate(
    speed_mps: np.ndarray,
    steer_rad: np.ndarray,
    wheelbase_m: np.ndarray,
    friction_mu: float,
) -> np.ndarray:
    """Kinematic bicycle yaw rate ``v tan(delta) / L`` [rad/s], bounded by the
    friction limit so that a full-lock command at speed cannot exceed ``mu g``
    of lateral acceleration (Rajamani, *Vehicle Dynamics and Control*, 2.2)."""
    raw = speed_mps * np.tan(steer_rad) / wheelbase_m
    bound = max_yaw_rate(speed_mps, friction_mu)
    return np.clip(raw, -bound, bound)


def lane_change_fraction(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smooth lateral profile of a scripted lane change.

    ``s(tau) = (1 - cos(pi tau)) / 2`` for ``tau`` in [0, 1]; returns ``s`` and
    ``ds/dtau``. Zero lateral speed at both ends; peak lateral speed ``pi/2``
    lane widths per duration.
    """
    tau = np.clip(tau, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * tau)), 0.5 * np.pi * np.sin(np.pi * tau)


def travel_distance(speed_mps: np.ndarray, accel_mps2: np.ndarray, dt_s: float):
    """New speed and distance covered over ``dt_s`` at constant acceleration,
    stopping at zero speed (no reversing): exact for piecewise-constant accel."""
    new_speed = speed_mps + accel_mps2 * dt_s
    stops = new_speed < 0.0
    decel = np.where(stops, -accel_mps2, 1.0)
    distance = np.where(
        stops,
        speed_mps**2 / (2.0 * decel),
        0.5 * (speed_mps + np.maximum(new_speed, 0.0)) * dt_s,
    )
    return np.maximum(new_speed, 0.0), distance
