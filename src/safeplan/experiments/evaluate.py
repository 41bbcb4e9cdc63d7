"""The safety evaluation suite: ``safeplan evaluate``.

Every policy runs on the same episodes (episode ``e`` of a scenario uses seed
``seed + e`` for every policy: a paired comparison), batched on the vector env, one
episode per env copy. Per AV and episode it records the outcome; the table gives each
metric's value with a 95% confidence interval.

Intervals count one episode as one cluster: the AVs of an episode share its
emergency, so they are not independent draws. Rates use the Wilson interval at the
effective sample size (AV-episodes over the design effect, between the number of
episodes and the number of AV-episodes; the number of episodes when the rate is 0 or
1); means use a cluster-robust Student t interval; the median and 5th percentile of
min TTC a bootstrap over episodes.

A run folder of several seeds (``OUT`` holding ``seed_K/final.pt``) evaluates every
seed on the same episodes and adds a group: its metrics pooled over the seeds'
episodes (an episode is then one cluster across all seeds and AVs) and the mean
over seeds with a 95% t interval across seeds.

Metrics (JSON names):
- ``success_rate``: share of AV-episodes that arrived with no impact, never off the road;
- ``failure_rate``: share of AV-episodes with an impact or off the road;
- ``arrival_rate``: share of AV-episodes that reached the road's end;
- ``collision_rate``: share of AV-episodes in which the AV took part in an impact;
- ``off_road_rate``: share of AV-episodes ended by leaving the road;
- ``first_collision_rate``: share of episodes with any impact at all;
- ``chain_collisions``: impacts after the first, per episode;
- ``delta_v``: the AV's largest delta-v [m/s] (0 without a crash);
- ``injury_risk``: the AV's P(MAIS3+) (0 without a crash);
- ``min_ttc``: the AV's smallest TTC over the episode [s] (capped at 100): median and p5;
- ``rss_violation_s``: time the AV spent closer than the RSS distance [s];
- ``jerk``: the AV's mean absolute jerk over its driving steps [m/s^3];
- ``time_of_arrival``: time to reach the road's end [s], over AVs that arrived;
- ``own_return``: the AV's own episode return (its reward terms, without the mode's
  shared or zero-sum part) under the reward given.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from safeplan.agents import make_policy
from safeplan.agents.policies import weights_file
from safeplan.envs import EmergencyCore, EnvConfig
from safeplan.envs.reward import RewardConfig
from safeplan.envs.sensors import sense
from safeplan.experiments.tables import aligned
from safeplan.sim.params import check_range

Z95 = 1.959963984540054
METRICS = (
    "success_rate", "failure_rate", "arrival_rate", "collision_rate", "off_road_rate",
    "first_collision_rate", "chain_collisions", "delta_v", "injury_risk", "min_ttc",
    "rss_violation_s", "jerk", "time_of_arrival", "own_return",
)  # fmt: skip
BOOTSTRAP_RESAMPLES = 1000
MAX_EPISODES = 100_000  # env copies one evaluation holds at once


@dataclass
class Outcomes:
    """One policy's results: every array is (E, k), a row per episode (one cluster).
    Per AV-episode arrays have k = AVs; ``impacts`` has one column per run. Pooling
    several seeds' outcomes on the same episodes puts their columns side by side."""

    collided: np.ndarray  # (E, A) bool
    impacts: np.ndarray  # (E, 1) impacts in the episode
    delta_v: np.ndarray  # (E, A)
    injury_risk: np.ndarray
    min_ttc: np.ndarray
    rss_violation_s: np.ndarray
    jerk: np.ndarray  # mean |jerk| over driving steps
    arrival_s: np.ndarray  # inf where not arrived
    off_road: np.ndarray  # (E, A) bool: ended by leaving the road
    own_return: np.ndarray  # (E, A)
    # (E, A) share of driving steps a safety layer changed the action in; None: no layer
    interventions: np.ndarray | None = None

    @property
    def arrived(self) -> np.ndarray:
        return np.isfinite(self.arrival_s)

    @property
    def failed(self) -> np.ndarray:
        return self.collided | self.off_road

    @staticmethod
    def pooled(runs: list[Outcomes]) -> Outcomes:
        """Several runs on the same episodes as one: their columns side by side."""
        columns = lambda name: [getattr(r, name) for r in runs]  # noqa: E731
        return Outcomes(**{
            f.name: None if any(c is None for c in columns(f.name))
            else np.concatenate(columns(f.name), axis=1)
            for f in fields(Outcomes)
        })  # fmt: skip


def run_policy(
    policy, scenario: str, episodes: int, seed: int, reward: RewardConfig | None = None,
    on_step: Callable[[np.ndarray, dict], None] | None = None, **fields: Any,
) -> Outcomes:  # fmt: skip
    """``episodes`` episodes of one policy (a name or a Policy), batched: env copy e is
    episode e. ``on_step(active, info)``, if given, sees each step's info and which
    AVs were driving when it began (the policy still holds that step's decision)."""
    check_range("evaluate", "episodes", episodes, 1, MAX_EPISODES)
    config = EnvConfig.make(scenario, reward=reward, **fields)
    core = EmergencyCore(config, num_envs=episodes, seed=seed)
    policy = make_policy(policy) if isinstance(policy, str) else policy
    obs = core.observe()
    policy.reset(obs, view=sense(core.state, config.params))
    shape = (episodes, core.n_avs)
    off_road = np.zeros(shape, dtype=bool)
    jerk_sum, driving_steps, own_return = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    intervened_steps = np.zeros(shape)
    info: dict = {}
    while not core.episode_over.all():
        view = sense(core.state, config.params) if policy.needs_view else None
        active = core.active.copy()
        action = policy.act(obs, view=view)
        intervened = getattr(policy, "last_intervened", None)  # a safety layer says where
        if intervened is not None:
            intervened_steps += intervened & active
        obs, reward_now, terminated, _, info = core.step(action)
        if on_step is not None:
            on_step(active, info)
        own_return += reward_now - info["reward_terms"]["shared"]
        jerk_sum += np.where(active, info["jerk"], 0.0)
        driving_steps += active
        off_road |= terminated & info["off_road"] & ~info["collision"]
    state = core.state
    return Outcomes(
        collided=info["collision"].copy(),
        impacts=state.impact_count.astype(np.float64)[:, None],
        delta_v=info["delta_v"].copy(),
        injury_risk=info["injury_risk"].copy(),
        min_ttc=info["min_ttc"].copy(),
        rss_violation_s=info["rss_violation_s"].copy(),
        jerk=jerk_sum / np.maximum(driving_steps, 1.0),
        arrival_s=info["time_of_arrival"].copy(),
        off_road=off_road,
        own_return=own_return,
        interventions=None
        if getattr(policy, "last_intervened", None) is None
        else intervened_steps / np.maximum(driving_steps, 1.0),
    )


def wilson(successes: float, n: int) -> tuple[float, float, float]:
    """Rate with its 95% Wilson score interval."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = successes / n
    denom = 1.0 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return p, max(0.0, centre - half), min(1.0, centre + half)


def mean_ci(values: np.ndarray) -> tuple[float, float, float]:
    """Mean with a 95% Student-t interval (normal quantile beyond 120 samples), kept
    within the range of the data (a delta-v interval does not go below 0)."""
    values = np.asarray(values, dtype=np.float64).ravel()
    n = values.size
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(values.mean())
    if n == 1:
        return mean, mean, mean
    half = _t95(n - 1) * float(values.std(ddof=1)) / math.sqrt(n)
    return mean, max(mean - half, float(values.min())), min(mean + half, float(values.max()))


def _t95(dof: int) -> float:
    """Two-sided 95% Student t quantile (table up to 30, normal beyond)."""
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
             9: 2.262, 10: 2.228, 12: 2.179, 15: 2.131, 20: 2.086, 25: 2.060, 30: 2.042}  # fmt: skip
    if dof >= 30:
        return Z95 if dof > 120 else 2.042 - (2.042 - Z95) * (dof - 30) / 90
    keys = sorted(table)
    for low, high in itertools.pairwise(keys):
        if low <= dof <= high:
            return table[low] + (table[high] - table[low]) * (dof - low) / (high - low)
    return table[keys[-1]]


def _as_clusters(values: np.ndarray) -> np.ndarray:
    """(E, k) float rows (a 1-d array: one value per cluster)."""
    values = np.asarray(values, dtype=np.float64)
    return values[:, None] if values.ndim == 1 else values


def clustered_rate(hits: np.ndarray) -> tuple[float, float, float]:
    """Share of the entries of ``hits`` (E, k) that are true, with a 95% Wilson interval
    at the effective sample size of E clusters of k: n / design effect, kept within
    [E, n]; E when the rate is 0 or 1 (no within-cluster spread to measure)."""
    hits = _as_clusters(hits)
    clusters, n = hits.shape[0], hits.size
    if n == 0:
        return math.nan, math.nan, math.nan
    p = float(hits.mean())
    if clusters < 2 or p in (0.0, 1.0):
        n_eff = float(clusters)
    else:
        per_cluster = hits.sum(axis=1) - p * hits.shape[1]
        var_clustered = clusters / (clusters - 1) * float(np.sum(per_cluster**2)) / n**2
        var_independent = p * (1.0 - p) / n
        n_eff = min(max(n * var_independent / max(var_clustered, 1e-300), clusters), n)
    return wilson(p * n_eff, n_eff)


def clustered_mean(
    values: np.ndarray, mask: np.ndarray | None = None
) -> tuple[float, float, float]:
    """Mean of the entries of ``values`` (E, k) where ``mask`` holds, with a 95%
    cluster-robust Student t interval (E - 1 degrees of freedom over the clusters that
    have an entry), kept within the range of the data."""
    values = _as_clusters(values)
    mask = np.ones(values.shape, dtype=bool) if mask is None else _as_clusters(mask) > 0
    n = int(mask.sum())
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(values[mask].mean())
    used = mask.any(axis=1)
    clusters = int(used.sum())
    if clusters < 2:
        return mean, mean, mean
    residual = np.where(mask, values - mean, 0.0).sum(axis=1)[used]
    se = math.sqrt(clusters / (clusters - 1) * float(np.sum(residual**2))) / n
    half = _t95(clusters - 1) * se
    data = values[mask]
    return mean, max(mean - half, float(data.min())), min(mean + half, float(data.max()))


def quantile_ci(values: np.ndarray, q: float, seed: int = 0) -> tuple[float, float, float]:
    """The q-quantile of the entries of ``values`` (E, k) with a 95% percentile
    bootstrap interval that resamples clusters (rows; seeded)."""
    values = _as_clusters(values)
    if values.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, values.shape[0], size=(BOOTSTRAP_RESAMPLES, values.shape[0]))
    stats = np.quantile(values[rows].reshape(BOOTSTRAP_RESAMPLES, -1), q, axis=1)
    return (
        float(np.quantile(values, q)),
        float(np.quantile(stats, 0.025)),
        float(np.quantile(stats, 0.975)),
    )


def summarize(out: Outcomes) -> dict[str, dict[str, float]]:
    """Every metric as {value, low, high} (min_ttc also as p5_*), episodes as clusters."""
    chain = np.maximum(out.impacts - 1.0, 0.0)
    arrived = out.arrived
    as_dict = lambda v: {"value": v[0], "low": v[1], "high": v[2]}  # noqa: E731
    median = quantile_ci(out.min_ttc, 0.5)
    p5 = quantile_ci(out.min_ttc, 0.05)
    return {
        "success_rate": as_dict(clustered_rate(arrived & ~out.failed)),
        "failure_rate": as_dict(clustered_rate(out.failed)),
        "arrival_rate": as_dict(clustered_rate(arrived)),
        "collision_rate": as_dict(clustered_rate(out.collided)),
        "off_road_rate": as_dict(clustered_rate(out.off_road)),
        "first_collision_rate": as_dict(clustered_rate(out.impacts > 0)),
        "chain_collisions": as_dict(clustered_mean(chain)),
        "delta_v": as_dict(clustered_mean(out.delta_v)),
        "injury_risk": as_dict(clustered_mean(out.injury_risk)),
        "min_ttc": {**as_dict(median), "p5": p5[0], "p5_low": p5[1], "p5_high": p5[2]},
        "rss_violation_s": as_dict(clustered_mean(out.rss_violation_s)),
        "jerk": as_dict(clustered_mean(out.jerk)),
        "time_of_arrival": {
            **as_dict(clustered_mean(np.where(arrived, out.arrival_s, 0.0), arrived)),
            "arrived": int(arrived.sum()),
        },
        "own_return": as_dict(clustered_mean(out.own_return)),
        **({} if out.interventions is None
           else {"interventions": as_dict(clustered_mean(out.interventions))}),
    }  # fmt: skip


def across_seeds(per_seed: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Each metric's mean over seeds with a 95% t interval across seeds (a seed whose
    metric has no value, e.g. no arrival, is left out of that metric)."""
    summary = {}
    shielded = all("interventions" in m for m in per_seed)
    for key in (*METRICS, "interventions") if shielded else METRICS:
        values = np.array([m[key]["value"] for m in per_seed], dtype=np.float64)
        values = values[np.isfinite(values)]
        mean, low, high = mean_ci(values) if values.size else (math.nan,) * 3
        summary[key] = {"value": mean, "low": low, "high": high, "seeds": int(values.size)}
    return summary


def seed_folders(policy: str) -> list[Path] | None:
    """The seed folders of a multi-seed run folder (``OUT/seed_K/final.pt``, or the
    exported ``actor.pt``), in seed order; None when ``policy`` is not one."""
    folder = Path(policy)
    if not folder.is_dir() or weights_file(folder) is not None:
        return None
    seeds = [d for d in folder.glob("seed_*") if weights_file(d) is not None]
    if not seeds:
        return None
    return sorted(
        seeds, key=lambda d: int(d.name.removeprefix("seed_")) if d.name[5:].isdigit() else -1
    )


def expand_policies(policies: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(every policy to run, {group: its seeds' policy names}): a multi-seed run folder
    becomes its seeds."""
    flat, groups = [], {}
    for name in policies:
        seeds = seed_folders(name)
        if seeds is None:
            flat.append(name)
        else:
            groups[name] = [str(d) for d in seeds]
            flat.extend(groups[name])
    return list(dict.fromkeys(flat)), groups


def evaluate(
    policies: list[str], scenario: str, episodes: int, seed: int,
    reward: dict[str, Any] | None = None, **fields,
) -> dict[str, Any]:  # fmt: skip
    """JSON-ready results of every policy on the same episodes of one scenario, and of
    every multi-seed run folder among them as a group (``groups``: pooled and across
    seeds)."""
    from safeplan.envs.reward import reward_config

    check_range("evaluate", "episodes", episodes, 1, MAX_EPISODES)
    reward_cfg = reward_config(reward or {})
    config = EnvConfig.make(
        scenario, reward=reward_cfg, **fields
    )  # validates before any policy runs
    flat, groups = expand_policies(policies)
    built = {name: make_policy(name) for name in flat}  # every name fails before any runs
    outcomes = {
        name: run_policy(policy, scenario, episodes, seed, reward_cfg, **fields)
        for name, policy in built.items()
    }
    results = {name: summarize(out) for name, out in outcomes.items()}
    return {
        "scenario": scenario,
        "episodes": episodes,
        "seed": seed,
        "scenario_fields": config.built_scenario.fields_dict(),
        "reward": dict(reward or {}),
        "policies": results,
        "groups": {
            group: {
                "seeds": members,
                "pooled": summarize(Outcomes.pooled([outcomes[m] for m in members])),
                "across_seeds": across_seeds([results[m] for m in members]),
            }
            for group, members in groups.items()
        },
    }


COLUMNS = (
    ("success_rate", "success", "{:.3f}"),
    ("failure_rate", "failure", "{:.3f}"),
    ("arrival_rate", "arrival", "{:.3f}"),
    ("collision_rate", "collision", "{:.3f}"),
    ("off_road_rate", "off-road", "{:.3f}"),
    ("first_collision_rate", "first coll.", "{:.3f}"),
    ("chain_collisions", "chain/ep", "{:.2f}"),
    ("delta_v", "dv m/s", "{:.1f}"),
    ("injury_risk", "MAIS3+", "{:.3f}"),
    ("min_ttc", "min TTC s", "{:.2f}"),
    ("rss_violation_s", "RSS viol s", "{:.1f}"),
    ("jerk", "jerk m/s^3", "{:.2f}"),
    ("time_of_arrival", "arrival s", "{:.1f}"),
    ("own_return", "return", "{:.1f}"),
)
# shown when a row has a safety layer: the share of its driving steps the layer changed
INTERVENTIONS_COLUMN = ("interventions", "shield", "{:.3f}")


def table_columns(rows: list[tuple[str, dict]]) -> tuple[tuple[str, str, str], ...]:
    """COLUMNS, and the interventions column when any row has a safety layer."""
    if any("interventions" in metrics for _, metrics in rows):
        return (*COLUMNS, INTERVENTIONS_COLUMN)
    return COLUMNS


def format_cell(metric: dict[str, float], fmt: str) -> str:
    """``value [low, high]`` of a metric; ``-`` when it has no value (NaN, or null
    in a strict JSON file)."""
    value, low, high = (
        math.nan if metric[k] is None else metric[k] for k in ("value", "low", "high")
    )
    if not math.isfinite(value):
        return "-"
    return f"{fmt.format(value)} [{fmt.format(low)}, {fmt.format(high)}]"


def table_rows(
    result: dict[str, Any], names: dict[str, str] | None = None
) -> list[tuple[str, dict]]:
    """(row title, metrics) of a result: each group pooled over its seeds' episodes and
    as the mean over seeds (interval across seeds), then every policy not in a group.
    ``names`` retitles groups (e.g. ``runs/ddpg_cooperative_2av`` -> a label)."""
    names = names or {}
    rows, in_group = [], set()
    for group, entry in result.get("groups", {}).items():
        title, count = names.get(group, group), len(entry["seeds"])
        rows.append((f"{title}, pooled over {count} seeds", entry["pooled"]))
        rows.append((f"{title}, mean over {count} seeds", entry["across_seeds"]))
        in_group.update(entry["seeds"])
    rows += [(name, m) for name, m in result["policies"].items() if name not in in_group]
    return rows


def row_cells(metrics: dict, columns=COLUMNS) -> list[str]:
    no_value = {"value": None, "low": None, "high": None}
    cells = [format_cell(metrics.get(key, no_value), fmt) for key, _, fmt in columns]
    p5 = metrics["min_ttc"].get("p5")
    if p5 is not None and math.isfinite(p5):
        cells[[k for k, _, _ in COLUMNS].index("min_ttc")] += f" p5 {p5:.2f}"
    return cells


INTERVALS_NOTE = (
    "mean [95% CI]; intervals count an episode as one cluster; a group's 'pooled' row "
    "pools its seeds' episodes, its 'mean over seeds' row has the interval across seeds"
)


def format_text(result: dict[str, Any]) -> str:
    table = table_rows(result)
    columns = table_columns(table)
    header = ["policy", *(title for _, title, _ in columns)]
    rows = [[title, *row_cells(m, columns)] for title, m in table]
    last = result["seed"] + result["episodes"] - 1
    title = f"{result['scenario']}: {result['episodes']} episodes, seeds {result['seed']}..{last}; {INTERVALS_NOTE}"
    return title + "\n" + aligned(header, rows, left_columns=len(header))


def markdown_table(result: dict[str, Any], names: dict[str, str] | None = None) -> list[str]:
    table = table_rows(result, names)
    columns = table_columns(table)
    header = ["policy", *(title for _, title, _ in columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for title, metrics in table:
        lines.append("| " + " | ".join([title, *row_cells(metrics, columns)]) + " |")
    return lines


def format_markdown(result: dict[str, Any]) -> str:
    return "\n".join([
        f"**{result['scenario']}**, {result['episodes']} episodes ({INTERVALS_NOTE}; min TTC: median, p5)",
        "",
        *markdown_table(result),
    ])  # fmt: skip
