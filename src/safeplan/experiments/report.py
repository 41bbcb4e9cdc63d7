"""The outputs of ``safeplan reproduce``, computed from the run folders alone.

- ``fig5_rewards.png`` (paper Figure 5): episode return against training env steps,
  per (mode, AVs) and for the PPO baseline: mean across seeds with a 95% t band; each
  seed's curve is a moving mean over one Figure-6 block, put on a common step grid.
  Seeds spend their episode budget in different numbers of steps; a line is thick
  while every seed has data and thin after, the mean of the seeds still training.
- ``fig6_collisions.png`` (paper Figure 6): AV collisions per block of episodes (50 of
  500) during training, mean across seeds with a 95% t band.
- ``claims.json`` / ``claims.md``: each claim of the paper, ours with a 95% interval
  across seeds (percentile bootstrap over seeds, seeded), and whether it holds. A claim
  holds when the interval lies on the paper's side of "no difference"; nothing is tuned.
- ``evaluation.md``: the evaluation suite on the held-out episodes: each learned group
  as the mean over its seeds (95% t interval across seeds), each baseline with its
  interval across episodes.
- ``episode_<mode>.gif``: one held-out episode of the 2-AV (else 1-AV) policy of seed 0.
- ``report.md``: how to read each output, the wall time, the machine.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from safeplan.experiments import jsonio
from safeplan.experiments.evaluate import markdown_table, mean_ci
from safeplan.experiments.timings import read_invocations

BOOTSTRAP = 2000
CLAIM_SEED = 0


def read_progress(folder: Path) -> list[dict[str, float]]:
    with open(folder / "progress.csv", newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def group_runs(out: Path, task) -> list[list[dict[str, float]]]:
    """Each seed's progress rows of one training configuration."""
    folder = out / "runs" / task.runs
    return [read_progress(folder / f"seed_{s}") for s in task.args["seeds"]]


def sharing_label(task) -> str:
    """How the AVs of a DDPG group share parameters, named in every row and line."""
    sharing = task.args.get("sharing", "shared")
    return f"{sharing}, the paper's scheme" if sharing == "leader-follower" else sharing


def label(task) -> str:
    if task.is_planner:
        return f"planner (--preset planner, {task.args['mode']}), {task.args['n_avs']} AV"
    if task.kind == "ddpg":
        return f"DDPG {task.args['mode']}, {task.args['n_avs']} AV ({sharing_label(task)})"
    return f"long2018-ppo, {task.args['n_avs']} AV"


def run_groups(train_tasks) -> list[tuple[Any, str]]:
    """One (configuration, label) per runs folder: configurations that coincide (the
    modes with one AV) share a line, a table row and a claim, labelled with them all."""
    by_runs: dict[str, list] = {}
    for task in train_tasks:
        by_runs.setdefault(task.runs, []).append(task)
    groups = []
    for tasks in by_runs.values():
        owner = next(t for t in tasks if t.runs == t.name)
        if len(tasks) == 1:
            groups.append((owner, label(owner)))
        else:
            modes = " = ".join(t.args["mode"] for t in tasks)
            groups.append(
                (owner, f"DDPG {modes}, {owner.args['n_avs']} AV ({sharing_label(owner)})")
            )
    return groups


def runs_folder(train_tasks, mode: str, n_avs: int) -> str:
    """The runs folder of the paper's DDPG configuration (mode, AVs)."""
    return next(t.runs for t in paper_rows(train_tasks) if t.kind == "ddpg"
                and t.args["mode"] == mode and t.args["n_avs"] == n_avs)  # fmt: skip


def paper_rows(train_tasks) -> list:
    """The configurations the paper's claims are about: all but the learned planner's."""
    return [task for task in train_tasks if not task.is_planner]


# -- statistics -------------------------------------------------------------------
def bootstrap_ci(stat, *samples: np.ndarray, seed: int = CLAIM_SEED) -> tuple[float, float, float]:
    """``stat(*samples)`` with a 95% percentile interval, resampling seeds (the same
    resampled seed indices for paired samples of equal length)."""
    rng = np.random.default_rng(seed)
    value = float(stat(*samples))
    draws = []
    n = len(samples[0])
    for _ in range(BOOTSTRAP):
        idx = rng.integers(0, n, size=n)
        draws.append(stat(*(s[idx] for s in samples)))
    draws = np.asarray(draws, dtype=np.float64)
    draws = draws[np.isfinite(draws)]
    if draws.size == 0:
        return value, math.nan, math.nan
    return value, float(np.quantile(draws, 0.025)), float(np.quantile(draws, 0.975))


def blocks(rows: list[dict[str, float]], block: int, key: str | None = "av_collisions",
           value=None) -> np.ndarray:  # fmt: skip
    """Sums of ``row[key]`` (or ``value(row)``) over consecutive blocks of episodes."""
    values = np.array([value(r) if value is not None else r[key] for r in rows])
    n = len(values) // block
    return values[: n * block].reshape(n, block).sum(axis=1)


def episodes_to_zero(rows: list[dict[str, float]], block: int) -> float:
    """Episodes until AV collisions stop for good: the end of the last block with one,
    after which every block is collision-free (0 when no block has one; the budget
    when the last block has one: never reached, censored). Not the first collision-free
    block: untrained AVs often leave the road or stop before they can collide, so an
    early block without collisions says nothing about learning."""
    per_block = blocks(rows, block)
    colliding = np.flatnonzero(per_block > 0)
    if colliding.size == 0:
        return 0.0
    return float((colliding[-1] + 1) * block)


def _ratio_pct(a: np.ndarray, b: np.ndarray) -> float:
    """(mean a - mean b) / |mean b| in percent."""
    denominator = abs(b.mean())
    return 100.0 * (a.mean() - b.mean()) / denominator if denominator > 0 else math.nan


# -- claims -----------------------------------------------------------------------
SCALING_MARGIN = 0.02  # "scales": 2 AVs' held-out collision rate within +-0.02 of 1 AV's


def kaplan_meier_median(times: np.ndarray, reached: np.ndarray) -> float:
    """Median episodes-to-zero-collisions with runs that never got there censored at
    the budget (Kaplan-Meier); inf when the survival curve never falls to one half."""
    order = np.lexsort((~reached, times))  # at a tie, events before censorings
    times, reached = times[order], reached[order]
    survival, at_risk = 1.0, len(times)
    for t, event in zip(times, reached, strict=True):
        if event:
            survival *= 1.0 - 1.0 / at_risk
            if survival <= 0.5:
                return float(t)
        at_risk -= 1
    return math.inf


def own_return(row: dict[str, float], n_avs: int) -> float:
    """An episode's own reward per AV: its return less the mode's shared or zero-sum part."""
    return (row["return"] - row.get("reward_shared", 0.0)) / n_avs


def failures(row: dict[str, float], n_avs: int) -> float:
    """AVs of an episode that collided or left the road."""
    return row["failure_rate"] * n_avs


def compute_claims(out: Path, protocol, train_tasks) -> list[dict[str, Any]]:
    """The paper's claims. Mode comparisons use the groups with several AVs only:
    with one AV the modes are one run, and pooling it would pad both sides."""
    ddpg = {(t.args["mode"], t.args["n_avs"]): group_runs(out, t)
            for t in paper_rows(train_tasks) if t.kind == "ddpg"}  # fmt: skip
    block = protocol.block
    both = [n for n in protocol.n_avs if n > 1
            and ("cooperative", n) in ddpg and ("competitive", n) in ddpg]  # fmt: skip
    claims = []
    for n in both:
        claims += _mode_claims(out, protocol, train_tasks, ddpg, n)
    for task, title in run_groups(paper_rows(train_tasks)):
        runs, n = group_runs(out, task), task.args["n_avs"]
        fail = [blocks(r, block, key=None, value=lambda row, n=n: failures(row, n)) for r in runs]
        coll = [blocks(r, block) for r in runs]
        first = np.array([f[0] for f in fail], dtype=np.float64)
        last = np.array([f[-1] for f in fail], dtype=np.float64)
        value = bootstrap_ci(lambda a, b: float(np.mean(a - b)), first, last)
        claims.append(_claim(
            f"failures-fall:{task.name}", f"Failures (collision or off-road) fall as training goes on: {title}",
            "collisions fall (every configuration)", value, "fewer per block", holds=value[1] > 0,
            detail=f"AV failures in the first vs the last {block}-episode block: {first.mean():.1f} -> "
                   f"{last.mean():.1f}; of them collisions {np.mean([c[0] for c in coll]):.1f} -> "
                   f"{np.mean([c[-1] for c in coll]):.1f} (mean over seeds)",
        ))  # fmt: skip
    claims.extend(_scaling_claims(out, protocol, train_tasks))
    return claims


def _mode_claims(out: Path, protocol, train_tasks, ddpg, n: int) -> list[dict[str, Any]]:
    """Competitive against cooperative with ``n`` AVs, paired by seed."""
    block = protocol.block
    coop, comp = ddpg[("cooperative", n)], ddpg[("competitive", n)]
    per_seed = lambda runs, fn: np.array([fn(rows) for rows in runs], dtype=np.float64)  # noqa: E731
    claims = []
    coll = lambda rows: sum(r["av_collisions"] for r in rows)  # noqa: E731
    a, b = per_seed(comp, coll), per_seed(coop, coll)
    value = bootstrap_ci(_ratio_pct, a, b)
    claims.append(_claim(
        f"competitive-collisions:{n}av", f"Competitive DDPG suffers more AV collisions in training than cooperative ({n} AVs)",
        "+211%", value, "%", holds=value[1] > 0,
        detail=f"AV collisions over {protocol.episodes} training episodes: competitive {a.mean():.1f} vs "
               f"cooperative {b.mean():.1f} per seed",
    ))  # fmt: skip
    train_own = lambda rows: float(np.mean([own_return(r, n) for r in rows]))  # noqa: E731
    claims.append(_reward_claim(
        f"cooperative-reward:{n}av", f"in training ({n} AVs)", per_seed(coop, train_own),
        per_seed(comp, train_own),
        f"each AV's own reward (return less the shared or zero-sum term), mean over the {protocol.episodes} "
        "training episodes",
    ))  # fmt: skip
    evaluation = json.loads((out / "evaluation" / f"{n}av.json").read_text())
    held = {mode: np.array([
        jsonio.number(evaluation["policies"][f"runs/{runs_folder(train_tasks, mode, n)}/seed_{s}"]["own_return"]["value"])
        for s in range(protocol.seeds)]) for mode in ("cooperative", "competitive")}  # fmt: skip
    claims.append(_reward_claim(
        f"cooperative-reward-held-out:{n}av", f"final policies on held-out episodes ({n} AVs)",
        held["cooperative"], held["competitive"],
        f"each AV's own return over {evaluation['episodes']} held-out episodes",
    ))  # fmt: skip
    times = {m: np.array([episodes_to_zero(rows, block) for rows in runs]) for m, runs in
             (("cooperative", coop), ("competitive", comp))}  # fmt: skip
    reached = {m: np.array([blocks(rows, block)[-1] == 0 for rows in runs]) for m, runs in
               (("cooperative", coop), ("competitive", comp))}  # fmt: skip

    def faster(coop_t, comp_t, coop_r, comp_r) -> float:
        coop_m, comp_m = kaplan_meier_median(coop_t, coop_r), kaplan_meier_median(comp_t, comp_r)
        if not (math.isfinite(coop_m) and math.isfinite(comp_m)) or comp_m == 0:
            return math.nan
        return 100.0 * (comp_m - coop_m) / comp_m

    value = bootstrap_ci(faster, times["cooperative"], times["competitive"],
                         reached["cooperative"], reached["competitive"])  # fmt: skip
    medians = {m: kaplan_meier_median(times[m], reached[m]) for m in times}
    shown = {m: "not reached" if math.isinf(v) else f"{v:.0f}" for m, v in medians.items()}
    claims.append(_claim(
        f"zero-collisions-sooner:{n}av", f"Cooperative DDPG reaches zero collisions sooner than competitive ({n} AVs)",
        "13% faster", value, "% faster", holds=math.isfinite(value[0]) and value[1] > 0,
        detail=f"Kaplan-Meier median of the episodes until AV collisions stop for good (the end of the last "
               f"{block}-episode block with one), runs whose last block has one censored at the budget: "
               f"cooperative {shown['cooperative']} ({(~reached['cooperative']).sum()} of {len(coop)} censored) vs "
               f"competitive {shown['competitive']} ({(~reached['competitive']).sum()} of {len(comp)} censored)",
    ))  # fmt: skip
    return claims


def _reward_claim(key: str, where: str, coop: np.ndarray, comp: np.ndarray, what: str) -> dict:
    """The paper's "+33% reward" claim as a difference in return units, paired by seed."""
    value = bootstrap_ci(lambda x, y: float(np.mean(x - y)), coop, comp)
    return _claim(
        key,
        f"Cooperative DDPG earns a higher average reward than competitive, {where}",
        "+33%",
        value,
        "return per AV-episode",
        holds=value[1] > 0,
        detail=f"{what}: cooperative {coop.mean():.2f} vs competitive {comp.mean():.2f} per seed",
    )


def _scaling_claims(out: Path, protocol, train_tasks) -> list[dict[str, Any]]:
    """Held-out AV collision rate with 2 AVs against 1 AV, per mode: the scheme scales
    when the interval of the change lies within +-SCALING_MARGIN (an equivalence test,
    margin stated before the results)."""
    if not {1, 2} <= set(protocol.n_avs):
        return []
    evaluation = {n: json.loads((out / "evaluation" / f"{n}av.json").read_text()) for n in (1, 2)}
    claims = []
    for mode in protocol.modes:
        rates = {}
        for n in (1, 2):
            runs = evaluation[n]["policies"]
            folder = runs_folder(train_tasks, mode, n)
            rates[n] = np.array([
                jsonio.number(runs[f"runs/{folder}/seed_{s}"]["collision_rate"]["value"])
                for s in range(protocol.seeds)
            ])  # fmt: skip
        value = bootstrap_ci(lambda two, one: float(np.mean(two - one)), rates[2], rates[1])
        inside = -SCALING_MARGIN <= value[1] and value[2] <= SCALING_MARGIN
        claims.append(_claim(
            f"scales:{mode}", f"The scheme scales from 1 to 2 AVs ({mode}): held-out collision rate per AV stays within +-{SCALING_MARGIN}",
            "scales", value, "change in rate", holds=inside,
            detail=f"held-out AV collision rate: 1 AV {rates[1].mean():.3f}, 2 AVs {rates[2].mean():.3f}; "
                   f"equivalence margin +-{SCALING_MARGIN}",
        ))  # fmt: skip
    return claims


def _claim(key, text, paper, value, unit, holds, detail) -> dict[str, Any]:
    mean, low, high = value
    if not math.isfinite(mean):  # not measurable (e.g. a median never reached): no interval
        low = high = math.nan
    return {"claim": key, "text": text, "paper": paper, "ours": mean, "low": low, "high": high,
            "unit": unit, "holds": bool(holds) and math.isfinite(low), "detail": detail}  # fmt: skip


def claims_markdown(claims: list[dict[str, Any]]) -> str:
    lines = [
        "# The paper's claims, checked",
        "",
        "Ours: mean across seeds [95% bootstrap interval over seeds, paired by seed]. A "
        "claim of a difference holds when the interval lies on the paper's side of no "
        "difference; the scaling claim holds when the interval lies within its stated "
        f"equivalence margin (+-{SCALING_MARGIN}). Mode comparisons use the 2-AV groups "
        "(with one AV the modes are one run); rewards are each AV's own reward, in return "
        "units; runs that never reach zero collisions are censored, not counted at the budget.",
        "",
        "| claim | paper | ours | holds | how measured |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        ours = f"{c['ours']:+.1f} [{c['low']:+.1f}, {c['high']:+.1f}] {c['unit']}"
        if not math.isfinite(c["ours"]):
            ours = "not measurable (see how measured)"
        if abs(c["ours"]) < 1 and "rate" in c["unit"]:
            ours = f"{c['ours']:+.3f} [{c['low']:+.3f}, {c['high']:+.3f}] {c['unit']}"
        lines.append(
            f"| {c['text']} | {c['paper']} | {ours} | {'yes' if c['holds'] else 'no'} | {c['detail']} |"
        )
    return "\n".join(lines) + "\n"


# -- figures ----------------------------------------------------------------------
def _band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% t band across the rows of ``curves``, per column over the rows
    that have a value there (NaN: a seed with no data at that point)."""
    stats = np.array([mean_ci(column[~np.isnan(column)]) for column in curves.T])
    return stats[:, 0], stats[:, 1], stats[:, 2]


def _axes():
    """A figure and its axes, drawn off-screen (Agg: no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(7, 4.2))


def _save(fig, ax, path: Path, xlabel: str, ylabel: str, title: str) -> Path:
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def reward_curves(runs: list[list[dict]], envs_per_seed: int, block: int):
    """(steps, curves): each seed's episode return, a moving mean over ``block``
    episodes, on a common grid of env steps per seed; NaN past the seed's last
    episode. The grid runs to the second-longest seed's end, so that every point has
    two seeds or more (a band); seeds that learn to survive run longer episodes, and so
    more steps in their episode budget."""
    ends = sorted((rows[-1]["env_step"] + 1) * envs_per_seed for rows in runs)
    horizon = ends[-2] if len(ends) > 1 else ends[-1]
    steps = np.linspace(0, horizon, 300)
    curves = np.full((len(runs), len(steps)), np.nan)
    for i, rows in enumerate(runs):
        x = (np.array([r["env_step"] for r in rows]) + 1) * envs_per_seed
        y = np.array([r["return"] for r in rows])
        k = min(block, len(y))
        smooth = np.convolve(y, np.ones(k) / k, mode="valid")
        reached = steps <= x[-1]
        curves[i, reached] = np.interp(steps[reached], x[k - 1 :], smooth)
    return steps, curves


def figure5(out: Path, protocol, train_tasks) -> Path:
    fig, ax = _axes()
    for task, title in run_groups(train_tasks):
        steps, curves = reward_curves(
            group_runs(out, task), task.args["envs_per_seed"], protocol.block
        )
        mean, low, high = _band(curves)
        every_seed = ~np.isnan(curves).any(axis=0)
        style = "--" if task.kind != "ddpg" else "-"
        (line,) = ax.plot(steps[every_seed], mean[every_seed], style, label=title)
        # thin: past the first seed's end, the mean of the seeds still training
        ax.plot(steps[~every_seed], mean[~every_seed], style, lw=0.7, color=line.get_color())
        ax.fill_between(steps, low, high, alpha=0.2, color=line.get_color())
    return _save(fig, ax, out / "fig5_rewards.png", "training time step (env steps per seed)",
                 f"episode reward (moving mean of {protocol.block})",
                 f"Figure 5: average reward, {protocol.seeds} seeds, 95% band "
                 "(thin: seeds still training)")  # fmt: skip


def figure6(out: Path, protocol, train_tasks) -> Path:
    fig, ax = _axes()
    block = protocol.block
    for task, title in run_groups(train_tasks):
        per_block = np.array([blocks(rows, block) for rows in group_runs(out, task)], dtype=float)
        x = block * (np.arange(per_block.shape[1]) + 1)
        mean, low, high = _band(per_block)
        style = "--" if task.kind != "ddpg" else "-"
        ax.plot(x, mean, style, marker="o", ms=3, label=title)
        ax.fill_between(x, low, high, alpha=0.2)
    return _save(fig, ax, out / "fig6_collisions.png", "training episode",
                 f"AV collisions per {block} episodes",
                 f"Figure 6: collisions during training, {protocol.seeds} seeds, 95% band")  # fmt: skip


# -- evaluation table -------------------------------------------------------------
def evaluation_markdown(out: Path, protocol, train_tasks) -> str:
    from safeplan.agents.policies import STRONG_RULE

    lines = [
        "# Held-out evaluation of the final policies against the baselines",
        "",
        "Read safety with progress: **success** (arrived with no impact and never off the "
        "road) is the headline; a policy that never arrives is a parked car, not safe "
        f"driving. `{STRONG_RULE}` is the strong rule reference (RSS-shielded IDM + MOBIL "
        "at 120 km/h); `full-stop` brakes to a standstill in its lane.",
        "",
        "Each learned configuration has two rows: **pooled** over its seeds' episodes (an "
        "interval comparable with the baselines': an episode is one cluster, across its "
        "seeds and AVs) and **mean over seeds** (a 95% t interval across seeds: how much "
        "one training run varies). Baselines: 95% intervals with an episode as one "
        "cluster. min TTC: median and 5th percentile.",
        "",
    ]
    for n in protocol.n_avs:
        result = json.loads((out / "evaluation" / f"{n}av.json").read_text())
        names = {f"runs/{task.runs}": title for task, title in run_groups(train_tasks)}
        last = result["seed"] + result["episodes"] - 1
        lines += [
            f"## {n} AV, {protocol.n_cvs} CVs: `{result['scenario']}`, {result['episodes']} episodes "
            f"(seeds {result['seed']}..{last})",
            "",
            *markdown_table(result, names),
            "",
        ]
    return "\n".join(lines)


# -- GIFs and the report ------------------------------------------------------------
def write_gifs(out: Path, protocol, train_tasks, log) -> list[Path]:
    from safeplan.experiments.render import episode_frames, write_animation
    from safeplan.seeds import EVAL_SEED

    n = max(protocol.n_avs)
    paths = []
    for gif, runs in episode_gifs(protocol, train_tasks).items():
        policy = out / "runs" / runs / "seed_0"
        frames = episode_frames(protocol.scenario, str(policy), EVAL_SEED, **protocol.fields(n))
        paths += write_animation(frames, out / gif)
        log(f"wrote {paths[-1]}")
    return paths


def episode_gifs(protocol, train_tasks) -> dict[str, str]:
    """{GIF name: the runs folder whose seed 0 drives it}: each mode's DDPG and the
    planner, with the most AVs, on the first held-out episode."""
    n = max(protocol.n_avs)
    gifs = {f"episode_{mode}.gif": runs_folder(train_tasks, mode, n) for mode in protocol.modes}
    for task in train_tasks:
        if task.is_planner and task.args["n_avs"] == n:
            gifs["episode_planner.gif"] = task.runs
    return gifs


def write_report(out: Path, protocol, train_tasks, gifs: bool, log=print) -> dict:
    claims = compute_claims(out, protocol, train_tasks)
    (out / "claims.json").write_text(jsonio.dumps(claims, indent=2) + "\n")
    (out / "claims.md").write_text(claims_markdown(claims))
    (out / "evaluation.md").write_text(evaluation_markdown(out, protocol, train_tasks))
    figures = [figure5(out, protocol, train_tasks), figure6(out, protocol, train_tasks)]
    # without writing them, the report lists the GIFs the folder already has
    gif_paths = (
        write_gifs(out, protocol, train_tasks, log)
        if gifs
        else [out / gif for gif in episode_gifs(protocol, train_tasks) if (out / gif).is_file()]
    )
    (out / "report.md").write_text(_report_text(out, protocol, train_tasks, claims, gif_paths))
    for path in (*figures, out / "claims.md", out / "evaluation.md", out / "report.md"):
        log(f"wrote {path}")
    return {"claims": claims}


def task_times(out: Path, protocol, train_tasks) -> tuple[list[str], float]:
    """Report lines of each training group's recorded time (``OUT/timings/NAME.json``;
    for DDPG runs from before any records, the run's own ``done.json``), then each
    evaluation's, and their sum [s]. Records of tasks not in this grid are ignored."""
    lines, total = [], 0.0

    def add(title: str, *candidates: Path) -> None:
        nonlocal total
        source = next((path for path in candidates if path.is_file()), None)
        if source is None:
            lines.append(f"  - {title}: not recorded (run before timings were kept)")
            return
        seconds = float(json.loads(source.read_text())["wall_s"])
        total += seconds
        lines.append(f"  - {title}: {seconds:.0f} s")

    for task, title in run_groups(train_tasks):  # each group's owner: one task, one record
        add(title, out / "timings" / f"{task.key}.json", out / "runs" / task.name / "done.json")
    for n in protocol.n_avs:
        add(f"evaluation, {n} AV", out / "timings" / f"{n}av.json")
    return lines, total


def _report_text(out, protocol, train_tasks, claims, gif_paths) -> str:

    task_lines, total_s = task_times(out, protocol, train_tasks)
    invocations = read_invocations(out)
    walls = [r["wall_s"] for r in invocations]
    machines = list(dict.fromkeys(r["machine"] for r in invocations)) or ["not recorded"]
    walls_text = (
        "one invocation" if len(walls) == 1
        else f"{len(walls)} invocations: " + " + ".join(f"{w:.0f}" for w in walls)
    )  # fmt: skip
    held = sum(c["holds"] for c in claims)
    gif_lines = [f"- `{p.name}`: one held-out episode, seed 0's policy" for p in gif_paths]
    shared = [title for _, title in run_groups(train_tasks) if " = " in title]
    shared_lines = [
        f"- {title}: with one AV the modes coincide (no other AV to share a reward with or "
        "to beat), so this group was trained once and stands for each of them, in every "
        "figure, table and claim; training it again per mode gives the same weights bit "
        "for bit." for title in shared
    ]  # fmt: skip
    return "\n".join(
        [
            "# safeplan reproduce: report",
            "",
            f"Protocol: {protocol.seeds} seeds x {protocol.episodes} training episodes per run; modes "
            f"{', '.join(protocol.modes)}; {', '.join(map(str, protocol.n_avs))} AVs with {protocol.n_cvs} CVs on "
            f"`{protocol.scenario}`; DDPG preset `{protocol.preset}`"
            + (f" with {json.dumps(protocol.ddpg, sort_keys=True)}" if protocol.ddpg else "")
            + (
                f"; reward overrides {json.dumps(protocol.reward, sort_keys=True)}"
                if protocol.reward
                else ""
            )
            + f"; parameter sharing `{protocol.sharing}`"
            + (
                "; beside them the learned planner (`--preset planner`, cooperative; not part "
                "of the paper's claims)"
                if protocol.planner
                else ""
            )
            + f"; {protocol.eval_episodes} held-out evaluation episodes. The paper: 10 seeds x 500 episodes.",
            "",
            "## How to read the outputs",
            "- `fig5_rewards.png` (paper Fig. 5): training episode reward against env steps; a line per "
            "configuration is the mean across seeds, the band its 95% t interval. Seeds spend their "
            f"{protocol.episodes} episodes in different numbers of steps (a seed that survives runs longer episodes): a line is "
            "thick while every seed has data and thin after the first has finished, where it is the mean of "
            "the seeds still training (to the second-longest). Rewards of the two modes "
            "are not the same quantity (the cooperative one adds neighbours' rewards, the competitive one a "
            "zero-sum arrival term), as in the paper.",
            f"- `fig6_collisions.png` (paper Fig. 6): AV collisions per block of {protocol.block} training "
            "episodes (mean across seeds, 95% band).",
            f"- `claims.md` / `claims.json`: {held} of {len(claims)} claims hold here. A claim that does not "
            "hold is reported as such; nothing was tuned to make one hold.",
            "- `evaluation.md`: the safety suite on held-out episodes: learned policies (mean over seeds) "
            "against the rule-based baselines on the same episodes.",
            *gif_lines,
            "- `runs/`: every run folder (config.json, progress.csv, tb/ TensorBoard logs, final.pt).",
            *shared_lines,
            "",
            "## Time and machine",
            f"- wall time: {sum(walls):.0f} s ({walls_text})",
            f"- time spent on each task, summed over the invocations that ran it (tasks run "
            f"side by side, so they add up to more than the wall time): {total_s:.0f} s in all",
            *task_lines,
            f"- machine: {'; '.join(machines)}. The numbers are the same bit for bit on a machine "
            "with the same CPU kernels; another CPU rounds some matmuls otherwise, and its "
            "runs diverge into other episodes (the same protocol, other samples of it).",
            "",
        ]
    )
