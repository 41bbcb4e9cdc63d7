"""The kernels see a state through ``state.arrays``, one structref over its fields.
A step must write into the state's own arrays (so the view stays valid and is built
once), and a field bound to a new array must reach the kernels all the same."""

from __future__ import annotations

import dataclasses

import numpy as np

from safeplan.sim import SimParams, SimState, Simulator, step

PARAMS = SimParams()


def _stepped(sim: Simulator, steps: int) -> None:
    action = np.zeros((sim.state.num_envs, sim.state.n_avs, 3))
    for _ in range(steps):
        sim.step(action)


def test_a_step_writes_into_the_states_own_arrays():
    sim = Simulator("mixed", num_envs=3, params=PARAMS, seed=3)
    before = {f.name: getattr(sim.state, f.name) for f in dataclasses.fields(SimState)}
    view = sim.state.arrays
    _stepped(sim, 40)
    rebound = [name for name, array in before.items() if getattr(sim.state, name) is not array]
    assert rebound == []
    assert sim.state.arrays is view
    assert sim.state.time_s[0] > 0.0  # it did move


def test_a_rebound_field_reaches_the_kernels():
    """Two copies of one state; in one, x is bound to a new array of the same values
    after its view was built. Both must step alike, and the rebound one must move
    its new array."""
    sim = Simulator("sudden-slowdown", num_envs=2, params=PARAMS, seed=5)
    kept, rebound = sim.state.copy(), sim.state.copy()
    action = np.zeros((2, kept.n_avs, 3))
    step(kept, action, PARAMS)
    step(rebound, action, PARAMS)
    new_x = rebound.x_m.copy()
    rebound.x_m = new_x
    for _ in range(30):
        step(kept, action, PARAMS)
        step(rebound, action, PARAMS)
    assert rebound.x_m is new_x
    for f in dataclasses.fields(SimState):
        np.testing.assert_array_equal(getattr(kept, f.name), getattr(rebound, f.name))
