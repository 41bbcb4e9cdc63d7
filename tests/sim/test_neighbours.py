"""The vectorized neighbour searches against plain pair-by-pair loops.

States come from running the simulator with random (partly wild) steering, so
they hold lane changes, boxes across lane lines, crashed and absent vehicles.
"""

from __future__ import annotations

import numpy as np
import pytest

from safeplan.sim import RoadParams, SimParams, Simulator
from safeplan.sim.collisions import Pose, candidate_pairs
from safeplan.sim.neighbours import (
    box_half_extent_y,
    collision_warnings,
    find_leaders,
    lane_span,
    x_order,
)
from safeplan.sim.state import NO_VEHICLE

PARAMS = SimParams(road=RoadParams(length_m=3000.0))


def random_states(scenario: str, num_envs: int, n_cvs: int, steps: int, seed: int):
    """Yields the simulator (its state after each step) under random actions."""
    sim = Simulator(
        scenario, num_envs=num_envs, params=PARAMS, seed=seed, n_cvs=n_cvs, n_avs=2, duration=1e3
    )
    sim.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        sim.step(rng.uniform([-0.6, 0.0, 0.0], [0.6, 1.0, 1.0], (num_envs, 2, 3)))
        yield sim


def loop_leaders(state) -> np.ndarray:
    """Nearest present vehicle ahead whose lane span overlaps, pair by pair."""
    low, high = lane_span(state, PARAMS.road)
    leader = np.full(state.x_m.shape, NO_VEHICLE)
    for e in range(state.num_envs):
        for v in range(state.num_vehicles):
            best = None
            for u in range(state.num_vehicles):
                shares = low[e, u] <= high[e, v] and low[e, v] <= high[e, u]
                ahead = state.x_m[e, u] > state.x_m[e, v]
                if u != v and state.present[e, u] and shares and ahead:
                    if best is None or state.x_m[e, u] < state.x_m[e, best]:
                        best = u
            if state.present[e, v] and best is not None:
                leader[e, v] = best
    return leader


CASES = [("mixed", 6, 10, 0), ("sudden-lane-change", 4, 6, 1), ("stalled-vehicle", 3, 3, 2)]


@pytest.mark.parametrize("scenario,num_envs,n_cvs,seed", CASES)
def test_leaders_match_the_pairwise_loop(scenario, num_envs, n_cvs, seed):
    checked_with_leader = 0
    for k, sim in enumerate(random_states(scenario, num_envs, n_cvs, steps=120, seed=seed)):
        if k % 10:
            continue
        state = sim.state
        found = find_leaders(state, PARAMS.road, x_order(state), box_half_extent_y(state))
        np.testing.assert_array_equal(found, loop_leaders(state))
        checked_with_leader += int((found != NO_VEHICLE).sum())
    assert checked_with_leader > 0


def loop_warnings(state, v2v):
    """Nearest sender ahead, heard within the range, pair by pair."""
    sender = (state.accel_mps2 < -v2v.cw_decel_threshold_mps2) | (
        state.ttc_s < v2v.cw_ttc_threshold_s
    )
    sender = (sender | state.crashed) & state.present
    received = np.zeros(state.x_m.shape, dtype=bool)
    range_m = np.zeros(state.x_m.shape)
    for e in range(state.num_envs):
        for v in range(state.num_vehicles):
            ahead = [
                u
                for u in range(state.num_vehicles)
                if sender[e, u] and state.present[e, u] and state.x_m[e, u] > state.x_m[e, v]
            ]
            if not ahead or not state.present[e, v]:
                continue
            u = min(ahead, key=lambda w: state.x_m[e, w])
            dist = np.hypot(state.x_m[e, u] - state.x_m[e, v], state.y_m[e, u] - state.y_m[e, v])
            if dist <= v2v.comm_range_m:
                received[e, v], range_m[e, v] = True, dist
    return sender, received, range_m


@pytest.mark.parametrize("scenario,num_envs,n_cvs,seed", CASES)
def test_collision_warnings_match_the_pairwise_loop(scenario, num_envs, n_cvs, seed):
    heard = 0
    for k, sim in enumerate(random_states(scenario, num_envs, n_cvs, steps=120, seed=seed)):
        if k % 10:
            continue
        state = sim.state
        got = collision_warnings(state, PARAMS.v2v, x_order(state))
        want = loop_warnings(state, PARAMS.v2v)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-9)
        heard += int(got[1].sum())
    assert heard > 0


@pytest.mark.parametrize("scenario,num_envs,n_cvs,seed", CASES)
def test_broad_phase_finds_every_close_pair(scenario, num_envs, n_cvs, seed):
    """Every pair of present vehicles, at least one moved, whose swept bounding
    circles come within reach: exactly the broad phase's candidates."""
    found_any = 0
    for sim in random_states(scenario, num_envs, n_cvs, steps=60, seed=seed):
        state = sim.state
        # a move from a shifted pose: some cars moved a lot, some not at all
        rng = np.random.default_rng(found_any)
        shift = rng.normal(0.0, 15.0, state.x_m.shape) * (rng.random(state.x_m.shape) < 0.5)
        before = Pose(state.x_m - shift, state.y_m.copy(), state.heading_rad.copy())
        e, i, j = candidate_pairs(state, before)
        pairs = list(zip(e.tolist(), i.tolist(), j.tolist(), strict=True))
        got = set(pairs)
        assert len(got) == len(pairs), "a pair reported twice"
        radius = 0.5 * np.hypot(state.length_m, state.width_m)
        reach = radius + np.abs(shift)
        want = set()
        for env in range(state.num_envs):
            for a in range(state.num_vehicles):
                for b in range(a + 1, state.num_vehicles):
                    both = state.present[env, a] and state.present[env, b]
                    moved = shift[env, a] != 0.0 or shift[env, b] != 0.0
                    dist = np.hypot(
                        state.x_m[env, a] - state.x_m[env, b], state.y_m[env, a] - state.y_m[env, b]
                    )
                    if both and moved and dist <= reach[env, a] + reach[env, b]:
                        want.add((env, a, b))
        assert got == want
        found_any += len(got)
    assert found_any > 0
