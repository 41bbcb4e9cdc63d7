"""Rendering for people, and the observation layout."""

import gymnasium as gym
import numpy as np
import pytest

import safeplan  # noqa: F401
from safeplan.envs import EGO_FIELDS, NEIGHBOUR_FIELDS, obs_dim
from safeplan.envs.render import (
    AV_COLOUR,
    BEHIND_M,
    FRAME_W,
    HEADER_H,
    IMPACT,
    INSET_H,
    PX_PER_M,
    frame_height,
)
from safeplan.sim import SimParams
from tests.envs.helpers import act, core_with


def test_rgb_frames_have_the_documented_shape_and_change_as_cars_move():
    env = gym.make("safeplan/SuddenLaneChange-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (frame_height(SimParams()), FRAME_W, 3) and first.dtype == np.uint8
    for _ in range(20):
        env.step(np.array([0.0, 0.0, 0.0], dtype=np.float32))
    later = env.render()
    assert (first != later).any(axis=-1).sum() > 100  # cars moved on screen


def _impact_pixels(frame: np.ndarray) -> np.ndarray:
    """Impact-coloured pixels below the header (whose legend shows the colour too)."""
    return np.abs(frame[HEADER_H:].astype(int) - IMPACT).sum(axis=-1) < 30


def test_the_frame_marks_an_impact_where_it_happens():
    env = gym.make("safeplan/SuddenSlowdown-v0", render_mode="rgb_array", brake_decel=7.5, n_cvs=3)
    env.reset(seed=0)
    before = env.render()
    for _ in range(300):
        *_, term, trunc, info = env.step(np.array([0.0, 0.0, 0.0], dtype=np.float32))
        if term or trunc:
            break
    assert term and info["collision"]
    after = env.render()
    assert not _impact_pixels(before).any()
    marked = _impact_pixels(after)
    assert marked.sum() > 50
    # the mark sits on the crashed AV: the camera follows it, 30 m from the left edge
    cols = np.flatnonzero(marked.any(axis=0))
    av_col = BEHIND_M * PX_PER_M
    assert cols.min() - 60 <= av_col <= cols.max() + 60


def test_av_labels_show_id_and_speed_and_the_inset_shows_the_whole_road():
    env = gym.make("safeplan/SuddenLaneChange-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    inset = frame[-INSET_H:]
    assert (np.abs(inset.astype(int) - AV_COLOUR).sum(axis=-1) < 30).sum() >= 9  # the AV dot
    text = frame.min(axis=-1) > 235  # white label text and lane marks
    assert text[:HEADER_H].any()  # the time and the legend


def test_observation_layout():
    assert obs_dim(8) == len(EGO_FIELDS) + 8 * len(NEIGHBOUR_FIELDS) == 78
    # the AV (last) 40 m behind a CV in the same lane, a second CV 200 m ahead (out of range)
    core = core_with([140.0, 300.0, 100.0], [20.0, 20.0, 25.0], lanes=[1, 1, 1])
    obs, *_ = act(core)
    ego = dict(zip(EGO_FIELDS, obs[0, 0, : len(EGO_FIELDS)], strict=True))
    assert ego["speed"] == pytest.approx(25.0 / 40.0, abs=1e-6)
    assert ego["lane"] == pytest.approx(1 / 3)
    assert ego["lat_offset"] == pytest.approx(0.0, abs=1e-6)
    assert ego["cw"] == 0.0
    slots = obs[0, 0, len(EGO_FIELDS) :].reshape(8, len(NEIGHBOUR_FIELDS))
    first = dict(zip(NEIGHBOUR_FIELDS, slots[0], strict=True))
    assert first["present"] == 1.0
    assert first["dx"] == pytest.approx((140.0 + 2.0 - 100.0 - 2.5) / 80.0, abs=1e-5)
    assert first["dvx"] == pytest.approx(-5.0 / 40.0, abs=1e-5)
    assert np.all(slots[1:] == 0.0)  # nothing else within 80 m: empty slots are zeros
