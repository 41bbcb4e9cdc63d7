"""`safeplan train` end to end in a subprocess on a tiny budget, then `evaluate` on the run."""

import csv
import json
import subprocess
import sys


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "safeplan.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_train_writes_a_folder_per_seed_and_evaluate_reads_it(tmp_path):
    out = tmp_path / "runs"
    done = run("train", "--episodes", "3", "--seeds", "0-1", "--envs-per-seed", "2", "--out", str(out),
               "--set", "n_cvs=2")  # fmt: skip
    assert done.returncode == 0, done.stderr
    for seed in (0, 1):
        folder = out / f"seed_{seed}"
        config = json.loads((folder / "config.json").read_text())
        assert config["seed"] == seed and config["preset"] == "default"
        assert config["scenario_fields"]["n_cvs"] == 2
        rows = list(csv.DictReader(open(folder / "progress.csv")))
        assert len(rows) == 3
        assert {
            "return",
            "reward_progress",
            "collisions",
            "chain_collisions",
            "mean_delta_v",
            "min_ttc",
            "arrived",
        } <= set(rows[0])
        assert (folder / "final.pt").stat().st_size > 0
    evaluated = run(
        "evaluate",
        "--policy",
        str(out / "seed_1"),
        "--policy",
        "no-op",
        "--episodes",
        "4",
        "--json",
    )
    assert evaluated.returncode == 0, evaluated.stderr
    result = json.loads(evaluated.stdout)
    assert set(result["policies"]) == {str(out / "seed_1"), "no-op"}


def test_bad_checkpoint_path_is_one_line(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    done = run("evaluate", "--policy", str(bad), "--episodes", "2")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "bad.pt" in done.stderr
