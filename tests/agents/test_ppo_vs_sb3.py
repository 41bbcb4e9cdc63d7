"""safeplan's PPO (``agents.ppo``) against SB3's, the one it must equal per seed
(``benchmarks/sb3_long2018.py`` trains with SB3's ``PPO`` itself): initial weights and
action noise bit for bit, the first rollout and one update to float tolerance, a
run's outputs in the same shape, and the plain actor acting as SB3's policy does."""

import numpy as np
import pytest
import torch
from benchmarks import sb3_long2018
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import obs_as_tensor
from torch import nn

from safeplan.agents import long2018
from safeplan.agents.cpu import configure_cpu
from safeplan.agents.long2018 import Long2018Config, Long2018Policy, save_long2018
from safeplan.agents.ppo import SeedBatchedLong2018, _flatten, train_long2018
from safeplan.envs import EnvConfig

SMALL = Long2018Config(rollout_steps=64, batch_size=16, n_epochs=2, hidden=(32, 16))
ENV = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=1)
SEEDS = [0, 3]
ENVS_PER_SEED = 2


class _Never(BaseCallback):
    def _on_step(self) -> bool:
        return True


def sb3_model(seed: int):
    """SB3's PPO for ``seed`` as ``train_sb3_long2018`` builds it for stage 1, with its
    first rollout collected; the caller's torch RNG is left as it was."""
    (stage1, *_rest) = long2018.stage_plan(ENV, SMALL, 40, seed)
    adapter = sb3_long2018.AVVecEnv(stage1.env_config, ENVS_PER_SEED, stage1.env_seed_base,
                                SMALL.reward, 0)  # fmt: skip
    configure_cpu()  # as train_sb3_long2018 builds its PPO: on one thread
    with torch.random.fork_rng(devices=[]):
        model = sb3_long2018.make_ppo(adapter, SMALL, seed, stage1.learning_rate)
        model.rollout_buffer.rng = np.random.default_rng(seed)
        model.rollout_buffer.live_env = adapter
        rng_after_init = torch.get_rng_state()
        model._setup_learn(10**9, _Never())
        callback = _Never()
        callback.init_callback(model)
        model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    return model, rng_after_init


@pytest.fixture(scope="module")
def models():
    return {seed: sb3_model(seed) for seed in SEEDS}


def test_initial_weights_and_noise_stream_are_sb3s_bit_for_bit(models):
    trainer = SeedBatchedLong2018(ENV, SEEDS, 40, SMALL, ENVS_PER_SEED)
    for row, seed in enumerate(SEEDS):
        model, rng_after_init = models[seed]
        ours = trainer.policy_state(row)
        for name, param in model.policy.named_parameters():
            assert torch.equal(ours[name], param.detach()), name
        assert torch.equal(trainer.runs[row].action_gen.get_state(), rng_after_init)


def test_first_rollout_matches_sb3(models):
    trainer = SeedBatchedLong2018(ENV, SEEDS, 40, SMALL, ENVS_PER_SEED)
    buffer = trainer._collect(list(range(len(SEEDS))))
    for row, seed in enumerate(SEEDS):
        sb3 = models[seed][0].rollout_buffer
        np.testing.assert_array_equal(buffer["obs"][row, 0], sb3.observations[0])
        np.testing.assert_allclose(buffer["actions"][row], sb3.actions, atol=1e-5)
        np.testing.assert_allclose(buffer["values"][row], sb3.values, atol=1e-5)
        np.testing.assert_allclose(buffer["log_probs"][row], sb3.log_probs, atol=1e-4)
        np.testing.assert_allclose(buffer["rewards"][row], sb3.rewards, atol=1e-5)
        np.testing.assert_array_equal(buffer["episode_starts"][row], sb3.episode_starts)
        np.testing.assert_array_equal(buffer["live"][row], sb3.live)
        assert buffer["live"][row].any() and not buffer["live"][row].all()


def test_one_update_on_sb3s_rollout_matches_sb3s_update():
    """SB3's rollout fed to both updates: the same minibatches (same permutations),
    the same clipped loss, clipping, Adam; weights agree to float tolerance."""
    seed = 3
    model, _ = sb3_model(seed)
    rb = model.rollout_buffer
    with torch.no_grad():
        last_values = model.policy.predict_values(obs_as_tensor(model._last_obs, "cpu"))
    buffer = {
        "obs": rb.observations, "actions": rb.actions, "rewards": rb.rewards,
        "episode_starts": rb.episode_starts, "values": rb.values, "log_probs": rb.log_probs,
        "live": rb.live, "last_values": last_values.numpy().reshape(-1),
        "last_dones": np.asarray(model._last_episode_starts),
    }  # fmt: skip
    buffer = {key: np.array(value)[None] for key, value in buffer.items()}
    trainer = SeedBatchedLong2018(ENV, [seed], 40, SMALL, ENVS_PER_SEED)
    data = _flatten(buffer, SMALL)
    np.testing.assert_allclose(
        data["advantages"][0].numpy(), rb.swap_and_flatten(rb.advantages).reshape(-1), atol=1e-5
    )
    trainer._learn(buffer, [0], [0])
    with torch.random.fork_rng(devices=[]):
        model.train()
    ours, initial = trainer.policy_state(0), trainer_initial(seed)
    moved = 0.0
    for name, param in model.policy.named_parameters():
        np.testing.assert_allclose(
            ours[name].numpy(), param.detach().numpy(), atol=2e-5, err_msg=name
        )
        moved = max(moved, float((ours[name] - initial[name]).abs().max()))
    assert moved > 1e-3  # the update did move the weights: the match is not trivial
    assert trainer.optimizer.steps(0) == model.policy.optimizer.state_dict()["state"][0]["step"]


def trainer_initial(seed: int) -> dict:
    trainer = SeedBatchedLong2018(ENV, [seed], 40, SMALL, ENVS_PER_SEED)
    return trainer.policy_state(0)


@pytest.fixture(scope="module")
def trained():
    return train_long2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)


def test_a_run_gives_what_sb3s_ppo_gives_per_seed(trained, tmp_path):
    sb3_state, sb3_records = sb3_long2018.train_sb3_long2018(
        ENV, SEEDS[1], 12, SMALL, ENVS_PER_SEED
    )
    state, records = trained[1]
    assert len(records) == len(sb3_records) == 12
    assert records[0].keys() == sb3_records[0].keys()
    assert state.meta.keys() == sb3_state.meta.keys()
    assert [s.keys() for s in state.meta["stages"]] == [s.keys() for s in sb3_state.meta["stages"]]
    assert [s["env_seeds"] for s in state.meta["stages"]] == [
        s["env_seeds"] for s in sb3_state.meta["stages"]
    ]
    for name, tensor in sb3_state.policy.items():
        assert state.policy[name].shape == tensor.shape
    sb3_opt, opt = sb3_state.optimizer, state.optimizer
    assert opt["state"].keys() == sb3_opt["state"].keys()
    for k, entry in sb3_opt["state"].items():
        assert {n: t.shape for n, t in opt["state"][k].items()} == {
            n: t.shape for n, t in entry.items()
        }
    path = save_long2018(tmp_path / "final.pt", state)
    policy = Long2018Policy.from_file(path)
    obs = np.zeros((3, 2, ENV.obs_dim), dtype=np.float32)
    assert policy.act(obs).shape == (3, 2, 3)


# -- the policy and checkpoints ------------------------------------------------------------
def obs_batch(dim: int) -> np.ndarray:
    return np.random.default_rng(1).normal(size=(5, 2, dim)).astype(np.float32)


def test_plain_actor_equals_sb3_deterministic_action(trained):
    state = trained[1][0]
    dim = state.meta["obs_dim"]
    sb3 = ActorCriticPolicy(
        spaces.Box(-10.0, 10.0, (dim,), np.float32),
        spaces.Box(np.array([-1, 0, 0], np.float32), np.ones(3, np.float32)),
        lambda _: 1e-4,
        net_arch={"pi": list(SMALL.hidden), "vf": list(SMALL.hidden)},
        activation_fn=nn.ReLU,
    )
    sb3.load_state_dict(state.policy)
    obs = obs_batch(dim)
    expected, _ = sb3.predict(obs.reshape(-1, dim), deterministic=True)
    actions = Long2018Policy(state).act(obs)
    assert actions.shape == (5, 2, 3)
    np.testing.assert_allclose(actions.reshape(-1, 3), expected, atol=1e-6)
    assert (actions[..., 0] >= -1).all() and (actions[..., 1:] >= 0).all() and (actions <= 1).all()


def test_live_buffer_trains_on_live_entries_only():
    obs_space = spaces.Box(-10.0, 10.0, (2,), np.float32)
    act_space = spaces.Box(np.array([-1, 0, 0], np.float32), np.ones(3, np.float32))
    buffer = sb3_long2018.LiveRolloutBuffer(4, obs_space, act_space, n_envs=2)
    buffer.rng = np.random.default_rng(0)
    live = np.array([[1, 1], [1, 0], [0, 0], [1, 1]], dtype=bool)

    class Source:
        pass

    buffer.live_env = Source()
    for t in range(4):
        buffer.live_env.live = live[t]
        obs = np.array([[t, 0], [t, 1]], np.float32)  # (step, sub-env)
        buffer.add(obs, np.zeros((2, 3)), np.zeros(2), np.zeros(2), torch.zeros(2), torch.zeros(2))
    buffer.compute_returns_and_advantage(torch.zeros(2), np.zeros(2))
    seen = np.concatenate([b.observations.numpy() for b in buffer.get(2)])
    expected = {(t, j) for t in range(4) for j in range(2) if live[t, j]}
    assert {tuple(int(v) for v in row) for row in seen} == expected and len(seen) == 5
