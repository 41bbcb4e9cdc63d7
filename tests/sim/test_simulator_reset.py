"""Partial resets draw the next episodes ahead, in one build for every copy that needs
one; the episodes must be exactly those built on demand, and generator snapshots must
not depend on what was drawn ahead."""

from __future__ import annotations

import dataclasses

import numpy as np

from safeplan.sim import SimParams, Simulator

MASKS = [
    [1, 0, 0, 1, 0, 0],
    [1, 0, 0, 0, 0, 0],  # copy 0 again: its episode drawn ahead is used, then redrawn
    [0, 1, 1, 1, 1, 1],
    [1, 1, 0, 0, 0, 1],
    [0, 0, 0, 0, 0, 0],
]


def assert_same_state(a, b) -> None:
    for f in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


def build_on_demand(sim: Simulator, mask: np.ndarray) -> None:
    """What a partial reset did before episodes were drawn ahead."""
    ids = np.flatnonzero(mask)
    if ids.size:
        sim.state.assign(mask, sim.scenario.build([sim.rngs[e] for e in ids], sim.params))


def test_partial_resets_give_the_episodes_built_on_demand():
    ahead = Simulator("mixed", num_envs=6, params=SimParams(), seed=7)
    demand = Simulator("mixed", num_envs=6, params=SimParams(), seed=7)
    actions = np.zeros((6, 1, 3))
    for mask in map(lambda m: np.array(m, dtype=bool), MASKS * 2):
        ahead.step(actions)
        demand.step(actions)
        ahead.reset(env_mask=mask)
        build_on_demand(demand, mask)
        assert_same_state(ahead.state, demand.state)
    # a full reset uses the episodes drawn ahead too
    ahead.reset()
    build_on_demand(demand, np.ones(6, dtype=bool))
    assert_same_state(ahead.state, demand.state)


def test_generator_snapshot_ignores_episodes_drawn_ahead():
    sim = Simulator("sudden-slowdown", num_envs=6, params=SimParams(), seed=3)
    for mask in MASKS[:2]:
        sim.reset(env_mask=np.array(mask, dtype=bool))
    assert sim._next_ready.any()  # some copies hold an episode drawn ahead
    saved_state, saved_rngs = sim.state.copy(), sim.rng_states()

    restored = Simulator("sudden-slowdown", num_envs=6, params=SimParams(), seed=99)
    restored.state = saved_state
    restored.set_rng_states(saved_rngs)
    for mask in MASKS[2:]:
        sim.reset(env_mask=np.array(mask, dtype=bool))
        restored.reset(env_mask=np.array(mask, dtype=bool))
        assert_same_state(sim.state, restored.state)


def test_reset_with_a_seed_forgets_episodes_drawn_ahead():
    sim = Simulator("sudden-slowdown", num_envs=3, params=SimParams(), seed=0)
    sim.reset(env_mask=np.array([True, False, True]))
    sim.reset(seed=5, env_mask=np.array([True, True, True]))
    fresh = Simulator("sudden-slowdown", num_envs=3, params=SimParams(), seed=5)
    assert_same_state(sim.state, fresh.state)
