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
