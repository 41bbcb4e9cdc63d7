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

import numpy as np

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


def boxes_overlap(ax, ay, a_heading, a_length, a_width, bx, by, b_heading, b_length, b_width):
    """SAT on separate coordinate arrays (all broadcastable); the simulator's hot path."""
    dx = bx - ax
    dy = by - ay
    a_cos, a_sin = np.cos(a_heading), np.sin(a_heading)
    b_cos, b_sin = np.cos(b_heading), np.sin(b_heading)
    a_hl, a_hw = 0.5 * a_length, 0.5 * a_width
    b_hl, b_hw = 0.5 * b_length, 0.5 * b_width
    # |cos| and |sin| of the angle between the two boxes' axes
    cross_cos = np.abs(a_cos * b_cos + a_sin * b_sin)
    cross_sin = np.abs(a_sin * b_cos - a_cos * b_sin)

    # Axes of a: its length direction (cos, sin) and width direction (-sin, cos).
    d_a_len = np.abs(dx * a_cos + dy * a_sin)
    d_a_wid = np.abs(-dx * a_sin + dy * a_cos)
    sep = d_a_len > a_hl + b_hl * cross_cos + b_hw * cross_sin + TOUCH_TOLERANCE_M
    sep |= d_a_wid > a_hw + b_hl * cross_sin + b_hw * cross_cos + TOUCH_TOLERANCE_M
    # Axes of b.
    d_b_len = np.abs(dx * b_cos + dy * b_sin)
    d_b_wid = np.abs(-dx * b_sin + dy * b_cos)
    sep |= d_b_len > b_hl + a_hl * cross_cos + a_hw * cross_sin + TOUCH_TOLERANCE_M
    sep |= d_b_wid > b_hw + a_hl * cross_sin + a_hw * cross_cos + TOUCH_TOLERANCE_M
    return ~sep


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
