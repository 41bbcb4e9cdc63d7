"""Car following for CVs (OVM, IDM). Each model is one compiled scalar function
(``ovm_accel_one``, ``idm_accel_one``) called per vehicle by the compiled sub-step
(:mod:`safeplan.sim.motion_kernels`); the array functions below broadcast the same
functions over arrays (for the rule-based baselines and the tests), so each formula
is written once. The AVs' yaw rate (``bicycle_yaw_rate_one``) is here too, for the
sub-step and the safety layer's look-ahead; the rest of the kinematic bicycle, the
motion at constant acceleration and the lane-change profile are in the compiled
sub-step."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize

from safeplan.sim.params import IDMParams, OVMParams

# the models' constants as the float64 arrays the scalar functions read
OVM_SENSITIVITY, OVM_V_SCALE, OVM_CURVATURE, OVM_OFFSET, OVM_TANH_OFFSET, OVM_V_INF = range(6)
IDM_MAX_ACCEL, IDM_DELTA, IDM_MIN_GAP, IDM_TIME_HEADWAY, IDM_TWO_SQRT_AB = range(5)
MIN_SPEED_FOR_YAW_MPS = 1.0  # below this the yaw-rate bound uses this speed


@njit(cache=True, inline="always")
def bicycle_yaw_rate_one(
    speed_mps: float, tan_steer: float, wheelbase_m: float, mu_g: float
) -> float:
    """Kinematic bicycle yaw rate ``v tan(delta) / L`` [rad/s], bounded so that the
    lateral acceleration ``v * yaw_rate`` stays within ``mu g`` (bound computed at
    ``max(v, MIN_SPEED_FOR_YAW_MPS)``; Rajamani, *Vehicle Dynamics and Control*, 2.2)."""
    raw = speed_mps * tan_steer / wheelbase_m
    bound = mu_g / max(speed_mps, MIN_SPEED_FOR_YAW_MPS)
    return min(max(raw, -bound), bound)


@vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def bicycle_yaw_rate(speed_mps, tan_steer, wheelbase_m, mu_g):
    """:func:`bicycle_yaw_rate_one` over arrays."""
    return bicycle_yaw_rate_one(speed_mps, tan_steer, wheelbase_m, mu_g)


def ovm_constants(ovm: OVMParams) -> np.ndarray:
    return np.array([
        ovm.sensitivity_per_s, ovm.v_scale_mps, ovm.curvature_per_m, ovm.headway_offset_m,
        ovm.tanh_offset, ovm.v_inf_mps,
    ])  # fmt: skip


def idm_constants(idm: IDMParams) -> np.ndarray:
    return np.array([
        idm.max_accel_mps2, idm.delta, idm.min_gap_m, idm.time_headway_s,
        2.0 * math.sqrt(idm.max_accel_mps2 * idm.comfort_decel_mps2),
    ])  # fmt: skip


@njit(cache=True)
def ovm_optimal_velocity_one(headway_m: float, desired_speed_mps: float, c) -> float:
    """Bando et al. (1995) optimal velocity, scaled per vehicle, clipped at 0 [m/s].

    ``V(h) = (v0 / V_B(inf)) * 16.8 [tanh(0.086 (h - 25)) + 0.913]`` with ``h`` the
    front-to-front headway [m] and ``v0`` the vehicle's desired speed, so that
    ``V(inf) = v0``. Bando's V is slightly negative for tiny headways; a car does
    not reverse, so it is clipped at 0. ``c``: :func:`ovm_constants`.
    """
    bando = c[OVM_V_SCALE] * (
        math.tanh(c[OVM_CURVATURE] * (headway_m - c[OVM_OFFSET])) + c[OVM_TANH_OFFSET]
    )
    return max(bando * (desired_speed_mps / c[OVM_V_INF]), 0.0)


@njit(cache=True)
def ovm_accel_one(speed_mps: float, headway_m: float, desired_speed_mps: float, c) -> float:
    """OVM acceleration ``a (V(h) - v)`` [m/s^2] (Bando et al. 1995, eq. 1)."""
    target = ovm_optimal_velocity_one(headway_m, desired_speed_mps, c)
    return c[OVM_SENSITIVITY] * (target - speed_mps)


@njit(cache=True)
def idm_accel_one(
    speed_mps: float, gap_m: float, closing_speed_mps: float, desired_speed_mps: float, c
) -> float:
    """IDM acceleration [m/s^2], Treiber, Hennecke and Helbing (2000):

    ``a [1 - (v / v0)^delta - (s*(v, dv) / s)^2]`` with the desired gap
    ``s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))``, ``s`` the bumper-to-bumper gap
    and ``dv = v - v_leader`` the closing speed. A vehicle whose desired speed is 0
    brakes to a stop (at its braking limit, after clipping) and never creeps forward.
    ``c``: :func:`idm_constants`.
    """
    if desired_speed_mps > 1e-6:
        free = 1.0 - (speed_mps / desired_speed_mps) ** c[IDM_DELTA]
    else:
        free = -1e6 if speed_mps > 0.0 else 0.0
    desired_gap = c[IDM_MIN_GAP] + max(
        0.0,
        speed_mps * c[IDM_TIME_HEADWAY] + speed_mps * closing_speed_mps / c[IDM_TWO_SQRT_AB],
    )
    interaction = (desired_gap / max(gap_m, 1e-3)) ** 2
    return c[IDM_MAX_ACCEL] * (free - interaction)


# the scalar functions broadcast over arrays (constants passed one by one: a ufunc
# takes scalars)
@vectorize(["float64(float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def _ovm_velocity_ufunc(headway, desired, v_scale, curvature, offset, tanh_offset, v_inf):
    c = np.array([0.0, v_scale, curvature, offset, tanh_offset, v_inf])
    return ovm_optimal_velocity_one(headway, desired, c)


@vectorize(
    ["float64(float64, float64, float64, float64, float64, float64, float64, float64, float64)"],
    cache=True,
)
def _idm_accel_ufunc(speed, gap, closing, desired, max_accel, delta, min_gap, headway, two_sqrt_ab):
    c = np.array([max_accel, delta, min_gap, headway, two_sqrt_ab])
    return idm_accel_one(speed, gap, closing, desired, c)


def ovm_optimal_velocity(
    headway_m: np.ndarray, desired_speed_mps: np.ndarray, ovm: OVMParams
) -> np.ndarray:
    """:func:`ovm_optimal_velocity_one` over arrays [m/s]."""
    return _ovm_velocity_ufunc(headway_m, desired_speed_mps, *ovm_constants(ovm)[1:])


def ovm_accel(
    speed_mps: np.ndarray, headway_m: np.ndarray, desired_speed_mps: np.ndarray, ovm: OVMParams
) -> np.ndarray:
    """:func:`ovm_accel_one` over arrays [m/s^2]."""
    target = ovm_optimal_velocity(headway_m, desired_speed_mps, ovm)
    return ovm.sensitivity_per_s * (target - np.asarray(speed_mps))


def idm_accel(
    speed_mps: np.ndarray,
    gap_m: np.ndarray,
    closing_speed_mps: np.ndarray,
    desired_speed_mps: np.ndarray,
    idm: IDMParams,
) -> np.ndarray:
    """:func:`idm_accel_one` over arrays [m/s^2]."""
    return _idm_accel_ufunc(
        speed_mps, gap_m, closing_speed_mps, desired_speed_mps, *idm_constants(idm)
    )


def ovm_equilibrium_headway(speed_mps: float, desired_speed_mps: float, ovm: OVMParams) -> float:
    """The headway [m] at which ``V(h) = speed``: the inverse of the scaled V."""
    ratio = speed_mps * ovm.v_inf_mps / (desired_speed_mps * ovm.v_scale_mps) - ovm.tanh_offset
    return float(ovm.headway_offset_m + np.arctanh(ratio) / ovm.curvature_per_m)
