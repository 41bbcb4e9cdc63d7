"""Checkpoints hold tensors and JSON only; bad files are refused without running them."""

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
from safeplan.agents.ddpg import SeedBatchedDDPG, preset
from tests.agents.helpers import hostile_pickles

OBS = 78


def trained_learner() -> SeedBatchedDDPG:
    learner = SeedBatchedDDPG(
        preset("default", hidden=(32, 24), batch_size=8, td3=True), OBS, seeds=[1, 2]
    )
    rng = np.random.default_rng(0)
    batch = {
        "obs": rng.random((2, 8, OBS), dtype=np.float32), "action": rng.random((2, 8, 3), dtype=np.float32),
        "reward": rng.random((2, 8), dtype=np.float32), "next_obs": rng.random((2, 8, OBS), dtype=np.float32),
        "terminal": np.zeros((2, 8), np.float32),
    }  # fmt: skip
    for _ in range(3):
        learner.update(batch)
    return learner


def test_save_load_gives_identical_actions_and_state(tmp_path):
    learner = trained_learner()
    path = save_learner(learner, tmp_path / "ckpt.pt")
    loaded = load_learner(path)
    obs = np.random.default_rng(1).normal(size=(2, 10, OBS)).astype(np.float32)
    assert np.array_equal(learner.act(obs), loaded.act(obs))
    assert loaded.seeds == [1, 2] and loaded.updates == 3 and loaded.config.td3
    for a, b in zip(
        learner.critic_target.parameters(), loaded.critic_target.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    assert (
        loaded.actor_opt.state_dict()["state"].keys()
        == learner.actor_opt.state_dict()["state"].keys()
    )


def test_truncated_corrupt_and_foreign_files_are_refused(tmp_path):
    good = save_learner(trained_learner(), tmp_path / "good.pt").read_bytes()
    cases = {
        "truncated.pt": good[: len(good) // 2],
        "corrupt.pt": bytes(b ^ 0x5A for b in good[:4000]) + good[4000:],
        "text.pt": b"hello, this is not a checkpoint",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CheckpointError, match=name):
            load_learner(tmp_path / name)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a safeplan learner checkpoint"):
        load_learner(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="no such file"):
        load_learner(tmp_path / "missing.pt")


def test_a_pickle_whose_payload_writes_a_file_is_refused_and_writes_nothing(tmp_path):
    files, marker = hostile_pickles(tmp_path, "safeplan-ddpg")
    for path in files:
        with pytest.raises(CheckpointError, match=path.name.replace(".", r"\.")):
            load_learner(path)
    assert not marker.exists()


def test_newer_format_version_is_named(tmp_path):
    path = save_learner(trained_learner(), tmp_path / "ckpt.pt")
    payload = torch.load(path, weights_only=True)
    payload["version"] = 99
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match="format version 99"):
        load_learner(path)


def test_a_version_2_file_loads_as_the_driving_actor_it_holds(tmp_path):
    import json

    learner = SeedBatchedDDPG(preset("default", hidden=(8, 8)), 78, seeds=[0])
    path = save_learner(learner, tmp_path / "v3.pt")
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta"])
    del meta["act_dim"], meta["squash"]
    torch.save({**payload, "version": 2, "meta": json.dumps(meta)}, tmp_path / "v2.pt")
    old = load_learner(tmp_path / "v2.pt")
    assert (old.act_dim, old.squash) == (3, "driving")
    obs = np.zeros((1, 2, 78), dtype=np.float32)
    np.testing.assert_array_equal(old.act(obs), learner.act(obs))


def test_an_observation_this_safeplan_does_not_build_is_refused_in_one_line(tmp_path):
    import json

    path = save_learner(
        SeedBatchedDDPG(preset("default", hidden=(8, 8)), 78, seeds=[0]), tmp_path / "c.pt"
    )
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta"])
    assert meta["config"]["observation"] == "paper"
    meta["config"]["observation"] = "planner-v0"
    torch.save({**payload, "meta": json.dumps(meta)}, path)
    with pytest.raises(CheckpointError, match=r"observation 'planner-v0'.*retrain it") as err:
        load_learner(path)
    assert "\n" not in str(err.value)
    del meta["config"]["observation"]  # written before the field: the paper's observation
    torch.save({**payload, "meta": json.dumps(meta)}, path)
    assert load_learner(path).config.observation == "paper"


def test_a_setting_this_safeplan_does_not_know_is_refused_in_one_line(tmp_path):
    import json

    path = save_learner(
        SeedBatchedDDPG(preset("default", hidden=(8, 8)), 78, seeds=[0]), tmp_path / "c.pt"
    )
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta"])
    meta["config"]["shield_from_the_future"] = 1.0  # as a newer safeplan may write
    torch.save({**payload, "meta": json.dumps(meta)}, path)
    with pytest.raises(CheckpointError, match=r"'shield_from_the_future' is unknown.*newer") as err:
        load_learner(path)
    assert "\n" not in str(err.value)


def test_an_exported_actor_acts_as_the_checkpoint_and_is_refused_for_training(tmp_path):
    learner = trained_learner()
    checkpoint = save_learner(learner, tmp_path / "final.pt")
    actor = export_actor(checkpoint, tmp_path / "actor.pt")
    assert actor.stat().st_size < checkpoint.stat().st_size / 4  # no critic, targets, Adam
    loaded, layout = load_learner_with_layout(actor, actor_only=True)
    obs = np.random.default_rng(1).normal(size=(2, 10, OBS)).astype(np.float32)
    assert np.array_equal(learner.act(obs), loaded.act(obs)) and layout == "shared"
    with pytest.raises(CheckpointError, match=r"exported actor .* not trained further"):
        load_learner(actor)
    with pytest.raises(FileExistsError):  # an export never replaces a file
        export_actor(checkpoint, actor)
    assert not list(tmp_path.glob("*.tmp"))
