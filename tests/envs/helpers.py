"""Environment cores over hand-built situations."""

from __future__ import annotations

import numpy as np

from safeplan.envs import EmergencyCore, EnvConfig
from safeplan.sim import SimParams
from tests.sim.helpers import line_up


def core_with(
    x_m: list[float],
    speed_mps: list[float],
    lanes: list[int] | None = None,
    n_avs: int = 1,
    mode: str = "cooperative",
    time_limit_s: float = 30.0,
    params: SimParams | None = None,
    **reward,
) -> EmergencyCore:
    """A core whose single env copy holds exactly these vehicles (last n_avs are AVs)."""
    from safeplan.envs import RewardConfig

    params = params or SimParams()
    config = EnvConfig.make(
        "sudden-slowdown", mode=mode, params=params, reward=RewardConfig(**reward),
        n_cvs=max(len(x_m) - n_avs, 1), n_avs=n_avs, brake_decel=0.0, lane=0,
    )  # fmt: skip
    core = EmergencyCore(config, num_envs=1, seed=0)
    state = line_up(x_m, speed_mps, lanes=lanes, n_avs=n_avs, params=params)
    state.time_limit_s[:] = time_limit_s
    core.sim.state = state
    core._start_episode(np.ones(1, dtype=bool))
    return core


def act(core: EmergencyCore, action=(0.0, 0.0, 0.0)):
    """One step with every AV taking ``action``."""
    actions = np.broadcast_to(np.asarray(action, dtype=np.float64), (1, core.n_avs, 3)).copy()
    return core.step(actions)
