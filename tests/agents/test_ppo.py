"""The PPO trainer (``agents.ppo``): initial weights on any thread count, seeds
that do not mix, and snapshots, checkpoints and resumes that end as uninterrupted
runs do (its match with SB3's PPO: test_ppo_vs_sb3.py)."""

import numpy as np
import pytest
import torch

from safeplan.agents.long2018 import Long2018Config
from safeplan.agents.ppo import SeedBatchedLong2018, train_long2018
from safeplan.envs import EnvConfig
from safeplan.experiments.train import TrainSpec, run_training, write_train_json
from tests.agents.helpers import assert_same_ppo_runs, killed_after_first_checkpoint

SMALL = Long2018Config(rollout_steps=64, batch_size=16, n_epochs=2, hidden=(32, 16))
ENV = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=1)
SEEDS = [0, 3]
ENVS_PER_SEED = 2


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


@pytest.fixture(scope="module")
def trained():
    return train_long2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)


def test_each_seed_reports_its_latest_losses():
    trainer = SeedBatchedLong2018(ENV, SEEDS, 12, SMALL, ENVS_PER_SEED)
    assert all(np.isnan(v).all() for v in trainer.last_losses.values())  # no update yet
    trainer.train()
    losses = trainer.last_losses
    assert set(losses) == {"policy_gradient_loss", "value_loss", "entropy_loss"}
    assert all(np.isfinite(v).all() for v in losses.values())
    assert (losses["value_loss"] >= 0).all()


def test_seeds_do_not_mix(trained):
    """Seed 3 trained beside seed 0 starts as seed 3 alone and its first stage's
    episodes (same env seeds) start alike; the two seeds differ."""
    ((_, alone_records),) = train_long2018(ENV, [3], 12, SMALL, ENVS_PER_SEED)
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


SPEC = TrainSpec(
    algo="long2018-ppo",
    n_avs=2,
    episodes=12,
    seeds=tuple(SEEDS),
    envs_per_seed=ENVS_PER_SEED,
    checkpoint_every=2,
    fields={"n_cvs": 1},
    ppo={"rollout_steps": 64, "batch_size": 16, "n_epochs": 2, "hidden": [32, 16]},
)  # as SMALL


def test_a_group_killed_after_a_checkpoint_resumes_from_it_and_ends_as_uninterrupted(tmp_path):
    """The run layer checkpoints every 2 episodes of the slowest seed; killed right
    after its first checkpoint (nothing finished yet) and resumed, it ends with the
    uninterrupted run's progress files and policies, and its checkpoints gone."""
    assert SPEC.ppo_config() == SMALL
    whole = run_training(tmp_path / "whole", SPEC)
    with killed_after_first_checkpoint():
        run_training(tmp_path / "killed", SPEC)
    assert (tmp_path / "killed" / "checkpoints" / "LATEST").is_file()
    assert not list((tmp_path / "killed").glob("seed_*/final.pt"))
    resumed = run_training(tmp_path / "killed", SPEC, resume=True)
    assert not (tmp_path / "killed" / "checkpoints").exists()
    assert_same_ppo_runs(whole, resumed)


def test_a_foreign_or_damaged_group_checkpoint_is_refused_before_training(tmp_path):
    from safeplan.agents.checkpoint import CheckpointError

    write_train_json(tmp_path, SPEC)
    step = tmp_path / "checkpoints" / "step_3"
    step.mkdir(parents=True)
    (tmp_path / "checkpoints" / "LATEST").write_text("step_3\n")

    def resume():
        run_training(tmp_path, SPEC, resume=True)

    (step / "trainer.json").write_text('{"format": "safeplan-trainer", "version": 2}')
    with pytest.raises(CheckpointError, match="not a safeplan PPO group checkpoint"):
        resume()
    (step / "trainer.json").write_text('{"format": "safeplan-ppo-group", "version": 1}')
    with pytest.raises(CheckpointError, match=r"step_3: cannot resume from it"):
        resume()
    (step / "trainer.json").write_text("{tor")
    with pytest.raises(CheckpointError, match=r"cannot read trainer\.json"):
        resume()
    assert not list(tmp_path.glob("seed_*"))  # nothing trained, nothing written
