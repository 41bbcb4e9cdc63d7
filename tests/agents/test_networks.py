"""The networks' hand-written backward passes against autograd on the same losses."""

import pytest
import torch

from safeplan.agents.networks import Actor, Critic

OBS, ACT, SEEDS, BATCH = 7, 3, 2, 5


def _generators():
    return [torch.Generator().manual_seed(s) for s in range(SEEDS)]


def _inputs(act_dim: int = ACT):
    gen = torch.Generator().manual_seed(99)
    obs = torch.randn(SEEDS, BATCH, OBS, generator=gen)
    action = torch.rand(SEEDS, BATCH, act_dim, generator=gen)
    return obs, action


def _grads(module) -> list[torch.Tensor]:
    grads = [p.grad.clone() for p in module.parameters()]
    module.zero_grad(set_to_none=True)
    return grads


def _assert_close(manual, auto):
    assert len(manual) == len(auto)
    for m, a in zip(manual, auto, strict=True):
        assert m.shape == a.shape
        torch.testing.assert_close(m, a, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n_q", [1, 2])
def test_critic_backward_matches_autograd(n_q):
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12), n_q=n_q)
    obs, action = _inputs()
    target = torch.randn(SEEDS, BATCH)
    q = critic(obs, action)
    ((q - target) ** 2).mean(dim=-1).sum().backward()
    auto = _grads(critic)
    q_manual, cache = critic.forward_cached(obs, action)
    torch.testing.assert_close(q_manual, q.detach())
    critic.backward(cache, (q_manual - target) * (2.0 / BATCH))
    _assert_close(_grads(critic), auto)


@pytest.mark.parametrize(
    "squash", ["driving", "planner", "planner-low-speed-steer", "lane-keeping", "symmetric"]
)
def test_actor_loss_gradient_through_the_critic_matches_autograd(squash):
    actor = Actor(_generators(), OBS, hidden=(16, 12), act_dim=ACT, squash=squash)
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12), n_q=2)
    with torch.no_grad():  # larger final layers so that the squash slopes matter
        actor.out.weight.mul_(300.0)
    obs, _ = _inputs()
    (-critic(obs, actor(obs))[0].mean(dim=-1)).sum().backward()
    auto = _grads(actor)
    critic.zero_grad(set_to_none=True)
    actor_pass = actor.forward_cached(obs)
    q_first, first_pass = critic.forward_cached(obs, actor_pass.out, twins=1)
    torch.testing.assert_close(q_first[0], critic(obs, actor(obs))[0].detach())
    d_action = critic.action_gradient(first_pass, torch.full_like(q_first, -1.0 / BATCH))
    actor.backward(actor_pass, d_action)
    _assert_close(_grads(actor), auto)
    assert all(p.grad is None for p in critic.parameters())  # the actor's loss leaves them


@pytest.mark.parametrize("squash", ["driving", "planner", "planner-low-speed-steer"])
def test_the_preactivation_penalty_gradient_matches_autograd(squash):
    """DDPG's actor loss with ``actor_preactivation_penalty``: -mean Q + c mean |z|^2."""
    penalty = 0.3
    actor = Actor(_generators(), OBS, hidden=(16, 12), act_dim=ACT, squash=squash)
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12))
    with torch.no_grad():  # saturated outputs: the penalty's part is the one that is left
        actor.out.weight.mul_(300.0)
    obs, _ = _inputs()
    auto_pass = actor.forward_cached(obs)
    loss = -critic(obs, auto_pass.out)[0].mean(dim=-1) + penalty * (auto_pass.z**2).sum(-1).mean(-1)
    loss.sum().backward()
    auto = _grads(actor)
    critic.zero_grad(set_to_none=True)
    actor_pass = actor.forward_cached(obs)
    q_first, first_pass = critic.forward_cached(obs, actor_pass.out, twins=1)
    d_action = critic.action_gradient(first_pass, torch.full_like(q_first, -1.0 / BATCH))
    actor.backward(actor_pass, d_action, actor_pass.z.detach() * (2.0 * penalty / BATCH))
    _assert_close(_grads(actor), auto)


def test_relu_masks_zero_the_gradient_of_dead_units():
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12))
    with torch.no_grad():
        critic.l1.bias[:, :, :8] = -1e3  # half the first layer's units never fire
    obs, action = _inputs()
    _, cache = critic.forward_cached(obs, action)
    critic.backward(cache, torch.ones(1, SEEDS, BATCH))
    assert torch.count_nonzero(critic.l1.weight.grad[:, :, :8]) == 0
    assert torch.count_nonzero(critic.l1.weight.grad[:, :, 8:]) > 0


def test_an_update_flushes_denormals_inside_and_restores_the_setting():
    from safeplan.agents.cpu import denormals_flushed, flushed_denormals

    assert not denormals_flushed()
    with flushed_denormals():
        assert denormals_flushed()
        tiny = torch.tensor([1e-39]) * 1.0  # a float32 denormal
        assert tiny.item() == 0.0
    assert not denormals_flushed()
    assert (torch.tensor([1e-39]) * 1.0).item() != 0.0


def test_the_lane_keeping_head_steers_as_the_controller_before_it_has_learned():
    import math

    from safeplan.agents.policy import EGO_INDEX, lane_keeping_steer
    from safeplan.sim.params import VehicleParams

    actor = Actor(_generators(), 14, hidden=(8, 8), squash="lane-keeping")
    with torch.no_grad():
        actor.out.weight.zero_()
        actor.out.bias.zero_()
    obs = torch.zeros(SEEDS, 4, 14)
    obs[..., EGO_INDEX["lat_offset"]] = torch.tensor([0.5, -0.5, 0.0, 1.0])  # half lane widths
    obs[..., EGO_INDEX["heading"]] = 0.01  # of pi
    action = actor(obs)
    offset_m = obs[..., EGO_INDEX["lat_offset"]] * 3.75 / 2
    want = lane_keeping_steer(offset_m, obs[..., EGO_INDEX["heading"]] * math.pi, VehicleParams())
    torch.testing.assert_close(action[..., 0], want)
    assert (action[:, [0, 2, 3], 0] < 0).all()  # left of the centre or heading left: right
    assert (action[:, 1, 0] > 0).all()  # right of it by more than the heading says: left
    assert torch.count_nonzero(action[..., 1:]) == 0  # no pedals


def test_the_low_speed_planner_head_widens_its_steering_range_below_10_mps_only():
    import math

    from safeplan.agents.policy import EGO_INDEX
    from safeplan.envs.observation import SPEED_SCALE_MPS

    speeds_mps = torch.tensor([30.0, 10.0, 5.0, 1.0, 0.0])
    obs = torch.zeros(SEEDS, len(speeds_mps), 14)
    obs[..., EGO_INDEX["speed"]] = speeds_mps / SPEED_SCALE_MPS
    heads = {
        squash: Actor(_generators(), 14, hidden=(8, 8), squash=squash)
        for squash in ("planner", "planner-low-speed-steer")
    }
    for actor in heads.values():
        with torch.no_grad():  # full left lock and full throttle
            actor.out.weight.zero_()
            actor.out.bias.copy_(torch.tensor([50.0, 50.0, 0.0]))
    plain, wide = (heads[name](obs) for name in ("planner", "planner-low-speed-steer"))
    torch.testing.assert_close(wide[..., 1:], plain[..., 1:])  # the pedals are the planner's
    wheel_deg = wide[0, :, 0] * 45.0
    torch.testing.assert_close(wheel_deg[:2], plain[0, :2, 0] * 45.0)  # 3 deg from 10 m/s up
    torch.testing.assert_close(wheel_deg[:2], torch.full((2,), 3.0))
    # at 5 m/s the lateral acceleration at full lock is 3 deg's at 10 m/s
    expected = math.degrees(math.atan(4.0 * math.tan(math.radians(3.0))))
    assert wheel_deg[2].item() == pytest.approx(expected, rel=1e-5)
    torch.testing.assert_close(wheel_deg[3:], torch.full((2,), 45.0))  # walking pace: full lock


def test_the_low_speed_planner_head_widens_no_further_than_its_widest_range():
    from safeplan.agents.policy import EGO_INDEX

    obs = torch.zeros(SEEDS, 2, 14)  # standing still: the widest range
    actor = Actor(_generators(), 14, hidden=(8, 8), squash="planner-low-speed-steer",
                  low_speed_steer_max_deg=12.0)  # fmt: skip
    with torch.no_grad():
        actor.out.weight.zero_()
        actor.out.bias.copy_(torch.tensor([50.0, 0.0, 0.0]))
    torch.testing.assert_close(actor(obs)[..., 0] * 45.0, torch.full((SEEDS, 2), 12.0))
    obs[..., EGO_INDEX["speed"]] = 0.5  # 20 m/s: the planner's 3 deg
    torch.testing.assert_close(actor(obs)[..., 0] * 45.0, torch.full((SEEDS, 2), 3.0))


@pytest.mark.parametrize("n_q", [1, 2])
def test_a_requery_of_the_critic_equals_its_forward_at_those_actions(n_q):
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12), n_q=n_q)
    obs, action = _inputs()
    _, cache = critic.forward_cached(obs, action)
    other = torch.rand(action.shape, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(critic.requery(cache, other), critic(obs, other), rtol=0, atol=0)


@pytest.mark.parametrize("squash", ["planner", "planner-low-speed-steer", "lane-keeping"])
def test_the_smoothness_term_gradient_matches_autograd(squash):
    """DDPG's actor loss with ``actor_smoothness_penalty``: -mean Q(s, mu(s)) + c mean
    (t(s) - t(s'))^2 over one pass of the states and their next states."""
    from safeplan.agents.ddpg import with_smoothness

    weight = 0.7
    actor = Actor(_generators(), OBS, hidden=(16, 12), act_dim=ACT, squash=squash)
    critic = Critic(_generators(), OBS, ACT, hidden=(16, 12))
    with torch.no_grad():  # the squash slopes matter
        actor.out.weight.mul_(30.0)
    obs, _ = _inputs()
    next_obs = obs + 0.5 * torch.randn(obs.shape, generator=torch.Generator().manual_seed(7))
    now, after = actor(obs), actor(next_obs)
    change = (now[..., 1] - now[..., 2]) - (after[..., 1] - after[..., 2])
    loss = -critic(obs, now)[0].mean(dim=-1) + weight * (change**2).mean(dim=-1)
    loss.sum().backward()
    auto = _grads(actor)
    critic.zero_grad(set_to_none=True)
    full_pass = actor.forward_cached(torch.cat([obs, next_obs], dim=1))
    own_pass = full_pass.head(BATCH)
    torch.testing.assert_close(own_pass.out, now.detach())
    q_first, first_pass = critic.forward_cached(obs, own_pass.out, twins=1)
    d_action = critic.action_gradient(first_pass, torch.full_like(q_first, -1.0 / BATCH))
    d_action, d_z, mean_sq = with_smoothness(full_pass, d_action, None, weight)
    actor.backward(full_pass, d_action, d_z)
    _assert_close(_grads(actor), auto)
    torch.testing.assert_close(mean_sq, (change.detach() ** 2).mean(dim=-1))
