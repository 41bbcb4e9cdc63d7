"""DDPG (Lillicrap et al. 2015) for S independent seeds at once, TD3 (Fujimoto et al.
2018) as flags on the same code.

Written as the paper reads: critic target ``y = r + gamma (1 - terminal) Q'(s',
mu'(s'))`` (TD3: the smaller of twin target critics, at a target action smoothed by
clipped noise), critic loss ``(Q(s, a) - y)^2``, actor loss ``-Q(s, mu(s))`` (TD3:
every ``policy_delay`` updates), Polyak targets ``theta' <- tau theta + (1 - tau) theta'``.

Seed batching: each seed's losses are means over its own batch and are summed across
seeds, so each seed's gradient is that of its own loss; Adam works element by element;
so seed s trains exactly as it would alone (same initial weights, same batches, same
noise), only in one process and one optimizer step.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from safeplan.agents.cpu import flushed_denormals
from safeplan.agents.networks import (
    DRIVING_SQUASHES,
    LANE_TARGET_LANES,
    LANE_TARGET_STEER,
    READS_OBSERVATION,
    SIGNED_ACCEL_HEADS,
    Actor,
    Critic,
    action_bounds,
    signed_acceleration,
)
from safeplan.agents.normalization import RunningNormalizer
from safeplan.agents.safety import SHIELD_FORMS
from safeplan.envs.observation import OBSERVATIONS
from safeplan.errors import ConfigError
from safeplan.sim.params import check_choice, check_range, whole

NOISE_FLOOR = 0.1  # decayed exploration keeps a tenth of its scale
SHIELDS = ("none", *SHIELD_FORMS)


@dataclass(frozen=True)
class DDPGConfig:
    """Hyperparameters; see PRESETS for the documented sets."""

    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 128
    hidden: tuple[int, int] = (400, 300)
    buffer_size: int = 200_000
    warmup_steps: int = 250  # batched env steps before learning (x copies = transitions)
    gradient_steps_per_env_step: float = 1.0
    noise: str = "ou"  # "ou" or "gaussian"
    noise_sigma: float = 0.2  # throttle and brake (and steer unless noise_sigma_steer)
    # steer's own scale: 1.0 of steer is 45 deg, and at highway speed a steer of 0.1 held
    # for 2 s leaves the road, so OU noise of 0.2 on steer ends nearly every episode
    # off-road before anything is learned (measured, docs/decisions.md)
    noise_sigma_steer: float | None = 0.05
    # exploration decays linearly to NOISE_FLOOR of its scale over this many of a seed's
    # episodes (0: never; the paper's DDPG keeps it constant)
    noise_decay_episodes: int = 0
    # "policy": actor + noise from the first step, as Lillicrap et al. (no random
    # warm-up); "uniform" over the box (SB3's learning_starts): +-45 deg steering noise
    warmup_actions: str = "policy"
    td3: bool = False  # twin critics, delayed actor, target smoothing
    # the actor's head on the env's [steer, throttle, brake]: "driving" (the paper's:
    # tanh steer over +-45 deg, sigmoid throttle and brake), "planner" (steer over
    # +-3 deg, one signed acceleration onto throttle and brake), "planner-low-speed-steer"
    # (the same, its steering range widening below 10 m/s up to 45 deg) or "lane-keeping"
    # (the lane-keeping controller toward a target line up to 1.5 lanes either side, and
    # the planner's acceleration); networks.py
    action_head: str = "driving"
    # the planner-low-speed-steer head's widest steering range [deg], reached at low speed
    low_speed_steer_max_deg: float = 45.0
    # the safety layer between the actor and the car, in training and deployment:
    # "none", "rss" or "rss-barrier" (rss with control-barrier caps that keep the car
    # from crossing the RSS distance and the speed limit at all; agents/safety.py); the
    # buffer stores the action the car executed,
    # and each AV step it intervenes costs the learner ``shield_penalty`` of reward
    shield: str = "none"
    shield_penalty: float = 0.0
    # the layer's comfort limit [m/s^3]: the actor's commanded acceleration moves from
    # the car's acceleration now by at most this times dt a step away from coasting, and
    # by at most shield_release_mps3 times dt back toward it (0: none, and the same
    # rate back; agents/safety.py)
    shield_jerk_mps3: float = 0.0
    shield_release_mps3: float = 0.0
    # the comfort limit in deployment only (evaluate, render): the actor learns without
    # it, so its critic's actions are the ones the car executes, and the deployed car
    # still drives with it (measured against the limit in training: docs/decisions.md)
    shield_jerk_deployed_only: bool = False
    # what the buffer learns from where the layer acted: "executed" (the action the car
    # executed, its reward less the penalty) or "both" (that action with its reward, and
    # the actor's own action with the reward less the penalty: Alshiekh et al., AAAI
    # 2018, "Safe reinforcement learning via shielding", which keeps the critic from
    # never seeing the actions the actor proposes)
    shield_store: str = "executed"
    # leader-follower: the leader's learner also trains on its followers' transitions,
    # each with the follower's own reward (the paper stores the leader's alone)
    learn_from_followers: bool = False
    # leader-follower: the followers' actions carry exploration noise too, drawn as the
    # leader's are (the paper's followers drive the parameters they received, without
    # it); with learn_from_followers the leader's learner then sees what its actor's
    # neighbours do from the followers' situations, not only what it does
    explore_followers: bool = False
    # what the actor and critic take in: "paper" (the env's observation) or
    # "planner-v1" (with the lane-resolved block of envs.observation.lane_features)
    observation: str = "paper"
    # the networks take each feature less its running mean over the observations the
    # actor has driven on, over its running standard deviation (agents/normalization.py);
    # the statistics are kept in checkpoints and exported actors
    normalize_obs: bool = False
    # the actor's loss also charges this times the mean square of its output layer's
    # pre-activation: a squashed output driven deep into tanh's flat tail (full brake
    # held from the first state) has almost no gradient left to leave it by, and the
    # penalty gives it one (the pre-tanh mean regulariser of SAC's reference code, 1e-3)
    actor_preactivation_penalty: float = 0.0
    # the planner and lane-keeping heads' actor loss also charges this times the mean
    # square of how much the signed acceleration command (tanh(z1): -1 full brake, +1
    # full throttle) changes from a state to the next state the buffer holds: the
    # temporal term of CAPS (Mysore et al., ICRA 2021, "Regularizing action policies for
    # smooth control"), so that the actor's own command is smooth where the comfort
    # limit would otherwise clip it (0: none)
    actor_smoothness_penalty: float = 0.0
    # the lane-keeping head's actor loss also charges this times the square of how far
    # [lanes] its target line lies from the centre of the left or right lane, where the
    # actor aims at its own lane and the critic rates that centre, with the actor's
    # acceleration, above the actor's own action by more than lane_search_margin (0:
    # none): a Q-filtered behaviour-cloning term (Nair et al., ICRA 2018), its
    # demonstrations the critic's own lane changes. Not in the preset: to the critic a
    # one-step lane change is worth about +0.01 whether the car waits behind a stopped
    # car or not, so the term cannot tell where to pull (docs/decisions.md)
    lane_search_weight: float = 0.0
    # [return]: what a lane change must be worth beyond the actor's own action for the
    # term to pull (waiting behind a stopped car forgoes up to about 0.1 of progress a
    # step)
    lane_search_margin: float = 0.5
    # the lane-keeping head's exploration also holds lane changes: each AV not in one
    # starts one at this rate [1/s] toward a lane beside it, its target line moved onto
    # that lane's centre until it is there or lane_excursion_max_s has passed (0: none;
    # agents/noise.py LaneExcursions)
    lane_excursion_rate_per_s: float = 0.0
    lane_excursion_max_s: float = 5.0
    policy_delay: int = 2
    target_noise: float = 0.2
    target_noise_clip: float = 0.5

    def noise_factor(self, episodes_done: np.ndarray) -> np.ndarray:
        """Multiplier of the exploration noise after ``episodes_done`` of a seed's episodes."""
        if self.noise_decay_episodes == 0:
            return np.ones(np.shape(episodes_done))
        left = 1.0 - np.asarray(episodes_done, dtype=np.float64) / self.noise_decay_episodes
        return np.maximum(left, NOISE_FLOOR)

    @property
    def noise_scale(self) -> np.ndarray:
        """Exploration noise scale per action dimension [steer, throttle, brake]."""
        steer = self.noise_sigma if self.noise_sigma_steer is None else self.noise_sigma_steer
        return np.array([steer, self.noise_sigma, self.noise_sigma])

    def __post_init__(self) -> None:
        self._check_types()
        for name in ("actor_lr", "critic_lr"):
            check_range("ddpg", name, getattr(self, name), 1e-9, 1.0)
        check_range("ddpg", "gamma", self.gamma, 0.0, 1.0)
        check_range("ddpg", "tau", self.tau, 1e-6, 1.0)
        check_range("ddpg", "batch_size", self.batch_size, 1, 65_536)
        check_range("ddpg", "buffer_size", self.buffer_size, self.batch_size, 10**8)
        check_range("ddpg", "warmup_steps", self.warmup_steps, 0, 10**9)
        check_range(
            "ddpg", "gradient_steps_per_env_step", self.gradient_steps_per_env_step, 0.0, 64.0
        )
        check_choice("ddpg", "action_head", self.action_head, DRIVING_SQUASHES)
        check_choice("ddpg", "shield", self.shield, SHIELDS)
        check_choice("ddpg", "shield_store", self.shield_store, ("executed", "both"))
        check_choice("ddpg", "observation", self.observation, OBSERVATIONS)
        check_range("ddpg", "shield_penalty", self.shield_penalty, 0.0, 1e3)
        for name in ("shield_jerk_mps3", "shield_release_mps3"):
            check_range("ddpg", name, getattr(self, name), 0.0, 1000.0)
            if getattr(self, name) > 0.0 and self.shield == "none":
                raise ConfigError(f"ddpg.{name}: a limit of the safety layer; set a shield")
        if self.shield_release_mps3 > 0.0 and self.shield_jerk_mps3 == 0.0:
            raise ConfigError("ddpg.shield_release_mps3: a rate of the comfort limit; set "
                              "shield_jerk_mps3 too")  # fmt: skip
        if self.shield_jerk_deployed_only and self.shield_jerk_mps3 == 0.0:
            raise ConfigError("ddpg.shield_jerk_deployed_only: says where the comfort limit "
                              "applies; set shield_jerk_mps3 too")  # fmt: skip
        check_range(
            "ddpg", "actor_preactivation_penalty", self.actor_preactivation_penalty, 0.0, 10.0
        )
        check_range("ddpg", "actor_smoothness_penalty", self.actor_smoothness_penalty, 0.0, 1e3)
        if self.actor_smoothness_penalty > 0.0 and self.action_head not in SIGNED_ACCEL_HEADS:
            raise ConfigError("ddpg.actor_smoothness_penalty: smooths the one signed "
                              f"acceleration of the {', '.join(SIGNED_ACCEL_HEADS)} heads, "
                              f"not {self.action_head!r}'s throttle and brake")  # fmt: skip
        check_range("ddpg", "lane_search_weight", self.lane_search_weight, 0.0, 100.0)
        check_range("ddpg", "lane_search_margin", self.lane_search_margin, 0.0, 1e3)
        if self.lane_search_weight > 0.0 and self.action_head != "lane-keeping":
            raise ConfigError("ddpg.lane_search_weight: proposes lane centres as target lines, "
                              f"which only the lane-keeping head sets, not {self.action_head!r}")  # fmt: skip
        check_range("ddpg", "lane_excursion_rate_per_s", self.lane_excursion_rate_per_s, 0.0, 10.0)
        check_range("ddpg", "lane_excursion_max_s", self.lane_excursion_max_s, 0.1, 60.0)
        if self.lane_excursion_rate_per_s > 0.0 and self.action_head != "lane-keeping":
            raise ConfigError("ddpg.lane_excursion_rate_per_s: moves the target line the "
                              f"lane-keeping head sets, not {self.action_head!r}")  # fmt: skip
        check_range("ddpg", "low_speed_steer_max_deg", self.low_speed_steer_max_deg, 3.0, 45.0)
        if self.low_speed_steer_max_deg != 45.0 and self.action_head != "planner-low-speed-steer":
            raise ConfigError("ddpg.low_speed_steer_max_deg: only the planner-low-speed-steer "
                              f"head widens its steering, not {self.action_head!r}")  # fmt: skip
        if self.normalize_obs and self.action_head in READS_OBSERVATION:
            raise ConfigError(
                f"ddpg.normalize_obs: the {self.action_head} head reads raw features (speed, "
                "lateral offset, heading) from its input; use it with normalize_obs false"
            )
        if self.noise not in ("ou", "gaussian"):
            raise ConfigError(f"ddpg.noise: must be ou or gaussian, got {self.noise!r}")
        check_range("ddpg", "noise_sigma", self.noise_sigma, 0.0, 10.0)
        if self.noise_sigma_steer is not None:
            check_range("ddpg", "noise_sigma_steer", self.noise_sigma_steer, 0.0, 10.0)
        check_range("ddpg", "noise_decay_episodes", self.noise_decay_episodes, 0, 10**7)
        if self.warmup_actions not in ("uniform", "policy"):
            raise ConfigError(
                f"ddpg.warmup_actions: must be uniform or policy, got {self.warmup_actions!r}"
            )
        check_range("ddpg", "policy_delay", self.policy_delay, 1, 100)
        check_range("ddpg", "target_noise", self.target_noise, 0.0, 10.0)
        check_range("ddpg", "target_noise_clip", self.target_noise_clip, 0.0, 10.0)

    def _check_types(self) -> None:
        """Whole numbers for the counts (2.0 is taken as 2), a pair of layer widths, a
        true bool for td3: what a ``--ddpg FIELD=VALUE`` or a JSON file may get wrong."""
        for name in ("batch_size", "buffer_size", "warmup_steps", "policy_delay"):
            object.__setattr__(self, name, whole("ddpg", name, getattr(self, name)))
        hidden = self.hidden
        if isinstance(hidden, (str, bytes)) or not hasattr(hidden, "__len__") or len(hidden) != 2:
            raise ConfigError(
                f"ddpg.hidden: must be two layer widths such as 400,300, got {hidden!r}"
            )
        widths = tuple(whole("ddpg", "hidden", w) for w in hidden)
        for width in widths:
            check_range("ddpg", "hidden", width, 1, 16_384)
        object.__setattr__(self, "hidden", widths)
        for name in ("td3", "learn_from_followers", "explore_followers", "normalize_obs",
                     "shield_jerk_deployed_only"):  # fmt: skip
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(
                    f"ddpg.{name}: must be true or false, got {getattr(self, name)!r}"
                )


def with_smoothness(full_pass, d_action, d_z, weight: float):
    """The actor's gradients over a pass of B states then their B next states, the
    smoothness term's added: ``weight * mean_b (t(s_b) - t(s'_b))^2`` with t = tanh(z1),
    the signed acceleration. ``d_action`` and ``d_z`` (or None) are those of the rest of
    the loss at the B states; returns (d_action, d_z) over all 2B rows and (S,) the
    mean square change."""
    batch_size = d_action.shape[1]
    accel = signed_acceleration(full_pass.out)
    now, after = accel[:, :batch_size], accel[:, batch_size:]
    d_change = (2.0 * weight / batch_size) * (now - after)  # d/dt(s) of the term
    d_smooth = torch.zeros_like(full_pass.z)
    d_smooth[:, :batch_size, 1] = d_change * (1.0 - now * now)
    d_smooth[:, batch_size:, 1] = -d_change * (1.0 - after * after)
    own = torch.zeros_like(d_smooth) if d_z is None else torch.cat([d_z, torch.zeros_like(d_z)], 1)
    d_action = torch.cat([d_action, torch.zeros_like(d_action)], dim=1)
    return d_action, own + d_smooth, ((now - after) ** 2).mean(dim=-1)


PRESETS = {
    # as the paper writes it (III-B): learning rate 1e-6, batch 32, layers of 400 and 300
    "paper": DDPGConfig(actor_lr=1e-6, critic_lr=1e-6, batch_size=32),
    # tuned to learn here: the common DDPG settings (actor 1e-4, critic 1e-3, tau 0.005)
    "default": DDPGConfig(),
    # the learned planner (docs/training.md, "The planner's pieces"): each piece kept
    # for what it measured on validation episodes (benchmarks/planner_ablation.py and,
    # against the preset before it, benchmarks/planner_check.py)
    "planner": DDPGConfig(
        action_head="lane-keeping",
        noise_sigma_steer=0.05,
        observation="planner-v1",
        actor_preactivation_penalty=1e-3,
        shield="rss-barrier",
        shield_penalty=0.05,
        shield_store="both",
        shield_jerk_mps3=2.0,
        shield_release_mps3=10.0,
        shield_jerk_deployed_only=True,
    ),
}


def preset(name: str, **overrides) -> DDPGConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    known = {f.name for f in fields(DDPGConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigError(
            f"ddpg: unknown setting {unknown[0]!r}; valid: {', '.join(sorted(known))}"
        )
    return replace(PRESETS[name], **overrides)


class SeedBatchedDDPG:
    """S independent DDPG (or TD3) learners with stacked weights.

    Seed ``seeds[s]`` seeds: the networks' initial weights (torch generator), the
    replay sampling and the TD3 smoothing noise (numpy/torch streams spawned from it),
    so run s equals a learner built with ``seeds=[seeds[s]]``."""

    def __init__(
        self,
        config: DDPGConfig,
        obs_dim: int,
        seeds: list[int],
        act_dim: int = 3,
        squash: str = "driving",
    ):
        self.config = config
        self.seeds = list(seeds)
        self.obs_dim, self.act_dim, self.squash = int(obs_dim), int(act_dim), squash
        self.action_low, self.action_high = action_bounds(squash, self.act_dim)
        init = [torch.Generator().manual_seed(int(s)) for s in self.seeds]
        self.actor = self.new_actor(init)
        n_q = 2 if config.td3 else 1
        self.critic = Critic(init, obs_dim, self.act_dim, config.hidden, n_q=n_q)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # fused Adam: one kernel for every parameter; 14-29% faster updates than foreach
        # here (benchmarks/update_step.py)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(
            self.critic.parameters(), lr=config.critic_lr, fused=True
        )
        streams = [np.random.SeedSequence(int(s)).spawn(2) for s in self.seeds]
        self.sample_rngs = [np.random.default_rng(a) for a, _ in streams]  # replay batches
        self.noise_rngs = [np.random.default_rng(b) for _, b in streams]  # exploration
        self.smoothing = [torch.Generator().manual_seed(int(s) + 7_919) for s in self.seeds]
        self.updates = 0
        self.obs_norm = RunningNormalizer(self.num_seeds, obs_dim) if config.normalize_obs else None

    def new_actor(self, generators: list[torch.Generator]) -> Actor:
        """An actor of this learner's shape and head, one row per generator."""
        cfg = self.config
        return Actor(generators, self.obs_dim, cfg.hidden, self.act_dim, self.squash,
                     cfg.low_speed_steer_max_deg)  # fmt: skip

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    @torch.no_grad()
    def subset(self, slots: list[int]) -> SeedBatchedDDPG:
        """The learners in ``slots`` alone (weights, targets, optimizer moments, random
        streams and counters copied): what those runs would hold trained by themselves."""
        one = SeedBatchedDDPG(
            self.config, self.obs_dim, [self.seeds[k] for k in slots], self.act_dim, self.squash
        )
        n = self.num_seeds
        for net_name in ("actor", "actor_target", "critic", "critic_target"):
            src, dst = getattr(self, net_name), getattr(one, net_name)
            n_q = getattr(src, "n_q", 1)
            rows = [q * n + k for q in range(n_q) for k in slots]  # critics stack twins q-major
            for p_src, p_dst in zip(src.parameters(), dst.parameters(), strict=True):
                p_dst.copy_(p_src[rows])
        for opt_name, net_name in (("actor_opt", "actor"), ("critic_opt", "critic")):
            n_q = getattr(getattr(self, net_name), "n_q", 1)
            rows = [q * n + k for q in range(n_q) for k in slots]
            _copy_adam_rows(getattr(self, opt_name), getattr(one, opt_name), rows)
        one.set_random_state(self.random_state(slots))
        one.updates = self.updates
        if self.obs_norm is not None:
            one.obs_norm = self.obs_norm.take(slots)
        return one

    def single(self, slot: int) -> SeedBatchedDDPG:
        return self.subset([slot])

    def random_state(self, slots: list[int] | None = None) -> dict:
        """JSON-able state of every random stream (of the given slots)."""
        slots = range(self.num_seeds) if slots is None else slots
        return {
            "sample": [self.sample_rngs[k].bit_generator.state for k in slots],
            "noise": [self.noise_rngs[k].bit_generator.state for k in slots],
            "smoothing": [self.smoothing[k].get_state().tolist() for k in slots],
        }

    def set_random_state(self, state: dict) -> None:
        for rngs, key in ((self.sample_rngs, "sample"), (self.noise_rngs, "noise")):
            if len(state[key]) != len(rngs):
                raise ValueError(
                    f"random state for {len(state[key])} seeds, learner has {len(rngs)}"
                )
            for rng, value in zip(rngs, state[key], strict=True):
                rng.bit_generator.state = value
        for gen, value in zip(self.smoothing, state["smoothing"], strict=True):
            gen.set_state(torch.tensor(value, dtype=torch.uint8))

    def network_input(self, obs: np.ndarray) -> torch.Tensor:
        """Observations (S, N, obs_dim) as the networks take them: normalised with each
        seed's running statistics under ``normalize_obs``, as they are otherwise."""
        if self.obs_norm is not None:
            obs = self.obs_norm.apply(obs)
        return torch.as_tensor(obs, dtype=torch.float32)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (S, N, act_dim) for observations (S, N, obs_dim)."""
        return self.actor(self.network_input(obs)).numpy()

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One gradient step for every seed on its own batch (arrays (S, B, ...));
        returns per-seed losses. Gradients come from the networks' hand-written
        backward passes (``networks.py``), checked against autograd in the tests;
        denormals are flushed to zero during the step (``cpu.flushed_denormals``)."""
        with flushed_denormals():
            return self._update(batch)

    @torch.no_grad()
    def _update(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        cfg = self.config
        obs = self.network_input(batch["obs"])
        action = torch.as_tensor(batch["action"])
        reward = torch.as_tensor(batch["reward"])
        next_obs = self.network_input(batch["next_obs"])
        terminal = torch.as_tensor(batch["terminal"])
        batch_size = obs.shape[1]
        target = reward + cfg.gamma * (1.0 - terminal) * self._target_q(next_obs)
        # critic loss per seed: sum over twins of mean_b (Q - y)^2, so dL/dQ = 2 (Q - y) / B
        q, critic_pass = self.critic.forward_cached(obs, action)  # (n_q, S, B)
        error = q - target
        self.critic.backward(critic_pass, error * (2.0 / batch_size))
        self.critic_opt.step()
        losses = {"critic_loss": (error * error).mean(dim=-1).sum(dim=0).numpy()}
        self.updates += 1
        if not cfg.td3 or self.updates % cfg.policy_delay == 0:
            # actor loss per seed: -mean_b Q_1(s, mu(s)) with the critic just updated,
            # + penalty * mean_b |z|^2 of the pre-activation (so dL/dz = 2 penalty z / B)
            # with the smoothness term, one pass over the states and their next states
            smooth = cfg.actor_smoothness_penalty > 0.0
            full_pass = self.actor.forward_cached(
                torch.cat([obs, next_obs], dim=1) if smooth else obs
            )
            actor_pass = full_pass.head(batch_size) if smooth else full_pass
            q_first, first_pass = self.critic.forward_cached(obs, actor_pass.out, twins=1)
            d_q = torch.full_like(q_first, -1.0 / batch_size)
            penalty = cfg.actor_preactivation_penalty
            d_z = None if penalty == 0.0 else actor_pass.z * (2.0 * penalty / batch_size)
            if cfg.lane_search_weight > 0.0:
                d_lane, pulled = self._lane_search_gradient(actor_pass, first_pass, q_first[0])
                d_z = d_lane if d_z is None else d_z + d_lane
                losses["lane_pulled"] = pulled.mean(dim=-1).numpy()
            d_action = self.critic.action_gradient(first_pass, d_q)
            if smooth:
                d_action, d_z, change = with_smoothness(
                    full_pass, d_action, d_z, cfg.actor_smoothness_penalty
                )
                losses["accel_change_sq"] = change.numpy()
            self.actor.backward(full_pass, d_action, d_z)
            self.actor_opt.step()
            self._soft_update()
            losses["actor_loss"] = -q_first[0].mean(dim=-1).numpy()
        return losses

    @staticmethod
    def lane_aim(actor_pass) -> tuple[torch.Tensor, torch.Tensor]:
        """((S, B) where the lane-keeping actor's target line lies, in lanes from its own
        lane's centre, left positive; (S, B) bool: it aims at its own lane, within half
        a lane of that centre)."""
        aim_lanes = LANE_TARGET_LANES * actor_pass.steer_tanh[..., 0]
        return aim_lanes, aim_lanes.abs() <= 0.5

    def lane_proposal(self, actor_pass, lane: float) -> torch.Tensor:
        """(S, B, act_dim) the lane-keeping actor's action of ``actor_pass`` with its
        target line on the centre of the lane ``lane`` lanes to its left (negative:
        right), its acceleration kept, in the env's box as the car would execute it."""
        proposal = actor_pass.out.clone()
        tanh_z0 = actor_pass.steer_tanh[..., 0]
        proposal[..., 0] += LANE_TARGET_STEER * (lane / LANE_TARGET_LANES - tanh_z0)
        return torch.maximum(torch.minimum(proposal, self.action_high), self.action_low)

    def _lane_search_gradient(self, actor_pass, critic_pass, q_own: torch.Tensor):
        """(dLoss/dz (S, B, act_dim), (S, B) float: 1 where pulled) of the lane-search
        term (``DDPGConfig.lane_search_weight``): where the actor aims at its own lane,
        its target line is pulled toward the better-rated centre of the lane to its left
        or right, where that beats ``q_own`` by ``lane_search_margin``."""
        cfg = self.config
        aim_lanes, staying = self.lane_aim(actor_pass)
        best_q, pull_to = q_own + cfg.lane_search_margin, aim_lanes
        for lane in (-1.0, 1.0):  # the right and the left lane's centre (left positive)
            q = self.critic.requery(critic_pass, self.lane_proposal(actor_pass, lane))[0]
            better = staying & (q > best_q)
            best_q = torch.where(better, q, best_q)
            pull_to = torch.where(better, torch.full_like(pull_to, lane), pull_to)
        # d/dz0 of weight * mean_b (aim - pull_to)^2, through aim = LANES * tanh(z0)
        batch_size = q_own.shape[-1]
        slope = LANE_TARGET_LANES * (1.0 - actor_pass.steer_tanh[..., 0] ** 2)
        d_z0 = (2.0 * cfg.lane_search_weight / batch_size) * (aim_lanes - pull_to) * slope
        d_z = torch.zeros_like(actor_pass.z)
        d_z[..., 0] = d_z0
        return d_z, (pull_to != aim_lanes).to(q_own.dtype)

    def _target_q(self, next_obs: torch.Tensor) -> torch.Tensor:
        """(S, B) bootstrap values: Q'(s', mu'(s')); TD3: min over twins at a smoothed action."""
        cfg = self.config
        next_action = self.actor_target(next_obs)
        if cfg.td3:
            noise = torch.stack([
                torch.randn(next_action.shape[1:], generator=g) for g in self.smoothing
            ])  # fmt: skip
            # in units of each output's own range (the planner's steer spans +-3 deg, not 45)
            span = 0.5 * (self.action_high - self.action_low)
            noise = (cfg.target_noise * noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            if self.squash in SIGNED_ACCEL_HEADS:
                noise = noise * span
            next_action = torch.maximum(
                torch.minimum(next_action + noise, self.action_high), self.action_low
            )
        return self.critic_target(next_obs, next_action).min(dim=0).values

    @torch.no_grad()
    def _soft_update(self) -> None:
        tau = self.config.tau
        for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), tau)


@torch.no_grad()
def _copy_adam_rows(src: torch.optim.Adam, dst: torch.optim.Adam, rows: list[int]) -> None:
    """Copy Adam's step counts and moments of the given seed rows into ``dst``."""
    src_params = [p for group in src.param_groups for p in group["params"]]
    dst_params = [p for group in dst.param_groups for p in group["params"]]
    for p_src, p_dst in zip(src_params, dst_params, strict=True):
        state = src.state.get(p_src)
        if not state:
            continue
        dst.state[p_dst] = {
            key: value.clone() if key == "step" else value[rows].clone()
            for key, value in state.items()
        }
