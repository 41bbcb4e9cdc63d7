"""The straight road: lanes, lateral offsets, off-road test.

Lane 0 is the rightmost lane, its centre at ``y = lane_width / 2``.
"""

from __future__ import annotations

import numpy as np

from safeplan.sim.params import RoadParams


def lane_index(y_m: np.ndarray, road: RoadParams) -> np.ndarray:
    """Lane holding the point's y (int array); points off the road map to the nearest lane."""
    lane = np.floor(np.asarray(y_m) / road.lane_width_m).astype(np.int64)
    return np.minimum(np.maximum(lane, 0), road.n_lanes - 1)  # np.clip costs more


def lane_center_y(lane: np.ndarray | int, road: RoadParams) -> np.ndarray:
    """Centre line y [m] of a lane index."""
    return (np.asarray(lane, dtype=np.float64) + 0.5) * road.lane_width_m


def lateral_offset(y_m: np.ndarray, road: RoadParams) -> np.ndarray:
    """Signed offset [m] from the centre of the lane holding y (left positive)."""
    return np.asarray(y_m) - lane_center_y(lane_index(y_m, road), road)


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
