"""Compiled loops (numba) for the env layer's per-AV bookkeeping of a step: the
actions going in, and the flags, safety counters and reward terms coming out. In
NumPy each was a few dozen small array operations per step, which on one env copy
cost more than the simulator's own step. Same arithmetic in the same order as the
NumPy code they replaced, so the numbers are unchanged bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from safeplan.envs.reward import REWARD_TERMS, weighted_terms
from safeplan.sim.road import lane_index_one

N_TERMS = len(REWARD_TERMS)
NONE = -1


@njit(cache=True)
def first_outside(values, low, high) -> int:
    """Flat index of the first value outside ``[low[k], high[k]]`` (k = index mod 3),
    or NONE. NaN is not outside (it is left to :func:`start_step`)."""
    for n in range(values.size):
        k = n % 3
        if values[n] < low[k] or values[n] > high[k]:
            return n
    return NONE


@njit(cache=True)
def start_step(actions, active, crashed, low, high, stopped):
    """The actions the cars apply, (E, A, 3): each AV's action clipped to the box, or
    ``stopped`` for AVs no longer in the episode; the AVs' crashed flags before the
    step, (E, A); and the flat index of the first non-finite action (NONE if all
    are finite, in which case the rest is valid)."""
    n_envs, n_avs = active.shape
    first_av = crashed.shape[1] - n_avs
    applied = np.empty((n_envs, n_avs, 3))
    crashed_before = np.empty((n_envs, n_avs), dtype=np.bool_)
    for e in range(n_envs):
        for a in range(n_avs):
            crashed_before[e, a] = crashed[e, first_av + a]
            for k in range(3):
                value = actions[e, a, k]
                if not np.isfinite(value):
                    return applied, crashed_before, (e * n_avs + a) * 3 + k
                clipped = min(max(value, low[k]), high[k])
                applied[e, a, k] = clipped if active[e, a] else stopped[k]
    return applied, crashed_before, NONE


@njit(cache=True)
def settle_step(
    s, was_active, crashed_before, applied, timed_out, lane_width_m, n_lanes, dt_s,
    reward_cfg, active, last_action, min_ttc_s, rss_violation_s,
):  # fmt: skip
    """After the simulator's step: per AV (arrays (E, A); the state ``s``, its
    :class:`~safeplan.sim.state.StateArrays`, holds the AVs in the last A slots) what
    ended its episode this step, the updated ``active``, ``last_action``,
    ``min_ttc_s`` and ``rss_violation_s`` (in place), and its weighted reward terms
    (N_TERMS, E, A) and own reward (their sum), zero once out of the episode.
    Returns (terms, own, crashed_now, off_road_now, arrived_now, terminated,
    truncated)."""
    crashed, off_road, arrived, ttc_s, y_m = s.crashed, s.off_road, s.arrived, s.ttc_s, s.y_m
    n_envs, n_avs = was_active.shape
    first_av = crashed.shape[1] - n_avs
    terms = np.empty((N_TERMS, n_envs, n_avs))
    own = np.empty((n_envs, n_avs))
    flags = np.zeros((5, n_envs, n_avs), dtype=np.bool_)
    row = np.empty(N_TERMS)
    for e in range(n_envs):
        for a in range(n_avs):
            i = first_av + a
            was = was_active[e, a]
            crashed_now = crashed[e, i] and not crashed_before[e, a] and was
            off_road_now = off_road[e, i] and was and not crashed_now
            arrived_now = arrived[e, i] and was and not crashed_now and not off_road_now
            terminated = crashed_now or off_road_now or arrived_now
            truncated = was and not terminated and timed_out[e]
            flags[0, e, a], flags[1, e, a], flags[2, e, a] = crashed_now, off_road_now, arrived_now
            flags[3, e, a], flags[4, e, a] = terminated, truncated
            active[e, a] = was and not terminated and not truncated
            for k in range(3):
                last_action[e, a, k] = applied[e, a, k] if was else 0.0
            if was and ttc_s[e, i] < min_ttc_s[e, a]:
                min_ttc_s[e, a] = ttc_s[e, i]
            rss_violation_s[e, a] += dt_s * (1.0 if s.rss_violation[e, i] and was else 0.0)

            lane = lane_index_one(y_m[e, i], lane_width_m, n_lanes)
            offset = y_m[e, i] - (lane + 0.5) * lane_width_m
            weighted_terms(
                row, s.vx_mps[e, i], crashed_now, s.delta_v_mps[e, i], ttc_s[e, i],
                s.headway_s[e, i], s.jerk_mps3[e, i], s.lateral_accel_mps2[e, i],
                abs(offset) / (0.5 * lane_width_m), off_road_now, arrived_now, was, reward_cfg,
            )  # fmt: skip
            total = 0.0
            for t in range(N_TERMS):
                terms[t, e, a] = row[t]
                total += row[t]
            own[e, a] = total
    return terms, own, flags[0], flags[1], flags[2], flags[3], flags[4]


@njit(cache=True)
def av_info(s, min_ttc_s, rss_violation_s):
    """The info arrays of every AV (E, A), the AVs last in the state ``s`` (its
    :class:`~safeplan.sim.state.StateArrays`), in three blocks by dtype: bool
    (collision, off_road, arrived), int (collisions, chain_collisions) and float
    (delta_v, injury_risk, min_ttc, rss_violation_s, time_of_arrival (inf: not
    arrived), |jerk|)."""
    crashed, arrived, impact_count = s.crashed, s.arrived, s.impact_count
    n_envs, n_avs = min_ttc_s.shape
    first_av = crashed.shape[1] - n_avs
    flags = np.empty((3, n_envs, n_avs), dtype=np.bool_)
    counts = np.empty((2, n_envs, n_avs), dtype=np.int64)
    values = np.empty((6, n_envs, n_avs))
    for e in range(n_envs):
        for a in range(n_avs):
            i = first_av + a
            flags[0, e, a], flags[1, e, a], flags[2, e, a] = (
                crashed[e, i],
                s.off_road[e, i],
                arrived[e, i],
            )
            counts[0, e, a] = impact_count[e]
            counts[1, e, a] = max(impact_count[e] - 1, 0)
            values[0, e, a] = s.delta_v_mps[e, i]
            values[1, e, a] = s.injury_risk[e, i]
            values[2, e, a] = min_ttc_s[e, a]
            values[3, e, a] = rss_violation_s[e, a]
            values[4, e, a] = s.arrival_time_s[e, i] if arrived[e, i] else np.inf
            values[5, e, a] = abs(s.jerk_mps3[e, i])
    return flags, counts, values
