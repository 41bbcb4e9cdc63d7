"""`safeplan render` writes an animation whose frames show the cars moving."""

import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest


@pytest.mark.parametrize("policy", ["no-op", "rss-shield:staged-braking"])
def test_render_writes_a_gif_of_the_whole_episode(tmp_path, policy):
    out = tmp_path / "episode.gif"
    done = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "render", "--scenario", "sudden-lane-change",
         "--policy", policy, "--seed", "1", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "wrote" in done.stdout
    frames = iio.imread(out, index=None)
    assert frames.ndim == 4 and frames.shape[0] > 10 and frames.shape[-1] in (3, 4)
    assert (frames[0] != frames[-1]).any()


def test_render_refuses_a_bad_output_name_before_any_work(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "safeplan.cli", "render", "--out", str(tmp_path / "x.png")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert (
        done.stderr.strip() == "safeplan: error: --out: give a .gif or .mp4 file name, got 'x.png'"
    )
    assert not list(tmp_path.iterdir())


def test_a_shielded_policys_frames_mark_where_the_safety_layer_acted():
    from safeplan.envs.render import SAFETY
    from safeplan.experiments.render import episode_frames

    def marked(frames) -> int:
        return sum(int(np.all(frame == SAFETY, axis=-1).sum() > 0) for frame in frames)

    shielded = episode_frames("sudden-slowdown", "safety:constant", 100000, n_avs=1)
    assert marked(shielded) > 0  # the legend, and the labels of the steps it acted on
    assert marked(episode_frames("sudden-slowdown", "constant", 100000, n_avs=1)) == 0
