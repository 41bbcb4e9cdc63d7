"""``safeplan train``: the run layer of every learner (DDPG / TD3, the planner and the
``long2018-ppo`` baseline, :mod:`safeplan.experiments.learners`), one run folder per seed.

Layout of ``OUT``::

    train.json               what the run group was made from (``--resume`` reads it)
    done.json                written last: the group finished (wall time)
    checkpoints/LATEST       name of the newest complete checkpoint folder
    checkpoints/step_N/      trainer.npz (arrays, no pickles), trainer.json, learner.pt
    seed_K/config.json       everything seed K's run was made from, resolved
    seed_K/progress.csv      one row per training episode
    seed_K/tb/               TensorBoard scalars (SB3's names + safety/*)
    seed_K/final.pt          the seed's learner when its episode budget was reached
    parts/part_J/            with --workers N: share J's own train.json, checkpoints/, done.json

A checkpoint folder is written under a temporary name and renamed when complete, and
``LATEST`` is replaced atomically after it, so a run killed at any moment resumes from
its last complete checkpoint and, the training being deterministic, ends with the
same weights as if it had never stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shutil
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safeplan.agents.checkpoint import CheckpointError, save_tensors
from safeplan.agents.cpu import MAX_THREADS
from safeplan.agents.ddpg import preset
from safeplan.agents.long2018 import Long2018Config
from safeplan.agents.trainer import SHARING_MODES
from safeplan.envs import EnvConfig
from safeplan.envs.reward import reward_config
from safeplan.errors import ConfigError
from safeplan.experiments import jsonio
from safeplan.experiments.learners import (
    ALGOS,
    DDPG,
    DDPG_CHECKPOINT,
    PPO,
    CheckpointFormat,
    GroupLearner,
    make_learner,
)
from safeplan.experiments.locks import folder_lock
from safeplan.seeds import ENV_SEED_STRIDE, MAX_TRAINING_SEEDS, VALIDATION_SEED

CHECKPOINT_EVERY = 50  # episodes of a group's slowest seed between its checkpoints
ROLLING_EPISODES = 100  # rollout/ep_rew_mean is a mean over this many episodes, as in SB3
MAX_SEED = MAX_TRAINING_SEEDS - 1  # training episodes stay below validation and held-out ones
# options of their own, so not scenario fields (--set) or DDPG settings (--ddpg)
OWN_OPTIONS = {"scenario": "--scenario", "mode": "--mode", "n_avs": "--n-avs"}


def check_training_seeds(seeds) -> None:
    """Distinct whole numbers in [0, MAX_SEED]: a training seed's episodes (env seeds
    ``1000 * seed + k``) stay below the validation and held-out ones."""
    if (not seeds or len(set(seeds)) != len(seeds)
            or any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED
                   for s in seeds)):  # fmt: skip
        raise ConfigError(
            f"--seeds: need distinct whole numbers in [0, {MAX_SEED}] (their episodes stay "
            f"below the validation seeds {VALIDATION_SEED}+), got {tuple(seeds)!r}"
        )


def check_whole_option(option: str, value, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
        raise ConfigError(f"{option}: must be a whole number in [1, {high}], got {value!r}")


def check_group_counts(spec) -> None:
    """The counts every training group has: episodes, env copies per seed, checkpoint
    spacing, the seeds."""
    check_whole_option("--episodes", spec.episodes, 10**9)
    check_whole_option("--envs-per-seed", spec.envs_per_seed, ENV_SEED_STRIDE - 1)
    check_whole_option("--checkpoint-every", spec.checkpoint_every, 10**9)
    if not isinstance(spec.seeds, tuple):
        raise ConfigError(f"--seeds: need a tuple of seeds, got {spec.seeds!r}")
    check_training_seeds(spec.seeds)


def parse_seeds(text: str) -> list[int]:
    """``"3"``, ``"0-9"`` or ``"1,4,7"`` -> a list of distinct seeds. Every number is
    checked against [0, MAX_SEED] before a range is expanded, so a huge range costs
    nothing."""
    if len(text) > 10_000:
        raise ConfigError(f"--seeds: {len(text)} characters; give N, A-B or A,B,C")
    try:
        ranges = [
            (int(low), int(high) if high else int(low))
            for low, _, high in (part.strip().partition("-") for part in text.split(","))
        ]
    except ValueError:
        raise ConfigError(f"--seeds: give N, A-B or A,B,C (whole numbers), got {text!r}") from None
    for number in (n for pair in ranges for n in pair):
        if not 0 <= number <= MAX_SEED:
            raise ConfigError(
                f"--seeds: {number} is outside [0, {MAX_SEED}] (training episodes stay below "
                f"the validation seeds {VALIDATION_SEED}+)"
            )
    seeds = [seed for low, high in ranges for seed in range(low, high + 1)]
    if any(
        high and int(low) > int(high)
        for low, _, high in (p.strip().partition("-") for p in text.split(","))
    ):
        raise ConfigError(f"--seeds: a range A-B needs A <= B, got {text!r}")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ConfigError(f"--seeds: need distinct non-negative seeds, got {text!r}")
    return seeds


@dataclass(frozen=True)
class TrainSpec:
    """Everything a training run group is made from (``train.json``)."""

    scenario: str = "sudden-slowdown"
    mode: str = "cooperative"
    n_avs: int = 1
    episodes: int = 500
    seeds: tuple[int, ...] = (0,)
    preset: str = "default"
    td3: bool = False
    envs_per_seed: int = 4
    sharing: str = "shared"
    share_every_steps: int = 10
    checkpoint_every: int = CHECKPOINT_EVERY  # episodes of the slowest seed between checkpoints
    fields: dict[str, Any] = field(default_factory=dict)  # scenario fields
    ddpg: dict[str, Any] = field(default_factory=dict)  # overrides of the preset
    reward: dict[str, Any] = field(default_factory=dict)  # overrides of RewardConfig
    workers: int = 1  # processes the seeds are split over (run_split); absent in older files
    threads: int = 1  # torch threads of each training process; absent in older files
    algo: str = DDPG  # the learner: "ddpg" (DDPG, TD3, the planner) or "long2018-ppo"
    ppo: dict[str, Any] = field(default_factory=dict)  # Long2018Config settings, but reward

    def ddpg_config(self):
        return preset(self.preset, td3=self.td3, **self.ddpg)

    def ppo_config(self) -> Long2018Config:
        known = sorted(f.name for f in dataclasses.fields(Long2018Config) if f.name != "reward")
        for key in sorted(set(self.ppo) - set(known)):
            raise ConfigError(f"long2018: unknown setting {key!r}; valid: {', '.join(known)}")
        return Long2018Config(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in self.ppo.items()})  # fmt: skip

    def __post_init__(self) -> None:
        """Every check that can fail, before anything is written or trained."""
        if self.algo not in ALGOS:
            raise ConfigError(f"--algo: must be {' or '.join(ALGOS)}, got {self.algo!r}")
        check_group_counts(self)
        if self.algo == PPO:
            self._check_ppo()
            return
        check_whole_option("--share-every", self.share_every_steps, 10**9)
        check_whole_option("--workers", self.workers, len(self.seeds))
        check_whole_option("--threads", self.threads, MAX_THREADS)
        if self.sharing not in SHARING_MODES:
            raise ConfigError(
                f"--sharing: must be one of {', '.join(SHARING_MODES)}, got {self.sharing!r}"
            )
        if not isinstance(self.td3, bool):
            raise ConfigError(f"td3: must be true or false, got {self.td3!r}")
        for option, given in (
            ("--set", self.fields),
            ("--ddpg", self.ddpg),
            ("--reward", self.reward),
        ):
            if not isinstance(given, dict):
                raise ConfigError(f"{option}: must be FIELD=VALUE settings, got {given!r}")
        for key in self.fields.keys() & OWN_OPTIONS.keys():
            raise ConfigError(f"--set {key}: give it as {OWN_OPTIONS[key]}")
        if "td3" in self.ddpg:
            raise ConfigError("--ddpg td3: give it as --td3")
        self.ddpg_config()  # a bad --ddpg setting fails here
        reward_config(self.reward)  # ... and a bad --reward setting
        if self.ppo:
            raise ConfigError("ppo: settings of --algo long2018-ppo, not of a ddpg run")

    def _check_ppo(self) -> None:
        """A PPO group has none of DDPG's settings; its own must be valid."""
        for name, default in DDPG_DEFAULTS.items():
            if getattr(self, name) != default:
                option = "--" + name.replace("_steps", "").replace("_", "-")
                raise ConfigError(f"--algo {PPO}: {option} applies to ddpg only")
        for option, given in (("--set", self.fields), ("long2018", self.ppo)):
            if not isinstance(given, dict):
                raise ConfigError(f"{option}: must be FIELD=VALUE settings, got {given!r}")
        for key in self.fields.keys() & OWN_OPTIONS.keys():
            raise ConfigError(f"--set {key}: give it as {OWN_OPTIONS[key]}")
        self.env_config()  # a bad scenario, mode or field fails here
        self.ppo_config()

    def env_config(self) -> EnvConfig:
        return EnvConfig.make(
            self.scenario, mode=self.mode, n_avs=self.n_avs, reward=reward_config(self.reward),
            **self.fields,
        )  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        """``train.json``: a DDPG group's has no ``algo`` key (its files never had one),
        a PPO group's names its algo and leaves out DDPG's settings."""
        data = {**dataclasses.asdict(self), "seeds": list(self.seeds)}
        if self.algo == DDPG:
            return {k: v for k, v in data.items() if k not in ("algo", "ppo")}
        kept = [k for k in data if k not in DDPG_DEFAULTS and k != "algo"]
        return {"algo": PPO, **{k: data[k] for k in kept}}

    @staticmethod
    def from_json(data: dict[str, Any]) -> TrainSpec:
        """The inverse of :meth:`to_json`: keys a spec does not have are refused, JSON
        lists back to tuples."""
        known = {f.name for f in dataclasses.fields(TrainSpec)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"train.json: unknown keys {sorted(unknown)}")
        if not isinstance(data.get("fields"), dict) or not isinstance(data.get("seeds"), list):
            raise ConfigError("train.json: fields must be an object and seeds a list")
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in data["fields"].items()}
        return TrainSpec(**{**data, "seeds": tuple(data["seeds"]), "fields": fields})


# DDPG's own settings, at their defaults (a PPO group has none of them)
DDPG_DEFAULTS = {
    f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
    for f in dataclasses.fields(TrainSpec)
    if f.name in ("preset", "td3", "sharing", "share_every_steps", "ddpg", "reward", "workers",
                  "threads")
}  # fmt: skip


def run_training(
    out: Path, spec: TrainSpec, progress: bool = False, resume: bool = False
) -> list[Path]:
    """Train (or, with ``resume``, continue) the run group ``spec`` into ``out``;
    returns the seed folders. With ``spec.workers > 1`` the seeds are split over that
    many processes (:func:`run_split`)."""
    out = Path(out)
    if resume and not (out / "train.json").is_file():
        load_spec(out)  # the one-line "no run here" error, before a lock file is made
    with folder_lock(out, "--resume" if resume else "--out"):
        if resume:
            spec = load_spec(out)
            if (out / "done.json").is_file():
                return seed_folders(out, spec)
            check_layout_matches(out, spec)
        elif (out / "train.json").exists():
            raise ConfigError(f"--out {out}: already holds a run; resume it with --resume {out}")
        elif any(out.glob("seed_*/final.pt")):  # a run of before train.json; never overwritten
            raise ConfigError(f"--out {out}: holds finished runs; use another --out")
        if spec.workers > 1:
            return run_split(out, spec, progress)
        return train_group(out, spec, progress, resume)


def check_layout_matches(out: Path, spec: TrainSpec) -> None:
    """A run resumes only as it was laid out: its checkpoints belong to one group
    (``checkpoints/``) or to ``workers`` shares (``parts/part_J``). A ``train.json``
    edited to another worker count would retrain from scratch beside them."""
    parts = (
        sorted(p.name for p in (out / "parts").glob("part_*")) if (out / "parts").is_dir() else []
    )
    one_group = (out / "checkpoints").is_dir()
    expected = [f"part_{k}" for k in range(spec.workers)] if spec.workers > 1 else []
    # a split run killed early may not have made every share's folder yet
    extra_parts = not set(parts) <= set(expected)
    if (spec.workers == 1 and parts) or (spec.workers > 1 and (one_group or extra_parts)):
        held = f"{len(parts)} shares (parts/)" if parts else "one group's checkpoints"
        raise ConfigError(
            f"--resume {out}: train.json says workers={spec.workers}, but the folder holds {held}; "
            "restore train.json's workers or start a new --out"
        )


def train_group(
    out: Path, spec: TrainSpec, progress: bool, resume: bool, runs: Path | None = None,
    bar_position: int = 0,
) -> list[Path]:  # fmt: skip
    """One seed-batched group, in this process: ``train.json``, ``checkpoints/`` and
    ``done.json`` in ``out``, the seed folders in ``runs`` (default ``out``)."""
    runs = out if runs is None else runs
    env_config = spec.env_config()  # a bad scenario field fails before anything is written
    learner = make_learner(spec, env_config)
    out.mkdir(parents=True, exist_ok=True)
    write_train_json(out, spec)
    wall_before = 0.0
    if resume and (checkpoint := latest_checkpoint(out)) is not None:
        wall_before = load_checkpoint(learner, checkpoint, learner.checkpoint)
    folders = seed_folders(runs, spec)
    finals = [folder / "final.pt" for folder in folders]
    for slot, folder in enumerate(folders):
        write_config(folder, spec, slot, env_config, learner, wall_s=None)
    logger = RunLogger(folders, spec, learner, progress, bar_position)
    started = time.perf_counter()
    slowest = lambda: min(len(learner.records(k)) for k in range(len(folders)))  # noqa: E731
    next_checkpoint = next_checkpoint_at(slowest(), spec.checkpoint_every)
    try:
        while not learner.done:
            learner.advance(logger.episode, finals)
            if slowest() >= next_checkpoint and not learner.done:
                save_checkpoint(learner, out, wall_before + time.perf_counter() - started,
                                learner.checkpoint)  # fmt: skip
                next_checkpoint = next_checkpoint_at(slowest(), spec.checkpoint_every)
    finally:
        logger.close()
    wall = wall_before + time.perf_counter() - started
    for slot, folder in enumerate(folders):
        write_config(folder, spec, slot, env_config, learner, wall_s=wall)
    write_done(out, wall, learner.env_steps)
    shutil.rmtree(out / "checkpoints", ignore_errors=True)  # the finals are what remains
    return folders


def write_done(out: Path, wall_s: float, env_steps: int) -> None:
    (out / "done.json").write_text(jsonio.dumps({"wall_s": wall_s, "env_steps": env_steps}) + "\n")


# -- several processes -----------------------------------------------------------
def split_seeds(seeds: tuple[int, ...], parts: int) -> list[tuple[int, ...]]:
    """``seeds`` in ``parts`` contiguous shares whose sizes differ by at most one."""
    return [tuple(int(s) for s in share) for share in np.array_split(seeds, parts)]


def part_folder(out: Path, k: int) -> Path:
    return Path(out) / "parts" / f"part_{k}"


def run_split(out: Path, spec: TrainSpec, progress: bool) -> list[Path]:
    """The seeds split over ``spec.workers`` processes, each training its share as one
    seed-batched group on ``spec.threads`` threads (by default one, as ``reproduce``'s
    pool uses the cores). A share lasts as long as its seeds' episodes, which differ by
    seed, so the run is as fast as its slowest share (benchmarks/train_workers.py).

    Layout: ``OUT/train.json`` (the whole spec), ``OUT/seed_K/`` as for one group, and
    per process ``OUT/parts/part_J/`` (its own ``train.json``, checkpoints and
    ``done.json``). A rerun with ``--resume`` resumes each part (a finished one is
    skipped). A seed's numbers depend on the seeds it shares a group with only by
    batched-matmul rounding, so a split run equals one group to float rounding, and
    the same split gives the same bits."""
    from safeplan.experiments.pool import process_pool

    spec.env_config()  # a bad scenario field fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    write_train_json(out, spec)
    parts = split_seeds(spec.seeds, spec.workers)
    with process_pool(len(parts)) as pool:
        shares = [dataclasses.replace(spec, seeds=seeds, workers=1) for seeds in parts]
        jobs = [pool.submit(train_part, out, k, share, progress) for k, share in enumerate(shares)]
        for job in jobs:
            job.result()  # a part's error (e.g. a damaged checkpoint) is raised here
    done = [json.loads((part_folder(out, k) / "done.json").read_text()) for k in range(len(parts))]
    # as one group's: the wall time and batched env steps of the share that ran longest
    write_done(out, max(d["wall_s"] for d in done), max(d["env_steps"] for d in done))
    return seed_folders(out, spec)


def train_part(out: Path, k: int, spec: TrainSpec, progress: bool) -> None:
    """Part ``k`` of a split run, in a worker process: trained, resumed or (finished)
    left as it is."""
    folder = part_folder(out, k)
    if (folder / "done.json").is_file():
        return
    resume = (folder / "train.json").is_file()
    if resume and load_spec(folder) != spec:
        raise ConfigError(f"--resume {out}: {folder}/train.json is not this run's part {k}")
    train_group(folder, spec, progress, resume, runs=out, bar_position=k)


def next_checkpoint_at(slowest_episodes: int, every: int) -> int:
    """The slowest seed's episode count at which the next checkpoint is due: the first
    multiple of ``every`` above ``slowest_episodes`` (a resumed run goes on counting)."""
    return (slowest_episodes // every + 1) * every


def seed_folders(out: Path, spec: TrainSpec) -> list[Path]:
    folders = [out / f"seed_{seed}" for seed in spec.seeds]
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
    return folders


def write_train_json(out: Path, spec: TrainSpec) -> None:
    """``OUT/train.json``: what a group is made from."""
    (Path(out) / "train.json").write_text(jsonio.dumps(spec.to_json(), indent=2) + "\n")


MAX_TRAIN_JSON_BYTES = 1_000_000  # a real one is about 1 KB


def read_train_json(out: Path) -> dict[str, Any]:
    """``OUT/train.json`` as an object; its ``"algo"`` says which trainer wrote it
    (absent: DDPG, whose files never had one)."""
    path = Path(out) / "train.json"
    if not path.is_file():
        raise ConfigError(f"--resume {out}: no train.json there (not a safeplan run folder)")
    if path.stat().st_size > MAX_TRAIN_JSON_BYTES:
        raise ConfigError(
            f"--resume {out}: train.json is damaged (over {MAX_TRAIN_JSON_BYTES} bytes)"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise ConfigError(f"--resume {out}: train.json is damaged ({type(err).__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--resume {out}: train.json is damaged (not an object)")
    return data


def load_spec(out: Path) -> TrainSpec:
    """The spec in ``OUT/train.json``; a damaged file is refused in one line."""
    data = read_train_json(out)
    try:
        return TrainSpec.from_json(data)
    except (KeyError, TypeError, AttributeError) as err:
        raise ConfigError(f"--resume {out}: train.json is damaged ({type(err).__name__})") from None
    except ConfigError as err:
        raise ConfigError(f"--resume {out}: train.json is damaged ({err})") from None


def write_config(folder: Path, spec: TrainSpec, slot: int, env_config, learner: GroupLearner,
                 wall_s) -> None:  # fmt: skip
    """``seed_K/config.json``: everything the seed's run was made from, resolved."""
    resolved = {
        "algo": spec.algo, "scenario": spec.scenario, "mode": spec.mode, "n_avs": spec.n_avs,
        "episodes": spec.episodes, "seed": spec.seeds[slot],
        "seeds_trained_together": list(spec.seeds), "envs_per_seed": spec.envs_per_seed,
        **learner.resolved(slot), "scenario_fields": env_config.built_scenario.fields_dict(),
        "reward": dataclasses.asdict(env_config.reward), "wall_s": wall_s,
        "torch": torch.__version__,
    }  # fmt: skip
    (folder / "config.json").write_text(jsonio.dumps(resolved, indent=2) + "\n")


# -- checkpoints ----------------------------------------------------------------
def save_checkpoint(
    trainer, out: Path, wall_s: float, kind: CheckpointFormat = DDPG_CHECKPOINT
) -> Path:
    """Write the trainer's whole state (its ``snapshot()``: arrays, JSON, tensors) as
    ``checkpoints/step_N`` (N: its ``step_count``) and point LATEST at it."""
    root = Path(out) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{trainer.step_count}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    arrays, meta, tensors = trainer.snapshot()
    try:
        # raw, not zlib: a reproduce group's full replay (1.3 GB) writes in 2 s instead of
        # 35 s, nine times per group (benchmarks/checkpoint_cost.py); the disk holds it
        # until the group ends, when the checkpoints are removed
        np.savez(tmp / "trainer.npz", **arrays)
        header = {"format": kind.name, "version": kind.version, "wall_s": wall_s}
        (tmp / "trainer.json").write_text(json.dumps({**header, **meta}))
        save_tensors({"format": kind.name, "tensors": tensors}, tmp / "learner.pt")
    except OSError:
        shutil.rmtree(
            tmp, ignore_errors=True
        )  # the space it took; LATEST still points at the last one
        raise
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    pointer = root / ".LATEST.tmp"
    pointer.write_text(name + "\n")
    pointer.replace(root / "LATEST")
    for old in root.glob("step_*"):
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out: Path) -> Path | None:
    """The checkpoint folder ``checkpoints/LATEST`` names: always ``step_N`` inside
    ``checkpoints/`` (a pointer elsewhere, or that is not text, is refused)."""
    pointer = Path(out) / "checkpoints" / "LATEST"
    if not pointer.is_file():
        return None
    raw = pointer.read_bytes()[:200]
    try:
        name = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        name = None
    if name is None or not re.fullmatch(r"step_[0-9]{1,12}", name):
        raise CheckpointError(f"{pointer}: damaged (not the name of a checkpoint step_N)")
    folder = pointer.parent / name
    if not folder.is_dir():
        raise CheckpointError(f"checkpoint {folder}: LATEST points to a missing folder")
    return folder


def load_checkpoint(trainer, folder: Path, kind: CheckpointFormat = DDPG_CHECKPOINT) -> float:
    """Restore ``trainer`` (its ``restore(arrays, meta, tensors)``) from a checkpoint
    folder; returns the wall time spent so far. Arrays load with ``allow_pickle=False``
    and tensors with ``weights_only=True``: nothing in the files runs."""
    try:
        meta = read_checkpoint_meta(folder, kind)
        with np.load(folder / "trainer.npz", allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
        payload = torch.load(folder / "learner.pt", map_location="cpu", weights_only=True)
        if not isinstance(payload, dict) or payload.get("format") != kind.name:
            raise CheckpointError(f"checkpoint {folder}: learner.pt is not a trainer checkpoint")
        trainer.restore(arrays, meta, payload["tensors"])
    except CheckpointError:
        raise
    except Exception as err:  # damaged, truncated or foreign files of any kind
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:120]
        raise CheckpointError(f"checkpoint {folder}: cannot resume from it ({reason})") from None
    return float(meta["wall_s"])


def read_checkpoint_meta(folder: Path, kind: CheckpointFormat) -> dict[str, Any]:
    """A checkpoint's JSON, refused unless it is of ``kind`` in a readable version."""
    try:
        meta = json.loads((folder / "trainer.json").read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint {folder}: cannot read trainer.json ({err})") from None
    if (not isinstance(meta, dict) or meta.get("format") != kind.name
            or meta.get("version") not in kind.readable):  # fmt: skip
        raise CheckpointError(
            f"checkpoint {folder}: not a {kind.label} checkpoint of version "
            f"{' or '.join(map(str, kind.readable))}"
        )
    return meta


# -- logging ----------------------------------------------------------------------
class RunLogger:
    """progress.csv rows, TensorBoard scalars and the progress bar, per finished episode."""

    def __init__(
        self, folders: list[Path], spec: TrainSpec, learner: GroupLearner, progress: bool,
        bar_position: int = 0,
    ):  # fmt: skip
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.spec, self.learner, self.folders = spec, learner, folders
        self.started = time.perf_counter()
        self.env_steps_at_start = [0] * len(folders)  # a seed's, for time/fps
        self.recent = [deque(maxlen=ROLLING_EPISODES) for _ in folders]
        self.csv_files, self.writers = [], []
        self.written = [0] * len(folders)  # progress.csv rows per seed
        for slot, folder in enumerate(folders):
            done = learner.records(slot)
            self.recent[slot].extend(row["return"] for row in done)
            handle = open(folder / "progress.csv", "w", newline="")  # rewritten from the records
            self.csv_files.append(handle)
            # a resumed run drops the events logged after its checkpoint's last episode
            self.env_steps_at_start[slot] = done[-1]["env_step"] + 1 if done else 0
            purge = self.env_steps_at_start[slot] * spec.envs_per_seed + 1
            self.writers.append(SummaryWriter(str(folder / "tb"), purge_step=purge))
            for row in done:
                self._csv_row(slot, row)
        total = spec.episodes * len(folders)
        initial = sum(len(learner.records(k)) for k in range(len(folders)))
        self.bar = tqdm(total=total, initial=initial, unit="ep", disable=not progress,
                        desc=f"train {spec.mode} {spec.n_avs} AV", dynamic_ncols=True,
                        position=bar_position)  # fmt: skip
        self.window = deque(maxlen=50)  # recent episodes of every seed, for the bar

    def _csv_row(self, slot: int, row: dict) -> None:
        handle, k = self.csv_files[slot], self.written[slot]
        writer = csv.DictWriter(handle, fieldnames=["episode", *row])
        if k == 0:
            writer.writeheader()
        writer.writerow({"episode": k, **row})
        handle.flush()
        self.written[slot] += 1

    def episode(self, slot: int, row: dict) -> None:
        if self.written[slot] >= self.spec.episodes:
            return  # the seed is done; its run folder is complete
        self._csv_row(slot, row)
        self.recent[slot].append(row["return"])
        self._scalars(slot, row)
        self.window.append(row)
        self.bar.update(1)
        self.bar.set_postfix(
            ret=f"{np.mean([r['return'] for r in self.window]):.1f}",
            coll=f"{np.mean([r['av_collided'] for r in self.window]):.2f}",
        )

    def _scalars(self, slot: int, row: dict) -> None:
        writer, m = self.writers[slot], self.spec.envs_per_seed
        step = (row["env_step"] + 1) * m  # env steps of this seed's copies
        elapsed = max(time.perf_counter() - self.started, 1e-9)
        writer.add_scalar("rollout/ep_rew_mean", float(np.mean(self.recent[slot])), step)
        steps = row["env_step"] + 1 - self.env_steps_at_start[slot]
        writer.add_scalar("time/fps", steps * m / elapsed, step)
        for name, value in self.learner.losses(slot).items():
            writer.add_scalar(f"train/{name}", value, step)
        for name in (
            "collisions",
            "chain_collisions",
            "av_collided",
            "mean_delta_v",
            "min_ttc",
            "arrived",
        ):
            writer.add_scalar(f"safety/{name}", float(row[name]), step)
        for name in (k for k in row if k.startswith("shield_")):  # a run with a safety layer
            writer.add_scalar(f"shield/{name.removeprefix('shield_')}", float(row[name]), step)

    def close(self) -> None:
        self.bar.close()
        for handle in self.csv_files:
            handle.close()
        for writer in self.writers:
            writer.close()
