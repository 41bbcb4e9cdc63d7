"""The evaluation suite: statistics on known synthetic cases, and the CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from safeplan.experiments.evaluate import METRICS, mean_ci, quantile_ci, wilson


def test_wilson_interval_known_values():
    p, low, high = wilson(10, 100)
    assert p == 0.1
    assert low == pytest.approx(0.0552, abs=1e-3) and high == pytest.approx(0.1744, abs=1e-3)
    assert wilson(0, 50)[1] == pytest.approx(0.0, abs=1e-12) and wilson(50, 50)[2] == pytest.approx(
        1.0
    )


def test_mean_interval_covers_the_truth_about_95_percent():
    rng = np.random.default_rng(0)
    covered = 0
    for _ in range(400):
        _, low, high = mean_ci(rng.normal(3.0, 2.0, size=40))
        covered += low <= 3.0 <= high
    assert 0.92 <= covered / 400 <= 0.98


def test_small_sample_mean_uses_student_t_within_the_data_range():
    values = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    _, low, high = mean_ci(values)
    assert (high - low) / 2 == pytest.approx(2.776 * values.std(ddof=1) / math.sqrt(5), rel=1e-3)
    _, low, _ = mean_ci(np.array([0.0, 0.0, 0.0, 9.0]))
    assert low == 0.0  # not below the smallest value


def test_quantile_bootstrap_is_seeded_and_brackets_the_estimate():
    values = np.arange(100.0)
    a, b = quantile_ci(values, 0.5), quantile_ci(values, 0.5)
    assert a == b
    assert a[1] <= a[0] <= a[2]


def test_evaluate_json_pairs_policies_and_echoes_fields():
    out = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "evaluate", "--policy", "no-op", "--policy",
         "staged-braking", "--scenario", "sudden-slowdown", "--episodes", "12", "--json",
         "--set", "n_cvs=3", "--set", "gap=25,35"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["scenario_fields"]["n_cvs"] == 3
    assert result["scenario_fields"]["gap"] == [25.0, 35.0]
    for policy in ("no-op", "staged-braking"):
        assert set(METRICS) <= set(result["policies"][policy])
    noop = result["policies"]["no-op"]["collision_rate"]
    staged = result["policies"]["staged-braking"]["collision_rate"]
    assert noop["value"] == 1.0 and staged["value"] < noop["value"]
    assert noop["low"] <= noop["value"] <= noop["high"]


def test_evaluate_rejects_unknown_fields_and_policies():
    for extra in (["--set", "gapp=3"], ["--policy", "teleport"]):
        out = subprocess.run(
            [sys.executable, "-m", "safeplan.cli", "evaluate", "--policy", "no-op", "--episodes", "2", *extra],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_clustered_rate_counts_an_episode_once_when_its_avs_agree():
    from safeplan.experiments.evaluate import clustered_rate

    rng = np.random.default_rng(0)
    per_episode = rng.random(400) < 0.2
    together = np.repeat(per_episode[:, None], 2, axis=1)  # both AVs share every outcome
    apart = rng.random((400, 2)) < 0.2
    p, low, high = clustered_rate(together)
    assert (p, low, high) == pytest.approx(wilson(per_episode.sum(), 400))  # 400, not 800
    _, low_apart, high_apart = clustered_rate(apart)
    _, low_800, high_800 = wilson(apart.sum(), 800)
    assert high_apart - low_apart == pytest.approx(high_800 - low_800, rel=0.15)
    # a rate of 0 has no spread to measure: the episodes are the sample
    assert clustered_rate(np.zeros((2000, 2), dtype=bool))[2] == pytest.approx(wilson(0, 2000)[2])


def test_clustered_mean_is_the_t_interval_with_one_value_per_episode():
    from safeplan.experiments.evaluate import clustered_mean

    values = np.random.default_rng(1).normal(size=200)
    assert clustered_mean(values) == pytest.approx(mean_ci(values))
    twice = np.repeat(values[:, None], 2, axis=1)
    assert clustered_mean(twice) == pytest.approx(mean_ci(values))  # not narrower


def test_a_multi_seed_run_folder_is_evaluated_seed_by_seed_pooled_and_across_seeds(tmp_path):
    run = tmp_path / "run"
    trained = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "train", "--seeds", "0-1", "--episodes", "1",
         "--envs-per-seed", "1", "--ddpg", "hidden=16,16", "--no-progress", "--out", str(run)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    out = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "evaluate", "--policy", str(run), "--policy",
         "rss-idm-mobil-120", "--episodes", "8", "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    group = result["groups"][str(run)]
    assert group["seeds"] == [str(run / "seed_0"), str(run / "seed_1")]
    assert set(group["seeds"]) | {"rss-idm-mobil-120"} == set(result["policies"])
    for key in ("success_rate", "failure_rate", "arrival_rate"):
        seeds = [result["policies"][s][key]["value"] for s in group["seeds"]]
        assert group["across_seeds"][key]["value"] == pytest.approx(np.mean(seeds))
        assert group["pooled"][key]["value"] == pytest.approx(np.mean(seeds))  # same episodes
    text = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "evaluate", "--policy", str(run), "--episodes", "4"],
        capture_output=True, text=True, timeout=300,
    ).stdout  # fmt: skip
    assert f"{run}, pooled over 2 seeds" in text and f"{run}, mean over 2 seeds" in text


def test_reward_overrides_reach_the_return_and_a_bad_one_is_one_line():
    base = ["evaluate", "--policy", "no-op", "--episodes", "4", "--json"]
    runs = [
        subprocess.run([sys.executable, "-m", "safeplan.cli", *base, *extra],
                       capture_output=True, text=True, timeout=120)
        for extra in ([], ["--reward", "w_collision=160"])
    ]  # fmt: skip
    default, doubled = (
        json.loads(r.stdout)["policies"]["no-op"]["own_return"]["value"] for r in runs
    )
    assert doubled < default
    for bad in ("w_colision=1", "w_collision=-1", "w_collision=fast"):
        out = subprocess.run([sys.executable, "-m", "safeplan.cli", *base, "--reward", bad],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_on_step_sees_every_step_with_the_avs_driving_when_it_began():
    """``run_policy``'s hook: one call per step, whose jerk, summed over the AVs that
    were driving, is the jerk the outcomes average."""
    from safeplan.experiments.evaluate import run_policy

    calls = []
    outcomes = run_policy("idm-mobil", "sudden-slowdown", 3, 0,
                          on_step=lambda active, info: calls.append((active.copy(), info["jerk"].copy())),
                          n_avs=2)  # fmt: skip
    assert calls and all(active.shape == (3, 2) for active, _ in calls)
    summed = sum(np.where(active, jerk, 0.0) for active, jerk in calls)
    steps = sum(active.astype(float) for active, _ in calls)
    assert np.allclose(summed / np.maximum(steps, 1.0), outcomes.jerk)
