"""Actor and critic MLPs for S independent runs at once: every weight carries a
leading seed axis, so one batched matmul (``torch.baddbmm``) serves all seeds and one
optimizer step updates them all, while no number flows between seeds.

Architecture (Lillicrap et al. 2015, "Continuous control with deep reinforcement
learning", section 7): actor ``obs -> 400 -> 300 -> action``; critic ``obs -> 400``,
then the action joins, ``-> 300 -> 1``; ReLU; hidden layers initialised in
``U[-1/sqrt(fan_in), 1/sqrt(fan_in)]``, final layers in ``U[-3e-3, 3e-3]``. The actor's
steer output is tanh (in [-1, 1]); throttle and brake are sigmoids (in [0, 1])
(``squash="driving"``). For other continuous-control envs (``squash="symmetric"``)
every output is tanh, to be scaled to the env's box by the caller.

Hand-written backward passes. Besides ``forward`` (autograd), each network has
``forward_cached`` (the forward pass, keeping what its backward needs) and
``backward`` (the gradients of a loss from the gradient at the output, written into
each parameter's ``.grad``). The DDPG update uses these: they skip autograd's graph
bookkeeping, and the actor's loss needs the critic's gradient with respect to the
action only, not its weights, which autograd computes and drops (1.25-1.5x faster
updates, benchmarks/update_step.py). ``tests/agents/test_networks.py`` checks
every gradient against autograd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from safeplan.agents.policy import EGO_INDEX, OFFSET_GAIN_RAD_PER_M, lane_keeping_steer
from safeplan.envs.observation import SPEED_SCALE_MPS
from safeplan.sim.params import VehicleParams
from safeplan.sim.step import ACTION_HIGH, ACTION_LOW

FINAL_INIT = 3e-3
# heads onto the env's [steer, throttle, brake]
DRIVING_SQUASHES = ("driving", "planner", "planner-low-speed-steer", "lane-keeping")
PLANNER_SQUASHES = ("planner", "planner-low-speed-steer")  # steer and one signed acceleration
# heads whose throttle and brake are one signed acceleration t = tanh(z1)
SIGNED_ACCEL_HEADS = (*PLANNER_SQUASHES, "lane-keeping")
SQUASHES = (*DRIVING_SQUASHES, "symmetric")
# heads whose steer is read off the raw observation as well as the actor's output: they
# need raw inputs (no normalize_obs), and their backward keeps tanh(z0)
READS_OBSERVATION = ("lane-keeping", "planner-low-speed-steer")
# the planner head's steering range: +-3 deg of wheel (the paper's +-45 deg box scaled by
# 1/15). At 30 m/s, 1.4 deg already reaches the mu g yaw-rate bound, so +-45 deg leaves
# nearly all of the actor's output range past it; 3 deg keeps lane changes possible at
# 10 m/s (docs/decisions.md)
PLANNER_STEER_DEG = 3.0
PLANNER_STEER_FRACTION = PLANNER_STEER_DEG / 45.0
# "planner-low-speed-steer": the same +-3 deg from WIDE_STEER_BELOW_MPS up; below it the
# range widens so that the path's lateral acceleration at full lock stays what 3 deg
# gives at that speed (tan(range) = tan(3 deg) (v_c / v)^2), up to a widest range
# (``ddpg.low_speed_steer_max_deg``; 45 deg, the vehicle's, from about 2.3 m/s down).
# A car behind a stopped one can then steer around it in a few metres at walking
# pace, where 3 deg needs 13.8 m at any speed (docs/decisions.md)
WIDE_STEER_BELOW_MPS = 10.0
# "lane-keeping": the lane-keeping controller (agents.policy.lane_keeping_steer, read
# from the observation's offset and heading) steering toward a target line the actor
# sets, up to LANE_TARGET_LANES lanes either side of the lane centre: tanh(z0) = 1 is
# the controller's steer for an offset of that many lanes, and the controller settles
# the car on the target line. An untrained actor (z0 near 0) keeps its lane; a lane
# change is one output held for a few seconds (the plain planner head's +-3 deg, held,
# settles about 1 m off the centre under lane keeping)
LANE_WIDTH_M = 3.75  # the observation's lat_offset is in half lane widths
DEFAULT_VEHICLE = VehicleParams()  # the steering range the head's controller assumes
LANE_TARGET_LANES = 1.5
LANE_TARGET_STEER = (
    OFFSET_GAIN_RAD_PER_M
    * LANE_TARGET_LANES
    * LANE_WIDTH_M
    / math.radians(DEFAULT_VEHICLE.max_steer_deg)
)  # steer per unit of tanh(z0): the controller's gain times the target offset


def planner_steer_fraction(obs: torch.Tensor, widest_deg: float) -> torch.Tensor:
    """(..., 1) the low-speed planner head's steering range for each observation, as a
    fraction of the vehicle's 45 deg, from the observation's own speed."""
    speed_mps = obs[..., EGO_INDEX["speed"] : EGO_INDEX["speed"] + 1] * SPEED_SCALE_MPS
    widening = (WIDE_STEER_BELOW_MPS / speed_mps.clamp(min=1e-3)) ** 2
    tan_range = math.tan(math.radians(PLANNER_STEER_DEG)) * widening.clamp(min=1.0)
    tan_range = tan_range.clamp(max=math.tan(math.radians(widest_deg)))
    return torch.atan(tan_range) / math.radians(DEFAULT_VEHICLE.max_steer_deg)


def lane_keeping_from_obs(obs: torch.Tensor) -> torch.Tensor:
    """(..., 1) the lane-keeping controller's steer for each observation."""
    offset_m = obs[..., EGO_INDEX["lat_offset"] : EGO_INDEX["lat_offset"] + 1] * (
        0.5 * LANE_WIDTH_M
    )
    heading_rad = obs[..., EGO_INDEX["heading"] : EGO_INDEX["heading"] + 1] * math.pi
    return lane_keeping_steer(offset_m, heading_rad, DEFAULT_VEHICLE)


def action_bounds(squash: str, act_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The box the actor's outputs live in (the planner's steer spans its own range)."""
    if squash in DRIVING_SQUASHES:
        low = torch.tensor(ACTION_LOW, dtype=torch.float32)
        high = torch.tensor(ACTION_HIGH, dtype=torch.float32)
        # (lane-keeping's steer spans the box, as the low-speed planner head's does)
        if squash == "planner":
            low[0], high[0] = -PLANNER_STEER_FRACTION, PLANNER_STEER_FRACTION
        return low, high
    return -torch.ones(act_dim), torch.ones(act_dim)


def signed_acceleration(action: torch.Tensor) -> torch.Tensor:
    """t = tanh(z1) of a SIGNED_ACCEL_HEADS action [steer, relu(t), relu(-t)]: throttle
    less brake, -1 full brake to +1 full throttle (the action's last axis dropped)."""
    return action[..., 1] - action[..., 2]


def signed_acceleration_gradient(action: torch.Tensor, d_action: torch.Tensor) -> torch.Tensor:
    """dL/dt from dL/d[steer, throttle, brake]: t reaches the car through the throttle
    where it is positive, through the brake (as -t) otherwise."""
    return torch.where(signed_acceleration(action) > 0, d_action[..., 1], -d_action[..., 2])


class SeedLinear(nn.Module):
    """``y[s] = x[s] @ W[s] + b[s]`` for every seed s; x (S, B, in) -> (S, B, out)."""

    def __init__(
        self,
        generators: list[torch.Generator],
        fan_in: int,
        fan_out: int,
        bound: float | None = None,
    ):
        super().__init__()
        seeds = len(generators)
        bound = 1.0 / math.sqrt(fan_in) if bound is None else bound
        weight = torch.empty(seeds, fan_in, fan_out)
        bias = torch.empty(seeds, 1, fan_out)
        for s, gen in enumerate(generators):  # each seed's init from its own stream
            weight[s].uniform_(-bound, bound, generator=gen)
            bias[s].uniform_(-bound, bound, generator=gen)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)

    def set_grads(self, x: torch.Tensor, d_out: torch.Tensor) -> None:
        """Gradients of the weight and bias for input x and output gradient d_out."""
        self.weight.grad = torch.bmm(x.transpose(1, 2), d_out)
        self.bias.grad = d_out.sum(dim=1, keepdim=True)


@dataclass
class _Pass:
    """What one forward pass keeps for its backward: each layer's input and the
    network's output (ReLU masks are read back from the layer inputs, which are
    post-ReLU activations)."""

    x0: torch.Tensor
    x1: torch.Tensor
    x2: torch.Tensor
    out: torch.Tensor
    z: torch.Tensor | None = None  # the actor output layer's pre-activation, before its squash
    # the lane-keeping and low-speed planner heads' tanh(z0): their steer less the
    # controller's part, or over its range, would lose it to rounding where tanh saturates
    steer_tanh: torch.Tensor | None = None

    def head(self, n: int) -> _Pass:
        """The pass of the first ``n`` rows of each seed's batch."""
        rows = [None if t is None else t[:, :n] for t in (self.z, self.steer_tanh)]
        return _Pass(self.x0[:, :n], self.x1[:, :n], self.x2[:, :n], self.out[:, :n], *rows)


def _relu_backward(d: torch.Tensor, activation: torch.Tensor) -> torch.Tensor:
    """ReLU's gradient, read from its output (as autograd: zero where the input <= 0).
    autograd's own kernel: one pass, where ``d * (activation > 0)`` made a mask and
    cast it (10% of a 10-seed update; benchmarks/update_step.py)."""
    return torch.ops.aten.threshold_backward(d, activation, 0.0)


class Actor(nn.Module):
    """Deterministic policy for S seeds: obs (S, B, obs_dim) -> action (S, B, act_dim)."""

    def __init__(
        self,
        generators: list[torch.Generator],
        obs_dim: int,
        hidden: tuple[int, int] = (400, 300),
        act_dim: int = 3,
        squash: str = "driving",
        low_speed_steer_max_deg: float = 45.0,  # the planner-low-speed-steer head's widest
    ):
        super().__init__()
        if squash not in SQUASHES or (squash in DRIVING_SQUASHES and act_dim != 3):
            raise ValueError(f"actor: squash {squash!r} with {act_dim} actions")
        h1, h2 = hidden
        self.squash = squash
        self.widest_steer_deg = float(low_speed_steer_max_deg)
        self.l1 = SeedLinear(generators, obs_dim, h1)
        self.l2 = SeedLinear(generators, h1, h2)
        self.out = SeedLinear(generators, h2, act_dim, bound=FINAL_INIT)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.forward_cached(obs).out

    def _squash(self, z: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        if self.squash == "symmetric":
            return torch.tanh(z)
        if self.squash == "lane-keeping":
            planner = self._squash_planner(z)
            target = (LANE_TARGET_STEER / PLANNER_STEER_FRACTION) * planner[..., :1]  # of tanh(z0)
            return torch.cat([target + lane_keeping_from_obs(obs), planner[..., 1:]], dim=-1)
        if self.squash == "planner":
            return self._squash_planner(z)
        if self.squash == "planner-low-speed-steer":
            planner = self._squash_planner(z)
            fraction = planner_steer_fraction(obs, self.widest_steer_deg)
            widened = planner[..., :1] * (fraction / PLANNER_STEER_FRACTION)
            return torch.cat([widened, planner[..., 1:]], dim=-1)
        return torch.cat([torch.tanh(z[..., :1]), torch.sigmoid(z[..., 1:])], dim=-1)

    @staticmethod
    def _squash_planner(z: torch.Tensor) -> torch.Tensor:
        """A physically scaled steer and one signed acceleration onto throttle / brake:
        an untrained actor (z near 0) drives straight and coasts (the third output is
        unused)."""
        t = torch.tanh(z[..., :2])
        steer = PLANNER_STEER_FRACTION * t[..., :1]
        return torch.cat([steer, torch.relu(t[..., 1:2]), torch.relu(-t[..., 1:2])], dim=-1)

    def forward_cached(self, obs: torch.Tensor) -> _Pass:
        """The forward pass with what ``backward`` needs (tracked by autograd unless
        called under ``torch.no_grad``, as the DDPG update does)."""
        h1 = torch.relu(self.l1(obs))
        h2 = torch.relu(self.l2(h1))
        z = self.out(h2)
        steer_tanh = torch.tanh(z[..., :1]) if self.squash in READS_OBSERVATION else None
        return _Pass(obs, h1, h2, self._squash(z, obs), z, steer_tanh)

    @torch.no_grad()
    def backward(
        self, cache: _Pass, d_action: torch.Tensor, d_preactivation: torch.Tensor | None = None
    ) -> None:
        """Parameter gradients from the gradient at the (squashed) action, plus, if
        given, a gradient at the pre-activation ``cache.z`` (a penalty on it)."""
        a = cache.out
        if self.squash == "symmetric":
            d_z = d_action * (1 - a * a)
        elif self.squash in SIGNED_ACCEL_HEADS:
            if self.squash == "planner":
                scale = PLANNER_STEER_FRACTION
            elif self.squash == "lane-keeping":
                scale = LANE_TARGET_STEER
            else:  # the low-speed head's range, per observation
                scale = planner_steer_fraction(cache.x0, self.widest_steer_deg)
            # tanh(z0) (the lane-keeping head's controller part has no weights)
            steer_t = a[..., :1] / scale if cache.steer_tanh is None else cache.steer_tanh
            accel_t = signed_acceleration(a)[..., None]
            d_accel = signed_acceleration_gradient(a, d_action)[..., None]
            d_z = torch.cat([
                d_action[..., :1] * scale * (1 - steer_t * steer_t),
                d_accel * (1 - accel_t * accel_t),
                torch.zeros_like(a[..., 2:3]),
            ], dim=-1)  # fmt: skip
        else:  # tanh'(z) = 1 - tanh^2 for steer, sigmoid'(z) = s (1 - s) for the rest
            slope = torch.cat([1 - a[..., :1] * a[..., :1], a[..., 1:] * (1 - a[..., 1:])], -1)
            d_z = d_action * slope
        if d_preactivation is not None:
            d_z = d_z + d_preactivation
        self.out.set_grads(cache.x2, d_z)
        d_h2 = _relu_backward(torch.bmm(d_z, self.out.weight.transpose(1, 2)), cache.x2)
        self.l2.set_grads(cache.x1, d_h2)
        d_h1 = _relu_backward(torch.bmm(d_h2, self.l2.weight.transpose(1, 2)), cache.x1)
        self.l1.set_grads(cache.x0, d_h1)


class Critic(nn.Module):
    """Q(obs, action) for S seeds and ``n_q`` critics each (2: TD3's twins), stacked on
    the seed axis as ``n_q * S`` independent networks: (S, B, .) -> (n_q, S, B)."""

    def __init__(
        self,
        generators: list[torch.Generator],
        obs_dim: int,
        act_dim: int = 3,
        hidden: tuple[int, int] = (400, 300),
        n_q: int = 1,
    ):
        super().__init__()
        h1, h2 = hidden
        self.n_q, self.act_dim = n_q, act_dim
        stacked = [g for _ in range(n_q) for g in generators]  # q-major: twin k of seed s
        self.l1 = SeedLinear(stacked, obs_dim, h1)
        self.l2 = SeedLinear(stacked, h1 + act_dim, h2)
        self.out = SeedLinear(stacked, h2, 1, bound=FINAL_INIT)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.forward_cached(obs, action)[0]

    def forward_cached(self, obs: torch.Tensor, action: torch.Tensor, twins: int | None = None):
        """Q of the first ``twins`` critics (all by default) as (twins, S, B), with the
        pass kept for ``backward`` (tracked by autograd unless under ``torch.no_grad``)."""
        twins = self.n_q if twins is None else twins
        seeds, batch = obs.shape[0], obs.shape[1]
        rows = twins * seeds
        if twins > 1:
            obs, action = obs.repeat(twins, 1, 1), action.repeat(twins, 1, 1)
        h1 = torch.relu(torch.baddbmm(self.l1.bias[:rows], obs, self.l1.weight[:rows]))
        x1, h2, q = self._after_first_layer(h1, action)
        return q.view(twins, seeds, batch), _Pass(obs, x1, h2, q)

    def _after_first_layer(self, h1: torch.Tensor, action: torch.Tensor):
        """(x1, h2, q) of the critics' rows of ``h1`` (rows, B, h1) at ``action``."""
        rows = h1.shape[0]
        x1 = torch.cat([h1, action], dim=-1)
        h2 = torch.relu(torch.baddbmm(self.l2.bias[:rows], x1, self.l2.weight[:rows]))
        q = torch.baddbmm(self.out.bias[:rows], h2, self.out.weight[:rows])
        return x1, h2, q

    @torch.no_grad()
    def requery(self, cache: _Pass, action: torch.Tensor) -> torch.Tensor:
        """Q (twins, S, B) of the critics of ``cache`` at other actions (S, B, act_dim)
        for the same observations: the first layer, which reads the observation alone,
        is taken from the cache."""
        rows, seeds, batch = cache.out.shape[0], action.shape[0], action.shape[1]
        h1 = cache.x1[..., : cache.x1.shape[-1] - self.act_dim]
        q = self._after_first_layer(h1, action.repeat(rows // seeds, 1, 1))[2]
        return q.view(rows // seeds, seeds, batch)

    @torch.no_grad()
    def backward(self, cache: _Pass, d_q: torch.Tensor) -> None:
        """Parameter gradients of every twin from d_q (n_q, S, B)."""
        if cache.out.shape[0] != self.out.weight.shape[0]:
            raise ValueError("critic backward: the forward pass must cover every twin")
        g = d_q.reshape(cache.out.shape)
        self.out.set_grads(cache.x2, g)
        d_h2 = _relu_backward(torch.bmm(g, self.out.weight.transpose(1, 2)), cache.x2)
        self.l2.set_grads(cache.x1, d_h2)
        hidden = cache.x1.shape[-1] - self.act_dim
        w_hidden = self.l2.weight[:, :hidden, :]
        d_h1 = _relu_backward(torch.bmm(d_h2, w_hidden.transpose(1, 2)), cache.x1[..., :hidden])
        self.l1.set_grads(cache.x0, d_h1)

    @torch.no_grad()
    def action_gradient(self, cache: _Pass, d_q: torch.Tensor) -> torch.Tensor:
        """dLoss/daction (S, B, act_dim) for the critics of ``cache`` (one twin: the
        actor's loss uses the first critic only); no parameter gradients."""
        rows = cache.out.shape[0]
        g = d_q.reshape(cache.out.shape)
        d_h2 = _relu_backward(torch.bmm(g, self.out.weight[:rows].transpose(1, 2)), cache.x2)
        w_action = self.l2.weight[:rows, -self.act_dim :, :]
        return torch.bmm(d_h2, w_action.transpose(1, 2))
