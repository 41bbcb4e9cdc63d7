"""Gymnasium ids, registered on ``import safeplan``."""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "safeplan/SuddenSlowdown-v0": "sudden-slowdown",
    "safeplan/SuddenLaneChange-v0": "sudden-lane-change",
    "safeplan/StalledVehicle-v0": "stalled-vehicle",
    "safeplan/Mixed-v0": "mixed",
}


def register_envs() -> None:
    for env_id, scenario in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="safeplan.envs.gym_env:EmergencyEnv",
            vector_entry_point="safeplan.envs.vector_env:EmergencyVectorEnv",
            kwargs={"scenario": scenario},
            disable_env_checker=False,
        )
