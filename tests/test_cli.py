"""The command line, end to end in a subprocess."""

import json
import subprocess
import sys


def safeplan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "safeplan.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_simulate_prints_the_outcome_table():
    out = safeplan(
        "simulate", "--scenario", "sudden-slowdown", "--episodes", "8", "--set", "n_cvs=3"
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert any(line.startswith("scenario") and "chain/ep" in line for line in lines)
    rows = [line for line in lines if line.startswith("sudden-slowdown")]
    assert len(rows) == 2  # no-op and cw-brake


def test_simulate_json_is_reproducible_and_honours_set():
    args = ("simulate", "--scenario", "sudden-slowdown", "--episodes", "6", "--json",
            "--set", "brake_decel=0", "--av", "no-op")  # fmt: skip
    first, second = safeplan(*args), safeplan(*args)
    assert first.returncode == 0, first.stderr
    a, b = json.loads(first.stdout), json.loads(second.stdout)
    for row in (a, b):
        del row[0]["wall_s"]
    assert a == b
    assert a[0]["first_collision_rate"] == 0.0  # no braking leader, no crash


def test_bad_input_is_one_line_and_exit_2():
    cases = [
        ("--scenario", "pileup"),
        ("--set", "gap=-4"),
        ("--set", "nonsense=1"),
        ("--av", "teleport"),
        ("--episodes", "0"),
    ]
    for extra in cases:
        out = safeplan("simulate", "--episodes", "2", *extra)
        assert out.returncode == 2, (extra, out.stderr)
        assert out.stdout == ""
        assert len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert out.stderr.startswith("safeplan: error:")
