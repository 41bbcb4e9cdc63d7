"""Safety metrics: surrogate measures to the leader, RSS distance, injury risk."""

from __future__ import annotations

import numpy as np
from numba import njit, vectorize

from safeplan.sim.params import RSSParams

MPS_TO_MPH = 2.2369362920544  # 1 m/s in mph

# Malliaris, Digges and DeBlois (1997), "Relationships between crash casualties and
# crash attributes", SAE 970393: P(MAIS3+) = 1 / (1 + exp(-(b0 + b1 * delta_v_mph))).
MAIS3_INTERCEPT = -5.450
MAIS3_SLOPE_PER_MPH = 0.178


def injury_risk_mais3(delta_v_mps: np.ndarray) -> np.ndarray:
    """Probability of an AIS 3+ injury for an impact with this delta-v [m/s]."""
    dv_mph = np.asarray(delta_v_mps) * MPS_TO_MPH
    return 1.0 / (1.0 + np.exp(-(MAIS3_INTERCEPT + MAIS3_SLOPE_PER_MPH * dv_mph)))


# -- surrogate safety measures to the leader --------------------------------------
# Each formula is written once, as a scalar compiled function: the simulator's
# kernels (``surroundings_kernels.surroundings``) call these per vehicle, and the array
# versions below broadcast the same functions (NumPy ufuncs), for the rule-based
# drivers and for tests.


@njit(cache=True)
def capped_ratio_one(gap_m: float, rate: float, cap_s: float) -> float:
    """``max(gap, 0) / rate`` where ``rate > 1e-9``, else ``cap_s``; at most ``cap_s``."""
    ratio = cap_s
    if rate > 1e-9:
        ratio = max(gap_m, 0.0) / rate
    return min(ratio, cap_s)


@njit(cache=True)
def drac_one(gap_m: float, closing_speed_mps: float) -> float:
    """DRAC ``dv^2 / (2 gap)`` [m/s^2] (Cooper and Ferguson 1976); 0 when not closing,
    at most 1000 m/s^2 where the gap is already closed."""
    if closing_speed_mps <= 0.0:
        return 0.0
    return min(closing_speed_mps * closing_speed_mps / (2.0 * max(gap_m, 1e-3)), 1000.0)


def rss_constants(rss: RSSParams) -> np.ndarray:
    """(rho, rho a_acc, a_acc rho^2 / 2, 1 / (2 b_min), 1 / (2 b_max)): what
    :func:`rss_distance_one` reads."""
    rho = rss.response_time_s
    return np.array([
        rho, rho * rss.accel_max_mps2, 0.5 * rss.accel_max_mps2 * rho**2,
        0.5 / rss.brake_min_mps2, 0.5 / rss.brake_max_mps2,
    ])  # fmt: skip


@njit(cache=True)
def rss_distance_one(rear_speed_mps: float, front_speed_mps: float, c) -> float:
    """RSS minimum safe longitudinal distance [m] (Shalev-Shwartz et al. 2017, Def. 1):
    ``[v_r rho + a_acc rho^2 / 2 + (v_r + rho a_acc)^2 / (2 b_min) - v_f^2 / (2 b_max)]_+``;
    ``c`` is :func:`rss_constants`."""
    v_r = max(rear_speed_mps, 0.0)
    v_f = max(front_speed_mps, 0.0)
    reach = v_r + c[1]  # rear speed after accelerating for rho
    d = v_r * c[0] + c[2] + reach * reach * c[3] - v_f * v_f * c[4]
    return max(d, 0.0)


@njit(cache=True)
def sends_warning_one(accel_mps2: float, ttc_s: float, crashed: bool, decel_threshold: float,
                      ttc_threshold: float, crashed_broadcast: bool) -> bool:  # fmt: skip
    """The collision-warning sender rule: braking harder than the threshold, a TTC to
    the leader below it, or (when crashed cars broadcast) crashed."""
    return accel_mps2 < -decel_threshold or ttc_s < ttc_threshold or (crashed_broadcast and crashed)


@vectorize(["float64(float64, float64, float64)"], cache=True)
def _capped_ratio_ufunc(gap, rate, cap):
    return capped_ratio_one(gap, rate, cap)


@vectorize(["float64(float64, float64)"], cache=True)
def _drac_ufunc(gap, closing):
    return drac_one(gap, closing)


@vectorize(["float64(float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def _rss_ufunc(v_r, v_f, c0, c1, c2, c3, c4):
    return rss_distance_one(v_r, v_f, (c0, c1, c2, c3, c4))


def _floats(*arrays):
    return [np.asarray(a, dtype=np.float64) for a in arrays]


def time_to_collision(gap_m: np.ndarray, closing_speed_mps: np.ndarray, cap_s: float):
    """Gap over closing speed [s]; ``cap_s`` where not closing; 0 where already touching."""
    return _capped_ratio_ufunc(*_floats(gap_m, closing_speed_mps), float(cap_s))


def time_headway(gap_m: np.ndarray, speed_mps: np.ndarray, cap_s: float) -> np.ndarray:
    """Gap over own speed [s], capped (``cap_s`` when standing still)."""
    return _capped_ratio_ufunc(*_floats(gap_m, speed_mps), float(cap_s))


def deceleration_to_avoid_crash(gap_m: np.ndarray, closing_speed_mps: np.ndarray):
    """DRAC [m/s^2] per :func:`drac_one`."""
    return _drac_ufunc(*_floats(gap_m, closing_speed_mps))


def rss_safe_distance(rear_speed_mps: np.ndarray, front_speed_mps: np.ndarray, rss: RSSParams):
    """RSS minimum safe longitudinal distance [m] per :func:`rss_distance_one`."""
    return _rss_ufunc(*_floats(rear_speed_mps, front_speed_mps), *rss_constants(rss))
