"""Outside check: Stable-Baselines3 trains on the Gymnasium env without complaint."""

import gymnasium as gym
import pytest

import safeplan  # noqa: F401  (registers the ids)

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_check_env_passes():
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make("safeplan/SuddenSlowdown-v0").unwrapped, warn=True)


@pytest.mark.parametrize("algo", ["PPO", "DDPG"])
def test_sb3_learns_a_few_steps(algo):
    import torch

    torch.set_num_threads(1)
    env = gym.make("safeplan/SuddenSlowdown-v0")
    cls = getattr(sb3, algo)
    kwargs = {"n_steps": 128, "batch_size": 64} if algo == "PPO" else {"learning_starts": 100}
    model = cls("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=500)
    assert model.num_timesteps >= 500
