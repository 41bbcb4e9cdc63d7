"""Oriented-rectangle overlap (``safeplan.sim.geometry``) against shapely.

The contract: ``rectangles_overlap(a, b)`` says whether the two *closed* rectangles
share a point, as ``shapely``'s ``intersects`` would; touching counts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from safeplan.sim.geometry import box_corners, rectangles_overlap

N_PER_KIND = 2000  # random pairs per placement kind (far, overlapping, near-touching)
APART_M = 1e-6  # "moved apart" distance for the exact touching cases


# -- helpers ----------------------------------------------------------------------


def polygons(boxes: np.ndarray) -> np.ndarray:
    """shapely polygons of boxes (..., 5), built from ``box_corners``."""
    corners = box_corners(boxes[..., 0], boxes[..., 1], boxes[..., 2], boxes[..., 3], boxes[..., 4])
    return shapely.polygons(corners)


def shapely_intersects(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return shapely.intersects(polygons(a), polygons(b))


def random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    """n boxes (n, 5) near the origin, of car-to-truck sizes; a quarter of them at a
    heading that is an exact multiple of pi/2 (the axis-aligned special cases)."""
    heading = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    aligned = rng.random(n) < 0.25
    heading[aligned] = rng.integers(-4, 5, aligned.sum()) * (np.pi / 2)
    return np.column_stack(
        [
            rng.uniform(-5.0, 5.0, n),
            rng.uniform(-5.0, 5.0, n),
            heading,
            rng.uniform(0.5, 12.0, n),
            rng.uniform(0.3, 3.0, n),
        ]
    )


def placed_at(a: np.ndarray, b: np.ndarray, direction: np.ndarray, distance: np.ndarray):
    """Copy of ``b`` with its centre ``distance`` from a's centre along unit ``direction``."""
    out = b.copy()
    out[:, 0] = a[:, 0] + distance * direction[:, 0]
    out[:, 1] = a[:, 1] + distance * direction[:, 1]
    return out


def touching_distance(a: np.ndarray, b: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Centre distance along ``direction`` at which b just touches a, by bisection on
    shapely's predicate (independent of the SAT code under test); accurate to ~1e-12 m."""
    lo = np.zeros(len(a))  # intersecting (same centre)
    hi = 0.5 * (np.hypot(a[:, 3], a[:, 4]) + np.hypot(b[:, 3], b[:, 4])) + 1.0  # disjoint
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        hit = shapely_intersects(a, placed_at(a, b, direction, mid))
        lo = np.where(hit, mid, lo)
        hi = np.where(hit, hi, mid)
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def random_pairs():
    """(a, b, kind) with kind 0 = far, 1 = overlapping, 2 = near-touching."""
    rng = np.random.default_rng(20240611)
    a = random_boxes(rng, 3 * N_PER_KIND)
    b = random_boxes(rng, 3 * N_PER_KIND)
    angle = rng.uniform(0, 2 * np.pi, 3 * N_PER_KIND)
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    kind = np.repeat([0, 1, 2], N_PER_KIND)
    far, over, near = (kind == k for k in range(3))

    # far: centre distance between ~0.5x and 3x the sum of half-diagonals, so
    # some still overlap (long thin boxes) and most do not
    reach = 0.5 * (np.hypot(a[:, 3], a[:, 4]) + np.hypot(b[:, 3], b[:, 4]))
    b[far] = placed_at(
        a[far], b[far], direction[far], reach[far] * rng.uniform(0.5, 3.0, far.sum())
    )
    # overlapping: centres close together
    b[over] = placed_at(a[over], b[over], direction[over], rng.uniform(0, 1.0, over.sum()))
    # near-touching: 1e-6 .. 1e-2 m inside or outside the exact touching distance,
    # far enough from it (>> 1e-7 m) that shapely's answer is not a rounding artefact
    touch = touching_distance(a[near], b[near], direction[near])
    offset = rng.choice([-1.0, 1.0], near.sum()) * 10.0 ** rng.uniform(-6, -2, near.sum())
    b[near] = placed_at(a[near], b[near], direction[near], touch + offset)
    return a, b, kind


# -- agreement with shapely ----------------------------------------------------------


def test_random_pairs_agree_with_shapely(random_pairs):
    a, b, kind = random_pairs
    got = rectangles_overlap(a, b)
    expected = shapely_intersects(a, b)
    assert got.dtype == bool and got.shape == (len(a),)
    bad = np.flatnonzero(got != expected)
    assert bad.size == 0, (
        f"{bad.size} disagreements with shapely; first: a={a[bad[0]].tolist()}, "
        f"b={b[bad[0]].tolist()}, got {got[bad[0]]}, shapely {expected[bad[0]]}"
    )
    # the sample is what it claims: far pairs mostly apart, close ones mostly
    # overlapping, near-touching ones split about evenly (each kind has both answers)
    share = [expected[kind == k].mean() for k in range(3)]
    assert 0.02 < share[0] < 0.3, share
    assert 0.7 < share[1] < 1.0, share
    assert 0.4 < share[2] < 0.6, share


def test_symmetric_on_random_pairs(random_pairs):
    a, b, _ = random_pairs
    np.testing.assert_array_equal(rectangles_overlap(a, b), rectangles_overlap(b, a))


# -- exactly touching -----------------------------------------------------------------

# A: 4 m x 2 m at the origin (half extents 2 and 1). Each case: (b touching A, unit
# direction along which moving b by APART_M separates them).
A = np.array([0.0, 0.0, 0.0, 4.0, 2.0])


def _vertex_on_flat_edge_45deg() -> tuple[np.ndarray, np.ndarray]:
    """(a, b): b is a 2 m square turned 45 degrees standing on one vertex on the top
    edge of a (4 m x 2 m, axis-aligned).

    b's lowest corner as box_corners computes it is y - sin - cos, which need not be
    a round number; a is then placed so that its top edge is exactly that y, so the
    polygons shapely sees touch exactly in floating point too."""
    heading = np.pi / 4
    b = np.array([0.3, 1.0 + math.sin(heading) + math.cos(heading), heading, 2.0, 2.0])
    low = box_corners(*b)[:, 1].min()
    a = np.array([0.0, low - 1.0, 0.0, 4.0, 2.0])
    assert box_corners(*a)[:, 1].max() == low  # exactly touching, as promised
    return a, b


TOUCHING = {
    "side by side along x": (np.array([3.5, 0.4, 0.0, 3.0, 2.0]), (1.0, 0.0)),
    "side by side along -x": (np.array([-3.5, -0.4, 0.0, 3.0, 2.0]), (-1.0, 0.0)),
    "side by side along y": (np.array([0.5, 1.75, 0.0, 3.0, 1.5]), (0.0, 1.0)),
    "side by side along -y": (np.array([-1.0, -1.75, 0.0, 3.0, 1.5]), (0.0, -1.0)),
    "corner to corner": (np.array([3.5, 1.75, 0.0, 3.0, 1.5]), (1.0, 0.0)),
    "corner to corner, diagonal": (np.array([-3.5, -1.75, 0.0, 3.0, 1.5]), (-0.6, -0.8)),
    # b turned a quarter turn: its half extent along x is half its width (0.5)
    "b rotated pi/2 along x": (np.array([2.5, 0.0, np.pi / 2, 3.0, 1.0]), (1.0, 0.0)),
    "b rotated pi/2 along y": (np.array([0.0, 2.5, np.pi / 2, 3.0, 1.0]), (0.0, 1.0)),
    "b rotated -pi/2 along y": (np.array([1.2, -2.5, -np.pi / 2, 3.0, 1.0]), (0.0, -1.0)),
    "b rotated pi along x": (np.array([3.5, 0.0, np.pi, 3.0, 2.0]), (1.0, 0.0)),
    "b rotated pi along y": (np.array([0.0, 1.75, np.pi, 3.0, 1.5]), (0.0, 1.0)),
}

# the same cases with A itself turned: A at heading pi/2 is 2 m along x and 4 m along y,
# so b is placed as in the mirrored case (x <-> y)
A_TURNED = np.array([0.0, 0.0, np.pi / 2, 4.0, 2.0])
TOUCHING_A_TURNED = {
    "a rotated pi/2, b along x": (np.array([2.5, 0.3, 0.0, 3.0, 2.0]), (1.0, 0.0)),
    "a rotated pi/2, b along y": (np.array([0.2, 2.75, 0.0, 3.0, 1.5]), (0.0, 1.0)),
}

A_FLAT, B_VERTEX = _vertex_on_flat_edge_45deg()
CASES = [
    *((A, *v, k) for k, v in TOUCHING.items()),
    *((A_TURNED, *v, k) for k, v in TOUCHING_A_TURNED.items()),
    (A_FLAT, B_VERTEX, (0.0, 1.0), "b rotated 45 deg, vertex on a's edge"),
]


@pytest.mark.parametrize(("a", "b", "direction", "name"), CASES, ids=[c[3] for c in CASES])
def test_exact_touching_counts_and_apart_does_not(a, b, direction, name):
    apart = b.copy()
    apart[0] += APART_M * direction[0]
    apart[1] += APART_M * direction[1]
    # shapely agrees on the reference answers (so the cases are what they claim)
    assert shapely_intersects(a, b), name
    assert not shapely_intersects(a, apart), name
    assert rectangles_overlap(a, b)
    assert rectangles_overlap(b, a)
    assert not rectangles_overlap(a, apart)
    assert not rectangles_overlap(apart, a)


@pytest.mark.parametrize("contact", ["end to end", "side by side"])
def test_touching_at_any_common_heading(contact):
    """Pairs of boxes at one arbitrary common heading, touching along a full edge:
    exact in real numbers, off by rounding in floating point, so only the SAT's
    touching slack makes them count. 1e-6 m apart they must not."""
    rng = np.random.default_rng(7)
    n = 500
    heading = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    a = np.column_stack([rng.uniform(-50, 50, (n, 2)), heading, np.full(n, 4.8), np.full(n, 1.8)])
    b = a.copy()
    if contact == "end to end":  # along the length axis, b 4.2 m long
        b[:, 3] = 4.2
        u = np.column_stack([np.cos(heading), np.sin(heading)])
        distance = 0.5 * (4.8 + 4.2)
    else:  # along the width axis, b 2.2 m wide
        b[:, 4] = 2.2
        u = np.column_stack([-np.sin(heading), np.cos(heading)])
        distance = 0.5 * (1.8 + 2.2)
    b[:, :2] = a[:, :2] + distance * u
    apart = b.copy()
    apart[:, :2] += APART_M * u
    assert np.all(shapely.distance(polygons(a), polygons(b)) < 1e-12)  # touching indeed
    assert not shapely_intersects(a, apart).any()
    assert rectangles_overlap(a, b).all()
    assert rectangles_overlap(b, a).all()
    assert not rectangles_overlap(a, apart).any()


def test_containment_counts_as_overlap():
    """A box entirely inside another shares points with it although no edges meet."""
    outer = np.array([0.0, 0.0, 0.4, 10.0, 6.0])
    inner = np.array([0.5, -0.2, 1.3, 1.0, 0.5])
    assert shapely_intersects(outer, inner)
    assert rectangles_overlap(outer, inner) and rectangles_overlap(inner, outer)


# -- shapes -------------------------------------------------------------------------


def test_broadcast_many_against_one(random_pairs):
    a, b, _ = random_pairs
    one = b[7]
    got = rectangles_overlap(a, one)
    assert got.shape == (len(a),)
    np.testing.assert_array_equal(got, rectangles_overlap(a, np.broadcast_to(one, a.shape)))
    np.testing.assert_array_equal(got, shapely_intersects(a, np.broadcast_to(one, a.shape)))


def test_broadcast_2x3_against_3(random_pairs):
    a, b, _ = random_pairs
    grid = a[:6].reshape(2, 3, 5)
    row = b[:3]
    got = rectangles_overlap(grid, row)
    assert got.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            assert got[i, j] == rectangles_overlap(grid[i, j], row[j])
            assert got[i, j] == shapely_intersects(grid[i, j], row[j])


def test_single_pair_gives_a_scalar_bool():
    got = rectangles_overlap(A, A)
    assert got.shape == () and got.dtype == bool and bool(got)


@pytest.mark.parametrize(
    ("shape_a", "shape_b"), [((4,), (5,)), ((5,), (6,)), ((3, 4), (3, 5)), ((2, 5), (2, 3))]
)
def test_bad_last_axis_raises(shape_a, shape_b):
    with pytest.raises(ValueError, match="size 5"):
        rectangles_overlap(np.zeros(shape_a), np.zeros(shape_b))
