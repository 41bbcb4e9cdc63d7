"""The straight road: lanes, lateral offsets, off-road test.

Lane 0 is the rightmost lane, its centre at ``y = lane_width / 2``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize

from safeplan.sim.params import RoadParams

# Lane geometry is written once, as scalar compiled functions the kernels call; the
# array versions broadcast them.
LANE_LINE_TOLERANCE_M = 1e-6  # a box exactly on a lane line does not occupy the next lane


@njit(cache=True)
def lane_index_one(y_m: float, lane_width_m: float, n_lanes: int) -> int:
    """Lane holding y; a point off the road maps to the nearest lane."""
    return min(max(math.floor(y_m / lane_width_m), 0), n_lanes - 1)


@njit(cache=True)
def lane_span_one(y_m: float, half_y_m: float, lane_width_m: float, n_lanes: int):
    """(lowest, highest) lane a box of half-extent ``half_y_m`` across the road touches
    (truncation after clipping to [0, top] is the floor, clipped)."""
    top = float(n_lanes - 1)
    low = int(min(max((y_m - half_y_m + LANE_LINE_TOLERANCE_M) / lane_width_m, 0.0), top))
    high = int(min(max((y_m + half_y_m - LANE_LINE_TOLERANCE_M) / lane_width_m, 0.0), top))
    return low, high


@vectorize(["int64(float64, float64, int64)"], cache=True)
def _lane_index_ufunc(y_m, lane_width_m, n_lanes):
    return lane_index_one(y_m, lane_width_m, n_lanes)


@vectorize(["int64(float64, float64, float64, int64)"], cache=True)
def _lane_low_ufunc(y_m, half_y_m, lane_width_m, n_lanes):
    return lane_span_one(y_m, half_y_m, lane_width_m, n_lanes)[0]


@vectorize(["int64(float64, float64, float64, int64)"], cache=True)
def _lane_high_ufunc(y_m, half_y_m, lane_width_m, n_lanes):
    return lane_span_one(y_m, half_y_m, lane_width_m, n_lanes)[1]


def lane_index(y_m: np.ndarray, road: RoadParams) -> np.ndarray:
    """Lane holding the point's y (int array); points off the road map to the nearest lane."""
    return _lane_index_ufunc(np.asarray(y_m, dtype=np.float64), road.lane_width_m, road.n_lanes)


def lane_span_arrays(y_m: np.ndarray, half_y_m: np.ndarray, road: RoadParams):
    """(low, high) lane indices each box touches, per :func:`lane_span_one`."""
    args = (np.asarray(y_m, dtype=np.float64), np.asarray(half_y_m, dtype=np.float64),
            road.lane_width_m, road.n_lanes)  # fmt: skip
    return _lane_low_ufunc(*args), _lane_high_ufunc(*args)


def lane_center_y(lane: np.ndarray | int, road: RoadParams) -> np.ndarray:
    """Centre line y [m] of a lane index."""
    return (np.asarray(lane, dtype=np.float64) + 0.5) * road.lane_width_m


def lateral_offset(y_m: np.ndarray, road: RoadParams) -> np.ndarray:
    """Signed offset [m] from the centre of the lane holding y (left positive)."""
    return np.asarray(y_m) - lane_center_y(lane_index(y_m, road), road)


@njit(cache=True)
def half_extent_y_one(length: float, width: float, heading: float) -> float:
    """Half the box's extent across the road [m]; no trigonometry when aligned."""
    if heading == 0.0:
        return 0.5 * width
    return 0.5 * (abs(length * math.sin(heading)) + abs(width * math.cos(heading)))


def half_extent_y(length_m: np.ndarray, width_m: np.ndarray, heading_rad: np.ndarray):
    """Half of the box's extent across the road [m]."""
    return 0.5 * (np.abs(length_m * np.sin(heading_rad)) + np.abs(width_m * np.cos(heading_rad)))


def is_off_road(
    y_m: np.ndarray,
    length_m: np.ndarray,
    width_m: np.ndarray,
    heading_rad: np.ndarray,
    road: RoadParams,
) -> np.ndarray:
    """True where any part of the box lies outside ``0 <= y <= road width``."""
    return outside_road(y_m, half_extent_y(length_m, width_m, heading_rad), road)


def outside_road(y_m: np.ndarray, half_y_m: np.ndarray, road: RoadParams) -> np.ndarray:
    """:func:`is_off_road` for boxes whose half extent across the road is known."""
    return (y_m - half_y_m < 0.0) | (y_m + half_y_m > road.width_m)
