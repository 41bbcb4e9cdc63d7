"""The planner's trained actors ship in the repository: a fresh clone evaluates and
renders them with no training."""

import json
from pathlib import Path

from safeplan.agents.ddpg import PRESETS, DDPGConfig
from safeplan.cli import main

SHIPPED = Path(__file__).resolve().parents[2] / "results" / "paper" / "runs"


def test_the_shipped_planner_is_ten_exported_actors_of_the_preset_per_av_count():
    for run in ("planner_1av", "planner_2av"):
        seeds = sorted((SHIPPED / run).glob("seed_*/actor.pt"))
        assert len(seeds) == 10, run
        for actor in seeds:
            config = json.loads((actor.parent / "config.json").read_text())
            assert config["preset"] == "planner"
            # as the checkpoint loader reads it: a setting newer than the export is at
            # its default, and the settings must then be the preset's
            assert DDPGConfig(**config["ddpg"]) == PRESETS["planner"]


def test_the_shipped_planner_evaluates_and_renders_from_the_repository(tmp_path, capsys):
    run = SHIPPED / "planner_2av"
    command = ["--scenario", "mixed", "--set", "n_cvs=2", "--set", "n_avs=2"]
    assert main(["evaluate", "--policy", str(run), *command, "--episodes", "4", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    group = result["groups"][str(run)]
    assert len(group["seeds"]) == 10
    assert 0.0 <= group["pooled"]["success_rate"]["value"] <= 1.0
    assert group["pooled"]["interventions"]["value"] > 0  # deployed with its safety layer
    gif = tmp_path / "planner.gif"
    assert main(["render", "--policy", str(run / "seed_1"), *command, "--out", str(gif)]) == 0
    assert gif.stat().st_size > 10_000
