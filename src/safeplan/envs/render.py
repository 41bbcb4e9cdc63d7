"""Top-down RGB frames of one env copy: road, lanes, vehicles coloured by kind,
crashed ones red, AVs receiving a collision warning outlined in yellow.

The view follows the first AV still on the road (else the first vehicle): 50 m behind
it to 150 m ahead, 5 pixels per metre. Pure NumPy; a frame is (FRAME_H, FRAME_W, 3)
uint8.
"""

from __future__ import annotations

import os

import numpy as np

from safeplan.sim import SimParams, SimState

PX_PER_M = 5
BEHIND_M, AHEAD_M = 50.0, 150.0
MARGIN_PX = 12
FRAME_W = int((BEHIND_M + AHEAD_M) * PX_PER_M)  # 1000

GRASS = (46, 110, 52)
ROAD = (64, 64, 68)
LINE = (235, 235, 235)
CV_COLOUR = (90, 140, 225)
AV_COLOUR = (60, 205, 95)
CRASHED = (225, 45, 45)
WARNING = (250, 210, 50)
FINISH = (250, 250, 250)


def frame_height(params: SimParams) -> int:
    return round(params.road.width_m * PX_PER_M) + 2 * MARGIN_PX


class _View:
    """Road metres <-> pixels for one frame."""

    def __init__(self, x0_m: float, road_width_m: float):
        self.x0_m, self.road_width_m = x0_m, road_width_m

    def col(self, x_m):
        return (np.asarray(x_m) - self.x0_m) * PX_PER_M

    def row(self, y_m):  # the left road edge at the top
        return MARGIN_PX + (self.road_width_m - np.asarray(y_m)) * PX_PER_M

    def road_x(self, col):
        return self.x0_m + (np.asarray(col) + 0.5) / PX_PER_M

    def road_y(self, row):
        return self.road_width_m - ((np.asarray(row) + 0.5) - MARGIN_PX) / PX_PER_M


def render_frame(state: SimState, params: SimParams, env: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 top-down view of env copy ``env``."""
    road = params.road
    height = frame_height(params)
    img = np.empty((height, FRAME_W, 3), dtype=np.uint8)
    img[:] = GRASS
    view = _View(_view_start(state, env), road.width_m)
    img[MARGIN_PX : height - MARGIN_PX] = ROAD
    columns = np.arange(FRAME_W)
    for line in range(road.n_lanes + 1):  # solid at the edges, dashed between lanes
        r = min(max(round(float(view.row(line * road.lane_width_m))), 0), height - 1)
        if line in (0, road.n_lanes):
            img[r, :] = LINE
        else:
            img[r, (view.road_x(columns) % 12.0) < 6.0] = LINE
    end = round(float(view.col(road.length_m)))
    if 0 <= end < FRAME_W:
        img[MARGIN_PX : height - MARGIN_PX, max(end - 1, 0) : end + 2] = FINISH
    for v in np.flatnonzero(state.present[env]):
        _paint(img, _box_pixels(state, env, v, view, 0.0), _colour(state, env, v))
    for v in np.flatnonzero(state.present[env] & state.is_av[env] & state.cw_received[env]):
        ring = _box_pixels(state, env, v, view, 0.6) & ~_box_pixels(state, env, v, view, 0.0)
        _paint(img, ring, WARNING)
    return img


def _view_start(state: SimState, env: int) -> float:
    avs = np.flatnonzero(state.present[env] & state.is_av[env])
    anchor = avs[0] if avs.size else int(np.argmax(state.valid[env]))
    return float(state.x_m[env, anchor]) - BEHIND_M


def _colour(state: SimState, env: int, v: int) -> tuple[int, int, int]:
    if state.crashed[env, v]:
        return CRASHED
    return AV_COLOUR if state.is_av[env, v] else CV_COLOUR


def _box_pixels(state: SimState, env: int, v: int, view: _View, grow_m: float) -> np.ndarray:
    """(H, W) bool: pixels whose centre lies in the vehicle's box grown by ``grow_m``."""
    height = MARGIN_PX * 2 + round(view.road_width_m * PX_PER_M)
    mask = np.zeros((height, FRAME_W), dtype=bool)
    x, y, h = state.x_m[env, v], state.y_m[env, v], state.heading_rad[env, v]
    half_l = 0.5 * state.length_m[env, v] + grow_m
    half_w = 0.5 * state.width_m[env, v] + grow_m
    reach = float(np.hypot(half_l, half_w))
    c0, c1 = max(int(view.col(x - reach)), 0), min(int(view.col(x + reach)) + 1, FRAME_W)
    r0, r1 = max(int(view.row(y + reach)), 0), min(int(view.row(y - reach)) + 1, height)
    if c0 >= c1 or r0 >= r1:
        return mask
    rr, cc = np.mgrid[r0:r1, c0:c1]
    dx, dy = view.road_x(cc) - x, view.road_y(rr) - y
    along = dx * np.cos(h) + dy * np.sin(h)
    across = -dx * np.sin(h) + dy * np.cos(h)
    mask[r0:r1, c0:c1] = (np.abs(along) <= half_l) & (np.abs(across) <= half_w)
    return mask


def _paint(img: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int]) -> None:
    img[mask] = colour


class HumanViewer:
    """Shows frames in a window when a display and matplotlib are available; on a
    machine without a display it shows nothing (and does not fail)."""

    def __init__(self, fps: int):
        self.fps = fps
        self._figure = None
        self._image = None
        self.enabled = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))

    def show(self, frame: np.ndarray) -> None:
        if not self.enabled:
            return
        try:
            import matplotlib.pyplot as plt
        except ImportError:
            self.enabled = False
            return
        if self._figure is None:
            plt.ion()
            self._figure, ax = plt.subplots(figsize=(10, 1.4))
            ax.axis("off")
            self._image = ax.imshow(frame)
        else:
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None
