"""Outside check: Stable-Baselines3 trains on the Gymnasium env without complaint."""

import gymnasium as gym
import pytest

import safeplan  # noqa: F401  (registers the ids)

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_check_env_passes():
    """SB3's checker raises on an env that breaks its API; with ``warn=True`` it also
    warns about what it advises against. The one warning expected: the action box is
    the paper's [steer, throttle, brake], not a symmetric [-1, 1]^3 (docs/decisions.md)."""
    import warnings

    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("safeplan/SuddenSlowdown-v0").unwrapped, warn=True)
    messages = [str(w.message) for w in caught if "stable_baselines3" in w.filename]
    unexpected = [m for m in messages if "symmetric and normalized Box action space" not in m]
    assert not unexpected, unexpected


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["PPO", "DDPG"])
def test_sb3_learns_a_few_steps(algo):
    import torch
    from benchmarks.sb3_long2018 import silent_logger

    torch.set_num_threads(1)
    env = gym.make("safeplan/SuddenSlowdown-v0")
    cls = getattr(sb3, algo)
    kwargs = {"n_steps": 128, "batch_size": 64} if algo == "PPO" else {"learning_starts": 100}
    model = cls("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    model.set_logger(silent_logger())
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=500)
    assert model.num_timesteps >= 500
    # it trained on what the env gave it: the weights moved and stay finite, and the
    # policy's actions lie in the env's action box
    after = list(model.policy.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    assert all(torch.isfinite(p).all() for p in after)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(env.action_space.dtype))
