"""Render one episode of a scenario under a policy to an animated GIF (and MP4 where
imageio-ffmpeg is installed): ``safeplan render``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safeplan.agents import make_policy
from safeplan.envs import EmergencyCore, EnvConfig
from safeplan.envs.render import render_frame
from safeplan.envs.sensors import sense
from safeplan.errors import ConfigError

FPS = 10  # one frame per 0.1 s decision step: real time


def episode_frames(scenario: str, policy_name: str, seed: int, **fields) -> list[np.ndarray]:
    """Frames of one episode (reset frame included) until no AV is still driving."""
    config = EnvConfig.make(scenario, **fields)
    core = EmergencyCore(config, num_envs=1, seed=seed)
    policy = make_policy(policy_name)
    obs = core.observe()
    policy.reset(obs, view=sense(core.state, config.params))
    frames = [render_frame(core.state, config.params)]
    while not core.episode_over[0]:
        view = sense(core.state, config.params) if policy.needs_view else None
        obs, *_ = core.step(policy.act(obs, view=view))
        intervened = getattr(policy, "last_intervened", None)  # a safety layer says where
        shown = None if intervened is None else intervened[0]
        frames.append(render_frame(core.state, config.params, intervened=shown))
    return frames


def write_animation(frames: list[np.ndarray], out: Path) -> list[Path]:
    """Write ``out`` (.gif or .mp4); with a .gif, also an .mp4 beside it when the
    ffmpeg plugin is available. Returns the files written."""
    import imageio.v3 as iio

    out = Path(out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise ConfigError(f"--out: give a .gif or .mp4 file name, got {out.name!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    written = []
    if out.suffix.lower() == ".gif":
        write_gif(frames, out)
        written.append(out)
        mp4 = out.with_suffix(".mp4")
    else:
        mp4 = out
    if _has_ffmpeg():
        iio.imwrite(mp4, np.stack(frames), fps=FPS, codec="libx264", macro_block_size=1)
        written.append(mp4)
    elif out.suffix.lower() == ".mp4":
        raise ConfigError(
            "--out: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); use a .gif"
        )
    return written


def write_gif(frames: list[np.ndarray], out: Path) -> None:
    """An animated GIF with one palette for every frame, taken from the first, middle
    and last frames together (so a crash's colours are in it): 10x faster than a
    palette per frame, and the colours do not flicker between frames."""
    from PIL import Image

    samples = np.concatenate([frames[0], frames[len(frames) // 2], frames[-1]], axis=0)
    palette = Image.fromarray(samples).quantize(colors=128, dither=Image.Dither.NONE)
    images = [
        Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    images[0].save(out, save_all=True, append_images=images[1:], duration=1000 // FPS, loop=0)


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True
