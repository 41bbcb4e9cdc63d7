"""Oriented-rectangle overlap by the separating-axis theorem (SAT).

Public contract (outside tools rely on it):
``rectangles_overlap(a, b)`` with ``a`` and ``b`` float arrays of shape ``(..., 5)``
holding ``x, y, heading [rad], length, width`` of centred rectangles (broadcast
against each other) returns a bool array of shape ``(...)``: True where the two
closed rectangles share at least one point (touching counts), as an exact polygon
intersection test would say.

Two convex polygons are disjoint iff some edge normal of one of them separates
their projections; a rectangle has two distinct edge normals, so four axes decide.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Projections are compared with this slack [m] so that exactly touching boxes whose
# corners are off by rounding (e.g. cos(pi/2) = 6e-17) still count as touching.
TOUCH_TOLERANCE_M = 1e-9


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Do centred oriented rectangles ``a`` and ``b`` overlap or touch? See module doc."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1] != 5 or b.shape[-1] != 5:
        raise ValueError(
            "rectangles_overlap: last axis must hold x, y, heading, length, width (size 5); "
            f"got shapes {a.shape} and {b.shape}"
        )
    return boxes_overlap(
        a[..., 0], a[..., 1], a[..., 2], a[..., 3], a[..., 4],
        b[..., 0], b[..., 1], b[..., 2], b[..., 3], b[..., 4],
    )  # fmt: skip


@njit(cache=True)
def box_pair_overlaps(ax, ay, a_heading, a_length, a_width, bx, by, b_heading, b_length, b_width):
    """SAT for one pair of boxes (floats): the simulator's collision kernels call it."""
    dx = bx - ax
    dy = by - ay
    a_cos, a_sin = math.cos(a_heading), math.sin(a_heading)
    b_cos, b_sin = math.cos(b_heading), math.sin(b_heading)
    a_hl, a_hw = 0.5 * a_length, 0.5 * a_width
    b_hl, b_hw = 0.5 * b_length, 0.5 * b_width
    # |cos| and |sin| of the angle between the two boxes' axes
    cross_cos = abs(a_cos * b_cos + a_sin * b_sin)
    cross_sin = abs(a_sin * b_cos - a_cos * b_sin)
    # Axes of a: its length direction (cos, sin) and width direction (-sin, cos).
    if (
        abs(dx * a_cos + dy * a_sin)
        > a_hl + b_hl * cross_cos + b_hw * cross_sin + TOUCH_TOLERANCE_M
    ):
        return False
    if (
        abs(-dx * a_sin + dy * a_cos)
        > a_hw + b_hl * cross_sin + b_hw * cross_cos + TOUCH_TOLERANCE_M
    ):
        return False
    # Axes of b.
    if (
        abs(dx * b_cos + dy * b_sin)
        > b_hl + a_hl * cross_cos + a_hw * cross_sin + TOUCH_TOLERANCE_M
    ):
        return False
    return not (
        abs(-dx * b_sin + dy * b_cos)
        > b_hw + a_hl * cross_sin + a_hw * cross_cos + TOUCH_TOLERANCE_M
    )


def boxes_overlap(ax, ay, a_heading, a_length, a_width, bx, by, b_heading, b_length, b_width):
    """:func:`box_pair_overlaps` over arrays broadcast against each other: a bool array
    of the broadcast shape (a NumPy bool for scalars)."""
    arrays = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64)
          for v in (ax, ay, a_heading, a_length, a_width, bx, by, b_heading, b_length, b_width))
    )  # fmt: skip
    shape = arrays[0].shape
    flat = (np.ascontiguousarray(v).ravel() for v in arrays)
    return _pairs_overlap(*flat).reshape(shape)[()]


@njit(cache=True)
def _pairs_overlap(ax, ay, ah, al, aw, bx, by, bh, bl, bw) -> np.ndarray:
    out = np.empty(ax.size, np.bool_)
    for k in range(ax.size):
        out[k] = box_pair_overlaps(
            ax[k], ay[k], ah[k], al[k], aw[k], bx[k], by[k], bh[k], bl[k], bw[k]
        )
    return out


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """Corners of centred boxes, shape ``(..., 4, 2)``, counter-clockwise from rear right."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * np.asarray(length), 0.5 * np.asarray(width)
    local = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])  # (4, 2)
    lx = local[:, 0] * hl[..., None]
    ly = local[:, 1] * hw[..., None]
    cx = np.asarray(x)[..., None] + lx * c[..., None] - ly * s[..., None]
    cy = np.asarray(y)[..., None] + lx * s[..., None] + ly * c[..., None]
    return np.stack([cx, cy], axis=-1)
