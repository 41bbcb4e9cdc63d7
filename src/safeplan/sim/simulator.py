"""``Simulator``: a scenario, its parameters, one random generator per env copy, and
the batched state; the convenient way to run the pure step function."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from safeplan.errors import ConfigError
from safeplan.sim.collisions import ImpactEvents
from safeplan.sim.params import SimParams
from safeplan.sim.scenarios import Mixed, Scenario, make_scenario
from safeplan.sim.state import SimState
from safeplan.sim.step import advance, step


def env_generators(seed: int | Sequence[int] | None, num_envs: int) -> list[np.random.Generator]:
    """One generator per env copy. An int seed ``s`` gives copy ``e`` the seed ``s + e``
    (Gymnasium's vector-env convention), so copy ``e`` of a batch and a single env
    seeded ``s + e`` draw the same numbers. ``None`` draws fresh entropy."""
    if seed is None:
        root = np.random.SeedSequence()
        return [np.random.default_rng(s) for s in root.spawn(num_envs)]
    if isinstance(seed, (int, np.integer)):
        seeds = [int(seed) + e for e in range(num_envs)]
    else:
        seeds = [int(s) for s in seed]
        if len(seeds) != num_envs:
            raise ConfigError(f"seed: need one seed per env copy ({num_envs}), got {len(seeds)}")
    if any(s < 0 for s in seeds):
        raise ConfigError(f"seed: must be non-negative, got {seed!r}")
    return [np.random.default_rng(s) for s in seeds]


class Simulator:
    """Batched emergency simulation of ``num_envs`` copies of one scenario.

    >>> sim = Simulator("sudden-slowdown", num_envs=4, seed=0, n_cvs=3)
    >>> events = sim.step(np.zeros((4, sim.state.n_avs, 3)))
    """

    def __init__(
        self,
        scenario: Scenario | Mixed | str,
        num_envs: int = 1,
        params: SimParams | None = None,
        seed: int | Sequence[int] | None = None,
        **fields: Any,
    ):
        if isinstance(scenario, str):
            scenario = make_scenario(scenario, **fields)
        elif fields:
            raise ConfigError("Simulator: give fields only with a scenario name")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ConfigError(f"num_envs: must be a whole number >= 1, got {num_envs!r}")
        self.scenario = scenario
        self.params = params if params is not None else SimParams()
        self.num_envs = int(num_envs)
        self.rngs = env_generators(seed, self.num_envs)
        self.state = self._build(self.rngs)
        self._next: SimState | None = None  # next episodes drawn ahead (see _draw_next)
        self._next_ready = np.zeros(self.num_envs, dtype=bool)
        self._rng_before_next: dict[int, dict] = {}

    def _build(self, rngs: list[np.random.Generator]) -> SimState:
        return self.scenario.build(rngs, self.params)  # complete, surroundings included

    def reset(
        self, seed: int | Sequence[int] | None = None, env_mask: np.ndarray | None = None
    ) -> SimState:
        """Start new episodes: all copies, or those where ``env_mask`` is True (their
        generators continue their streams unless a seed is given)."""
        if env_mask is None:
            if seed is not None:
                self.rngs = env_generators(seed, self.num_envs)
                self._drop_next()
            if not self._next_ready.any():
                self.state = self._build(self.rngs)
                return self.state
            env_mask = np.ones(self.num_envs, dtype=bool)  # use the episodes drawn ahead
        env_mask = np.asarray(env_mask, dtype=bool)
        ids = np.flatnonzero(env_mask)
        if seed is not None:  # copy e still gets seed s + e (or seed[e])
            fresh = env_generators(seed, self.num_envs)
            for e in ids:
                self.rngs[e] = fresh[e]
            self._next_ready[ids] = False
        if ids.size:
            if not self._next_ready[ids].all():
                self._draw_next()
            self.state.copy_rows(ids, self._next)
            self._next_ready[ids] = False
        return self.state

    # Partial resets build their episodes ahead, for every copy that needs one at
    # once: one build has a fixed cost of ~100 NumPy calls, and a vector env resets a
    # few copies nearly every step. Copy e's next episode is drawn from its own
    # generator either way (nothing else draws from it), so the numbers are the same
    # as building on demand; ``rng_states`` reports each stream as it was before the
    # episode drawn ahead, so snapshots do not depend on this cache.
    def _draw_next(self) -> None:
        todo = np.flatnonzero(~self._next_ready)
        self._rng_before_next.update({int(e): self.rngs[e].bit_generator.state for e in todo})
        built = self._build([self.rngs[e] for e in todo])
        if self._next is None:
            self._next = self.state.copy()
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[todo] = True
        self._next.assign(mask, built)
        self._next_ready[todo] = True

    def _drop_next(self) -> None:
        self._next_ready[:] = False
        self._rng_before_next.clear()

    def rng_states(self) -> list[dict]:
        """Each copy's generator state, not counting an episode drawn ahead."""
        return [
            self._rng_before_next[e] if self._next_ready[e] else rng.bit_generator.state
            for e, rng in enumerate(self.rngs)
        ]

    def set_rng_states(self, states: list[dict]) -> None:
        """Restore ``rng_states``; episodes drawn ahead are dropped (drawn again)."""
        if len(states) != self.num_envs:
            raise ValueError(f"{len(states)} generator states for {self.num_envs} env copies")
        for rng, value in zip(self.rngs, states, strict=True):
            rng.bit_generator.state = value
        self._drop_next()

    def step(self, av_action: np.ndarray) -> ImpactEvents:
        """Advance all copies one decision step; ``av_action`` is (num_envs, n_avs, 3)."""
        return step(self.state, av_action, self.params)

    def advance(self, av_action: np.ndarray) -> ImpactEvents:
        """``step`` for an action already checked and clipped by
        :func:`safeplan.sim.step.checked_av_action` (the env layer checks its own)."""
        return advance(self.state, av_action, self.params)

    @property
    def done(self) -> np.ndarray:
        """(E,) copies whose scenario time limit has passed."""
        return self.state.time_s >= self.state.time_limit_s - 1e-9
