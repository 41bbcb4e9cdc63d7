"""The seed-batched DDPG / TD3 core."""

import numpy as np
import pytest
import torch

from safeplan.agents.ddpg import PRESETS, SeedBatchedDDPG, preset
from safeplan.agents.replay import SeedReplay
from safeplan.agents.trainer import train
from safeplan.envs import EnvConfig
from safeplan.errors import ConfigError

SMALL = {"hidden": (32, 24), "batch_size": 16, "warmup_steps": 50, "buffer_size": 2000}
OBS = 78


def random_batch(rng, seeds: int, batch: int) -> dict[str, np.ndarray]:
    return {
        "obs": rng.random((seeds, batch, OBS), dtype=np.float32),
        "action": rng.random((seeds, batch, 3), dtype=np.float32),
        "reward": rng.random((seeds, batch), dtype=np.float32),
        "next_obs": rng.random((seeds, batch, OBS), dtype=np.float32),
        "terminal": (rng.random((seeds, batch)) < 0.1).astype(np.float32),
    }


def params_of(learner, seed_slot: int) -> list[torch.Tensor]:
    nets = [learner.actor, learner.critic]
    return [p.detach()[seed_slot].clone() for net in nets for p in net.parameters()]


@pytest.mark.parametrize("td3", [False, True])
def test_each_seed_trains_as_it_would_alone(td3):
    cfg = preset("default", td3=td3, **SMALL)
    together = SeedBatchedDDPG(cfg, OBS, seeds=[3, 5])
    alone = SeedBatchedDDPG(cfg, OBS, seeds=[5])
    for a, b in zip(params_of(together, 1), params_of(alone, 0), strict=True):
        assert torch.equal(a, b)  # identical initial weights
    replay_t, replay_a = SeedReplay(2, 500, OBS), SeedReplay(1, 500, OBS)
    rng = np.random.default_rng(0)
    data = random_batch(rng, 2, 300)
    for s in range(2):
        replay_t.add(
            s,
            data["obs"][s],
            data["action"][s],
            data["reward"][s],
            data["next_obs"][s],
            data["terminal"][s],
            np.zeros(300, int),
        )
    replay_a.add(
        0,
        data["obs"][1],
        data["action"][1],
        data["reward"][1],
        data["next_obs"][1],
        data["terminal"][1],
        np.zeros(300, int),
    )
    for _ in range(6):
        bt = replay_t.sample(16, together.sample_rngs)
        ba = replay_a.sample(16, alone.sample_rngs)
        assert np.array_equal(bt["obs"][1], ba["obs"][0])  # identical batches
        together.update(bt)
        alone.update(ba)
    # the same computation, batched: equal to float rounding
    for a, b in zip(params_of(together, 1), params_of(alone, 0), strict=True):
        assert torch.allclose(a, b, atol=1e-6, rtol=1e-5)


def test_target_networks_move_by_tau():
    cfg = preset("default", tau=0.1, **SMALL)
    learner = SeedBatchedDDPG(cfg, OBS, seeds=[0])
    old_target = [p.clone() for p in learner.actor_target.parameters()]
    learner.update(random_batch(np.random.default_rng(1), 1, 16))
    for old, new, online in zip(
        old_target, learner.actor_target.parameters(), learner.actor.parameters(), strict=True
    ):
        assert torch.allclose(new, 0.9 * old + 0.1 * online, atol=1e-7)
    assert not torch.equal(old_target[0], next(learner.actor_target.parameters()))


def test_final_layers_start_small_and_actions_are_in_the_box():
    learner = SeedBatchedDDPG(preset("default"), OBS, seeds=[0, 1])
    assert learner.actor.out.weight.abs().max() <= 3e-3
    assert learner.critic.out.weight.abs().max() <= 3e-3
    action = learner.act(np.random.default_rng(0).normal(size=(2, 50, OBS)).astype(np.float32) * 5)
    assert action.shape == (2, 50, 3)
    assert np.all(action[..., 0] >= -1) and np.all(action[..., 0] <= 1)
    assert np.all(action[..., 1:] >= 0) and np.all(action[..., 1:] <= 1)


def test_replay_wraps_around():
    replay = SeedReplay(1, 5, 2)
    for k in range(7):
        replay.add(
            0,
            np.full((1, 2), k),
            np.zeros((1, 3)),
            np.array([k]),
            np.zeros((1, 2)),
            np.zeros(1),
            np.zeros(1, int),
        )
    assert replay.size[0] == 5 and replay.position[0] == 2
    assert sorted(replay.reward[0].tolist()) == [2, 3, 4, 5, 6]  # the two oldest overwritten


def test_presets_are_documented_values():
    assert PRESETS["paper"].actor_lr == PRESETS["paper"].critic_lr == 1e-6
    assert PRESETS["paper"].batch_size == 32 and PRESETS["paper"].hidden == (400, 300)
    assert (PRESETS["default"].actor_lr, PRESETS["default"].critic_lr) == (1e-4, 1e-3)
    assert (PRESETS["default"].gamma, PRESETS["default"].tau) == (0.99, 0.005)
    np.testing.assert_array_equal(PRESETS["default"].noise_scale, [0.05, 0.2, 0.2])
    assert preset("default", noise_sigma_steer=None).noise_scale.tolist() == [0.2, 0.2, 0.2]
    with pytest.raises(ConfigError, match="warmup_actions"):
        preset("default", warmup_actions="random")
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("fast")
    with pytest.raises(ConfigError, match=r"ddpg\.tau"):
        preset("default", tau=0.0)


@pytest.mark.parametrize(("name", "td3"), [("default", False), ("paper", False), ("default", True)])
def test_tiny_learn_runs(name, td3):
    cfg = preset(name, td3=td3, **SMALL)
    learner, log = train(EnvConfig.make("sudden-slowdown"), seeds=[0, 1], env_steps=150, config=cfg)
    assert learner.updates > 0
    assert all(torch.isfinite(p.detach()).all() for p in learner.critic.parameters())
    assert any(len(r) for r in log.returns)


def test_same_seed_same_weights_and_seed_alone_matches_warmup():
    cfg = preset("default", **SMALL)
    env = EnvConfig.make("sudden-slowdown")
    a, _log_a = train(env, seeds=[4], env_steps=120, config=cfg)
    b, _log_b = train(env, seeds=[4], env_steps=120, config=cfg)
    for p, q in zip(params_of(a, 0), params_of(b, 0), strict=True):
        assert torch.equal(p, q)  # bit for bit on the CPU
    _both, log_both = train(env, seeds=[9, 4], env_steps=50, config=cfg)  # warm-up only
    _alone, log_alone = train(env, seeds=[4], env_steps=50, config=cfg)
    assert log_both.returns[1] == log_alone.returns[0]


def test_a_learned_actor_runs_through_the_evaluation_suite():
    from safeplan.agents.policies import LearnedPolicy
    from safeplan.experiments.evaluate import run_policy

    learner = SeedBatchedDDPG(preset("default", **SMALL), OBS, seeds=[0, 1])
    policy = LearnedPolicy(learner, seed_slot=1)
    out = run_policy(policy, "sudden-slowdown", episodes=4, seed=10_000)
    assert out.collided.shape == (4, 1)
    obs = np.zeros((3, 1, OBS), dtype=np.float32)
    assert np.allclose(
        policy.act(obs), learner.act(np.zeros((2, 3, OBS), np.float32))[1].reshape(3, 1, 3)
    )


def test_with_an_episode_budget_each_seed_ends_as_it_would_alone():
    cfg = preset("default", **SMALL)
    env = EnvConfig.make("sudden-slowdown")
    _, together = train(env, seeds=[2, 6], env_steps=0, config=cfg, episodes=3)
    _, alone = train(env, seeds=[6], env_steps=0, config=cfg, episodes=3)
    assert together.records[1][:3] == alone.records[0][:3]
    for a, b in zip(params_of(together.final[1], 0), params_of(alone.final[0], 0), strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_exploration_decays_to_its_floor_and_stays_constant_by_default():
    from safeplan.agents.ddpg import NOISE_FLOOR, DDPGConfig

    decaying = DDPGConfig(noise_decay_episodes=100)
    assert decaying.noise_factor(np.array([0, 50, 100, 1000])).tolist() == [
        1.0,
        0.5,
        NOISE_FLOOR,
        NOISE_FLOOR,
    ]
    assert DDPGConfig().noise_factor(np.array([0, 10_000])).tolist() == [1.0, 1.0]
    with pytest.raises(ConfigError, match="noise_decay_episodes"):
        DDPGConfig(noise_decay_episodes=-1)


def test_lane_search_is_refused_without_the_lane_keeping_head():
    with pytest.raises(ConfigError, match=r"lane_search_weight: .*not 'planner'"):
        preset("planner", action_head="planner", lane_search_weight=1.0)
    with pytest.raises(ConfigError, match="lane_search_weight"):
        preset("planner", lane_search_weight=-1.0)


def test_the_smoothness_term_is_refused_without_one_signed_acceleration():
    with pytest.raises(ConfigError, match=r"actor_smoothness_penalty: .*not 'driving'"):
        preset("default", actor_smoothness_penalty=1.0)  # the paper's throttle and brake
    with pytest.raises(ConfigError, match="actor_smoothness_penalty"):
        preset("planner", actor_smoothness_penalty=-1.0)


def _lane_search_learner(
    weight: float, margin: float = 0.0
) -> tuple[SeedBatchedDDPG, torch.Tensor]:
    cfg = preset("planner", lane_search_weight=weight, lane_search_margin=margin, **SMALL)
    learner = SeedBatchedDDPG(cfg, OBS, seeds=[3, 5], squash="lane-keeping")
    with torch.no_grad():  # aims spread over the lanes, and a critic that tells them apart
        learner.actor.out.weight[..., 0].mul_(3000.0)
        learner.critic.l2.weight[:, -3:, :].mul_(30.0)
    obs = torch.as_tensor(np.random.default_rng(1).random((2, 64, OBS), dtype=np.float32))
    return learner, obs


def test_the_lane_search_pulls_a_car_that_stays_toward_the_better_lane_and_matches_autograd():
    """The term's gradient, against autograd on weight * mean_b (aim - lane)^2, where
    lane is the better-rated centre of the lane left or right of a sample that aims at
    its own lane, wherever it beats the actor's action by the margin (found here by its
    own loop over the samples)."""
    from safeplan.agents.networks import LANE_TARGET_LANES, LANE_TARGET_STEER

    weight, margin = 0.7, 0.002
    learner, obs = _lane_search_learner(weight, margin)
    actor, critic = learner.actor, learner.critic
    with torch.no_grad():
        actor_pass = actor.forward_cached(obs)
        q_own, critic_pass = critic.forward_cached(obs, actor_pass.out, twins=1)
        d_z, pulled = learner._lane_search_gradient(actor_pass, critic_pass, q_own[0])
    aim = LANE_TARGET_LANES * actor_pass.steer_tanh[..., 0]
    q_at = {}  # each lane centre's Q, with the actor's pedals, as the car would execute it
    for lane in (-1.0, 1.0):
        proposal = actor_pass.out.clone()
        proposal[..., 0] += LANE_TARGET_STEER * (lane - aim) / LANE_TARGET_LANES
        q_at[lane] = critic(obs, proposal.clamp(-1.0, 1.0))[0]
    want = aim.clone()
    for s in range(2):
        for b in range(64):
            if abs(aim[s, b]) > 0.5:
                continue  # aims at another lane already: left alone
            best_q = q_own[0, s, b] + margin
            for lane, q in q_at.items():
                if q[s, b] > best_q:
                    best_q, want[s, b] = q[s, b], lane
    assert torch.equal(pulled.bool(), want != aim)
    assert 0 < int(pulled.sum()) < pulled.numel()  # some samples pulled, some not
    z = actor_pass.z.clone().requires_grad_(True)
    loss = weight * ((LANE_TARGET_LANES * torch.tanh(z[..., 0]) - want) ** 2).mean(dim=-1)
    loss.sum().backward()
    torch.testing.assert_close(d_z, z.grad, rtol=1e-5, atol=1e-7)


def test_a_critic_that_rates_every_action_alike_pulls_nothing():
    learner, obs = _lane_search_learner(1.0)
    with torch.no_grad():
        learner.critic.out.weight.zero_()  # Q = its bias whatever the action
        actor_pass = learner.actor.forward_cached(obs)
        q_own, critic_pass = learner.critic.forward_cached(obs, actor_pass.out, twins=1)
        d_z, pulled = learner._lane_search_gradient(actor_pass, critic_pass, q_own[0])
    assert not pulled.any() and not d_z.any()


def test_an_update_with_lane_search_reports_the_share_pulled():
    learner, _ = _lane_search_learner(1.0)
    losses = learner.update(random_batch(np.random.default_rng(2), 2, 16))
    assert losses["lane_pulled"].shape == (2,)
    assert ((0.0 <= losses["lane_pulled"]) & (losses["lane_pulled"] <= 1.0)).all()
