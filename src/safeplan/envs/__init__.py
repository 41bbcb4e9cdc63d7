"""safeplan.envs: Gymnasium, PettingZoo and batched vector views over the simulator.

All three wrap :class:`safeplan.envs.core.EmergencyCore`; see ``observation.py`` for
the observation layout and ``reward.py`` for the reward terms and modes.
"""

from safeplan.envs.core import INFO_KEYS, EmergencyCore, EnvConfig
from safeplan.envs.gym_env import EmergencyEnv
from safeplan.envs.observation import EGO_FIELDS, NEIGHBOUR_FIELDS, obs_dim
from safeplan.envs.parallel_env import EmergencyParallelEnv, parallel_env
from safeplan.envs.registration import ENV_IDS, register_envs
from safeplan.envs.reward import MODES, REWARD_TERMS, RewardConfig
from safeplan.envs.vector_env import BatchedEmergencyEnv, EmergencyVectorEnv

__all__ = [
    "EGO_FIELDS",
    "ENV_IDS",
    "INFO_KEYS",
    "MODES",
    "NEIGHBOUR_FIELDS",
    "REWARD_TERMS",
    "BatchedEmergencyEnv",
    "EmergencyCore",
    "EmergencyEnv",
    "EmergencyParallelEnv",
    "EmergencyVectorEnv",
    "EnvConfig",
    "RewardConfig",
    "obs_dim",
    "parallel_env",
    "register_envs",
]
