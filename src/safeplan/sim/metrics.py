"""Safety metrics: surrogate measures to the leader, RSS distance, injury risk."""

from __future__ import annotations

import numpy as np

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


def _capped_ratio(gap_m: np.ndarray, rate: np.ndarray, cap_s: float) -> np.ndarray:
    """``max(gap, 0) / rate`` where ``rate > 1e-9``, else ``cap_s``; capped at ``cap_s``."""
    gap_m, rate = np.broadcast_arrays(np.asarray(gap_m, dtype=float), np.asarray(rate))
    ratio = np.full(gap_m.shape, float(cap_s))
    np.divide(np.maximum(gap_m, 0.0), rate, out=ratio, where=rate > 1e-9)
    return np.minimum(ratio, cap_s, out=ratio)


def time_to_collision(gap_m: np.ndarray, closing_speed_mps: np.ndarray, cap_s: float):
    """Gap over closing speed [s]; ``cap_s`` where not closing; 0 where already touching."""
    return _capped_ratio(gap_m, closing_speed_mps, cap_s)


def time_headway(gap_m: np.ndarray, speed_mps: np.ndarray, cap_s: float) -> np.ndarray:
    """Gap over own speed [s], capped (``cap_s`` when standing still)."""
    return _capped_ratio(gap_m, speed_mps, cap_s)


def deceleration_to_avoid_crash(gap_m: np.ndarray, closing_speed_mps: np.ndarray):
    """DRAC ``dv^2 / (2 gap)`` [m/s^2] (Cooper and Ferguson 1976); 0 when not closing.
    Capped at 1000 m/s^2 where the gap is already closed."""
    closing = closing_speed_mps > 0.0
    drac = closing_speed_mps**2 / (2.0 * np.maximum(gap_m, 1e-3))
    return np.where(closing, np.minimum(drac, 1000.0), 0.0)


def rss_safe_distance(rear_speed_mps: np.ndarray, front_speed_mps: np.ndarray, rss: RSSParams):
    """RSS minimum safe longitudinal distance [m] (Shalev-Shwartz et al. 2017, Def. 1):

    ``[v_r rho + a_acc rho^2 / 2 + (v_r + rho a_acc)^2 / (2 b_min) - v_f^2 / (2 b_max)]_+``
    """
    rho = rss.response_time_s
    v_r = np.maximum(rear_speed_mps, 0.0)
    v_f = np.maximum(front_speed_mps, 0.0)
    reach = v_r + rho * rss.accel_max_mps2  # rear speed after accelerating for rho
    d = (
        v_r * rho
        + 0.5 * rss.accel_max_mps2 * rho**2
        + reach * reach * (0.5 / rss.brake_min_mps2)
        - v_f * v_f * (0.5 / rss.brake_max_mps2)
    )
    return np.maximum(d, 0.0)
