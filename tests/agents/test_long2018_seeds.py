"""Seed-batched long2018-ppo against SB3's PPO, the one it must equal per seed:
initial weights and action noise bit for bit, the first rollout and one update to
float tolerance, and the run's outputs in the same shape as ``train_long2018``'s."""

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor

from safeplan.agents import long2018
from safeplan.agents.cpu import configure_cpu
from safeplan.agents.long2018 import Long2018Config, Long2018Policy, save_long2018, train_long2018
from safeplan.agents.long2018_seeds import SeedBatchedLong2018, _flatten, train_long2018_seeds
from safeplan.envs import EnvConfig
from tests.agents.helpers import assert_same_ppo_runs, killed_after_first_checkpoint

SMALL = Long2018Config(rollout_steps=64, batch_size=16, n_epochs=2, hidden=(32, 16))
ENV = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=1)
SEEDS = [0, 3]
ENVS_PER_SEED = 2


class _Never(BaseCallback):
    def _on_step(self) -> bool:
        return True


def sb3_model(seed: int):
    """SB3's PPO for ``seed`` as ``train_long2018`` builds it for stage 1, with its
    first rollout collected; the caller's torch RNG is left as it was."""
    (stage1, *_rest) = long2018.stage_plan(ENV, SMALL, 40, seed)
    adapter = long2018.AVVecEnv(stage1.env_config, ENVS_PER_SEED, stage1.env_seed_base,
                                SMALL.reward, 0)  # fmt: skip
    configure_cpu()  # as train_long2018 builds its PPO: on one thread
    with torch.random.fork_rng(devices=[]):
        model = long2018._make_ppo(adapter, SMALL, seed, stage1.learning_rate)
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
        ours = trainer.sb3_policy(row)
        for name, param in model.policy.named_parameters():
            assert torch.equal(ours[name], param.detach()), name
        assert torch.equal(trainer.runs[row].action_gen.get_state(), rng_after_init)


def test_initial_weights_do_not_depend_on_the_callers_thread_count():
    """SB3's orthogonal init is a QR factorization, which rounds differently on two
    threads (2e-7 here): the trainer builds on one, whatever the caller had set."""
    before = torch.get_num_threads()
    try:
        built = []
        for threads in (2, 1):
            torch.set_num_threads(threads)
            built.append(SeedBatchedLong2018(ENV, SEEDS, 40, SMALL, ENVS_PER_SEED).flat)
        assert torch.equal(*built)
    finally:
        torch.set_num_threads(before)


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
    ours, initial = trainer.sb3_policy(0), trainer_initial(seed)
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
    return trainer.sb3_policy(0)


@pytest.fixture(scope="module")
def trained():
    return train_long2018_seeds(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)


def test_a_run_gives_what_train_long2018_gives_per_seed(trained, tmp_path):
    sb3_state, sb3_records = train_long2018(ENV, SEEDS[1], 12, SMALL, ENVS_PER_SEED)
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


def test_seeds_do_not_mix(trained):
    """Seed 3 trained beside seed 0 starts as seed 3 alone and its first stage's
    episodes (same env seeds) start alike; the two seeds differ."""
    ((_, alone_records),) = train_long2018_seeds(ENV, [3], 12, SMALL, ENVS_PER_SEED)
    beside = trained[1][1]
    assert beside[0] == pytest.approx(alone_records[0], rel=1e-4)
    assert (
        trained[0][0]
        .policy["action_net.weight"]
        .ne(trained[1][0].policy["action_net.weight"])
        .any()
    )


def _train_stopping_after(trainer: SeedBatchedLong2018, rollouts: int):
    """Train until ``rollouts`` rollouts are done; then the snapshot, or None when the
    run ended first."""
    taken = []

    class Stop(Exception):
        pass

    def on_rollout(_episodes):
        if trainer.rollouts == rollouts:
            taken.append(trainer.snapshot())
            raise Stop

    try:
        trainer.train(on_rollout=on_rollout)
    except Stop:
        return taken[0]
    return None


def test_a_restored_snapshot_trains_on_as_if_never_stopped(trained):
    """Stopped after 2 rollouts (both seeds in stage 1 or between stages), restored into
    a fresh trainer through files (npz, JSON, weights-only tensors) and trained on: the
    same weights, optimizer moments and records as the uninterrupted run, bit for bit."""
    import json as _json

    stopped = SeedBatchedLong2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)
    arrays, meta, tensors = _train_stopping_after(stopped, 2)
    meta = _json.loads(_json.dumps(meta))  # as a checkpoint file holds it
    resumed = SeedBatchedLong2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)
    resumed.restore({k: np.array(v) for k, v in arrays.items()}, meta,
                    {k: v.clone() for k, v in tensors.items()})  # fmt: skip
    finals = resumed.train()
    for (state, records), (want_state, want_records) in zip(finals, trained, strict=True):
        assert records == want_records
        for name, tensor in want_state.policy.items():
            assert torch.equal(state.policy[name], tensor), name
        for k, entry in want_state.optimizer["state"].items():
            for key, value in entry.items():
                assert torch.equal(state.optimizer["state"][k][key], value), (k, key)


def test_a_snapshot_of_another_run_is_refused():
    stopped = SeedBatchedLong2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)
    arrays, meta, tensors = _train_stopping_after(stopped, 1)
    other = SeedBatchedLong2018(ENV, SEEDS, 13, SMALL, ENVS_PER_SEED)
    with pytest.raises(ValueError, match="episodes: 12, not 13"):
        other.restore(arrays, meta, tensors)
    tensors["flat"] = tensors["flat"][:, :-1]
    with pytest.raises(ValueError, match="'flat' is not"):
        SeedBatchedLong2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED).restore(arrays, meta, tensors)


def test_a_group_killed_after_a_checkpoint_resumes_from_it_and_ends_as_uninterrupted(tmp_path):
    """The run-folder writer checkpoints every 2 episodes of the slowest seed; killed
    right after its first checkpoint (nothing finished yet) and resumed, it ends with
    the uninterrupted run's progress files and policies, and its checkpoints gone."""
    from safeplan.experiments import train_ppo

    def train(out, **kwargs):
        return train_ppo.run_long2018_training(
            out, "sudden-slowdown", "cooperative", 2, 12, SEEDS, ENVS_PER_SEED,
            ppo_config=SMALL, checkpoint_every=2, n_cvs=1, **kwargs,
        )  # fmt: skip

    whole = train(tmp_path / "whole")
    with killed_after_first_checkpoint():
        train(tmp_path / "killed")
    assert (tmp_path / "killed" / "checkpoints" / "LATEST").is_file()
    assert not list((tmp_path / "killed").glob("seed_*/final.pt"))
    resumed = train(tmp_path / "killed", resume=True)
    assert not (tmp_path / "killed" / "checkpoints").exists()
    assert_same_ppo_runs(whole, resumed)


def test_a_foreign_or_damaged_group_checkpoint_is_refused_before_training(tmp_path):
    from safeplan.agents.checkpoint import CheckpointError
    from safeplan.experiments.train_ppo import run_long2018_training

    step = tmp_path / "checkpoints" / "step_3"
    step.mkdir(parents=True)
    (tmp_path / "checkpoints" / "LATEST").write_text("step_3\n")

    def resume():
        run_long2018_training(tmp_path, "sudden-slowdown", "cooperative", 2, 12, SEEDS,
                              ENVS_PER_SEED, ppo_config=SMALL, resume=True, n_cvs=1)  # fmt: skip

    (step / "trainer.json").write_text('{"format": "safeplan-trainer", "version": 2}')
    with pytest.raises(CheckpointError, match="not a safeplan PPO group checkpoint"):
        resume()
    (step / "trainer.json").write_text('{"format": "safeplan-ppo-group", "version": 1}')
    with pytest.raises(CheckpointError, match=r"trainer\.json is damaged"):
        resume()
    (step / "trainer.json").write_text("{tor")
    with pytest.raises(CheckpointError, match=r"cannot read trainer\.json"):
        resume()
    assert not list(tmp_path.glob("seed_*"))  # nothing trained, nothing written
