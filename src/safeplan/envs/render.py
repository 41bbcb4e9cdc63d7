"""Top-down RGB frames of one env copy, drawn to be read by a person.

A frame, top to bottom:

- a header: the episode time and a legend;
- the camera: 10 pixels per metre, following the AVs (from 30 m behind the rearmost
  AV still driving to 90 m ahead of it). AVs are green and labelled with their id and
  speed, CVs blue; a braking car shows red brake lights; a car broadcasting a
  collision warning (CW) has a yellow ring, an AV receiving one a yellow outline; a
  crashed car is red, marked with an orange cross and its delta-v; where a safety
  layer changed an AV's action on this step, its label is magenta and says "safety";
- an inset of the whole road, each car a dot, the camera's window outlined.

Drawn with Pillow; a frame is (FRAME_H, FRAME_W, 3) uint8.
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from safeplan.sim import SimParams, SimState

PX_PER_M = 10  # camera scale: a 4.8 m car is 48 pixels long
BEHIND_M, AHEAD_M = 30.0, 90.0  # camera window around the rearmost driving AV
FRAME_W = int((BEHIND_M + AHEAD_M) * PX_PER_M)  # 1200
HEADER_H = 26
ROAD_MARGIN_PX = 24  # grass above and below the road: room for labels
INSET_H, INSET_PAD_PX = 38, 10
BRAKING_MPS2 = -0.5  # brake lights on below this acceleration

GRASS = (46, 110, 52)
ROAD = (64, 64, 68)
LINE = (235, 235, 235)
CV_COLOUR = (90, 140, 225)
AV_COLOUR = (60, 205, 95)
CRASHED = (150, 25, 35)
IMPACT = (255, 150, 30)
BRAKE_LIGHT = (255, 30, 30)
WARNING = (250, 210, 50)
FINISH = (250, 250, 250)
TEXT = (245, 245, 245)
PANEL = (28, 28, 32)
SAFETY = (240, 110, 230)


@functools.cache
def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def frame_height(params: SimParams) -> int:
    return HEADER_H + _camera_height(params) + INSET_H


def _camera_height(params: SimParams) -> int:
    return round(params.road.width_m * PX_PER_M) + 2 * ROAD_MARGIN_PX


class _Camera:
    """Road metres -> pixels of the camera band (the left road edge at the top)."""

    def __init__(self, x0_m: float, road_width_m: float):
        self.x0_m, self.road_width_m = x0_m, road_width_m

    def col(self, x_m):
        return (np.asarray(x_m) - self.x0_m) * PX_PER_M

    def row(self, y_m):
        return HEADER_H + ROAD_MARGIN_PX + (self.road_width_m - np.asarray(y_m)) * PX_PER_M


def render_frame(
    state: SimState, params: SimParams, env: int = 0, intervened: np.ndarray | None = None
) -> np.ndarray:
    """(H, W, 3) uint8 frame of env copy ``env``; ``intervened`` (A,) bool: the AVs
    whose action a safety layer changed (None: the policy has no safety layer)."""
    road = params.road
    image = Image.new("RGB", (FRAME_W, frame_height(params)), GRASS)
    draw = ImageDraw.Draw(image)
    camera = _Camera(_camera_start(state, env), road.width_m)
    _draw_road(draw, camera, params)
    present = np.flatnonzero(state.present[env])
    for v in present:
        _draw_vehicle(draw, state, env, v, camera)
    crashed = present[state.crashed[env, present]]
    stagger = {v: k % 3 for k, v in enumerate(crashed[np.argsort(state.x_m[env, crashed])])}
    first_av = state.num_vehicles - state.n_avs  # AVs fill the last slots
    for v in present:  # labels and marks over every car; neighbouring wrecks' labels staggered
        safety = intervened is not None and v >= first_av and bool(intervened[v - first_av])
        _draw_marks(draw, state, env, v, camera, stagger.get(v, 0), safety)
    _draw_header(draw, float(state.time_s[env]), with_safety=intervened is not None)
    _draw_inset(draw, state, env, params, camera)
    return np.asarray(image)


def _camera_start(state: SimState, env: int) -> float:
    """Left edge [m]: BEHIND_M behind the rearmost AV still on the road (else the
    rearmost AV, else the first vehicle)."""
    avs = np.flatnonzero(state.is_av[env] & state.valid[env])
    driving = avs[state.present[env, avs] & ~state.crashed[env, avs]]
    anchor = driving if driving.size else (avs if avs.size else np.array([0]))
    return float(state.x_m[env, anchor].min()) - BEHIND_M


def _draw_road(draw: ImageDraw.ImageDraw, camera: _Camera, params: SimParams) -> None:
    road = params.road
    top, bottom = camera.row(road.width_m), camera.row(0.0)
    draw.rectangle([0, top, FRAME_W, bottom], fill=ROAD)
    dash_m = 3.0  # 3 m painted, 3 m gap, fixed to the road so the dashes move past
    first = math.floor(camera.x0_m / (2 * dash_m)) * 2 * dash_m
    for line in range(road.n_lanes + 1):
        row = float(camera.row(line * road.lane_width_m))
        if line in (0, road.n_lanes):
            draw.line([0, row, FRAME_W, row], fill=LINE, width=2)
            continue
        for x in np.arange(first, camera.x0_m + FRAME_W / PX_PER_M, 2 * dash_m):
            draw.line(
                [float(camera.col(x)), row, float(camera.col(x + dash_m)), row], fill=LINE, width=1
            )
    end = float(camera.col(road.length_m))
    if 0 <= end < FRAME_W:
        draw.rectangle([end - 2, top, end + 2, bottom], fill=FINISH)


def _corners_m(state: SimState, env: int, v: int, grow_m: float = 0.0) -> np.ndarray:
    """(4, 2) road coordinates of the vehicle's box grown by ``grow_m``."""
    x, y, h = state.x_m[env, v], state.y_m[env, v], state.heading_rad[env, v]
    half_l = 0.5 * state.length_m[env, v] + grow_m
    half_w = 0.5 * state.width_m[env, v] + grow_m
    local = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, -half_w], [-half_l, half_w]])
    rot = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
    return local @ rot.T + [x, y]


def _pixels(camera: _Camera, points_m: np.ndarray) -> list[tuple[float, float]]:
    return [(float(camera.col(px)), float(camera.row(py))) for px, py in points_m]


def _draw_vehicle(draw, state: SimState, env: int, v: int, camera: _Camera) -> None:
    colour = CRASHED if state.crashed[env, v] else (AV_COLOUR if state.is_av[env, v] else CV_COLOUR)
    outline = WARNING if (state.is_av[env, v] and state.cw_received[env, v]) else (20, 20, 20)
    draw.polygon(_pixels(camera, _corners_m(state, env, v)), fill=colour, outline=outline,
                 width=3 if outline == WARNING else 1)  # fmt: skip
    if state.accel_mps2[env, v] < BRAKING_MPS2 and not state.crashed[env, v]:
        _draw_brake_lights(draw, state, env, v, camera)


def _draw_brake_lights(draw, state: SimState, env: int, v: int, camera: _Camera) -> None:
    h = state.heading_rad[env, v]
    back = -0.5 * state.length_m[env, v] + 0.3  # just inside the rear bumper
    for side in (-1.0, 1.0):
        across = side * (0.5 * state.width_m[env, v] - 0.3)
        x = state.x_m[env, v] + back * math.cos(h) - across * math.sin(h)
        y = state.y_m[env, v] + back * math.sin(h) + across * math.cos(h)
        c, r = float(camera.col(x)), float(camera.row(y))
        draw.rectangle([c - 3, r - 3, c + 3, r + 3], fill=BRAKE_LIGHT)


def _draw_marks(
    draw, state: SimState, env: int, v: int, camera: _Camera, stagger: int, safety: bool = False
) -> None:
    """The CW ring of a sender that still drives, a wreck's impact cross and delta-v
    (``stagger`` rows lower), an AV's id and speed (and "safety" where the safety layer
    changed its action)."""
    c, r = float(camera.col(state.x_m[env, v])), float(camera.row(state.y_m[env, v]))
    if state.cw_sender[env, v] and not state.crashed[env, v]:
        radius = 0.5 * state.length_m[env, v] * PX_PER_M + 8
        draw.ellipse([c - radius, r - radius, c + radius, r + radius], outline=WARNING, width=2)
        draw.text((c + radius + 2, r - 8), "CW", fill=WARNING, font=_font(13))
    if state.crashed[env, v]:
        size = 12
        draw.line([c - size, r - size, c + size, r + size], fill=IMPACT, width=4)
        draw.line([c - size, r + size, c + size, r - size], fill=IMPACT, width=4)
        draw.text((c - 30, r + 10 + 14 * stagger), f"dv {state.delta_v_mps[env, v]:.1f} m/s", fill=IMPACT,
                  font=_font(13), stroke_width=2, stroke_fill=PANEL)  # fmt: skip
    if state.is_av[env, v]:
        k = int(v - (state.num_vehicles - state.n_avs))  # AVs fill the last slots
        speed_kmh = 3.6 * float(state.speed_mps[env, v])
        label = f"AV{k}: {speed_kmh:.0f} km/h" + (", safety" if safety else "")
        draw.text((c - 32, r - 30 - 14 * stagger), label, fill=SAFETY if safety else TEXT, font=_font(13),
                  stroke_width=2, stroke_fill=PANEL)  # fmt: skip


def _draw_header(draw: ImageDraw.ImageDraw, time_s: float, with_safety: bool = False) -> None:
    draw.rectangle([0, 0, FRAME_W, HEADER_H], fill=PANEL)
    draw.text((10, 5), f"t = {time_s:5.1f} s", fill=TEXT, font=_font(15))
    x = 170
    legend = [(AV_COLOUR, "AV"), (CV_COLOUR, "CV"), (CRASHED, "crashed"), (BRAKE_LIGHT, "braking"),
              (WARNING, "collision warning"), (IMPACT, "impact (delta-v)")]  # fmt: skip
    if with_safety:
        legend.append((SAFETY, "safety layer acted"))
    for colour, name in legend:
        draw.rectangle([x, 8, x + 12, 20], fill=colour)
        draw.text((x + 17, 6), name, fill=TEXT, font=_font(13))
        x += 30 + int(draw.textlength(name, font=_font(13)))


def _draw_inset(draw, state: SimState, env: int, params: SimParams, camera: _Camera) -> None:
    """The whole road, thin, with every car as a dot and the camera window outlined."""
    road = params.road
    top = HEADER_H + _camera_height(params)
    draw.rectangle([0, top, FRAME_W, top + INSET_H], fill=PANEL)
    scale = (FRAME_W - 2 * INSET_PAD_PX) / road.length_m  # px per m along the road
    band_top, band_h = top + 10, INSET_H - 20
    col = lambda x: INSET_PAD_PX + x * scale  # noqa: E731
    row = lambda y: band_top + (road.width_m - y) / road.width_m * band_h  # noqa: E731
    draw.rectangle([col(0.0), band_top, col(road.length_m), band_top + band_h], fill=ROAD)
    window = [col(max(camera.x0_m, 0.0)), band_top - 3,
              col(min(camera.x0_m + FRAME_W / PX_PER_M, road.length_m)), band_top + band_h + 3]  # fmt: skip
    draw.rectangle(window, outline=TEXT, width=1)
    for v in np.flatnonzero(state.present[env]):
        colour = (
            CRASHED if state.crashed[env, v] else (AV_COLOUR if state.is_av[env, v] else CV_COLOUR)
        )
        c, r = col(float(state.x_m[env, v])), row(float(state.y_m[env, v]))
        draw.rectangle([c - 2, r - 2, c + 2, r + 2], fill=colour)
    draw.text((INSET_PAD_PX, top + INSET_H - 11), "0 m", fill=TEXT, font=_font(10))
    draw.text((FRAME_W - INSET_PAD_PX - 30, top + INSET_H - 11), f"{road.length_m:.0f} m",
              fill=TEXT, font=_font(10))  # fmt: skip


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
            height, width = frame.shape[:2]
            self._figure, ax = plt.subplots(figsize=(12, 12 * height / width))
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
