"""The ``safeplan`` command line: a thin layer over the library.

Errors in what the user typed (an unknown scenario, a bad field value) print one
line naming the problem and exit with status 2.
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from safeplan.errors import ConfigError


def parse_field(text: str, option: str = "--set") -> tuple[str, object]:
    """``FIELD=VALUE`` where VALUE is a number, ``low,high``, none, true, false or a word;
    for ``--ddpg``, also a list of numbers (``hidden=400,300,200``)."""
    if "=" not in text:
        raise ConfigError(f"{option}: expected FIELD=VALUE, got {text!r}")
    key, raw = (part.strip() for part in text.split("=", 1))
    words = {"none": None, "true": True, "false": False}  # e.g. noise_sigma_steer=none
    if raw.lower() in words:
        return key, words[raw.lower()]
    parts = [p.strip() for p in raw.split(",")]
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        return key, raw
    numbers = [
        int(n) if n.is_integer() and "." not in p else n
        for n, p in zip(numbers, parts, strict=True)
    ]
    if len(numbers) == 1:
        return key, numbers[0]
    if len(numbers) == 2 or option == "--ddpg":
        return key, tuple(numbers)
    raise ConfigError(f"{option} {key}: a value is a number or low,high; got {raw!r}")


def cmd_simulate(args: argparse.Namespace) -> int:
    from safeplan.experiments.simulate import format_table, run_episodes, summary_row
    from safeplan.sim import SCENARIO_NAMES

    fields = scenario_fields(args.set, ("scenario", "episodes", "seed", "behaviour"))
    if fields.get("n_avs", 1) == 0:
        raise ConfigError("--set n_avs: simulate reports the AVs' outcomes; give at least 1")
    scenarios = SCENARIO_NAMES if args.scenario == ["all"] else args.scenario
    rows = []
    for scenario in scenarios:
        for behaviour in args.av:
            outcomes = run_episodes(scenario, args.episodes, args.seed, behaviour, **fields)
            rows.append((scenario, behaviour, summary_row(outcomes)))
    if args.json:
        print(json.dumps([{"scenario": s, "av": b, **m} for s, b, m in rows], indent=2))
    else:
        print(
            f"{args.episodes} episodes per row, seed {args.seed}; AV behaviours are reflexes, not policies"
        )
        print(format_table(rows))
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Every scenario with its fields: default, unit, allowed values, meaning."""
    import dataclasses

    from safeplan.sim.scenarios import MIXED_DEFAULT_KINDS, SCENARIOS

    for name, cls in SCENARIOS.items():
        print(f"{name}: {(cls.__doc__ or '').strip().splitlines()[0]}")
        for f in dataclasses.fields(cls):
            meta = f.metadata
            low, high = meta["bounds"]
            default = "steady platoon" if f.default is None else f.default
            if isinstance(default, tuple):
                default = f"{default[0]:g},{default[1]:g}"
            print(
                f"  {f.name:<18} {default!s:<16} [{meta['unit']}] in [{low:g}, {high:g}]  {meta['doc']}"
            )
        print()
    print(f"mixed: each env copy draws one of kinds (default {','.join(MIXED_DEFAULT_KINDS)});")
    print("  fields of the kinds apply to every kind that has them")
    return 0


# ``safeplan train``'s options and defaults; the parser's defaults are None so that
# what the user gave can be told from what was defaulted (and refused where it would
# be ignored).
TRAIN_DEFAULTS = {
    "algo": "ddpg", "scenario": "sudden-slowdown", "mode": "cooperative", "n_avs": 1,
    "episodes": 500, "seed": 0, "seeds": None, "preset": "default", "envs_per_seed": 4,
    "sharing": "shared", "share_every": 10, "out": "runs/ddpg", "checkpoint_every": 50,
    "workers": 1, "threads": 1,
}  # fmt: skip
DDPG_ONLY = (
    "td3",
    "ddpg",
    "reward",
    "sharing",
    "preset",
    "share_every",
    "workers",
    "threads",
)


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def parse_fields(items: list[str], option: str = "--set") -> dict[str, object]:
    """``--set`` / ``--ddpg`` items as a dict; a field given twice is refused."""
    fields: dict[str, object] = {}
    for item in items:
        key, value = parse_field(item, option)
        if key in fields:
            raise ConfigError(f"{option} {key}: given twice ({fields[key]!r} and {value!r})")
        fields[key] = value
    return fields


def scenario_fields(items: list[str], own: tuple[str, ...]) -> dict[str, object]:
    """``--set`` items as scenario fields; ``own`` names the command's options, which a
    field may not shadow (``--set seed=3`` is refused: give ``--seed 3``)."""
    fields = parse_fields(items)
    for key in fields.keys() & set(own):
        raise ConfigError(f"--set {key}: give it as {_option(key)}")
    return fields


def _given_train_options(args: argparse.Namespace) -> set[str]:
    given = {k for k in TRAIN_DEFAULTS if getattr(args, k) is not None}
    given |= {k for k in ("td3", "ddpg", "reward", "set") if getattr(args, k)}
    given |= {"resume"} if args.resume is not None else set()
    return given | ({"progress"} if args.progress is not None else set())


def cmd_train(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from safeplan.experiments.train import TrainSpec, parse_seeds, run_training

    given = _given_train_options(args)
    opts = argparse.Namespace(**{**vars(args), **{
        k: default for k, default in TRAIN_DEFAULTS.items() if getattr(args, k) is None
    }})  # fmt: skip
    if {"seed", "seeds"} <= given:
        raise ConfigError("--seed and --seeds: give one of them")
    if args.resume is not None:
        return _resume(Path(args.resume), given, args.progress)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    if opts.algo == "long2018-ppo":
        return _train_long2018(opts, given, progress)
    if opts.algo != "ddpg":
        raise ConfigError(f"--algo: must be ddpg or long2018-ppo, got {opts.algo!r}")
    spec = TrainSpec(
        scenario=opts.scenario, mode=opts.mode, n_avs=opts.n_avs, episodes=opts.episodes,
        seeds=tuple(parse_seeds(opts.seeds if opts.seeds is not None else str(opts.seed))),
        preset=opts.preset, td3=opts.td3, envs_per_seed=opts.envs_per_seed,
        sharing=opts.sharing, share_every_steps=opts.share_every,
        checkpoint_every=opts.checkpoint_every, fields=parse_fields(opts.set),
        ddpg=parse_fields(opts.ddpg, "--ddpg"), reward=parse_fields(opts.reward, "--reward"),
        workers=opts.workers, threads=opts.threads,
    )  # fmt: skip
    folders = run_training(Path(opts.out), spec, progress=progress)
    for folder in folders:
        print(f"wrote {folder}/ (config.json, progress.csv, tb/, final.pt)")
    return 0


def _resume(out: Path, given: set[str], progress: bool | None) -> int:
    """``--resume OUT``: continue the DDPG or PPO run there, as its train.json says."""
    from safeplan.experiments.train import TrainSpec, run_training

    ignored = sorted(given - {"resume", "progress"})
    if ignored:
        raise ConfigError(
            f"--resume continues the run as its train.json says; drop {', '.join(map(_option, ignored))}"
        )
    bar = sys.stderr.isatty() if progress is None else progress
    folders = run_training(out, TrainSpec(), progress=bar, resume=True)
    for folder in folders:
        print(f"wrote {folder}/ (config.json, progress.csv, tb/, final.pt)")
    return 0


def _train_long2018(opts: argparse.Namespace, given: set[str], progress: bool) -> int:
    """The PPO baseline: the seeds trained together (seed-batched), checkpointed for
    ``--resume``; each seed's folder is written as soon as it finishes."""
    from pathlib import Path

    from safeplan.experiments.train import OWN_OPTIONS, TrainSpec, parse_seeds, run_training

    refused = [_option(name) for name in DDPG_ONLY if name in given]
    if refused:
        raise ConfigError(f"--algo long2018-ppo: {', '.join(refused)} apply to ddpg only")
    spec = TrainSpec(
        algo="long2018-ppo", scenario=opts.scenario, mode=opts.mode, n_avs=opts.n_avs,
        episodes=opts.episodes,
        seeds=tuple(parse_seeds(opts.seeds if opts.seeds is not None else str(opts.seed))),
        envs_per_seed=opts.envs_per_seed, checkpoint_every=opts.checkpoint_every,
        fields=scenario_fields(opts.set, tuple(OWN_OPTIONS)),
    )  # fmt: skip
    folders = run_training(Path(opts.out), spec, progress=progress)
    for folder in folders:
        print(f"wrote {folder}/ (config.json, progress.csv, tb/, final.pt)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from safeplan.experiments.reproduce import Protocol, report_only, reproduce

    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    if args.report_only:
        report_only(Path(args.out), log=log)
        print(f"report: {Path(args.out) / 'report.md'}")
        return 0

    overrides = {
        key: value
        for key, value in (
            ("seeds", args.seeds), ("episodes", args.episodes),
            ("eval_episodes", args.eval_episodes), ("envs_per_seed", args.envs_per_seed),
        )
        if value is not None
    }  # fmt: skip
    overrides["preset"] = args.preset
    overrides["ppo"] = not args.no_ppo
    overrides["planner"] = not args.no_planner
    overrides["ddpg"] = parse_fields(args.ddpg, "--ddpg")
    overrides["reward"] = parse_fields(args.reward, "--reward")
    protocol = Protocol.quick(**overrides) if args.quick else Protocol(**overrides)
    result = reproduce(Path(args.out), protocol, args.workers, args.backend, args.address,
                       gifs=not args.no_gifs, log=log)  # fmt: skip
    for claim in result["claims"]:
        verdict = "holds" if claim["holds"] else "does not hold"
        print(f"{claim['text']}: paper {claim['paper']}, ours {claim['ours']:+.2f} "
              f"[{claim['low']:+.2f}, {claim['high']:+.2f}] {claim['unit']}: {verdict}")  # fmt: skip
    print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from safeplan.experiments.evaluate import evaluate, format_markdown, format_text
    from safeplan.sim import SCENARIO_NAMES

    fields = scenario_fields(args.set, ("scenario", "episodes", "seed", "policies", "policy"))
    reward = parse_fields(args.reward, "--reward")
    scenarios = SCENARIO_NAMES if args.scenario == ["all"] else args.scenario
    results = [
        evaluate(args.policy, s, args.episodes, args.seed, reward=reward, **fields)
        for s in scenarios
    ]
    if args.json:
        from safeplan.experiments import jsonio

        print(jsonio.dumps(results if len(results) > 1 else results[0], indent=2))
    elif args.markdown:
        print("\n\n".join(format_markdown(r) for r in results))
    else:
        print("\n\n".join(format_text(r) for r in results))
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from pathlib import Path

    from safeplan.agents import make_policy
    from safeplan.experiments.locks import exclusive
    from safeplan.experiments.render import episode_frames, write_animation

    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ConfigError(f"--out: give a .gif or .mp4 file name, got {out.name!r}")
    if out.is_dir():
        raise ConfigError(f"--out {out}: is a folder; give a .gif or .mp4 file name")
    make_policy(args.policy)  # an unknown name fails before any work
    fields = scenario_fields(args.set, ("scenario", "policy", "seed"))
    lock = out.parent / f".{out.name}.lock"
    with exclusive(lock, f"--out {out}"):
        frames = episode_frames(args.scenario, args.policy, args.seed, **fields)
        written = write_animation(frames, out)
    lock.unlink(missing_ok=True)
    for path in written:
        print(f"wrote {path} ({len(frames)} frames, {(len(frames) - 1) * 0.1:.1f} s of driving)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    import shutil
    from pathlib import Path

    from safeplan.agents.checkpoint import export_actor
    from safeplan.experiments.evaluate import seed_folders

    run = Path(args.run)
    seeds = seed_folders(str(run))
    if seeds is None and not (run / "final.pt").is_file():
        raise ConfigError(f"{run}: not a trained run folder (no final.pt, nor seed_K/final.pt)")
    out = Path(args.out) if args.out else run
    pairs = [(run, out)] if seeds is None else [(d, out / d.name) for d in seeds]
    for source, target in pairs:
        target.mkdir(parents=True, exist_ok=True)
        written = export_actor(source / "final.pt", target / "actor.pt")
        if (source / "config.json").is_file() and target != source:
            shutil.copyfile(source / "config.json", target / "config.json")
        print(f"wrote {written}")
    return 0


def add_field_overrides(parser: argparse.ArgumentParser) -> None:
    """The ``--set FIELD=VALUE`` option every scenario-running command takes."""
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="override a scenario field: a number or low,high (repeatable)",
    )  # fmt: skip


def add_reward_overrides(parser: argparse.ArgumentParser) -> None:
    """The ``--reward FIELD=VALUE`` option: weights and thresholds of the reward."""
    parser.add_argument(
        "--reward", action="append", default=[], metavar="FIELD=VALUE",
        help="override a reward weight or threshold, e.g. w_collision=100 (repeatable; "
        "fields: see safeplan.envs.reward.RewardConfig)",
    )  # fmt: skip


def add_ddpg_overrides(parser: argparse.ArgumentParser) -> None:
    """The ``--ddpg FIELD=VALUE`` option of every command that trains DDPG."""
    parser.add_argument(
        "--ddpg", action="append", default=[], metavar="FIELD=VALUE",
        help="override a DDPG setting of the preset, e.g. batch_size=256 (repeatable)",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safeplan",
        description="Safety planning for autonomous vehicles in highway emergencies.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser(
        "simulate",
        help="run emergency scenarios with scripted AVs and print the outcome table",
        description="Run batched episodes of emergency scenarios and print their outcomes.",
    )
    sim.add_argument(
        "--scenario", nargs="+", default=["all"],
        help="scenario names (sudden-slowdown, sudden-lane-change, stalled-vehicle, mixed) or all",
    )  # fmt: skip
    sim.add_argument("--episodes", type=int, default=200, help="episodes per scenario (batched)")
    sim.add_argument("--seed", type=int, default=0, help="episode e uses seed SEED + e")
    sim.add_argument(
        "--av", nargs="+", default=["no-op", "cw-brake"], help="AV behaviours: no-op, cw-brake"
    )
    add_field_overrides(sim)
    sim.add_argument("--json", action="store_true", help="print JSON instead of a table")
    sim.set_defaults(func=cmd_simulate)
    tr = sub.add_parser(
        "train",
        help="train DDPG (or TD3) AVs, several seeds at once, one run folder per seed",
        description="Seed-batched DDPG training; writes OUT/seed_K/{config.json,progress.csv,final.pt}.",
    )
    tr.add_argument(
        "--algo", default=None,
        help="ddpg (the paper's method; --td3 for TD3; the default) or long2018-ppo (Long et "
        "al. 2018: one shared PPO policy, two-stage training; the baseline)",
    )  # fmt: skip
    tr.add_argument("--scenario", help="scenario name (default: sudden-slowdown)")
    tr.add_argument("--mode", help="cooperative (default), competitive or selfish")
    tr.add_argument("--n-avs", type=int, help="AVs per env copy (default: 1; see --sharing)")
    tr.add_argument("--episodes", type=int, help="training episodes per seed (default: 500)")
    tr.add_argument("--seed", type=int, help="one seed in [0, 99] (default: 0)")
    tr.add_argument("--seeds", help="several seeds trained at once: A-B or A,B,C")
    tr.add_argument(
        "--preset",
        help="default (the default), paper (its learning rate and batch) or planner (the learned "
        "planner: its actor head and the safety layer in the loop)",
    )
    tr.add_argument(
        "--td3", action="store_true", help="TD3: twin critics, delayed actor, smoothing"
    )
    add_ddpg_overrides(tr)
    add_reward_overrides(tr)
    tr.add_argument("--envs-per-seed", type=int, help="env copies per seed (default: 4)")
    tr.add_argument(
        "--sharing",
        help="how several AVs learn: shared (one actor and critic; the default), leader-follower (the "
        "paper: the front AV learns and sends its actor to followers in V2V range every "
        "--share-every steps), independent (one learner per AV)",
    )  # fmt: skip
    tr.add_argument(
        "--share-every", type=int, help="leader-follower: steps between broadcasts (default: 10)"
    )
    tr.add_argument(
        "--workers", type=int,
        help="processes to split --seeds over, each training its share seed-batched "
        "(default: 1); the run takes as long as its slowest share",
    )  # fmt: skip
    tr.add_argument(
        "--threads", type=int,
        help="torch threads of each training process (default: 1); on an idle machine, "
        "up to its cores divided by --workers train faster",
    )  # fmt: skip
    tr.add_argument("--out", help="output folder (default: runs/ddpg)")
    tr.add_argument(
        "--checkpoint-every", type=int,
        help="episodes (of the slowest seed) between checkpoints for --resume (default: 50)",
    )  # fmt: skip
    tr.add_argument(
        "--resume", metavar="OUT", default=None,
        help="continue the interrupted run in OUT from its last checkpoint, as its train.json "
        "says (give no other training option)",
    )  # fmt: skip
    bar = tr.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="show a progress bar (default: when stderr is a terminal)")  # fmt: skip
    bar.add_argument("--no-progress", dest="progress", action="store_false")
    add_field_overrides(tr)
    tr.set_defaults(func=cmd_train)
    rp = sub.add_parser(
        "reproduce",
        help="the paper's experiments: train the grid, evaluate, figures 5/6, claims, report",
        description="Train modes {cooperative, competitive} x AVs {1, 2} (10 seeds x 500 "
        "episodes each, plus the long2018-ppo baseline and the learned planner), evaluate every final policy and the "
        "baselines on held-out episodes, and write figures, claims and a report. Rerunning "
        "resumes: finished runs are skipped.",
    )  # fmt: skip
    rp.add_argument("--quick", action="store_true", help="reduced grid: 2 seeds x 50 episodes")
    rp.add_argument(
        "--report-only", action="store_true",
        help="recompute claims, evaluation.md, the figures and report.md from the files in "
        "--out (protocol.json, runs/*/seed_*/progress.csv, evaluation/*.json): no training",
    )  # fmt: skip
    rp.add_argument("--out", default="results/paper", help="output folder")
    rp.add_argument("--workers", type=int, default=None, help="parallel tasks (default: cores)")
    rp.add_argument("--backend", default="local", help="local (process pool) or ray")
    rp.add_argument("--address", default=None, help="Ray cluster address (default: start one)")
    rp.add_argument("--preset", default="default", help="DDPG preset: default or paper")
    rp.add_argument("--seeds", type=int, default=None, help="seeds per configuration")
    rp.add_argument("--episodes", type=int, default=None, help="training episodes per run")
    rp.add_argument("--eval-episodes", type=int, default=None, help="held-out episodes")
    rp.add_argument("--envs-per-seed", type=int, default=None, help="env copies per seed")
    add_ddpg_overrides(rp)
    add_reward_overrides(rp)
    rp.add_argument("--no-ppo", action="store_true", help="skip the long2018-ppo baseline")
    rp.add_argument(
        "--no-planner", action="store_true",
        help="skip the learned planner's rows (--preset planner, cooperative)",
    )  # fmt: skip
    rp.add_argument("--no-gifs", action="store_true", help="skip the episode GIFs")
    rp.set_defaults(func=cmd_reproduce)
    ev = sub.add_parser(
        "evaluate",
        help="the safety evaluation table of policies on the same episodes",
        description="Run policies on the same scenario episodes and print safety metrics "
        "with 95% confidence intervals.",
    )
    ev.add_argument(
        "--policy", action="append", required=True, metavar="NAME",
        help="policy (repeatable): no-op, constant, full-stop, staged-braking, "
        "staged-braking-ttc, idm-mobil, rss-shield, rss-shield:NAME, rss-idm-mobil-120 (the "
        "strong rule reference); a rule's parameters as NAME@FIELD=VALUE,... (e.g. "
        "idm-mobil@desired_speed_kmh=110); or a trained run: a seed folder (OUT/seed_K), a "
        "run folder of several seeds (OUT: every seed, pooled and across seeds) or a .pt file",
    )  # fmt: skip
    ev.add_argument(
        "--scenario", nargs="+", default=["sudden-slowdown"], help="scenario names or all"
    )
    ev.add_argument("--episodes", type=int, default=200, help="episodes per scenario and policy")
    ev.add_argument(
        "--seed", type=int, default=100_000,
        help="episode e uses seed SEED + e (default 100000: the held-out episodes, above every "
        "training episode's seed)",
    )  # fmt: skip
    add_field_overrides(ev)
    add_reward_overrides(ev)
    fmt = ev.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print JSON")
    fmt.add_argument("--markdown", action="store_true", help="print Markdown tables")
    ev.set_defaults(func=cmd_evaluate)
    ren = sub.add_parser(
        "render",
        help="animate one episode (top-down GIF, and MP4 with imageio-ffmpeg)",
        description="Write a top-down animation of one episode of a scenario under a policy.",
    )
    ren.add_argument("--scenario", default="sudden-lane-change", help="scenario name")
    ren.add_argument("--policy", default="no-op", help="policy name (see safeplan evaluate --help)")
    ren.add_argument("--seed", type=int, default=0, help="episode seed")
    ren.add_argument("--out", default="episode.gif", help="output file (.gif or .mp4)")
    add_field_overrides(ren)
    ren.set_defaults(func=cmd_render)
    exp = sub.add_parser(
        "export",
        help="write a trained DDPG run's actors alone (actor.pt), the form a policy ships in",
        description="Write each seed's actor, without critic, targets or optimizer state, as "
        "SEED_FOLDER/actor.pt: about an eighth of final.pt, and evaluated and rendered like it.",
    )
    exp.add_argument("run", help="a run folder (OUT, with seed_K/final.pt) or one seed folder")
    exp.add_argument(
        "--out", help="folder to write into, mirroring the seed folders, with each config.json "
        "(default: beside each final.pt)",
    )  # fmt: skip
    exp.set_defaults(func=cmd_export)
    scen = sub.add_parser("scenarios", help="list the scenarios and their fields")
    scen.set_defaults(func=cmd_scenarios)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        episodes = getattr(args, "episodes", None)
        if episodes is not None and episodes < 1:
            raise ConfigError(f"--episodes: must be >= 1, got {args.episodes}")
        return args.func(args)
    except ConfigError as err:
        print(f"safeplan: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"safeplan: interrupted; {_after_interrupt(args)}", file=sys.stderr)
        return 130
    except OSError as err:
        if err.errno not in OS_REFUSALS:
            raise  # not the operating system refusing what was asked: a bug, with its traceback
        print(f"safeplan: error: {os_refusal(err)}", file=sys.stderr)
        return 2


# what the operating system refuses for reasons of the user's machine, not of safeplan
OS_REFUSALS = {
    errno.EEXIST: "already exists", errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted (immutable?)", errno.ENOTDIR: "not a folder",
    errno.EISDIR: "is a folder", errno.ENOSPC: "no space left", errno.EDQUOT: "disk quota exceeded",
    errno.ENAMETOOLONG: "name too long", errno.EROFS: "read-only file system",
    errno.ENOENT: "no such file or folder",
}  # fmt: skip


def os_refusal(err: OSError) -> str:
    """One line for an operating-system refusal, naming the path (``no space left on
    PATH``)."""
    where = err.filename if err.filename is not None else "the output folder"
    what = OS_REFUSALS[err.errno]
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"{what} on {where}; the last checkpoint there is still usable (free space, then --resume)"
    name = str(where)
    shown = name if len(name) <= 120 else name[:60] + "..." + name[-40:]
    return f"{shown}: {what}"


def _after_interrupt(args: argparse.Namespace) -> str:
    """What to do after Ctrl-C: training and the grid resume from their last checkpoint."""
    if getattr(args, "command", None) == "train":
        out = getattr(args, "resume", None) or getattr(args, "out", None) or TRAIN_DEFAULTS["out"]
        return f"continue with: safeplan train --resume {out}"
    if getattr(args, "command", None) == "reproduce":
        return f"continue with: safeplan reproduce --out {args.out} (finished work is kept)"
    return "nothing was written that needs cleaning up"


if __name__ == "__main__":
    sys.exit(main())
