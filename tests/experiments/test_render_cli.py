"""`safeplan render` writes an animation whose frames show the cars moving."""

import subprocess
import sys

import imageio.v3 as iio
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
