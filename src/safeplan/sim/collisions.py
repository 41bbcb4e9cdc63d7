"""Collision detection over all pairs of each env, and plastic impacts.

Swept test: a step moves cars by up to a few metres, so overlap is tested not only
at the end of the step but at enough intermediate points (positions and headings
interpolated linearly) that no corner moves relative to the other box by more than
half the narrower car's width between two samples (translation plus rotation): a
crash cannot hide between samples, whatever the closing speed (60 m/s head-on
included), up to ``kernels.MAX_SWEEP_SAMPLES`` per pair and step.

Broad phase: vehicles are sorted by x per env; a pair can only touch if their x
distance is within the sum of their bounding radii plus how far they moved, so each
vehicle is paired only with those behind it up to the largest such reach (exact, and
cheap on a road where cars spread out along x). Narrow phase: the separating-axis
test of :mod:`safeplan.sim.geometry` on the remaining candidates only. Both are
compiled loops (:mod:`safeplan.sim.collision_kernels`).

Impacts: a new contact (a pair that touches during this step and did not at the
end of the previous one) is a perfectly plastic impact: both cars take their common
velocity ``(m_i v_i + m_j v_j) / (m_i + m_j)``, which conserves momentum exactly,
and each car's delta-v is ``m_other / (m_i + m_j) * |v_i - v_j|``. Both are then
crashed: they brake to a stop and stay on the road as obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from safeplan.sim import collision_kernels as kernels
from safeplan.sim.metrics import injury_risk_mais3
from safeplan.sim.neighbours import FAR_X_M
from safeplan.sim.state import SimState
from safeplan.sim.surroundings_kernels import front_to_back


@dataclass
class ImpactEvents:
    """Impacts, one entry each (1-D arrays of equal length)."""

    env: np.ndarray  # int
    time_s: np.ndarray  # end of the step in which it happened
    vehicle_a: np.ndarray  # int, the lower index of the pair
    vehicle_b: np.ndarray  # int
    closing_speed_mps: np.ndarray  # |v_a - v_b| just before the impact
    delta_v_a_mps: np.ndarray
    delta_v_b_mps: np.ndarray

    @staticmethod
    def empty() -> ImpactEvents:
        return _NO_IMPACTS

    @staticmethod
    def concatenate(parts: list[ImpactEvents]) -> ImpactEvents:
        if len(parts) == 1:
            return parts[0]
        return ImpactEvents(
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in fields(ImpactEvents)
            }
        )

    def __len__(self) -> int:
        return int(self.env.size)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


# the impacts of a step without any: shared (most steps have none), its arrays read-only
_INT, _FLOAT = np.int64, np.float64
_NO_IMPACTS = ImpactEvents(
    *(
        _read_only(np.zeros(0, dtype))
        for dtype in (_INT, _FLOAT, _INT, _INT, _FLOAT, _FLOAT, _FLOAT)
    )
)


@dataclass
class Pose:
    """Where the boxes were at the start of the move being tested, (E, V) each."""

    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray

    @staticmethod
    def of(state: SimState) -> Pose:
        return Pose(state.x_m.copy(), state.y_m.copy(), state.heading_rad.copy())


def candidate_pairs(state: SimState, before: Pose | None = None):
    """Pairs (env, i, j) of present vehicles, i < j, at least one of which moved
    since ``before``, whose swept bounding circles come within reach of each other."""
    pairs, _ = kernels.candidates(*_move(state, before), before is None)
    return pairs[:, 1], pairs[:, 3], pairs[:, 4]


def overlapping_pairs(state: SimState, before: Pose | None = None):
    """Pairs (env, i, j), i < j, at least one of which moved, whose boxes touch at
    the end of the move or at any sample of the swept move from ``before``; also
    returns whether each still touches at the end."""
    move = _move(state, before)
    pairs, _ = kernels.candidates(*move, before is None)
    hit, at_end = kernels.swept_overlaps(pairs, *move[:8])
    return pairs[hit, 1], pairs[hit, 3], pairs[hit, 4], at_end[hit]


def _move(state: SimState, before: Pose | None) -> tuple:
    """The kernels' description of the move from ``before`` (the current pose when
    None) to the current pose: poses, sizes, presence and each env's front-to-back
    order. Sorts by x and keeps the order in ``state.x_order`` (positions do not
    change again before the end-of-step refresh, which reuses it)."""
    start = Pose(state.x_m, state.y_m, state.heading_rad) if before is None else before
    present = state.present
    flat, slots = front_to_back(state.x_m, present, FAR_X_M)
    state.x_order[...] = flat  # in place: the kernels' view of the state holds it
    return (
        state.x_m, state.y_m, state.heading_rad, start.x_m, start.y_m, start.heading_rad,
        state.length_m, state.width_m, present, slots,
    )  # fmt: skip


def resolve_collisions(
    state: SimState, time_s: np.ndarray, before: Pose | None = None
) -> ImpactEvents:
    """Detect contacts during the move from ``before`` (or at the current positions),
    apply plastic impacts to new contacts and record them. ``time_s`` (E,) is the
    time at the end of the move.

    Contact memory: a pair in which neither box moved keeps its state; the pairs of
    a moved box are forgotten, then those touching at the end are set again."""
    pairs = kernels.new_contacts(*_move(state, before), state.in_contact, before is None)
    e, i, j = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    if e.size == 0:
        return ImpactEvents.empty()
    return _apply_impacts(state, e, i, j, time_s)


def _apply_impacts(state: SimState, e, i, j, time_s) -> ImpactEvents:
    """Plastic impacts for new contacts, in rounds so that each vehicle meets at most
    one partner per round (a three-car pile-up in one step resolves pair by pair,
    each pair conserving momentum)."""
    parts = []
    pending = np.ones(e.size, dtype=bool)
    while pending.any():
        chosen = _one_partner_each(state.num_vehicles, e, i, j, pending)
        parts.append(_plastic_impact(state, e[chosen], i[chosen], j[chosen], time_s))
        pending &= ~chosen
    return ImpactEvents.concatenate(parts)


def _one_partner_each(num_vehicles: int, e, i, j, pending) -> np.ndarray:
    """Mask of pending pairs such that no vehicle appears twice (greedy, in order)."""
    chosen = np.zeros(e.size, dtype=bool)
    used: set[int] = set()
    for k in np.flatnonzero(pending):  # loops over this step's new impacts only
        a, b = int(e[k] * num_vehicles + i[k]), int(e[k] * num_vehicles + j[k])
        if a not in used and b not in used:
            chosen[k] = True
            used.update((a, b))
    return chosen


def _plastic_impact(state: SimState, e, i, j, time_s) -> ImpactEvents:
    m_i, m_j = state.mass_kg[e, i], state.mass_kg[e, j]
    vx_i, vy_i = state.vx_mps[e, i], state.vy_mps[e, i]
    vx_j, vy_j = state.vx_mps[e, j], state.vy_mps[e, j]
    total = m_i + m_j
    vx_c = (m_i * vx_i + m_j * vx_j) / total
    vy_c = (m_i * vy_i + m_j * vy_j) / total
    speed_c = np.sqrt(vx_c**2 + vy_c**2)
    closing = np.sqrt((vx_i - vx_j) ** 2 + (vy_i - vy_j) ** 2)
    dv_i = m_j / total * closing
    dv_j = m_i / total * closing
    for idx, dv in ((i, dv_i), (j, dv_j)):
        state.vx_mps[e, idx] = vx_c
        state.vy_mps[e, idx] = vy_c
        state.speed_mps[e, idx] = speed_c
        state.course_rad[e, idx] = np.where(
            speed_c > 1e-9, np.arctan2(vy_c, vx_c), state.course_rad[e, idx]
        )
        first = ~state.crashed[e, idx]
        state.crash_time_s[e, idx] = np.where(first, time_s[e], state.crash_time_s[e, idx])
        state.crashed[e, idx] = True
        state.yaw_rate_radps[e, idx] = 0.0
        state.n_impacts[e, idx] += 1
        state.delta_v_mps[e, idx] = np.maximum(state.delta_v_mps[e, idx], dv)
        # combined risk of several impacts: 1 - prod(1 - p_k)
        risk = injury_risk_mais3(dv)
        state.injury_risk[e, idx] = 1.0 - (1.0 - state.injury_risk[e, idx]) * (1.0 - risk)
    np.add.at(state.impact_count, e, 1)
    return ImpactEvents(
        env=e.copy(),
        time_s=time_s[e].copy(),
        vehicle_a=i.copy(),
        vehicle_b=j.copy(),
        closing_speed_mps=closing,
        delta_v_a_mps=dv_i,
        delta_v_b_mps=dv_j,
    )
