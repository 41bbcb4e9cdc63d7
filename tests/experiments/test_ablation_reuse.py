"""``benchmarks/planner_ablation.py`` reuses a finished run folder for a row only when
the folder holds that row's training."""

import argparse
import json
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def test_a_reused_folder_must_hold_the_rows_settings(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import planner_ablation

    rows = {name: overrides for name, _, _, overrides in planner_ablation.CONFIGURATIONS}
    args = argparse.Namespace(n_avs=1, episodes=1, seeds="0")
    folder = planner_ablation.train(
        "preset-lane-keeping", rows["preset-lane-keeping"], args, tmp_path
    )
    assert (folder / "done.json").is_file()
    again = planner_ablation.train(
        "preset-lane-keeping", rows["preset-lane-keeping"], args, tmp_path
    )
    assert again == folder  # finished: reused, not retrained
    # a folder of the row before it, under this row's name, is refused in one line
    (tmp_path / "preset-lane-keeping-noise").symlink_to(folder)
    with pytest.raises(SystemExit, match=r"ddpg\.noise_sigma_steer=0\.005, the row wants 0\.05"):
        planner_ablation.train(
            "preset-lane-keeping-noise", rows["preset-lane-keeping-noise"], args, tmp_path
        )
    # and so is one of another protocol
    two_avs = argparse.Namespace(n_avs=2, episodes=1, seeds="0")
    (tmp_path / "preset-lane-keeping_2av").symlink_to(folder)
    with pytest.raises(SystemExit, match="holds another protocol"):
        planner_ablation.train(
            "preset-lane-keeping", rows["preset-lane-keeping"], two_avs, tmp_path
        )


def test_an_unfinished_folder_is_read_from_its_train_json(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import planner_ablation
    from safeplan.experiments.train import TrainSpec

    rows = {name: overrides for name, _, _, overrides in planner_ablation.CONFIGURATIONS}

    def spec(row: str) -> TrainSpec:
        return TrainSpec(n_avs=1, episodes=1, seeds=(0,), ddpg=dict(rows[row]))

    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "train.json").write_text(json.dumps(spec("preset-lane-keeping").to_json()))
    planner_ablation.check_holds(folder, spec("preset-lane-keeping"))  # it resumes
    with pytest.raises(
        SystemExit, match=r"ddpg\.action_head='lane-keeping', the row wants 'planner'"
    ):
        planner_ablation.check_holds(folder, spec("preset-planner-head"))
