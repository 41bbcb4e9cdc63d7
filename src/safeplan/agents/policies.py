"""Policies by name, one batched interface: ``act(obs, view) -> actions`` with
observations (E, A, obs_dim), the sensor view of :mod:`safeplan.envs.sensors` (used
by rule-based policies; ``needs_view``), and actions (E, A, 3) = [steer, throttle,
brake].

- ``no-op``: no throttle, no brake, wheel straight (the car coasts: there is no drag).
- ``constant``: holds the speed it had at reset and the centre of its lane.
- ``full-stop``: brakes fully from the start and keeps its lane (a parked car).
- ``staged-braking``, ``staged-braking-ttc``, ``idm-mobil``: see
  :mod:`safeplan.agents.rule_based`.
- ``rss-shield`` (over ``constant``) or ``rss-shield:NAME``: the RSS shield over any
  named policy.
- ``safety:NAME``: the full safety layer of :mod:`safeplan.agents.safety` (RSS,
  speed limit, lateral gap and road edge) over any named policy or run folder; a run
  trained with ``shield=rss`` is deployed with it.
- ``rss-idm-mobil-120``: the strong rule reference, RSS-shielded IDM + MOBIL with a
  desired speed of 120 km/h (``rss-shield:idm-mobil@desired_speed_kmh=120``).

A rule's parameters are set in its name: ``NAME@FIELD=VALUE,FIELD=VALUE``, e.g.
``idm-mobil@desired_speed_kmh=110,politeness=0.5`` (``RULE_PARAMETERS`` lists the
fields and their bounds).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from safeplan.agents.policy import (
    EGO_INDEX,
    SPEED_GAIN_PER_S,
    Policy,
    lane_keeping_steer,
    longitudinal_action,
)
from safeplan.agents.rule_based import IDMMobil, RSSShield, StagedBraking
from safeplan.agents.safety import ShieldedPolicy, shield_layer
from safeplan.envs.observation import SPEED_SCALE_MPS, learner_observation
from safeplan.envs.spaces import in_box
from safeplan.errors import ConfigError
from safeplan.sim.params import VehicleParams


class NoOpPolicy(Policy):
    name = "no-op"

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        return np.zeros((*obs.shape[:-1], 3))


class ConstantPolicy(Policy):
    """Hold the speed of the reset and the lane centre (from the observation alone)."""

    name = "constant"

    def __init__(self, vehicle: VehicleParams | None = None, lane_width_m: float = 3.75):
        self.vehicle = vehicle or VehicleParams()
        self.lane_half_m = 0.5 * lane_width_m
        self.target_mps: np.ndarray | None = None

    def reset(self, obs: np.ndarray, env_mask: np.ndarray | None = None, view=None) -> None:
        speed = obs[..., EGO_INDEX["speed"]] * SPEED_SCALE_MPS
        if self.target_mps is None or env_mask is None:
            self.target_mps = speed.astype(np.float64)
        else:
            self.target_mps[env_mask] = speed[env_mask]

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        if self.target_mps is None:
            self.reset(obs)
        speed = obs[..., EGO_INDEX["speed"]] * SPEED_SCALE_MPS
        action = longitudinal_action(SPEED_GAIN_PER_S * (self.target_mps - speed), self.vehicle)
        offset_m = obs[..., EGO_INDEX["lat_offset"]] * self.lane_half_m
        heading_rad = obs[..., EGO_INDEX["heading"]] * np.pi
        action[..., 0] = lane_keeping_steer(offset_m, heading_rad, self.vehicle)
        return action


class FullStopPolicy(Policy):
    """Brake fully from the first step and keep the lane: the parked car that a
    safety table must not mistake for safe driving."""

    name = "full-stop"

    def __init__(self, vehicle: VehicleParams | None = None, lane_width_m: float = 3.75):
        self.vehicle = vehicle or VehicleParams()
        self.lane_half_m = 0.5 * lane_width_m

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        action = np.zeros((*obs.shape[:-1], 3))
        action[..., 2] = 1.0
        offset_m = obs[..., EGO_INDEX["lat_offset"]] * self.lane_half_m
        heading_rad = obs[..., EGO_INDEX["heading"]] * np.pi
        action[..., 0] = lane_keeping_steer(offset_m, heading_rad, self.vehicle)
        return action


class LearnedPolicy(Policy):
    """A trained actor acting deterministically: one seed's actor from a
    :class:`~safeplan.agents.ddpg.SeedBatchedDDPG` for every AV (``layout="shared"``),
    or, for independent learners (``layout="per-agent"``), slot a's actor for AV a."""

    def __init__(self, learner, seed_slot: int = 0, layout: str = "shared"):
        from safeplan.agents.networks import DRIVING_SQUASHES  # torch: only for a learned policy

        self.learner, self.slot, self.layout = learner, seed_slot, layout
        self.name = f"ddpg-seed-{learner.seeds[seed_slot]}"
        self.observation = learner.config.observation
        self.needs_view = self.observation != "paper"  # the lane block comes from the view
        if learner.act_dim != 3 or learner.squash not in DRIVING_SQUASHES:
            raise ConfigError(
                f"{self.name}: trained for {learner.act_dim} actions ({learner.squash} squash), "
                "not the driving action [steer, throttle, brake]"
            )

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        if self.observation != "paper" and view is None:
            raise ValueError(
                f"{self.name}: the {self.observation} observation needs the sensor view"
            )
        obs = learner_observation(obs, view, self.observation)
        if obs.shape[-1] != self.learner.obs_dim:
            raise ConfigError(
                f"{self.name}: observations have {obs.shape[-1]} floats, the policy was "
                f"trained on {self.learner.obs_dim} (another neighbours setting?)"
            )
        if self.layout == "per-agent":
            n_avs, trained = obs.shape[-2], self.learner.num_seeds
            if n_avs != trained:
                raise ConfigError(
                    f"policy has one learner per AV for {trained} AVs; this env has {n_avs} (set n_avs={trained})"
                )
            return in_box(self.learner.act(np.swapaxes(obs, 0, 1)).swapaxes(0, 1))
        flat = obs.reshape(1, -1, obs.shape[-1])
        stacked = np.repeat(flat, self.learner.num_seeds, axis=0)
        return in_box(self.learner.act(stacked)[self.slot].reshape(*obs.shape[:-1], 3))


def _registry() -> dict:
    return {
        "no-op": NoOpPolicy,
        "constant": ConstantPolicy,
        "full-stop": FullStopPolicy,
        "staged-braking": lambda: StagedBraking("stopping-time"),
        "staged-braking-ttc": lambda: StagedBraking("fixed-ttc"),
        "idm-mobil": IDMMobil,
    }


# what a trained seed's folder acts from: the run's final checkpoint, or the actor
# exported from it (``safeplan export``), the form in which trained policies ship
WEIGHTS_FILES = ("final.pt", "actor.pt")


def weights_file(folder: str | Path) -> Path | None:
    """The file a seed folder's policy loads (``WEIGHTS_FILES``, first found), or None."""
    found = [Path(folder) / name for name in WEIGHTS_FILES if (Path(folder) / name).is_file()]
    return found[0] if found else None


STRONG_RULE = "rss-idm-mobil-120"  # the strong rule reference every learner is read against
ALIASES = {STRONG_RULE: "rss-shield:idm-mobil@desired_speed_kmh=120"}
POLICY_NAMES = (
    "no-op",
    "constant",
    "full-stop",
    "staged-braking",
    "staged-braking-ttc",
    "idm-mobil",
    "rss-shield",
    STRONG_RULE,
)
# the fields a rule takes in its name (NAME@FIELD=VALUE,...) and their bounds
RULE_PARAMETERS = {
    "idm-mobil": {
        "desired_speed_kmh": (1.0, 250.0),
        "politeness": (0.0, 1.0),
        "b_safe_mps2": (0.1, 15.0),
        "a_threshold_mps2": (0.0, 5.0),
    },
}
MAX_NAME_CHARS = 1000  # a longer name is refused before it is parsed


def parse_rule_parameters(name: str) -> tuple[str, dict[str, float]]:
    """``NAME@F=V,...`` -> (NAME, {F: V}); a plain name has no parameters."""
    base, sep, text = name.partition("@")
    if not sep or base not in _registry():  # e.g. a run folder whose path holds an @
        return name, {}
    allowed = RULE_PARAMETERS.get(base)
    if allowed is None:
        takes = ", ".join(RULE_PARAMETERS)
        raise ConfigError(f"policy {name!r}: {base!r} takes no parameters (only {takes} do)")
    values: dict[str, float] = {}
    for item in text.split(","):
        field, eq, raw = item.partition("=")
        if field not in allowed:
            raise ConfigError(
                f"policy {name!r}: {base} has no parameter {field!r}; valid: {', '.join(allowed)}"
            )
        low, high = allowed[field]
        try:
            value = float(raw) if eq else math.nan
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and low <= value <= high):
            raise ConfigError(
                f"policy {name!r}: {field} must be a number in [{low}, {high}], got {raw!r}"
            )
        values[field] = value
    return base, values


def make_policy(name: str) -> Policy:
    """A policy by name; ``rss-shield`` or ``rss-shield:NAME`` wraps ``NAME`` (default
    ``constant``) in the RSS safety shield; ``NAME@F=V,...`` sets a rule's parameters;
    a run folder (``OUT/seed_K``) or a checkpoint file loads a trained DDPG actor or
    long2018-ppo policy."""
    if len(name) > MAX_NAME_CHARS:
        raise ConfigError(f"policy name of {len(name)} characters: at most {MAX_NAME_CHARS}")
    if name == "safety:" or name == "safety":
        raise ConfigError("policy 'safety:NAME' needs the policy it wraps, e.g. safety:idm-mobil")
    if name in ALIASES:
        policy = make_policy(ALIASES[name])
        policy.name = name
        return policy
    registry = _registry()
    if name == "rss-shield" or name.startswith("rss-shield:"):
        base = name.partition(":")[2] or "constant"
        return RSSShield(make_policy(base))
    if name.startswith("safety:"):
        return ShieldedPolicy(make_policy(name.partition(":")[2]))
    base, parameters = parse_rule_parameters(name)
    if base in registry:
        policy = registry[base](**parameters)
        if parameters:
            policy.name = name
        return policy
    path = Path(name)
    if path.is_dir() or path.suffix == ".pt":
        from safeplan.agents.checkpoint import load_learner_with_layout
        from safeplan.agents.long2018 import Long2018Policy, checkpoint_format

        file = (weights_file(path) or path / WEIGHTS_FILES[0]) if path.is_dir() else path
        if checkpoint_format(file) == "safeplan-ppo":
            return Long2018Policy.from_file(file)
        learner, layout = load_learner_with_layout(file, actor_only=True)
        policy = LearnedPolicy(learner, 0, layout)
        if learner.config.shield != "none":  # deployed under the layer it was trained with
            layer = shield_layer(learner.config, deployed=True)
            return ShieldedPolicy(policy, layer, name=f"{policy.name}+safety")
        return policy
    raise ConfigError(
        f"unknown policy {name!r}; valid: {', '.join(POLICY_NAMES)} (or rss-shield:NAME, safety:NAME, "
        "NAME@FIELD=VALUE, a run folder or a .pt checkpoint)"
    )
