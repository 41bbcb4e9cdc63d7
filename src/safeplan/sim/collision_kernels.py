"""Compiled loops (numba) of the collision test: the broad phase over x-sorted
vehicles, the swept narrow phase (oriented boxes sampled along each pair's relative
motion) and the new contacts of a step. Each loops over the env copies itself, so
the single env and the batched env run the same code."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from safeplan.sim.geometry import box_pair_overlaps

MAX_SWEEP_SAMPLES = 4096  # per pair and step: 0.9 km of relative motion at 0.45 m spacing


@njit(cache=True)
def _overlap_at(e, i, j, frac, x1, y1, h1, x0, y0, h0, length, width) -> bool:
    """SAT for vehicles i, j of env e at fraction ``frac`` of the move from (x0, y0, h0)."""
    xi = x0[e, i] + frac * (x1[e, i] - x0[e, i])
    yi = y0[e, i] + frac * (y1[e, i] - y0[e, i])
    hi = h0[e, i] + frac * (h1[e, i] - h0[e, i])
    xj = x0[e, j] + frac * (x1[e, j] - x0[e, j])
    yj = y0[e, j] + frac * (y1[e, j] - y0[e, j])
    hj = h0[e, j] + frac * (h1[e, j] - h0[e, j])
    return box_pair_overlaps(
        xi, yi, hi, length[e, i], width[e, i], xj, yj, hj, length[e, j], width[e, j]
    )


@njit(cache=True)
def _grown(buffer: np.ndarray, used: int) -> np.ndarray:
    bigger = np.empty((2 * buffer.shape[0], buffer.shape[1]), dtype=buffer.dtype)
    bigger[:used] = buffer[:used]
    return bigger


@njit(cache=True)
def broad_phase(x, y, present, reach_of, moving, order):
    """Candidate pairs: present vehicles of one env, at least one of them moving, whose
    x distance is within the sum of their reaches and whose centres are within it too.

    ``order`` (E, V): each env's vehicle indices front to back, absent ones last.
    Returns rows (offset in that order, env, slot of the front one, i, j) with i < j,
    sorted by (offset, env, slot): the order in which an offset-by-offset search over
    every env at once finds them, which the impact rounds depend on."""
    num_envs, num_vehicles = x.shape
    reach = 0.0
    for e in range(num_envs):
        for v in range(num_vehicles):
            reach = max(reach, reach_of[e, v])
    reach *= 2.0
    found = np.empty((4 * num_envs * num_vehicles + 16, 5), dtype=np.int64)
    count = 0
    for e in range(num_envs):
        for p in range(num_vehicles):
            a = order[e, p]
            if not present[e, a]:
                break  # absent vehicles sort last
            for q in range(p + 1, num_vehicles):
                b = order[e, q]
                if not present[e, b]:
                    break
                dx = x[e, a] - x[e, b]  # >= 0: sorted front to back
                if dx > reach:
                    break  # every later one is farther still
                if not (moving[e, a] or moving[e, b]) or dx > reach_of[e, a] + reach_of[e, b]:
                    continue
                i, j = min(a, b), max(a, b)
                dxc = x[e, j] - x[e, i]
                dyc = y[e, j] - y[e, i]
                both = reach_of[e, i] + reach_of[e, j]
                if dxc * dxc + dyc * dyc > both * both:
                    continue
                if count == found.shape[0]:
                    found = _grown(found, count)
                found[count, 0] = q - p
                found[count, 1] = e
                found[count, 2] = p
                found[count, 3] = i
                found[count, 4] = j
                count += 1
    found = found[:count]
    # by offset, then env, then slot (each key below the next's stride)
    key = (found[:, 0] * num_envs + found[:, 1]) * num_vehicles + found[:, 2]
    return found[np.argsort(key, kind="mergesort")]


@njit(cache=True)
def swept_overlaps(pairs, x1, y1, h1, x0, y0, h0, length, width):
    """For candidate pairs (rows ``(.., e, .., i, j)`` of :func:`broad_phase`): whether
    the boxes touch at the end of the move from (x0, y0, h0) to (x1, y1, h1) or at any
    of the samples along it, and whether they touch at the end.

    Samples: enough that no corner moves relative to the other box by more than half
    the narrower width between two of them (translation plus each box's rotation
    about its centre), at most MAX_SWEEP_SAMPLES."""
    n = pairs.shape[0]
    hit = np.zeros(n, dtype=np.bool_)
    at_end = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        e, i, j = pairs[k, 1], pairs[k, 3], pairs[k, 4]
        if _overlap_at(e, i, j, 1.0, x1, y1, h1, x0, y0, h0, length, width):
            hit[k] = at_end[k] = True
            continue
        rel_x = (x1[e, j] - x0[e, j]) - (x1[e, i] - x0[e, i])
        rel_y = (y1[e, j] - y0[e, j]) - (y1[e, i] - y0[e, i])
        corner_i = 0.5 * math.sqrt(length[e, i] * length[e, i] + width[e, i] * width[e, i])
        corner_j = 0.5 * math.sqrt(length[e, j] * length[e, j] + width[e, j] * width[e, j])
        sweep = (
            math.sqrt(rel_x * rel_x + rel_y * rel_y)
            + abs(h1[e, i] - h0[e, i]) * corner_i
            + abs(h1[e, j] - h0[e, j]) * corner_j
        )
        narrow = 0.5 * min(width[e, i], width[e, j])
        samples = min(max(math.ceil(sweep / narrow), 1), MAX_SWEEP_SAMPLES)
        for s in range(1, samples):
            if _overlap_at(e, i, j, s / samples, x1, y1, h1, x0, y0, h0, length, width):
                hit[k] = True
                break
    return hit, at_end


@njit(cache=True)
def candidates(x, y, heading, x0, y0, h0, length, width, present, order, everyone_moved):
    """Which boxes moved from (x0, y0, h0) to (x, y, heading), and the
    :func:`broad_phase` rows of that move (reach: bounding radius plus the distance
    moved along x and y). ``everyone_moved``: count every box as moved (a fresh
    state, tested where it stands: pass its pose as the start)."""
    num_envs, num_vehicles = x.shape
    moving = np.empty((num_envs, num_vehicles), np.bool_)
    reach_of = np.empty((num_envs, num_vehicles))
    for e in range(num_envs):
        for v in range(num_vehicles):
            moving[e, v] = everyone_moved or (
                x[e, v] != x0[e, v] or y[e, v] != y0[e, v] or heading[e, v] != h0[e, v]
            )
            radius = 0.5 * math.sqrt(length[e, v] * length[e, v] + width[e, v] * width[e, v])
            reach_of[e, v] = radius + abs(x[e, v] - x0[e, v]) + abs(y[e, v] - y0[e, v])
    return broad_phase(x, y, present, reach_of, moving, order), moving


@njit(cache=True)
def new_contacts(
    x, y, heading, x0, y0, h0, length, width, present, order, in_contact, everyone_moved
):
    """The collision test of one move (:func:`candidates`, :func:`swept_overlaps`),
    with the contact memory ``in_contact`` (E, V, V) updated in place: pairs in which a
    box moved are forgotten, then those touching at the end are set. Returns the new
    contacts (touching during the move, not in contact before) as rows (env, i, j),
    i < j, in :func:`broad_phase` order."""
    num_envs, num_vehicles = x.shape
    pairs, moving = candidates(
        x, y, heading, x0, y0, h0, length, width, present, order, everyone_moved
    )
    hit, at_end = swept_overlaps(pairs, x, y, heading, x0, y0, h0, length, width)
    new = np.zeros(pairs.shape[0], np.bool_)
    for k in range(pairs.shape[0]):
        if hit[k]:
            new[k] = not in_contact[pairs[k, 1], pairs[k, 3], pairs[k, 4]]
    for e in range(num_envs):
        for a in range(num_vehicles):
            if moving[e, a]:
                for b in range(num_vehicles):
                    in_contact[e, a, b] = False
                    in_contact[e, b, a] = False
    for k in range(pairs.shape[0]):
        if at_end[k]:
            e, i, j = pairs[k, 1], pairs[k, 3], pairs[k, 4]
            in_contact[e, i, j] = True
            in_contact[e, j, i] = True
    rows = pairs[new]
    out = np.empty((rows.shape[0], 3), np.int64)
    out[:, 0] = rows[:, 1]
    out[:, 1] = rows[:, 3]
    out[:, 2] = rows[:, 4]
    return out


# -- observation --------------------------------------------------------------------
