"""Run batches of scenario episodes with a simple scripted AV behaviour and
summarize what happened: the project's main job until learned policies exist.

AV behaviours here are reflexes for the simulator demo, not baselines:
``no-op`` (no throttle, no brake, straight: the car coasts) and ``cw-brake``
(full brake as soon as a collision warning is received or TTC < 2 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safeplan.errors import ConfigError
from safeplan.experiments.tables import aligned
from safeplan.sim import SimParams, Simulator

AV_BEHAVIOURS = ("no-op", "cw-brake")
CW_BRAKE_TTC_S = 2.0


def av_action(behaviour: str, sim: Simulator) -> np.ndarray:
    """(E, n_avs, 3) actions of the scripted AV behaviour."""
    state = sim.state
    action = np.zeros((state.num_envs, state.n_avs, 3))
    if behaviour == "cw-brake":
        av = slice(state.num_vehicles - state.n_avs, None)
        alarm = state.cw_received[:, av] | (state.ttc_s[:, av] < CW_BRAKE_TTC_S)
        action[..., 2] = alarm.astype(np.float64)
    return action


@dataclass
class EpisodeOutcomes:
    """Per-episode outcomes of a batch (arrays of length episodes)."""

    impacts: np.ndarray  # impacts in the episode (all vehicles)
    av_crashed: np.ndarray  # bool: some AV took part in an impact
    av_delta_v_mps: np.ndarray  # largest AV delta-v (0 if none)
    av_injury_risk: np.ndarray  # largest AV P(MAIS3+) (0 if none)
    av_min_ttc_s: np.ndarray  # smallest TTC of any AV over the episode (capped)
    av_arrived: np.ndarray  # fraction of AVs that reached the road's end
    wall_s: float


MAX_EPISODES = 100_000  # env copies one batch holds at once


def run_episodes(
    scenario: str,
    episodes: int,
    seed: int,
    behaviour: str = "no-op",
    params: SimParams | None = None,
    **fields,
) -> EpisodeOutcomes:
    """One batched run: ``episodes`` env copies stepped until each one's time limit."""
    import time

    from safeplan.sim.params import check_range

    check_range("simulate", "episodes", episodes, 1, MAX_EPISODES)

    if behaviour not in AV_BEHAVIOURS:
        raise ConfigError(f"unknown AV behaviour {behaviour!r}; valid: {', '.join(AV_BEHAVIOURS)}")
    start = time.perf_counter()
    sim = Simulator(scenario, num_envs=episodes, params=params, seed=seed, **fields)
    state = sim.state
    av = slice(state.num_vehicles - state.n_avs, None)
    min_ttc = state.ttc_s[:, av].min(axis=1, initial=math.inf)
    snapshot = None
    recorded = np.zeros(episodes, dtype=bool)
    while not recorded.all():
        sim.step(av_action(behaviour, sim))
        min_ttc = np.where(
            recorded, min_ttc, np.minimum(min_ttc, state.ttc_s[:, av].min(axis=1, initial=math.inf))
        )
        newly = sim.done & ~recorded
        if snapshot is None:
            snapshot = state.copy()
        if newly.any():
            snapshot.assign(newly, state.select(newly))
            recorded |= newly
    assert snapshot is not None
    av_part = slice(snapshot.num_vehicles - snapshot.n_avs, None)
    n_avs = max(snapshot.n_avs, 1)
    return EpisodeOutcomes(
        impacts=snapshot.impact_count.astype(np.float64),
        av_crashed=snapshot.crashed[:, av_part].any(axis=1),
        av_delta_v_mps=snapshot.delta_v_mps[:, av_part].max(axis=1, initial=0.0),
        av_injury_risk=snapshot.injury_risk[:, av_part].max(axis=1, initial=0.0),
        av_min_ttc_s=np.minimum(min_ttc, sim.params.ttc_cap_s),
        av_arrived=snapshot.arrived[:, av_part].sum(axis=1) / n_avs,
        wall_s=time.perf_counter() - start,
    )


def summary_row(outcomes: EpisodeOutcomes) -> dict[str, float]:
    crashed = outcomes.av_crashed
    chain = np.maximum(outcomes.impacts - 1.0, 0.0)
    return {
        "episodes": float(outcomes.impacts.size),
        "first_collision_rate": float((outcomes.impacts > 0).mean()),
        "av_collision_rate": float(crashed.mean()),
        "impacts_per_episode": float(outcomes.impacts.mean()),
        "chain_collisions": float(chain.mean()),
        "av_delta_v_mps": float(outcomes.av_delta_v_mps[crashed].mean()) if crashed.any() else 0.0,
        "av_injury_risk": float(outcomes.av_injury_risk[crashed].mean()) if crashed.any() else 0.0,
        "av_min_ttc_median_s": float(np.median(outcomes.av_min_ttc_s)),
        "av_arrival_rate": float(outcomes.av_arrived.mean()),
        "wall_s": outcomes.wall_s,
    }


COLUMNS = (
    ("first_collision_rate", "any crash", "{:.2f}"),
    ("av_collision_rate", "AV crash", "{:.2f}"),
    ("impacts_per_episode", "impacts/ep", "{:.2f}"),
    ("chain_collisions", "chain/ep", "{:.2f}"),
    ("av_delta_v_mps", "AV dv m/s", "{:.1f}"),
    ("av_injury_risk", "AV MAIS3+", "{:.3f}"),
    ("av_min_ttc_median_s", "min TTC s", "{:.2f}"),
    ("av_arrival_rate", "arrived", "{:.2f}"),
)


def format_table(rows: list[tuple[str, str, dict[str, float]]]) -> str:
    """Rows of (scenario, behaviour, summary) as an aligned text table."""
    header = ["scenario", "AV", *(title for _, title, _ in COLUMNS)]
    body = [
        [scenario, behaviour, *(fmt.format(summary[key]) for key, _, fmt in COLUMNS)]
        for scenario, behaviour, summary in rows
    ]
    return aligned(header, body, left_columns=2)
