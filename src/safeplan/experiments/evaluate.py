"""The safety evaluation suite: ``safeplan evaluate``.

Every policy runs on the same episodes (episode ``e`` of a scenario uses seed
``seed + e`` for every policy: a paired comparison), batched on the vector env, one
episode per env copy. Per AV and episode it records the outcome; the table gives each
metric's mean with a 95% confidence interval across episodes (Wilson for rates,
Student t for means; the median and 5th percentile of min TTC by bootstrap).

Metrics (JSON names):
- ``collision_rate``: share of AV-episodes in which the AV took part in an impact;
- ``first_collision_rate``: share of episodes with any impact at all;
- ``chain_collisions``: impacts after the first, per episode;
- ``delta_v``: the AV's largest delta-v [m/s] (0 without a crash);
- ``injury_risk``: the AV's P(MAIS3+) (0 without a crash);
- ``min_ttc``: the AV's smallest TTC over the episode [s] (capped at 100): median and p5;
- ``rss_violation_s``: time the AV spent closer than the RSS distance [s];
- ``jerk``: the AV's mean absolute jerk over its driving steps [m/s^3];
- ``time_of_arrival``: time to reach the road's end [s], over AVs that arrived;
- ``off_road_rate``: share of AV-episodes ended by leaving the road.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeplan.agents import make_policy
from safeplan.envs import EmergencyCore, EnvConfig
from safeplan.envs.sensors import sense
from safeplan.experiments.tables import aligned

Z95 = 1.959963984540054
METRICS = (
    "collision_rate", "first_collision_rate", "chain_collisions", "delta_v", "injury_risk",
    "min_ttc", "rss_violation_s", "jerk", "time_of_arrival", "off_road_rate",
)  # fmt: skip
BOOTSTRAP_RESAMPLES = 1000


@dataclass
class Outcomes:
    """Per episode (E,) and per AV-episode (E, A) results of one policy."""

    collided: np.ndarray  # (E, A) bool
    impacts: np.ndarray  # (E,)
    delta_v: np.ndarray  # (E, A)
    injury_risk: np.ndarray
    min_ttc: np.ndarray
    rss_violation_s: np.ndarray
    jerk: np.ndarray  # mean |jerk| over driving steps
    arrival_s: np.ndarray  # inf where not arrived
    off_road: np.ndarray  # (E, A) bool: ended by leaving the road


def run_policy(policy, scenario: str, episodes: int, seed: int, **fields: Any) -> Outcomes:
    """``episodes`` episodes of one policy (a name or a Policy), batched: env copy e is
    episode e."""
    config = EnvConfig.make(scenario, **fields)
    core = EmergencyCore(config, num_envs=episodes, seed=seed)
    policy = make_policy(policy) if isinstance(policy, str) else policy
    obs = core.observe()
    policy.reset(obs, view=sense(core.state, config.params))
    shape = (episodes, core.n_avs)
    off_road = np.zeros(shape, dtype=bool)
    jerk_sum, driving_steps = np.zeros(shape), np.zeros(shape)
    info: dict = {}
    while not core.episode_over.all():
        view = sense(core.state, config.params) if policy.needs_view else None
        active = core.active.copy()
        obs, _, terminated, _, info = core.step(policy.act(obs, view=view))
        jerk_sum += np.where(active, info["jerk"], 0.0)
        driving_steps += active
        off_road |= terminated & info["off_road"] & ~info["collision"]
    state = core.state
    return Outcomes(
        collided=info["collision"].copy(),
        impacts=state.impact_count.astype(np.float64),
        delta_v=info["delta_v"].copy(),
        injury_risk=info["injury_risk"].copy(),
        min_ttc=info["min_ttc"].copy(),
        rss_violation_s=info["rss_violation_s"].copy(),
        jerk=jerk_sum / np.maximum(driving_steps, 1.0),
        arrival_s=info["time_of_arrival"].copy(),
        off_road=off_road,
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


def quantile_ci(values: np.ndarray, q: float, seed: int = 0) -> tuple[float, float, float]:
    """The q-quantile with a 95% percentile-bootstrap interval (seeded)."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    resampled = rng.choice(values, size=(BOOTSTRAP_RESAMPLES, values.size), replace=True)
    stats = np.quantile(resampled, q, axis=1)
    return (
        float(np.quantile(values, q)),
        float(np.quantile(stats, 0.025)),
        float(np.quantile(stats, 0.975)),
    )


def summarize(out: Outcomes) -> dict[str, dict[str, float]]:
    """Every metric as {value, low, high} (min_ttc also as p5_*)."""
    n_av = out.collided.size
    chain = np.maximum(out.impacts - 1.0, 0.0)
    arrived = np.isfinite(out.arrival_s)
    as_dict = lambda v: {"value": v[0], "low": v[1], "high": v[2]}  # noqa: E731
    median = quantile_ci(out.min_ttc, 0.5)
    p5 = quantile_ci(out.min_ttc, 0.05)
    return {
        "collision_rate": as_dict(wilson(float(out.collided.sum()), n_av)),
        "first_collision_rate": as_dict(wilson(float((out.impacts > 0).sum()), out.impacts.size)),
        "chain_collisions": as_dict(mean_ci(chain)),
        "delta_v": as_dict(mean_ci(out.delta_v)),
        "injury_risk": as_dict(mean_ci(out.injury_risk)),
        "min_ttc": {**as_dict(median), "p5": p5[0], "p5_low": p5[1], "p5_high": p5[2]},
        "rss_violation_s": as_dict(mean_ci(out.rss_violation_s)),
        "jerk": as_dict(mean_ci(out.jerk)),
        "time_of_arrival": {
            **as_dict(mean_ci(out.arrival_s[arrived])),
            "arrived": int(arrived.sum()),
        },
        "off_road_rate": as_dict(wilson(float(out.off_road.sum()), n_av)),
    }


def evaluate(
    policies: list[str], scenario: str, episodes: int, seed: int, **fields
) -> dict[str, Any]:
    """JSON-ready results of every policy on the same episodes of one scenario."""
    config = EnvConfig.make(scenario, **fields)  # validates before any policy runs
    for name in policies:
        make_policy(name)
    results = {
        name: summarize(run_policy(name, scenario, episodes, seed, **fields)) for name in policies
    }
    return {
        "scenario": scenario,
        "episodes": episodes,
        "seed": seed,
        "scenario_fields": config.built_scenario.fields_dict(),
        "policies": results,
    }


COLUMNS = (
    ("collision_rate", "collision", "{:.2f}"),
    ("first_collision_rate", "first coll.", "{:.2f}"),
    ("chain_collisions", "chain/ep", "{:.2f}"),
    ("delta_v", "dv m/s", "{:.1f}"),
    ("injury_risk", "MAIS3+", "{:.3f}"),
    ("min_ttc", "min TTC s", "{:.2f}"),
    ("rss_violation_s", "RSS viol s", "{:.1f}"),
    ("jerk", "jerk m/s^3", "{:.2f}"),
    ("time_of_arrival", "arrival s", "{:.1f}"),
    ("off_road_rate", "off-road", "{:.2f}"),
)


def format_cell(metric: dict[str, float], fmt: str) -> str:
    """``value [low, high]`` of a metric; ``-`` when it has no value (NaN, or null
    in a strict JSON file)."""
    value, low, high = (
        math.nan if metric[k] is None else metric[k] for k in ("value", "low", "high")
    )
    if not math.isfinite(value):
        return "-"
    return f"{fmt.format(value)} [{fmt.format(low)}, {fmt.format(high)}]"


def format_text(result: dict[str, Any]) -> str:
    header = ["policy", *(title for _, title, _ in COLUMNS)]
    rows = []
    for name, metrics in result["policies"].items():
        row = [name, *(format_cell(metrics[key], fmt) for key, _, fmt in COLUMNS)]
        ttc = metrics["min_ttc"]
        row[header.index("min TTC s")] += f" p5 {ttc['p5']:.2f}"
        rows.append(row)
    last = result["seed"] + result["episodes"] - 1
    title = f"{result['scenario']}: {result['episodes']} episodes, seeds {result['seed']}..{last}; mean [95% CI]"
    return title + "\n" + aligned(header, rows, left_columns=len(header))


def format_markdown(result: dict[str, Any]) -> str:
    header = ["policy", *(title for _, title, _ in COLUMNS)]
    lines = [
        f"**{result['scenario']}**, {result['episodes']} episodes (mean [95% CI]; min TTC: median, p5)",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for name, metrics in result["policies"].items():
        cells = [format_cell(metrics[key], fmt) for key, _, fmt in COLUMNS]
        cells[5] += f", p5 {metrics['min_ttc']['p5']:.2f}"
        lines.append("| " + " | ".join([name, *cells]) + " |")
    return "\n".join(lines)
