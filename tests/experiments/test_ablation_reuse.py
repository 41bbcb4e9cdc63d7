"""``benchmarks/planner_ablation.py`` reuses a finished run folder for a row only when
the folder holds that row's training."""

import argparse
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
