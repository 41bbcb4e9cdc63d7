"""Sharing modes, and resuming a run: resumed == uninterrupted, bit for bit."""

import json

import numpy as np
import pytest
import torch

from safeplan.agents.checkpoint import CheckpointError
from safeplan.agents.ddpg import preset
from safeplan.agents.trainer import Trainer
from safeplan.envs import EnvConfig
from safeplan.envs.spaces import in_box
from safeplan.errors import ConfigError
from safeplan.experiments.train import load_checkpoint, save_checkpoint

TINY = dict(hidden=(32, 32), batch_size=16, warmup_steps=20, buffer_size=2_000)


# the planner's pieces: safety layer, lane-resolved observation, followers' experience
PLANNER = dict(action_head="planner", shield="rss", shield_penalty=0.05,
               observation="planner-v1", learn_from_followers=True)  # fmt: skip


def tiny_trainer(
    sharing="shared", td3=False, seeds=(0, 1), env_steps=90, ddpg=None, **kw
) -> Trainer:
    env = EnvConfig.make("sudden-slowdown", n_avs=2, n_cvs=2)
    warmup = "uniform" if td3 else "policy"  # both warm-up kinds are covered
    config = preset("default", td3=td3, warmup_actions=warmup, **TINY, **(ddpg or {}))
    return Trainer(env, list(seeds), config, envs_per_seed=2, sharing=sharing,
                   share_every_steps=kw.pop("share_every_steps", 5), env_steps=env_steps, **kw)  # fmt: skip


def weights(trainer: Trainer) -> list[torch.Tensor]:
    nets = [trainer.learner.actor, trainer.learner.critic, trainer.learner.actor_target]
    out = [p.detach().clone() for net in nets for p in net.parameters()]
    if trainer.followers is not None:
        out += [p.detach().clone() for p in trainer.followers.actor.parameters()]
    for norm in (trainer.learner.obs_norm, getattr(trainer.followers, "obs_norm", None)):
        if norm is not None:  # the running observation statistics
            out += [torch.from_numpy(a.copy()) for a in (norm.mean, norm.var, norm.count)]
    return out


@pytest.mark.parametrize(("sharing", "td3", "ddpg"), [
    ("shared", True, None), ("independent", False, None), ("leader-follower", False, None),
    ("leader-follower", False, PLANNER), ("leader-follower", False, {**PLANNER, "normalize_obs": True}),
    ("independent", True, {"normalize_obs": True}),
    ("leader-follower", False, {"action_head": "lane-keeping", "lane_excursion_rate_per_s": 2.0,
                                "lane_excursion_max_s": 1.0}),
    ("leader-follower", False, {"action_head": "lane-keeping", "actor_smoothness_penalty": 1.0,
                                "explore_followers": True, "learn_from_followers": True}),
])  # fmt: skip
def test_resumed_run_equals_uninterrupted(tmp_path, sharing, td3, ddpg):
    whole = tiny_trainer(sharing, td3, ddpg=ddpg)
    whole.run()
    first = tiny_trainer(sharing, td3, ddpg=ddpg)
    first.run(stop_after_steps=47)  # mid-episode, after learning started
    folder = save_checkpoint(first, tmp_path, wall_s=1.0)
    resumed = tiny_trainer(sharing, td3, ddpg=ddpg)
    assert load_checkpoint(resumed, folder) == 1.0
    resumed.run()
    assert resumed.step_count == whole.step_count
    for a, b in zip(weights(whole), weights(resumed), strict=True):
        assert torch.equal(a, b)
    assert resumed.records == whole.records
    np.testing.assert_array_equal(resumed.replay.obs, whole.replay.obs)


def test_independent_mode_has_a_learner_and_a_buffer_per_av():
    trainer = tiny_trainer("independent", env_steps=30)
    trainer.run()
    assert trainer.learner.num_seeds == 4  # 2 seeds x 2 AVs
    assert trainer.learner.seeds == [0, 1, 1000, 1001]
    for slot in range(4):
        size = trainer.replay.size[slot]
        assert size > 0 and set(trainer.replay.agent[slot, :size]) == {slot % 2}
    first, second = trainer.learner.actor.l1.weight[0], trainer.learner.actor.l1.weight[1]
    assert not torch.equal(first, second)  # the two AVs' learners start apart
    learner, layout = trainer.seed_learner(1)
    assert layout == "per-agent" and learner.seeds == [1000, 1001]


def test_leader_follower_stores_only_the_leaders_transitions():
    trainer = tiny_trainer("leader-follower", env_steps=60)
    for _ in range(60):
        before = trainer.replay.size.sum()
        leaders_driving = (trainer.env.core.active & trainer.followers.is_leader()).sum()
        trainer.step()
        assert trainer.replay.size.sum() - before == leaders_driving
    x = trainer.env.core.state.x_m[:, trainer.env.core.av_slice]
    starting = trainer.followers.episode_step == 0  # leaders are chosen at the start
    np.testing.assert_array_equal(trainer.followers.leader[starting], x[starting].argmax(axis=1))
    shared = tiny_trainer("shared", env_steps=60)
    shared.run()
    assert shared.replay.size.sum() > trainer.replay.size.sum()  # sharing stores every AV


def test_learning_from_followers_stores_every_avs_transitions_in_the_leaders_buffer():
    trainer = tiny_trainer("leader-follower", env_steps=30, ddpg={"learn_from_followers": True})
    for _ in range(30):
        before = trainer.replay.size.sum()
        driving = trainer.env.core.active.sum()
        trainer.step()
        assert trainer.replay.size.sum() - before == driving
    assert set(trainer.replay.agent[0, : trainer.replay.size[0]]) == {0, 1}


@pytest.mark.parametrize("explore", [False, True])
def test_followers_explore_with_the_noise_drawn_for_their_rows_only_when_asked(explore):
    trainer = tiny_trainer("leader-follower", env_steps=1, ddpg={"explore_followers": explore})
    trainer._exploration_noise = lambda: np.full(trainer.action_shape, 0.01)
    action = trainer._actions()
    follower = ~trainer.followers.is_leader()
    own = trainer.followers.act(trainer.obs)
    expected = in_box(own + 0.01) if explore else own
    np.testing.assert_allclose(action[follower], expected[follower], atol=1e-7)
    leaders = trainer.layout.from_slots(trainer.learner.act(trainer.layout.to_slots(trainer.obs)))
    np.testing.assert_allclose(action[~follower], in_box(leaders + 0.01)[~follower], atol=1e-7)


def test_with_one_av_the_followers_settings_change_nothing():
    env = EnvConfig.make("sudden-slowdown", n_avs=1, n_cvs=2)
    runs = []
    for flag in (False, True):
        config = preset("default", explore_followers=flag, learn_from_followers=flag, **TINY)
        runs.append(Trainer(env, [0, 1], config, envs_per_seed=2, sharing="leader-follower",
                            env_steps=60))  # fmt: skip
        runs[-1].run()
    for a, b in zip(weights(runs[0]), weights(runs[1]), strict=True):
        assert torch.equal(a, b)


def test_exploring_followers_take_the_uniform_warm_up_actions_too():
    trainer = tiny_trainer("leader-follower", td3=True, env_steps=1,
                           ddpg={"explore_followers": True})  # fmt: skip
    action = trainer._actions()
    follower = ~trainer.followers.is_leader()
    assert not np.allclose(action[follower], trainer.followers.act(trainer.obs)[follower])


def test_followers_receive_the_leaders_actor_only_in_range_and_when_due():
    trainer = tiny_trainer("leader-follower", env_steps=1, share_every_steps=5)
    followers, learner = trainer.followers, trainer.learner
    with torch.no_grad():
        for p in learner.actor.parameters():
            p.add_(1.0)  # the leader has learned since the followers' last copy
    followers.leader[:] = 0
    in_range = np.zeros((4, 2, 2), dtype=bool)
    in_range[0, 0, 1] = True  # copy 0: follower 1 within 80 m of leader 0; others out
    followers.episode_step[:] = 3  # not due
    followers.broadcast(learner, in_range, trainer.learner_row())
    obs = trainer.obs
    mine = learner.act(trainer.layout.to_slots(obs))
    theirs = trainer.layout.to_slots(followers.act(obs))
    assert not np.allclose(theirs[0, 1], mine[0, 1])  # not due: nothing sent
    followers.episode_step[:] = 5  # due
    followers.broadcast(learner, in_range, trainer.learner_row())
    theirs = trainer.layout.to_slots(followers.act(obs))
    np.testing.assert_allclose(theirs[0, 1], mine[0, 1], atol=1e-6)  # copy 0, AV 1
    assert not np.allclose(theirs[0, 3], mine[0, 3])  # copy 1, AV 1: out of range


def episode_trainer(sharing="shared", seeds=(0, 1)) -> Trainer:
    return tiny_trainer(sharing, seeds=seeds, env_steps=None, episodes=3)


def run_to_first_retirement(trainer: Trainer) -> None:
    while len(trainer.live) == trainer.layout.n_slots:
        trainer.run(stop_after_steps=1)


def test_a_seed_that_has_spent_its_budget_leaves_the_learner():
    trainer = episode_trainer()
    finals = {}

    def keep(slot, learner, _layout):
        finals[slot] = learner

    while not finals:
        trainer.run(on_seed_done=keep, stop_after_steps=1)
    (first,) = finals
    assert trainer.live.tolist() == [1 - first] and trainer.learner.num_seeds == 1
    stored = trainer.replay.size[first]
    trainer.run(on_seed_done=keep, stop_after_steps=5)
    assert trainer.replay.size[first] == stored  # its copies run on, nothing is kept
    assert len(trainer.records[first]) == 3
    trainer.run(on_seed_done=keep)
    for slot, seed in enumerate((0, 1)):  # each seed ends as it would have alone
        alone, final_alone = episode_trainer(seeds=(seed,)), {}
        alone.run(on_seed_done=lambda s, learner, _, out=final_alone: out.setdefault(s, learner))
        for together, by_itself in zip(
            trainer.records[slot][:3], alone.records[0][:3], strict=True
        ):
            assert together == pytest.approx(by_itself, rel=1e-6)  # batched-matmul rounding
        for a, b in zip(weights_of(finals[slot]), weights_of(final_alone[0]), strict=True):
            assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def weights_of(learner) -> list[torch.Tensor]:
    return [p.detach() for net in (learner.actor, learner.critic) for p in net.parameters()]


@pytest.mark.parametrize("sharing", ["shared", "independent", "leader-follower"])
def test_resumed_after_a_seed_retired_equals_uninterrupted(tmp_path, sharing):
    whole = episode_trainer(sharing)
    whole.run()
    first = episode_trainer(sharing)
    run_to_first_retirement(first)
    first.run(stop_after_steps=3)
    folder = save_checkpoint(first, tmp_path, wall_s=1.0)
    resumed = episode_trainer(sharing)
    load_checkpoint(resumed, folder)
    assert resumed.live.tolist() == first.live.tolist()
    resumed.run()
    for a, b in zip(weights(whole), weights(resumed), strict=True):
        assert torch.equal(a, b)
    assert resumed.records == whole.records


def test_a_version_1_checkpoint_retires_its_finished_seeds_on_resume(tmp_path, monkeypatch):
    whole = episode_trainer()
    whole.run()
    old = episode_trainer()
    monkeypatch.setattr(old, "_retire", lambda slot: None)  # version 1 kept every seed in
    while not any(old.seed_done):
        old.run(stop_after_steps=1)
    folder = save_checkpoint(old, tmp_path, wall_s=0.0)
    meta = json.loads((folder / "trainer.json").read_text())
    del meta["live"]
    (folder / "trainer.json").write_text(json.dumps({**meta, "version": 1}))
    resumed = episode_trainer()
    load_checkpoint(resumed, folder)
    assert resumed.learner.num_seeds == 1
    resumed.run()
    # the step that finished a seed updated the other on a group of 2 here, of 1 in the
    # whole run: batched-matmul rounding (on an AVX2 machine MKL rounds a one-seed
    # group's one-wide output otherwise)
    for ours, theirs in zip(resumed.records, whole.records, strict=True):
        assert len(ours) == len(theirs)
        for a, b in zip(ours, theirs, strict=True):
            assert a == pytest.approx(b, rel=1e-6)
    for a, b in zip(weights(whole), weights(resumed), strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_unknown_sharing_mode_is_refused():
    with pytest.raises(ConfigError, match="sharing"):
        tiny_trainer("swarm")


def test_a_damaged_or_foreign_checkpoint_is_refused(tmp_path):
    trainer = tiny_trainer(env_steps=25)
    trainer.run(stop_after_steps=10)
    folder = save_checkpoint(trainer, tmp_path, wall_s=0.0)
    other = tiny_trainer(seeds=(0, 1, 2), env_steps=25)  # another run's shapes
    with pytest.raises(CheckpointError, match="cannot resume"):
        load_checkpoint(other, folder)
    (folder / "trainer.npz").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match=str(folder.name)):
        load_checkpoint(tiny_trainer(env_steps=25), folder)
    meta = json.loads((folder / "trainer.json").read_text())
    (folder / "trainer.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(CheckpointError, match="not a safeplan trainer"):
        load_checkpoint(tiny_trainer(env_steps=25), folder)


def test_the_low_speed_heads_widest_range_reaches_the_learner_and_its_followers():
    ddpg = {"action_head": "planner-low-speed-steer", "low_speed_steer_max_deg": 12.0}
    trainer = tiny_trainer("leader-follower", ddpg=ddpg)
    assert trainer.learner.actor.widest_steer_deg == 12.0
    assert trainer.followers.actor.widest_steer_deg == 12.0


@pytest.mark.parametrize("head", ["planner", "planner-low-speed-steer", "lane-keeping"])
def test_followers_drive_with_the_leaders_action_head(head):
    trainer = tiny_trainer("leader-follower", ddpg={"action_head": head})
    obs = trainer.obs  # every AV holds the leader's initial actor
    theirs = trainer.followers.act(obs)
    ours = trainer.learner.act(trainer.layout.to_slots(obs))
    np.testing.assert_allclose(theirs, trainer.layout.from_slots(ours), rtol=1e-6, atol=1e-7)
    assert np.abs(theirs[..., 0]).max() < 0.5  # not the paper's +-45 deg tanh


def test_a_lane_keeping_actor_past_full_lock_still_acts_inside_the_box():
    # the head's steer is its target line's plus the lane-keeping controller's: a target
    # far left on a car right of its lane centre, heading right, passes full lock
    from safeplan.agents.policies import LearnedPolicy
    from safeplan.agents.policy import EGO_INDEX

    trainer = tiny_trainer("leader-follower", ddpg={"action_head": "lane-keeping"})
    with torch.no_grad():
        for actor in (trainer.learner.actor, trainer.followers.actor):
            actor.out.bias[..., 0] = 10.0  # tanh(z0) = 1: the target 1.5 lanes left
    obs = trainer.obs.copy()
    obs[..., EGO_INDEX["lat_offset"]] = -2.0  # a lane right of the centre
    obs[..., EGO_INDEX["heading"]] = -0.3  # of pi: heading right
    raw = trainer.learner.act(trainer.layout.to_slots(obs))
    assert raw[..., 0].max() > 1.0  # the case: the actor's own steer is past the box
    assert np.abs(trainer.followers.act(obs)).max() <= 1.0
    deployed = LearnedPolicy(trainer.learner, seed_slot=0)
    assert np.abs(deployed.act(obs[:1])).max() <= 1.0


def test_lane_excursions_move_the_leaders_explored_steer_and_nothing_when_off():
    lane_keeping = {"action_head": "lane-keeping"}
    plain = tiny_trainer("leader-follower", ddpg=lane_keeping, env_steps=60)
    held = tiny_trainer("leader-follower", ddpg={**lane_keeping, "lane_excursion_rate_per_s": 2.0},
                        env_steps=60)  # fmt: skip
    plain.run()
    held.run()
    steer_gap = np.abs(held.replay.action[..., 0] - plain.replay.action[..., 0])
    assert steer_gap.max() > 0.1  # a held lane change: about 0.24 of steer per lane
    with pytest.raises(ConfigError, match="lane_excursion_rate_per_s"):
        preset("default", lane_excursion_rate_per_s=1.0)  # the paper's head sets no target line


def test_a_lane_excursion_heads_for_a_lane_beside_and_ends_there_or_when_it_runs_out():
    from safeplan.agents.noise import LaneExcursions

    rngs = [np.random.default_rng(s) for s in (0, 1)]
    trips = LaneExcursions((2, 3), rngs, rate_per_step=1.0, max_steps=4, steer_per_lane=0.25)
    lane = np.array([[0, 1, 2], [0, 1, 2]])  # right edge, middle, left edge of 3 lanes
    first = trips.steer_offsets(lane, n_lanes=3)
    np.testing.assert_array_equal(trips.target[:, [0, 2]], 1)  # from the edges: inward
    assert set(trips.target[:, 1].tolist()) <= {0, 2}
    np.testing.assert_allclose(first, 0.25 * (trips.target - lane))  # left positive
    arrived = trips.target.copy()
    trips.steer_offsets(arrived, n_lanes=3)  # every car now in the lane it went for
    np.testing.assert_array_equal(np.abs(trips.target - arrived), 1)  # ended; new ones from there
    stuck = LaneExcursions((1, 1), rngs[:1], rate_per_step=1.0, max_steps=3, steer_per_lane=0.25)
    held = [stuck.steer_offsets(np.array([[1]]), n_lanes=3)[0, 0] for _ in range(3)]
    assert len(set(held)) == 1 and held[0] != 0  # one trip, held for max_steps
    assert stuck.steps_left[0, 0] == 0
    stuck.steer_offsets(np.array([[1]]), n_lanes=3)  # ran out: a new trip begins
    assert stuck.steps_left[0, 0] == 2
    alone = LaneExcursions((1, 1), rngs[:1], rate_per_step=1.0, max_steps=3, steer_per_lane=0.25)
    assert alone.steer_offsets(np.array([[0]]), n_lanes=1)[0, 0] == 0.0  # one lane: no trip
