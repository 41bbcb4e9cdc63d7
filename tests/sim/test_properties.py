"""Invariants of the simulator under random scenarios and random (also wild) actions.

- every float in the state stays finite;
- boxes only overlap after an impact between them was recorded;
- plastic impacts conserve momentum, with the documented delta-v;
- collision detection does not depend on which slot holds which vehicle;
- no tunnelling: fast cars that pass through (or jump past) each other in one step
  still register the impact;
- a batch of env copies evolves exactly like the copies run one at a time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from safeplan.sim import (
    SCENARIO_NAMES,
    RoadParams,
    SimParams,
    SimState,
    Simulator,
    empty_state,
    make_scenario,
    rectangles_overlap,
    refresh_surroundings,
    step,
)
from safeplan.sim.collisions import ImpactEvents, Pose, overlapping_pairs, resolve_collisions
from safeplan.sim.road import lane_center_y

PARAMS = SimParams()
LANE_Y = float(lane_center_y(1, PARAMS.road))
CAR_LENGTH = PARAMS.vehicle.length_m
CAR_WIDTH = PARAMS.vehicle.width_m

# hypothesis budget: each episode example runs 60-150 steps of about 1 ms
EPISODES = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
QUICK = settings(max_examples=150, deadline=None)


# -- random episodes ------------------------------------------------------------------

SHORT_ROAD_M = 300.0  # front cars reach the end (and leave) within an episode


@dataclass(frozen=True)
class Episode:
    """A scenario configuration plus a reproducible stream of AV actions."""

    name: str
    n_cvs: int | tuple[int, int]  # a range: each env copy draws its count (others invalid)
    n_avs: int
    seed: int
    gap: float | None  # None: the scenario's default gaps
    speed: float | None  # None: the scenario's default speed range
    road_m: float  # road length; on the shorter road the front cars arrive (leave)
    cv_model: str  # car following of the CVs: "ovm" or "idm"
    substeps: int  # physics sub-steps per step
    steps: int
    bias: tuple[float, float, float]  # mean [steer, throttle, brake], may be out of the box
    noise: float
    noise_seed: int

    def simulator(self, num_envs: int = 1, seed: int | None = None) -> Simulator:
        fields = {"n_cvs": self.n_cvs, "n_avs": self.n_avs}
        if self.gap is not None:
            fields["gap"] = self.gap
        if self.speed is not None:
            fields["speed"] = self.speed
        # just long enough for the worst-case layout, so the front cars soon arrive
        need = make_scenario(self.name, **fields).worst_case_length_m(SimParams())
        return Simulator(
            self.name,
            num_envs=num_envs,
            params=SimParams(
                road=RoadParams(length_m=max(self.road_m, need + 1.0)),
                cv_model=self.cv_model,
                substeps=self.substeps,
            ),
            seed=self.seed if seed is None else seed,
            **fields,
        )

    def actions(self, num_envs: int = 1) -> np.ndarray:
        """(steps, num_envs, n_avs, 3); about 5% of the entries are wild but finite."""
        rng = np.random.default_rng(self.noise_seed)
        shape = (self.steps, num_envs, self.n_avs, 3)
        act = np.asarray(self.bias) + self.noise * rng.standard_normal(shape)
        wild = rng.random(shape) < 0.05
        act[wild] = rng.choice([-1e300, -1e6, -3.0, 3.0, 1e6, 1e300], int(wild.sum()))
        return act


@st.composite
def episodes(draw, min_steps: int = 60, max_steps: int = 150) -> Episode:
    road_m = draw(st.sampled_from([PARAMS.road.length_m, SHORT_ROAD_M]))
    short = road_m == SHORT_ROAD_M  # then gaps and speeds such that every layout fits
    # small gaps make crashes (and so the impact code paths) common
    gap = draw(st.floats(0.5, 8.0) if short else st.one_of(st.none(), st.floats(0.5, 50.0)))
    speed = draw(st.one_of(st.none(), st.floats(0.0, 40.0 if short else 70.0)))
    n_cvs = draw(st.integers(1, 6))
    if draw(st.booleans()):
        n_cvs = (draw(st.integers(1, n_cvs)), n_cvs)
    return Episode(
        name=draw(st.sampled_from(SCENARIO_NAMES)),
        n_cvs=n_cvs,
        n_avs=draw(st.integers(0, 3)),
        seed=draw(st.integers(0, 10_000)),
        gap=gap,
        speed=speed,
        road_m=road_m,
        cv_model=draw(st.sampled_from(["ovm", "idm"])),
        substeps=draw(st.sampled_from([1, 1, 2])),
        steps=draw(st.integers(min_steps, max_steps)),
        bias=(
            draw(st.floats(-1.5, 1.5)),
            draw(st.floats(-0.5, 1.5)),
            draw(st.floats(-0.5, 1.5)),
        ),
        noise=draw(st.sampled_from([0.0, 0.3, 1.0])),
        noise_seed=draw(st.integers(0, 2**32 - 1)),
    )


# -- helpers -------------------------------------------------------------------------


def boxes(state: SimState) -> np.ndarray:
    """(E, V, 5) boxes for rectangles_overlap."""
    return np.stack(
        [state.x_m, state.y_m, state.heading_rad, state.length_m, state.width_m], axis=-1
    )


def overlapping_now(state: SimState) -> set[tuple[int, int, int]]:
    """(env, i, j), i < j, of present vehicles whose boxes overlap now (all pairs)."""
    b = boxes(state)
    hit = rectangles_overlap(b[:, :, None, :], b[:, None, :, :])
    present = state.present
    hit &= present[:, :, None] & present[:, None, :]
    hit &= np.triu(np.ones((state.num_vehicles,) * 2, dtype=bool), k=1)
    return {(int(e), int(i), int(j)) for e, i, j in zip(*np.nonzero(hit), strict=True)}


def event_pairs(events: ImpactEvents) -> set[tuple[int, int, int]]:
    return {
        (int(e), int(a), int(b))
        for e, a, b in zip(events.env, events.vehicle_a, events.vehicle_b, strict=True)
    }


def momentum(state: SimState) -> tuple[float, float]:
    return float(np.sum(state.mass_kg * state.vx_mps)), float(np.sum(state.mass_kg * state.vy_mps))


def hand_state(cars: list[dict], n_avs: int = 0) -> SimState:
    """One env holding ``cars`` in slot order (the last ``n_avs`` are AVs). Keys: x, y,
    heading, speed, course (default heading), mass, length, width, desired, crashed;
    missing ones keep the defaults of ``empty_state``. Velocity follows speed and course."""
    state = empty_state(1, len(cars), n_avs, PARAMS)
    for k, car in enumerate(cars):
        heading = car.get("heading", 0.0)
        course = car.get("course", heading)
        speed = car.get("speed", 0.0)
        state.x_m[0, k] = car.get("x", 0.0)
        state.y_m[0, k] = car.get("y", LANE_Y)
        state.heading_rad[0, k] = heading
        state.course_rad[0, k] = course
        state.speed_mps[0, k] = speed
        state.vx_mps[0, k] = speed * math.cos(course)
        state.vy_mps[0, k] = speed * math.sin(course)
        state.mass_kg[0, k] = car.get("mass", state.mass_kg[0, k])
        state.length_m[0, k] = car.get("length", state.length_m[0, k])
        state.width_m[0, k] = car.get("width", state.width_m[0, k])
        state.desired_speed_mps[0, k] = car.get("desired", speed)
        state.crashed[0, k] = car.get("crashed", False)
    return state


def stepped_state(cars: list[dict], n_avs: int = 0) -> SimState:
    """``hand_state`` ready for ``step``: surroundings (leaders, ...) refreshed."""
    state = hand_state(cars, n_avs)
    refresh_surroundings(state, PARAMS)
    return state


def no_action(state: SimState) -> np.ndarray:
    return np.zeros((state.num_envs, state.n_avs, 3))


# -- finiteness ------------------------------------------------------------------------


def assert_all_finite(state: SimState, when: str) -> None:
    for name, value in state.float_fields().items():
        bad = ~np.isfinite(value)
        assert not bad.any(), f"{when}: {name} not finite at {np.argwhere(bad)[:3].tolist()}"


@EPISODES
@given(episodes())
def test_state_stays_finite(ep: Episode):
    sim = ep.simulator()
    assert_all_finite(sim.state, "after reset")
    for k, action in enumerate(ep.actions()):
        sim.step(action)
        assert_all_finite(sim.state, f"after step {k + 1}")


# -- overlap only after an impact --------------------------------------------------------


def check_impact_bookkeeping(state: SimState, events: ImpactEvents, counts: np.ndarray) -> None:
    """Events name a lower and a higher slot of valid vehicles, both crashed; the
    per-env impact counter matches the events seen so far (``counts``, updated)."""
    assert np.all(events.vehicle_a < events.vehicle_b)
    assert np.all(state.valid[events.env, events.vehicle_a])
    assert np.all(state.valid[events.env, events.vehicle_b])
    assert np.all(state.crashed[events.env, events.vehicle_a])
    assert np.all(state.crashed[events.env, events.vehicle_b])
    np.add.at(counts, events.env, 1)
    np.testing.assert_array_equal(state.impact_count, counts)


def run_checking_overlaps(sim: Simulator, actions: np.ndarray) -> int:
    """Step through ``actions`` asserting that every pair of present boxes overlapping
    at the end of a step had an impact recorded at some step so far. Returns the
    number of step ends at which some boxes overlapped."""
    impacted: set[tuple[int, int, int]] = set()
    counts = np.zeros(sim.num_envs, dtype=np.int64)
    steps_with_overlap = 0
    for k, action in enumerate(actions):
        events = sim.step(action)
        check_impact_bookkeeping(sim.state, events, counts)
        impacted |= event_pairs(events)
        overlapping = overlapping_now(sim.state)
        unrecorded = overlapping - impacted
        assert not unrecorded, f"step {k + 1}: boxes overlap without an impact: {unrecorded}"
        steps_with_overlap += bool(overlapping)
    return steps_with_overlap


@EPISODES
@given(episodes())
def test_boxes_overlap_only_after_a_recorded_impact(ep: Episode):
    run_checking_overlaps(ep.simulator(), ep.actions())


def test_overlap_check_sees_crashes():
    """The property above is not vacuous: AVs at full throttle into a braking
    platoon crash, and their boxes stay overlapping (plastic impact) afterwards."""
    sim = Simulator("sudden-slowdown", num_envs=2, seed=3, n_cvs=3, n_avs=2, gap=6.0)
    actions = np.broadcast_to([0.0, 1.0, 0.0], (80, 2, 2, 3))
    assert run_checking_overlaps(sim, actions) > 10
    assert sim.state.impact_count.sum() > 0


# -- momentum -------------------------------------------------------------------------

masses = st.floats(50.0, 60_000.0)
velocity = st.floats(-70.0, 70.0)


def assert_momentum_equal(before: tuple[float, float], after: tuple[float, float], scale: float):
    """Equal to rtol 1e-12 (with an absolute floor of 1e-12 of the total |m v|, for
    momenta that cancel to about zero)."""
    for p0, p1 in zip(before, after, strict=True):
        assert np.isclose(p1, p0, rtol=1e-12, atol=1e-12 * scale), (before, after)


@QUICK
@given(
    m=st.tuples(masses, masses),
    vx=st.tuples(velocity, velocity),
    vy=st.tuples(velocity, velocity),
    offset=st.tuples(st.floats(-4.0, 4.0), st.floats(-1.5, 1.5), st.floats(-0.5, 0.5)),
)
def test_plastic_impact_conserves_momentum(m, vx, vy, offset):
    # two overlapping boxes (centres at most 4 m / 1.5 m apart, slightly turned)
    cars = [
        {"x": 100.0, "mass": m[0]},
        {"x": 100.0 + offset[0], "y": LANE_Y + offset[1], "heading": offset[2], "mass": m[1]},
    ]
    state = hand_state(cars)
    # at the far corners of that range the boxes do not touch (4 m ahead, 1.5 m across,
    # turned 0.5 rad: 0.39 m apart); those examples test nothing here
    boxes = np.stack([state.x_m, state.y_m, state.heading_rad, state.length_m, state.width_m], -1)
    assume(bool(rectangles_overlap(boxes[0, 0], boxes[0, 1])))
    state.vx_mps[0] = vx
    state.vy_mps[0] = vy
    state.speed_mps[0] = np.hypot(vx, vy)
    p_before = momentum(state)
    scale = float(np.sum(state.mass_kg * np.hypot(state.vx_mps, state.vy_mps))) + 1.0

    events = resolve_collisions(state, np.array([2.5]))

    assert len(events) == 1
    assert (events.vehicle_a[0], events.vehicle_b[0]) == (0, 1)
    assert_momentum_equal(p_before, momentum(state), scale)
    closing = math.hypot(vx[0] - vx[1], vy[0] - vy[1])
    total = m[0] + m[1]
    assert np.isclose(events.closing_speed_mps[0], closing, rtol=1e-12, atol=1e-12)
    assert np.isclose(events.delta_v_a_mps[0], m[1] / total * closing, rtol=1e-12, atol=1e-12)
    assert np.isclose(events.delta_v_b_mps[0], m[0] / total * closing, rtol=1e-12, atol=1e-12)
    # plastic: one common velocity afterwards; both crashed at this time
    assert state.vx_mps[0, 0] == state.vx_mps[0, 1] and state.vy_mps[0, 0] == state.vy_mps[0, 1]
    assert state.crashed[0].all()
    np.testing.assert_array_equal(state.crash_time_s[0], [2.5, 2.5])
    np.testing.assert_array_equal(state.n_impacts[0], [1, 1])
    np.testing.assert_array_equal(
        state.delta_v_mps[0], [events.delta_v_a_mps[0], events.delta_v_b_mps[0]]
    )
    assert state.impact_count[0] == 1


@QUICK
@given(
    n=st.integers(3, 5),
    m=st.lists(masses, min_size=5, max_size=5),
    vx=st.lists(velocity, min_size=5, max_size=5),
    vy=st.lists(velocity, min_size=5, max_size=5),
)
def test_pile_up_conserves_momentum(n, m, vx, vy):
    """n boxes on one spot: every pair is a new contact, resolved pair by pair."""
    state = hand_state([{"x": 100.0 + 0.3 * k, "mass": m[k]} for k in range(n)])
    state.vx_mps[0] = vx[:n]
    state.vy_mps[0] = vy[:n]
    p_before = momentum(state)
    scale = float(np.sum(state.mass_kg * np.hypot(state.vx_mps, state.vy_mps))) + 1.0

    events = resolve_collisions(state, np.array([1.0]))

    assert event_pairs(events) == {(0, i, j) for i in range(n) for j in range(i + 1, n)}
    assert_momentum_equal(p_before, momentum(state), 10 * scale)
    assert state.crashed[0].all()
    np.testing.assert_array_equal(state.n_impacts[0], n - 1)


@pytest.mark.parametrize(("av_speed", "gap"), [(20.0, 1.0), (45.0, 0.5), (60.0, 3.0)])
def test_momentum_conserved_in_a_stepped_impact(av_speed, gap):
    """Through ``step``: an AV runs into a stopped CV. Momentum right after the step
    equals the momentum the same two cars have after the same step when the CV
    stands one lane over (same motion and braking, no impact): the impact itself
    adds nothing."""
    cv_x = 200.0

    def cars(cv_y):
        return [
            {"x": cv_x, "y": cv_y, "mass": 1800.0},
            {"x": cv_x - CAR_LENGTH - gap, "speed": av_speed, "mass": 1300.0},
        ]

    hit = stepped_state(cars(LANE_Y), n_avs=1)
    miss = stepped_state(cars(LANE_Y + PARAMS.road.lane_width_m), n_avs=1)
    action = np.array([[[0.0, 0.4, 0.0]]])
    events_hit = step(hit, action, PARAMS)
    events_miss = step(miss, action, PARAMS)

    assert len(events_hit) == 1 and len(events_miss) == 0
    scale = 1300.0 * av_speed
    assert_momentum_equal(momentum(miss), momentum(hit), scale)
    assert hit.vx_mps[0, 0] == hit.vx_mps[0, 1]  # plastic: common velocity
    assert np.isclose(events_hit.closing_speed_mps[0], miss.vx_mps[0, 1], rtol=1e-12)
    # they now slide together to a stop, in contact all along: one impact, not one a step
    for _ in range(40):
        assert len(step(hit, action, PARAMS)) == 0
        assert overlapping_now(hit) == {(0, 0, 1)}
    np.testing.assert_array_equal(hit.n_impacts[0], [1, 1])
    assert hit.impact_count[0] == 1 and hit.speed_mps[0].max() == 0.0


# -- symmetry under slot swaps --------------------------------------------------------

coordinate = st.floats(-6.0, 6.0)
turn = st.floats(-math.pi, math.pi)


@st.composite
def moving_cars(draw, n: int):
    """n cars (dicts for hand_state) near one spot, each with a start pose
    (x0, y0, h0) for a swept move to its (x, y, heading); about half do not move."""
    cars = []
    for _ in range(n):
        x0, y0, h0 = 100.0 + draw(coordinate), LANE_Y + draw(coordinate), draw(turn)
        if draw(st.booleans()):
            dx, dy, dh = draw(st.floats(-15.0, 15.0)), draw(coordinate), draw(turn)
        else:
            dx, dy, dh = 0.0, 0.0, 0.0
        car = {"x0": x0, "y0": y0, "h0": h0, "x": x0 + dx, "y": y0 + dy, "heading": h0 + dh}
        car["speed"], car["course"] = draw(st.floats(0.0, 70.0)), draw(turn)
        car["mass"] = draw(masses)
        car["length"], car["width"] = draw(st.floats(3.0, 12.0)), draw(st.floats(1.5, 2.6))
        cars.append(car)
    return cars


def start_pose(cars: list[dict]) -> Pose:
    return Pose(
        np.array([[c["x0"] for c in cars]]),
        np.array([[c["y0"] for c in cars]]),
        np.array([[c["h0"] for c in cars]]),
    )


@QUICK
@given(cars=moving_cars(2))
def test_impact_same_when_slots_swapped(cars):
    state = hand_state(cars)
    swapped = hand_state(cars[::-1])
    time = np.array([4.0])
    events = resolve_collisions(state, time, start_pose(cars))
    events_sw = resolve_collisions(swapped, time, start_pose(cars[::-1]))

    assert len(events) == len(events_sw)
    if len(events):
        assert (events.vehicle_a[0], events.vehicle_b[0]) == (0, 1)
        assert (events_sw.vehicle_a[0], events_sw.vehicle_b[0]) == (0, 1)
        assert events.closing_speed_mps[0] == events_sw.closing_speed_mps[0]
        assert events.delta_v_a_mps[0] == events_sw.delta_v_b_mps[0]
        assert events.delta_v_b_mps[0] == events_sw.delta_v_a_mps[0]
    for name in ("vx_mps", "vy_mps", "speed_mps", "course_rad", "crashed", "delta_v_mps"):
        np.testing.assert_array_equal(getattr(state, name), getattr(swapped, name)[:, ::-1], name)
    np.testing.assert_array_equal(state.in_contact[0], swapped.in_contact[0][::-1, ::-1])


@QUICK
@given(cars=moving_cars(5), perm=st.permutations(range(5)))
def test_detected_pairs_do_not_depend_on_slot_order(cars, perm):
    """The swept overlap test finds the same pairs whatever the slot order."""
    shuffled = [cars[p] for p in perm]
    _, i, j, at_end = overlapping_pairs(hand_state(cars), start_pose(cars))
    _, i2, j2, at_end2 = overlapping_pairs(hand_state(shuffled), start_pose(shuffled))
    found = {(int(a), int(b)): bool(end) for a, b, end in zip(i, j, at_end, strict=True)}
    found_sw = {
        (min(perm[a], perm[b]), max(perm[a], perm[b])): bool(end)
        for a, b, end in zip(i2, j2, at_end2, strict=True)
    }
    assert found == found_sw
    assert len(found) == len(i) and len(found_sw) == len(i2)  # no pair reported twice


@QUICK
@given(
    rear_speed=st.floats(5.0, 70.0),
    front_speed=st.floats(0.0, 30.0),
    gap=st.floats(0.0, 4.0),
    y_offset=st.floats(-1.7, 1.7),
)
def test_stepped_crash_same_when_slots_swapped(rear_speed, front_speed, gap, y_offset):
    """Two CVs, the rear one closing fast: ``step`` gives the same impact and the
    same per-vehicle state whichever slot holds the rear car."""
    rear = {"x": 100.0, "speed": rear_speed, "mass": 1400.0}
    front = {"x": 100.0 + CAR_LENGTH + gap, "y": LANE_Y + y_offset, "speed": front_speed}
    state, swapped = stepped_state([rear, front]), stepped_state([front, rear])
    events = step(state, no_action(state), PARAMS)
    events_sw = step(swapped, no_action(swapped), PARAMS)

    assert len(events) == len(events_sw) <= 1
    if len(events):
        assert events.closing_speed_mps[0] == events_sw.closing_speed_mps[0]
        assert events.delta_v_a_mps[0] == events_sw.delta_v_b_mps[0]
    for name in ("x_m", "y_m", "vx_mps", "vy_mps", "speed_mps", "crashed", "gap_m", "ttc_s"):
        np.testing.assert_array_equal(getattr(state, name), getattr(swapped, name)[:, ::-1], name)


# -- no tunnelling ------------------------------------------------------------------

# Two cars for hand_state: slot 0 a CV, slot 1 an AV (its action: coast).
FRONT_X = 300.0


def rear_end(av_speed: float, gap: float):
    """AV at av_speed, its front bumper ``gap`` behind a stopped CV."""
    return [{"x": FRONT_X}, {"x": FRONT_X - CAR_LENGTH - gap, "speed": av_speed}]


def head_on(speed_each: float, gap: float):
    """CV at speed_each, the AV facing it (heading pi) at speed_each, bumpers ``gap`` apart."""
    return [
        {"x": FRONT_X, "speed": speed_each},
        {"x": FRONT_X + CAR_LENGTH + gap, "speed": speed_each, "heading": math.pi},
    ]


def crossing(av_speed: float, gap: float):
    """AV heading across the road (pi/2), ``gap`` below the side of a stopped CV."""
    below = LANE_Y - 0.5 * CAR_WIDTH - 0.5 * CAR_LENGTH - gap
    return [{"x": FRONT_X}, {"x": FRONT_X, "y": below, "speed": av_speed, "heading": math.pi / 2}]


def sideways_slide(speed: float, gap: float):
    """A crashed CV sliding straight across the road (course pi/2, heading 0) at
    ``speed``, its side ``gap`` below the side of a stopped car: the boxes overlap
    only over 1.8 + 1.8 m of the relative motion, the narrowest band there is."""
    below = LANE_Y - CAR_WIDTH - gap
    return [
        {"x": FRONT_X + 1.0, "y": below, "speed": speed, "course": math.pi / 2, "crashed": True},
        {"x": FRONT_X},
    ]


TUNNEL_CASES = {
    # closing at 60 m/s: 6 m of relative motion per step, the boxes end up overlapping
    "rear-end 60 m/s, gap 0.5 m": (rear_end(60.0, 0.5), 60.0, False),
    "rear-end 60 m/s, gap 5.5 m": (rear_end(60.0, 5.5), 60.0, False),
    "head-on 30+30 m/s, gap 1 m": (head_on(30.0, 1.0), 60.0, False),
    "head-on 30+30 m/s, gap 5 m": (head_on(30.0, 5.0), 60.0, False),
    # relative motion per step > sum of lengths + gap: completely past by the step's end
    "rear-end 150 m/s jumps past": (rear_end(150.0, 1.0), 150.0, True),
    "rear-end 400 m/s jumps past": (rear_end(400.0, 1.0), 400.0, True),
    "head-on 80+80 m/s jumps past": (head_on(80.0, 1.0), 160.0, True),
    "crossing 100 m/s jumps past": (crossing(100.0, 1.0), 100.0, True),
    # a 60 m/s slide moves 6 m per step, more than the 3.6 m band plus the gap
    "sliding sideways 60 m/s, gap 1.0 m": (sideways_slide(60.0, 1.0), 60.0, True),
}


@pytest.mark.parametrize(
    ("cars", "closing", "past_at_end"), TUNNEL_CASES.values(), ids=TUNNEL_CASES.keys()
)
def test_fast_impact_is_not_missed(cars, closing, past_at_end):
    state = stepped_state(cars, n_avs=1)
    assert not overlapping_now(state)  # apart at the start
    events = step(state, no_action(state), PARAMS)

    assert event_pairs(events) == {(0, 0, 1)}
    # closing speed of the impact ~ the initial one (the CV may brake a little)
    assert abs(events.closing_speed_mps[0] - closing) < 0.02 * closing
    assert state.crashed[0].all()
    # the jump-past cases really need the swept test: the end poses do not overlap
    assert bool(overlapping_now(state)) != past_at_end


@pytest.mark.parametrize(("speed", "max_gap"), [(60.0, 2.1), (250.0, 21.0)])
def test_sideways_slide_is_caught_at_every_phase(speed, max_gap):
    """Where the samples of the swept test fall relative to the narrow overlap band
    depends on the start gap: one env per gap, from touching to the largest gap
    that still ends the step past the car, and every one must register."""
    gaps = np.linspace(0.0, max_gap, 200)
    state = SimState.concatenate([hand_state(sideways_slide(speed, g), n_avs=1) for g in gaps])
    refresh_surroundings(state, PARAMS)
    events = step(state, no_action(state), PARAMS)
    missed = gaps[np.bincount(events.env, minlength=gaps.size) != 1]
    assert missed.size == 0, f"impact not registered for start gaps {missed.tolist()}"
    assert not overlapping_now(state)  # all of them past by the end


# -- crashed cars slide along their course -------------------------------------------


def assert_velocity_follows_course(state: SimState, which: np.ndarray, when: str) -> None:
    """state.py: vx = speed cos(course), vy = speed sin(course), where ``which``."""
    vx = state.speed_mps * np.cos(state.course_rad)
    vy = state.speed_mps * np.sin(state.course_rad)
    ok = np.isclose(state.vx_mps, vx, rtol=1e-9, atol=1e-9)
    ok &= np.isclose(state.vy_mps, vy, rtol=1e-9, atol=1e-9)
    bad = which & ~ok
    assert not bad.any(), f"{when}: velocity off its course at {np.argwhere(bad)[:3].tolist()}"


# a cut-in CV slowed below LC_MIN_SPEED_MPS mid-change, its lane change held
HELD_CUT_IN = Episode(
    name="mixed", n_cvs=(1, 5), n_avs=1, seed=284, gap=None, speed=0.0, road_m=886.0,
    cv_model="ovm", substeps=1, steps=60, bias=(0.0, 0.0, 0.0), noise=0.0, noise_seed=0,
)  # fmt: skip


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(episodes())
@example(HELD_CUT_IN)
def test_velocity_follows_speed_and_course(ep: Episode):
    sim = ep.simulator()
    for k, action in enumerate(ep.actions()):
        sim.step(action)
        state = sim.state
        assert_velocity_follows_course(state, state.present, f"step {k + 1}")


@pytest.mark.parametrize("heading", [0.0, 0.2])
@pytest.mark.parametrize("is_av", [False, True])
def test_crashed_car_slides_along_its_course(is_av, heading):
    """A wreck pointing (nearly) along the road but sliding straight across it (course
    pi/2, as after a side impact) moves across the road as it brakes, by exactly the
    distance travelled, whatever its heading; AV or CV alike. (A wreck in an AV slot
    must not also move by distance * sin(heading) across the road: docs/decisions.md.)"""
    wreck = {"x": 100.0, "speed": 20.0, "heading": heading, "course": math.pi / 2}
    wreck["crashed"] = True
    state = stepped_state([{"x": 40.0}, wreck], n_avs=int(is_av))
    x0, y0 = state.x_m[0, 1], state.y_m[0, 1]
    step(state, no_action(state), PARAMS)

    speed = 20.0 - PARAMS.crash_decel_mps2 * PARAMS.dt_s
    assert np.isclose(state.speed_mps[0, 1], speed)
    assert np.isclose(state.y_m[0, 1] - y0, 0.5 * (20.0 + speed) * PARAMS.dt_s)
    assert abs(state.x_m[0, 1] - x0) < 1e-9
    assert state.heading_rad[0, 1] == heading  # a wreck does not turn
    assert np.isclose(state.vy_mps[0, 1], speed) and abs(state.vx_mps[0, 1]) < 1e-9


@pytest.mark.parametrize("is_av", [False, True])
def test_wrecks_of_a_side_impact_slide_together(is_av):
    """A wreck sliding sideways at 20 m/s hits a stopped car beside it: after the
    plastic impact both share one velocity and brake alike, so they stay together."""
    slider = {"x": 100.0, "y": LANE_Y - CAR_WIDTH - 0.2, "speed": 20.0, "course": math.pi / 2}
    slider["crashed"] = True
    state = stepped_state([slider, {"x": 100.5}], n_avs=int(is_av))
    assert len(step(state, no_action(state), PARAMS)) == 1
    for k in range(15):
        step(state, no_action(state), PARAMS)
        assert state.vx_mps[0, 0] == state.vx_mps[0, 1], k
        assert state.vy_mps[0, 0] == state.vy_mps[0, 1], k
        assert overlapping_now(state) == {(0, 0, 1)}, k
    assert_velocity_follows_course(state, state.present, "after the slide")


# -- batched == alone -----------------------------------------------------------------

FLAT_INDEX_FIELDS = ("x_order", "leader_flat")  # flat into (E, V): compare modulo V


def assert_env_equal(batched: SimState, e: int, alone: SimState, when: str) -> None:
    v = batched.num_vehicles
    for f in dataclasses.fields(SimState):
        got, want = getattr(batched, f.name)[e], getattr(alone, f.name)[0]
        if f.name in FLAT_INDEX_FIELDS:
            got, want = got % v, want % v
        assert np.array_equal(got, want), f"{when}: env {e} field {f.name} differs"


def assert_events_equal(events: ImpactEvents, e: int, alone: ImpactEvents, when: str) -> None:
    mine = events.env == e
    assert np.all(alone.env == 0)
    for f in dataclasses.fields(ImpactEvents):
        if f.name != "env":
            got, want = getattr(events, f.name)[mine], getattr(alone, f.name)
            assert np.array_equal(got, want), f"{when}: env {e} impact {f.name} differs"


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ep=episodes(min_steps=60, max_steps=100), num_envs=st.integers(2, 4))
def test_batch_equals_envs_run_alone(ep: Episode, num_envs: int):
    batch = ep.simulator(num_envs)
    alone = [ep.simulator(1, seed=ep.seed + e) for e in range(num_envs)]
    actions = ep.actions(num_envs)
    for e, sim in enumerate(alone):
        assert_env_equal(batch.state, e, sim.state, "after reset")
    for k, action in enumerate(actions):
        events = batch.step(action)
        for e, sim in enumerate(alone):
            events_alone = sim.step(action[e : e + 1])
            assert_env_equal(batch.state, e, sim.state, f"step {k + 1}")
            assert_events_equal(events, e, events_alone, f"step {k + 1}")
