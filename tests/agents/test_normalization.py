"""Running observation normalisation (ddpg.normalize_obs): exact statistics per seed,
the networks' input, and the statistics kept in checkpoints and exported actors."""

import numpy as np
import pytest
import torch

from safeplan.agents.checkpoint import (
    CheckpointError,
    export_actor,
    load_learner,
    load_learner_with_layout,
    save_learner,
)
from safeplan.agents.ddpg import preset
from safeplan.agents.normalization import CLIP, VAR_FLOOR, RunningNormalizer
from safeplan.agents.trainer import Trainer
from safeplan.envs import EnvConfig
from safeplan.errors import ConfigError

TINY = dict(hidden=(32, 32), batch_size=16, warmup_steps=10, buffer_size=2_000)


def test_merged_batches_give_the_statistics_of_all_observations_per_row():
    rng = np.random.default_rng(0)
    norm = RunningNormalizer(rows=3, dim=4)
    seen = [[] for _ in range(3)]
    for step in range(6):
        obs = rng.normal(loc=[1.0, -2.0, 5.0, 0.0], scale=[0.5, 2.0, 1.0, 3.0], size=(3, 7, 4))
        mask = rng.random((3, 7)) < 0.6
        mask[2] = step < 2  # row 2 sees observations only in the first two batches
        norm.update(obs, mask)
        for r in range(3):
            seen[r].append(obs[r][mask[r]])
    for r in range(3):
        every = np.concatenate(seen[r])
        assert norm.count[r] == len(every)
        np.testing.assert_allclose(norm.mean[r], every.mean(axis=0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(norm.var[r], every.var(axis=0), rtol=1e-10)


def test_a_row_that_saw_nothing_passes_its_input_through_and_outliers_are_clipped():
    norm = RunningNormalizer(rows=2, dim=2)
    obs = np.array([[[0.5, -0.25]], [[3.0, 1.0]]])
    norm.update(obs, np.array([[False], [True]]))
    out = norm.apply(np.array([[[0.5, -0.25]], [[3.0, 1e6]]]))
    np.testing.assert_allclose(out[0], obs[0] / np.sqrt(1.0 + VAR_FLOOR), rtol=1e-6)
    assert out.dtype == np.float32
    assert out[1, 0, 0] == 0.0 and out[1, 0, 1] == CLIP  # its mean, and past the clip


def test_normalize_obs_is_refused_with_the_lane_keeping_head_and_must_be_a_bool():
    with pytest.raises(ConfigError, match="lane-keeping"):
        preset("default", normalize_obs=True, action_head="lane-keeping")
    with pytest.raises(ConfigError, match="planner-low-speed-steer head reads raw"):
        preset("default", normalize_obs=True, action_head="planner-low-speed-steer")
    with pytest.raises(ConfigError, match="only the planner-low-speed-steer head widens"):
        preset("planner", low_speed_steer_max_deg=12.0)
    with pytest.raises(ConfigError, match="low_speed_steer_max_deg"):
        preset("default", action_head="planner-low-speed-steer", low_speed_steer_max_deg=60.0)
    with pytest.raises(ConfigError, match="normalize_obs"):
        preset("default", normalize_obs="yes")


def normalised_trainer(sharing: str = "leader-follower") -> Trainer:
    env = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=2)
    # the planner preset with the +-3 deg head: its lane-keeping head reads raw inputs
    config = preset("planner", action_head="planner", normalize_obs=True, **TINY)
    trainer = Trainer(env, [0, 1], config, envs_per_seed=2, sharing=sharing,
                      share_every_steps=5, env_steps=40)  # fmt: skip
    trainer.run()
    return trainer


def test_training_counts_every_driving_avs_observation_and_followers_drive_as_the_leader():
    trainer = normalised_trainer()
    learner, followers = trainer.learner, trainer.followers
    norm = learner.obs_norm
    # 40 steps x 2 copies x 2 AVs per seed at most (an AV out of its episode is not counted)
    assert (norm.count > 40).all() and (norm.count <= 160).all()
    assert not np.array_equal(norm.mean[0], norm.mean[1])  # each seed its own
    # once every AV has received its seed's actor, a follower drives as the learner
    followers.receive(learner, np.ones((4, 2), dtype=bool))
    obs = np.random.default_rng(2).normal(size=(4, 2, learner.obs_dim))  # copies 0-1: seed 0
    own = learner.act(obs.reshape(2, 4, -1)).reshape(4, 2, 3)
    np.testing.assert_allclose(followers.act(obs), own, rtol=1e-6, atol=1e-7)


def test_statistics_survive_a_checkpoint_and_an_export_and_a_file_without_them_is_refused(
    tmp_path,
):
    learner = normalised_trainer().learner
    obs = np.random.default_rng(1).normal(size=(2, 5, learner.obs_dim))
    saved = save_learner(learner, tmp_path / "ckpt.pt")
    loaded = load_learner(saved)
    np.testing.assert_array_equal(loaded.obs_norm.mean, learner.obs_norm.mean)
    np.testing.assert_array_equal(loaded.obs_norm.count, learner.obs_norm.count)
    np.testing.assert_array_equal(loaded.act(obs), learner.act(obs))
    exported, _ = load_learner_with_layout(
        export_actor(saved, tmp_path / "actor.pt"), actor_only=True
    )
    np.testing.assert_array_equal(exported.act(obs), learner.act(obs))
    # the statistics change what the actor does: without them it is another driver
    with torch.no_grad():
        raw = learner.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    assert not np.allclose(raw, learner.act(obs))

    payload = torch.load(saved, weights_only=True)
    del payload["obs_norm"]
    torch.save(payload, tmp_path / "without.pt")
    with pytest.raises(CheckpointError, match="no observation statistics"):
        load_learner(tmp_path / "without.pt")
    payload = torch.load(saved, weights_only=True)
    payload["obs_norm"]["var"] = -payload["obs_norm"]["var"]
    torch.save(payload, tmp_path / "negative.pt")
    with pytest.raises(CheckpointError, match="'var' hold invalid values"):
        load_learner(tmp_path / "negative.pt")
