"""Checkpoints of a seed-batched learner: tensors and JSON only.

A checkpoint is a ``torch.save`` of a dict holding state dicts (tensors), plain
numbers and a JSON string; it is read back with ``torch.load(weights_only=True)``,
which refuses anything else a pickle could carry, so loading a file someone hands
you runs none of its content. A ``format`` tag and a ``version`` say what it is.
Any problem (missing, truncated, corrupt, foreign, pickled objects, newer version)
raises :class:`CheckpointError` with one line naming the file and the problem.

An exported actor (``save_actor``, ``safeplan export``) is the same kind of file with
the actor alone: the policy to ship, which evaluates and renders but does not train.
"""

from __future__ import annotations

import dataclasses
import errno
import itertools
import json
import os
from pathlib import Path

import torch

from safeplan.agents.ddpg import DDPGConfig, SeedBatchedDDPG
from safeplan.envs.observation import OBSERVATIONS
from safeplan.errors import ConfigError

FORMAT = "safeplan-ddpg"
VERSION = 3  # 2: random streams and the policy layout; 3: action size and squash
READABLE_VERSIONS = (2, 3)  # version 2 files all hold driving actors (3 actions)
# an exported policy: the actor's weights and what builds it, no critic, targets,
# optimizers or random streams (an eighth of a checkpoint's size); it acts, it cannot
# resume training
ACTOR_FORMAT = "safeplan-actor"
ACTOR_VERSION = 1
LAYOUTS = ("shared", "per-agent")  # one actor for every AV, or slot a acts for AV a
TRAINING_PARTS = ("critic", "actor_target", "critic_target", "actor_opt", "critic_opt")


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used."""


def save_learner(learner: SeedBatchedDDPG, path: str | Path, layout: str = "shared") -> Path:
    """Write ``learner`` (weights, targets, optimizers, random streams, counters).
    ``layout`` says how its slots act: ``shared`` (each slot is one run whose actor
    drives every AV) or ``per-agent`` (slot a drives AV a: independent learners)."""
    if layout not in LAYOUTS:
        raise ConfigError(f"checkpoint layout: must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = dataclasses.asdict(learner.config)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "meta": json.dumps(
            {
                "config": config,
                "seeds": learner.seeds,
                "obs_dim": learner.obs_dim,
                "act_dim": learner.act_dim,
                "squash": learner.squash,
                "updates": learner.updates,
                "layout": layout,
                "random_state": learner.random_state(),
            }
        ),
        "actor": learner.actor.state_dict(),
        "critic": learner.critic.state_dict(),
        "actor_target": learner.actor_target.state_dict(),
        "critic_target": learner.critic_target.state_dict(),
        "actor_opt": learner.actor_opt.state_dict(),
        "critic_opt": learner.critic_opt.state_dict(),
        **observation_statistics(learner),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_tensors(payload, tmp)
    tmp.replace(path)  # a crash mid-write never leaves a half checkpoint under the name
    return path


LOW_SPACE_BYTES = 64 * 1024**2  # below this much free space, a failed write ran out of it


def save_tensors(payload, path: Path) -> None:
    """``torch.save``, with its failed writes as ``OSError``: torch reports a full disk as
    ``RuntimeError: [enforce fail at inline_container.cc...]``, which never says so. The
    partial file is removed."""
    import shutil

    try:
        torch.save(payload, path)
    except RuntimeError as err:
        Path(path).unlink(missing_ok=True)
        if "enforce fail" not in str(err) and "write" not in str(err).lower():
            raise
        free = shutil.disk_usage(Path(path).parent).free
        code = errno.ENOSPC if free < LOW_SPACE_BYTES else errno.EIO
        raise OSError(code, os.strerror(code), str(Path(path).parent)) from err


def save_actor(learner: SeedBatchedDDPG, path: str | Path, layout: str = "shared") -> Path:
    """Write ``learner``'s actor alone, as a policy to deploy (``ACTOR_FORMAT``). The file
    must not exist yet: an export never replaces one."""
    if layout not in LAYOUTS:
        raise ConfigError(f"checkpoint layout: must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    path = Path(path)
    if path.exists():
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(path))
    meta = {
        "config": dataclasses.asdict(learner.config),
        "seeds": learner.seeds,
        "obs_dim": learner.obs_dim,
        "act_dim": learner.act_dim,
        "squash": learner.squash,
        "layout": layout,
    }
    payload = {
        "format": ACTOR_FORMAT,
        "version": ACTOR_VERSION,
        "meta": json.dumps(meta),
        "actor": learner.actor.state_dict(),
        **observation_statistics(learner),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_tensors(payload, tmp)
    try:
        os.link(tmp, path)  # fails, rather than replaces, if the name was taken meanwhile
    finally:
        tmp.unlink()
    return path


def observation_statistics(learner: SeedBatchedDDPG) -> dict:
    """The part of a file that holds the running observation statistics (none without
    ``normalize_obs``): the actor reads its input through them."""
    return {} if learner.obs_norm is None else {"obs_norm": learner.obs_norm.state_dict()}


def export_actor(checkpoint: str | Path, path: str | Path) -> Path:
    """``checkpoint``'s actor (a learner checkpoint or an exported actor) written to
    ``path`` as an exported actor."""
    learner, layout = load_learner_with_layout(checkpoint, actor_only=True)
    return save_actor(learner, path, layout)


def load_learner(path: str | Path) -> SeedBatchedDDPG:
    return load_learner_with_layout(path)[0]


MAX_WIDTH = 8192  # widest layer, observation or action this code builds from a file
MAX_SLOTS = 50 * 64  # learner slots: every training seed x the most AVs


def check_declared_size(
    path: Path, payload: dict, config, obs_dim: int, slots: int, act_dim: int
) -> None:
    """Refuse, before anything is built, a file whose declared model is larger than the
    code builds or than the actor weights it carries: a hostile file must cost no more
    memory than its own size and the model it really holds."""
    widths = [obs_dim, *config.hidden, act_dim]
    if not (1 <= slots <= MAX_SLOTS and all(1 <= int(w) <= MAX_WIDTH for w in widths)):
        raise CheckpointError(
            f"checkpoint {path}: declares {slots} learners of widths {widths}, beyond what "
            f"safeplan builds (at most {MAX_SLOTS} learners, widths up to {MAX_WIDTH})"
        )
    declared = slots * sum(a * b + b for a, b in itertools.pairwise(widths))
    carried = sum(t.numel() for t in payload["actor"].values() if isinstance(t, torch.Tensor))
    if carried != declared:
        raise CheckpointError(
            f"checkpoint {path}: declares an actor of {declared} weights but holds {carried}"
        )


def check_observation(path: Path, config: dict) -> None:
    """A checkpoint's actor reads one observation; this safeplan builds OBSERVATIONS
    (a checkpoint from before the field existed read the paper's)."""
    observation = config.get("observation", "paper")
    if observation not in OBSERVATIONS:
        raise CheckpointError(
            f"checkpoint {path}: trained on observation {str(observation)[:40]!r}, this safeplan "
            f"builds {', '.join(OBSERVATIONS)}; retrain it"
        )


def check_settings(path: Path, config: dict) -> None:
    """A checkpoint's DDPG settings are all ones this safeplan knows (a newer safeplan
    may write one it does not: it would be dropped, and the learner rebuilt without it)."""
    known = {f.name for f in dataclasses.fields(DDPGConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise CheckpointError(
            f"checkpoint {path}: setting {unknown[0][:40]!r} is unknown to this safeplan "
            "(written by a newer one?); update safeplan to read it"
        )


def load_learner_with_layout(
    path: str | Path, actor_only: bool = False
) -> tuple[SeedBatchedDDPG, str]:
    """The learner in ``path`` and its layout. With ``actor_only`` an exported actor is
    read too, and only the actor is loaded: the rest of the learner is freshly built,
    for acting and never for training."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for bad files; none may escape
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path}: not a readable tensors-only file ({reason[:120]})"
        ) from None
    formats = {FORMAT: READABLE_VERSIONS, ACTOR_FORMAT: (ACTOR_VERSION,)}
    kind = payload.get("format") if isinstance(payload, dict) else None
    if kind not in formats:
        raise CheckpointError(f"checkpoint {path}: not a safeplan learner checkpoint")
    if kind == ACTOR_FORMAT and not actor_only:
        raise CheckpointError(
            f"checkpoint {path}: an exported actor (no critic or optimizer state); it can "
            "be evaluated and rendered, not trained further"
        )
    if payload.get("version") not in formats[kind]:
        raise CheckpointError(
            f"checkpoint {path}: format version {payload.get('version')!r}, this safeplan reads {formats[kind]}"
        )
    try:
        meta = json.loads(payload["meta"])
        check_observation(path, meta["config"])
        check_settings(path, meta["config"])
        config = DDPGConfig(**meta["config"])  # its checks make the JSON list of hidden a tuple
        seeds = [int(s) for s in meta["seeds"]]
        if payload["version"] == 2:  # written before other action spaces existed
            meta = {**meta, "act_dim": 3, "squash": "driving"}
        check_declared_size(
            path, payload, config, int(meta["obs_dim"]), len(seeds), int(meta["act_dim"])
        )
        learner = SeedBatchedDDPG(
            config, int(meta["obs_dim"]), seeds, int(meta["act_dim"]), meta["squash"]
        )
        learner.actor.load_state_dict(payload["actor"])
        if learner.obs_norm is not None:
            if "obs_norm" not in payload:
                raise CheckpointError(
                    f"checkpoint {path}: trained with normalize_obs but holds no "
                    "observation statistics"
                )
            try:
                learner.obs_norm.load_state_dict(payload["obs_norm"])
            except ValueError as err:
                raise CheckpointError(f"checkpoint {path}: {err}") from None
        if kind == FORMAT and not actor_only:
            for name in TRAINING_PARTS:
                getattr(learner, name).load_state_dict(payload[name])
            learner.updates = int(meta["updates"])
            learner.set_random_state(meta["random_state"])
        layout = meta["layout"]
        if layout not in LAYOUTS:
            raise ValueError(layout)
    except CheckpointError:
        raise  # already says what is wrong
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, ConfigError) as err:
        raise CheckpointError(
            f"checkpoint {path}: damaged contents ({type(err).__name__})"
        ) from None
    return learner, layout
