"""Car following for CVs (OVM, IDM): pure functions over arrays, called once per
sub-step. The kinematic bicycle of the AVs, the motion at constant acceleration and
the lane-change profile are in the compiled sub-step (:mod:`safeplan.sim.kernels`)."""

from __future__ import annotations

import numpy as np

from safeplan.sim.params import IDMParams, OVMParams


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
