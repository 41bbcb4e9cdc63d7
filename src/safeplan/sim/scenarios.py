"""Emergency scenarios: named frozen configs with randomized ranges, and the
builders that turn one into an initial :class:`SimState` for every env copy.

Every numeric field accepts a number or a ``(low, high)`` range in SI units; a range
is drawn uniformly per env copy at reset, from that copy's own
``numpy.random.Generator`` (so a batch of copies equals the copies run alone).

Layouts (x grows along the road; "file" = vehicles one behind the other in a lane):

- ``sudden-slowdown``: one file in one lane, front to back ``CV0 ... CV(n-1), AV0 ...
  AV(m-1)``. CV0 brakes hard at ``brake_time`` with ``brake_decel`` down to
  ``brake_to_speed``; the CVs behind follow by the car-following model.
- ``sudden-lane-change``: CV0 drives slower (``cut_in_speed``) in a lane next to the
  AVs' file and cuts in ahead of AV0 over ``cut_in_duration`` when their bumper gap
  falls to ``cut_in_gap`` (or at ``cut_in_time`` at the latest), then brakes with
  ``brake_decel``; the other CVs drive ahead of it in the AVs' lane.
- ``stalled-vehicle``: CV0 stands still ``obstacle_distance`` ahead of AV0; CV1 drives
  just ahead of AV0, hiding it, and swerves into the next lane when its gap to the
  stopped car falls to ``reveal_gap``; further CVs follow behind the AVs.
- ``mixed``: each env copy draws one of ``kinds`` at reset.

The platoon is steady at the start: it shares one initial speed, and unless
``desired_speed`` is given each following CV's desired speed is the one whose
car-following equilibrium at its initial gap is that speed (so nothing happens
until the scripted emergency).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from safeplan.errors import ConfigError
from safeplan.sim.params import SimParams
from safeplan.sim.road import lane_center_y
from safeplan.sim.state import NEVER_S, NO_VEHICLE, SimState, empty_state

KMH = 1.0 / 3.6  # 1 km/h in m/s
REAR_START_X_M = 10.0  # rear bumper of the rearmost vehicle starts at least here [m]
MAX_DESIRED_SPEED_FACTOR = 2.0
# The episode time limit: the 886 m road at the paper's lowest speed, 80 km/h, takes
# 39.9 s; 5 s more lets a driver that slows for the emergency still arrive
# (docs/decisions.md, "Episodes long enough to arrive"; benchmarks/feasibility.py).
DEFAULT_DURATION_S = 45.0  # a derived desired speed is at most this x initial speed

FieldValue = float | int | tuple[float, float]


def scenario_field(default: Any, unit: str, low: float, high: float, doc: str, integer=False):
    """A scenario field: its default, unit, allowed bounds and one-line doc."""
    meta = {"unit": unit, "bounds": (low, high), "doc": doc, "integer": integer}
    return field(default=default, metadata=meta)


class EnvDraws:
    """Uniform draws for E env copies, each from its own generator.

    Every call takes the same number of numbers from every generator, whatever the
    values, so env copy ``e`` sees the same stream batched or alone."""

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = rngs

    @property
    def num_envs(self) -> int:
        return len(self.rngs)

    def unit(self, k: int = 1) -> np.ndarray:
        """(E, k) uniforms in [0, 1)."""
        out = np.empty((len(self.rngs), k))
        for row, rng in zip(out, self.rngs, strict=True):
            rng.random(k, out=row)
        return out

    def uniform(self, bounds: tuple[float, float], k: int = 1) -> np.ndarray:
        low, high = bounds
        return low + (high - low) * self.unit(k)

    def integers(self, bounds: tuple[float, float], k: int = 1) -> np.ndarray:
        """(E, k) whole numbers uniform in [low, high] (both included)."""
        low, high = int(bounds[0]), int(bounds[1])
        return np.minimum(low + np.floor(self.unit(k) * (high - low + 1)), high).astype(np.int64)


@dataclass(frozen=True)
class Scenario:
    """Fields shared by every emergency scenario."""

    name: ClassVar[str] = ""
    min_cvs: ClassVar[int] = 1

    n_cvs: FieldValue = scenario_field(2, "vehicles", 0, 255, "conventional vehicles", True)
    n_avs: int = scenario_field(1, "vehicles", 0, 64, "autonomous vehicles (agents)", True)
    speed: FieldValue = scenario_field(
        (80 * KMH, 120 * KMH), "m/s", 0.0, 70.0, "initial speed of the platoon"
    )
    desired_speed: FieldValue | None = scenario_field(
        None, "m/s", 0.0, 70.0, "CV desired speed; unset: the steady-platoon value"
    )
    gap: FieldValue = scenario_field(
        (30.0, 50.0), "m", 0.5, 500.0, "initial bumper-to-bumper gaps in a file"
    )
    lane: FieldValue = scenario_field((0, 3), "lane", 0, 15, "lane of the AVs' file", True)
    duration: FieldValue = scenario_field(
        DEFAULT_DURATION_S, "s", 0.5, 3600.0, "episode time limit"
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = _checked_value(self.name, f, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
        if isinstance(self.n_avs, tuple):
            raise ConfigError(
                f"{self.name}.n_avs: must be a whole number (the agent count is fixed), "
                f"got {self.n_avs!r}"
            )
        if self.bounds("n_cvs")[0] < self.min_cvs:
            raise ConfigError(
                f"{self.name}.n_cvs: must be at least {self.min_cvs}, got {self.n_cvs!r}"
            )
        if self.max_vehicles > 256:
            raise ConfigError(
                f"{self.name}: n_cvs + n_avs must be at most 256, got {self.max_vehicles}"
            )

    # -- fields ---------------------------------------------------------------
    def bounds(self, name: str) -> tuple[float, float]:
        """A field's value as a (low, high) range."""
        value = getattr(self, name)
        return tuple(value) if isinstance(value, tuple) else (value, value)

    @property
    def max_vehicles(self) -> int:
        return int(self.bounds("n_cvs")[1]) + int(self.n_avs)

    def fields_dict(self) -> dict[str, Any]:
        """The resolved fields, JSON-friendly (ranges as 2-lists)."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in dataclasses.fields(self)
        }

    @classmethod
    def field_docs(cls) -> dict[str, str]:
        out = {}
        for f in dataclasses.fields(cls):
            low, high = f.metadata["bounds"]
            out[f.name] = f"{f.metadata['doc']} [{f.metadata['unit']}], in [{low}, {high}]"
        return out

    # -- building ---------------------------------------------------------------
    def build(self, rngs: list[np.random.Generator], params: SimParams) -> SimState:
        """Initial state for ``len(rngs)`` env copies, surroundings included; copy ``e``
        draws from ``rngs[e]``."""
        from safeplan.sim.step import refresh_surroundings  # (no cycle at import time)

        draws = EnvDraws(rngs)
        self.check_against(params)
        state = empty_state(len(rngs), self.max_vehicles, int(self.n_avs), params)
        n_cvs_max = int(self.bounds("n_cvs")[1])
        cv_count = draws.integers(self.bounds("n_cvs"))[:, 0]
        state.valid[:, :n_cvs_max] = np.arange(n_cvs_max)[None, :] < cv_count[:, None]
        lane = draws.integers(self.bounds("lane"))[:, 0]
        speed = draws.uniform(self.bounds("speed"))[:, 0]
        gaps = draws.uniform(self.bounds("gap"), state.num_vehicles)
        desired = (
            draws.uniform(self.bounds("desired_speed"), state.num_vehicles)
            if self.desired_speed is not None
            else None
        )
        state.time_limit_s[:] = draws.uniform(self.bounds("duration"))[:, 0]
        state.kind[:] = SCENARIO_NAMES.index(self.name)
        self._layout(state, draws, params, lane, speed, gaps)
        state.vx_mps[:] = state.speed_mps  # everyone starts heading along the road
        refresh_surroundings(state, params)  # a complete state: leaders, TTC, warnings
        _set_desired_speeds(state, params, desired)
        return state

    def _layout(self, state, draws, params, lane, speed, gaps) -> None:
        raise NotImplementedError

    def check_against(self, params: SimParams) -> None:
        """Errors that need the road and vehicles: lanes that do not exist, braking
        beyond the tyres' grip, and layouts that could run past the road's end for
        some draw (checked on the worst case, so no later reset can fail)."""
        max_lane = params.road.n_lanes - 1
        if self.bounds("lane")[1] > max_lane:
            raise ConfigError(
                f"{self.name}.lane: the road has lanes 0..{max_lane}, got {self.lane!r}"
            )
        grip = params.vehicle.max_brake_mps2
        if (
            "brake_decel" in {f.name for f in dataclasses.fields(self)}
            and self.bounds("brake_decel")[1] > grip + 1e-9
        ):
            raise ConfigError(
                f"{self.name}.brake_decel: at most the tyres' grip mu g = {grip:.2f} m/s^2, got {self.brake_decel!r}"
            )
        need = self.worst_case_length_m(params)
        if need >= params.road.length_m:
            raise ConfigError(
                f"{self.name}: the vehicles may need {need:.0f} m and do not fit on the "
                f"{params.road.length_m} m road; lower n_cvs or gap, or lengthen the road"
            )

    def worst_case_length_m(self, params: SimParams) -> float:
        """Front bumper of the frontmost vehicle at the start, for the largest draws."""
        car = params.vehicle.length_m
        return (
            REAR_START_X_M
            + self.max_vehicles * (car + self.bounds("gap")[1])
            + self._extra_length_m(car)
        )

    def _extra_length_m(self, car_m: float) -> float:
        """Room the scenario needs beyond one file of all vehicles."""
        return 0.0


def _checked_value(scenario: str, f: dataclasses.Field, value: Any) -> Any:
    """Validate one field value against its metadata; returns it normalized."""
    if "bounds" not in f.metadata:
        return value
    if value is None and f.default is None:
        return None
    low, high = f.metadata["bounds"]
    unit = f.metadata["unit"]
    integer = f.metadata["integer"]
    where = f"{scenario}.{f.name}"
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(f"{where}: a range must be (low, high), got {value!r}")
        pair = tuple(_checked_number(where, v, low, high, unit, integer) for v in value)
        if pair[0] > pair[1]:
            raise ConfigError(f"{where}: range low must not exceed high, got {value!r}")
        return pair
    return _checked_number(where, value, low, high, unit, integer)


def _checked_number(where: str, value: Any, low: float, high: float, unit: str, integer: bool):
    kind = "a whole number" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(
            f"{where}: must be {kind} or (low, high) in [{low}, {high}] {unit}, got {value!r}"
        )
    if not math.isfinite(value) or not low <= value <= high:
        raise ConfigError(f"{where}: must be in [{low}, {high}] {unit}, got {value!r}")
    if integer:
        if int(value) != value:
            raise ConfigError(f"{where}: must be a whole number, got {value!r}")
        return int(value)
    return float(value)


# -- layout helpers -------------------------------------------------------------


def _place_file(
    state, columns: list[int], gaps: np.ndarray, rear_bumper_x: np.ndarray
) -> np.ndarray:
    """Place ``columns`` (front to back) one behind the other; invalid slots take no
    room. Each vehicle's rear bumper is ``gaps`` ahead of the front bumper of the one
    behind (the rearmost: ``gaps`` ahead of ``rear_bumper_x``). Returns the front
    bumper x of the frontmost vehicle (E,)."""
    cols = np.asarray(columns, dtype=np.int64)
    if cols.size == 0:
        return rear_bumper_x.copy()
    valid = state.valid[:, cols]
    length = state.length_m[:, cols]
    room = np.where(valid, gaps[:, cols] + length, 0.0)
    front = rear_bumper_x[:, None] + np.cumsum(room[:, ::-1], axis=1)[:, ::-1]
    state.x_m[:, cols] = np.where(valid, front - 0.5 * length, state.x_m[:, cols])
    return front[:, 0]


def _adjacent_lane(lane: np.ndarray, side_draw: np.ndarray, n_lanes: int) -> np.ndarray:
    """A lane next to ``lane``: left or right by the draw, forced inward at the edges."""
    left = side_draw < 0.5
    target = np.where(left, lane + 1, lane - 1)
    target = np.where(target > n_lanes - 1, lane - 1, target)
    target = np.where(target < 0, lane + 1, target)
    if n_lanes < 2:
        raise ConfigError("this scenario needs a road of at least 2 lanes")
    return target


def _set_desired_speeds(state: SimState, params: SimParams, drawn: np.ndarray | None) -> None:
    """Desired speeds of CVs that have none yet (``desired_speed_mps == -1``); the
    surroundings (leaders, gaps) must be fresh."""
    unset = state.desired_speed_mps < 0.0
    value = drawn if drawn is not None else _steady_desired_speed(state, params)
    state.desired_speed_mps = np.where(unset, value, state.desired_speed_mps)


def _steady_desired_speed(state: SimState, params: SimParams) -> np.ndarray:
    """Desired speed at which the car-following model holds the current speed at the
    current gap to the leader (the speed itself where there is no leader)."""
    v = state.speed_mps
    has = (state.leader != NO_VEHICLE) & (state.gap_m < params.road.length_m)
    if params.cv_model == "ovm":
        ovm = params.ovm
        lead_len = np.take_along_axis(state.length_m, np.maximum(state.leader, 0), axis=1)
        headway = state.gap_m + lead_len
        shape = np.tanh(ovm.curvature_per_m * (headway - ovm.headway_offset_m)) + ovm.tanh_offset
        factor = ovm.v_scale_mps * shape / ovm.v_inf_mps  # V(h) / V(inf)
    else:
        idm = params.idm
        s_star = idm.min_gap_m + v * idm.time_headway_s
        inner = 1.0 - (s_star / np.maximum(state.gap_m, 1e-3)) ** 2
        factor = np.where(inner > 0.0, np.maximum(inner, 1e-12) ** (1.0 / idm.delta), 0.0)
    factor = np.maximum(factor, 1.0 / MAX_DESIRED_SPEED_FACTOR)
    return np.where(has, v / factor, v)


def _mark_cvs_unset(state: SimState) -> None:
    state.desired_speed_mps = np.where(state.is_av, 0.0, -1.0)


# -- scenarios --------------------------------------------------------------------


@dataclass(frozen=True)
class SuddenSlowdown(Scenario):
    """A platoon's leading CV brakes hard; the cars behind must not pile up."""

    name: ClassVar[str] = "sudden-slowdown"

    brake_decel: FieldValue = scenario_field((5.0, 7.8), "m/s^2", 0.0, 15.0, "leader's braking")
    brake_time: FieldValue = scenario_field((1.0, 3.0), "s", 0.0, 3600.0, "when the leader brakes")
    brake_to_speed: FieldValue = scenario_field(
        0.0, "m/s", 0.0, 70.0, "leader brakes down to (0: stop)"
    )

    def _layout(self, state, draws, params, lane, speed, gaps) -> None:
        n_cvs_max = int(self.bounds("n_cvs")[1])
        state.y_m[:] = lane_center_y(lane, params.road)[:, None]
        state.speed_mps[:] = speed[:, None]
        _mark_cvs_unset(state)
        _place_file(
            state, list(range(state.num_vehicles)), gaps, np.full(state.num_envs, REAR_START_X_M)
        )
        state.desired_speed_mps[:, 0] = speed
        brake_time = draws.uniform(self.bounds("brake_time"))[:, 0]
        brake_decel = draws.uniform(self.bounds("brake_decel"))[:, 0]
        brake_to = draws.uniform(self.bounds("brake_to_speed"))[:, 0]
        if n_cvs_max > 0:
            state.brake_time_s[:, 0] = np.where(brake_decel > 0.0, brake_time, NEVER_S)
            state.brake_decel_mps2[:, 0] = brake_decel
            state.brake_to_speed_mps[:, 0] = brake_to


@dataclass(frozen=True)
class SuddenLaneChange(Scenario):
    """A slower CV cuts in ahead of an AV with a small gap, then brakes (paper, Fig. 1)."""

    name: ClassVar[str] = "sudden-lane-change"

    cut_in_gap: FieldValue = scenario_field(
        (12.0, 25.0), "m", 0.0, 200.0, "bumper gap to AV0 when the cut-in starts"
    )
    cut_in_speed: FieldValue = scenario_field((16.0, 22.0), "m/s", 0.0, 70.0, "cutting car's speed")
    cut_in_duration: FieldValue = scenario_field((1.5, 3.0), "s", 0.2, 20.0, "lane change time")
    cut_in_time: FieldValue = scenario_field(
        (1.0, 3.0), "s", 0.0, 3600.0, "latest start of the cut-in"
    )
    brake_decel: FieldValue = scenario_field(
        (3.0, 6.0), "m/s^2", 0.0, 15.0, "braking after the cut-in (0: none)"
    )
    brake_to_speed: FieldValue = scenario_field(0.0, "m/s", 0.0, 70.0, "cutting car brakes down to")

    def _extra_length_m(self, car_m: float) -> float:
        closing = max(self.bounds("speed")[1] - self.bounds("cut_in_speed")[0], 0.0)
        return self.bounds("cut_in_gap")[1] + closing * self.bounds("cut_in_time")[1] + car_m

    def _layout(self, state, draws, params, lane, speed, gaps) -> None:
        road = params.road
        n_cvs_max = int(self.bounds("n_cvs")[1])
        n_avs = int(self.n_avs)
        v = state.num_vehicles
        side_lane = _adjacent_lane(lane, draws.unit()[:, 0], road.n_lanes)
        cut_speed = draws.uniform(self.bounds("cut_in_speed"))[:, 0]
        cut_gap = draws.uniform(self.bounds("cut_in_gap"))[:, 0]
        cut_duration = draws.uniform(self.bounds("cut_in_duration"))[:, 0]
        cut_time = draws.uniform(self.bounds("cut_in_time"))[:, 0]
        brake_decel = draws.uniform(self.bounds("brake_decel"))[:, 0]
        brake_to = draws.uniform(self.bounds("brake_to_speed"))[:, 0]

        state.y_m[:] = lane_center_y(lane, road)[:, None]
        state.speed_mps[:] = speed[:, None]
        _mark_cvs_unset(state)
        start = np.full(state.num_envs, REAR_START_X_M)
        av_front = _place_file(state, list(range(n_cvs_max, v)), gaps, start)
        # the AV the cut-in aims at: AV0 (with no AV, the cut-in goes by time alone)
        target = n_cvs_max if n_avs > 0 else NO_VEHICLE
        # CV0 starts where, at constant speeds, its gap to AV0 is cut_in_gap at cut_in_time
        closing = np.maximum(speed - cut_speed, 0.0) if n_avs > 0 else np.zeros_like(speed)
        rear0 = av_front + cut_gap + closing * cut_time
        if n_cvs_max == 0:
            return
        length0 = state.length_m[:, 0]
        state.x_m[:, 0] = rear0 + 0.5 * length0
        state.y_m[:, 0] = lane_center_y(side_lane, road)
        state.speed_mps[:, 0] = cut_speed
        state.desired_speed_mps[:, 0] = cut_speed
        state.lc_has_script[:, 0] = True
        state.lc_from_y_m[:, 0] = state.y_m[:, 0]
        state.lc_to_y_m[:, 0] = lane_center_y(lane, road)
        state.lc_trigger_ref[:, 0] = target
        state.lc_trigger_gap_m[:, 0] = cut_gap
        state.lc_latest_s[:, 0] = cut_time
        state.lc_duration_s[:, 0] = cut_duration
        state.brake_after_lane_change[:, 0] = brake_decel > 0.0
        state.brake_decel_mps2[:, 0] = brake_decel
        state.brake_to_speed_mps[:, 0] = brake_to
        # the other CVs lead in the AVs' lane, ahead of the cut-in point
        leaders = list(range(1, n_cvs_max))
        if leaders:
            _place_file(state, leaders, gaps, rear0 + length0)
            state.desired_speed_mps[:, 1] = speed


@dataclass(frozen=True)
class StalledVehicle(Scenario):
    """A stopped car hidden behind a leader that swerves away at the last moment."""

    name: ClassVar[str] = "stalled-vehicle"

    obstacle_distance: FieldValue = scenario_field(
        (100.0, 180.0), "m", 12.0, 2000.0, "bumper gap from AV0 to the stopped car at the start"
    )
    reveal_gap: FieldValue = scenario_field(
        (35.0, 50.0), "m", 0.0, 500.0, "leader's gap to the stopped car when it swerves"
    )
    swerve_duration: FieldValue = scenario_field(
        (1.2, 2.0), "s", 0.2, 20.0, "leader's lane change time"
    )

    def _extra_length_m(self, car_m: float) -> float:
        return self.bounds("obstacle_distance")[1] + car_m

    def _layout(self, state, draws, params, lane, speed, gaps) -> None:
        road = params.road
        n_cvs_max = int(self.bounds("n_cvs")[1])
        v = state.num_vehicles
        side_lane = _adjacent_lane(lane, draws.unit()[:, 0], road.n_lanes)
        distance = draws.uniform(self.bounds("obstacle_distance"))[:, 0]
        reveal = draws.uniform(self.bounds("reveal_gap"))[:, 0]
        swerve = draws.uniform(self.bounds("swerve_duration"))[:, 0]

        state.y_m[:] = lane_center_y(lane, road)[:, None]
        state.speed_mps[:] = speed[:, None]
        _mark_cvs_unset(state)
        # file front to back: AVs, then CVs 2.. behind them
        file = list(range(n_cvs_max, v)) + list(range(2, n_cvs_max))
        front = _place_file(state, file, gaps, np.full(state.num_envs, REAR_START_X_M))
        obstacle_rear = front + distance
        state.x_m[:, 0] = obstacle_rear + 0.5 * state.length_m[:, 0]
        state.speed_mps[:, 0] = 0.0
        state.desired_speed_mps[:, 0] = 0.0
        if n_cvs_max < 2:
            return
        # CV1 hides the obstacle: just ahead of the file, at most halfway to it
        length1 = state.length_m[:, 1]
        gap1 = np.minimum(gaps[:, 1], 0.5 * np.maximum(distance - length1, 0.0))
        state.x_m[:, 1] = front + gap1 + 0.5 * length1
        state.desired_speed_mps[:, 1] = speed
        state.cruise[:, 1] = True
        state.lc_has_script[:, 1] = True
        state.lc_from_y_m[:, 1] = state.y_m[:, 1]
        state.lc_to_y_m[:, 1] = lane_center_y(side_lane, road)
        state.lc_trigger_ref[:, 1] = 0
        state.lc_trigger_gap_m[:, 1] = reveal
        state.lc_duration_s[:, 1] = swerve


SCENARIO_NAMES = ("sudden-slowdown", "sudden-lane-change", "stalled-vehicle", "mixed")
SCENARIOS: dict[str, type[Scenario]] = {
    cls.name: cls for cls in (SuddenSlowdown, SuddenLaneChange, StalledVehicle)
}
MIXED_DEFAULT_KINDS = ("sudden-slowdown", "sudden-lane-change")


@dataclass(frozen=True)
class Mixed:
    """Each env copy draws one scenario kind at reset, uniformly among ``kinds``.

    Field overrides apply to every kind that has the field; a field that no chosen
    kind has is an error. Vehicle counts must agree across kinds."""

    name: ClassVar[str] = "mixed"
    kinds: tuple[str, ...] = MIXED_DEFAULT_KINDS
    overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        kinds = tuple(self.kinds)
        if not kinds:
            raise ConfigError("mixed.kinds: give at least one scenario kind")
        for kind in kinds:
            if kind not in SCENARIOS:
                raise ConfigError(
                    f"mixed.kinds: unknown scenario {kind!r}; valid: {', '.join(SCENARIOS)}"
                )
        object.__setattr__(self, "kinds", kinds)
        known = set().union(*(_field_names(SCENARIOS[k]) for k in kinds))
        for key, _ in self.overrides:
            if key not in known:
                raise ConfigError(
                    f"mixed: unknown field {key!r}; valid: {', '.join(sorted(known))}"
                )
        members = tuple(
            SCENARIOS[k](
                **{key: val for key, val in self.overrides if key in _field_names(SCENARIOS[k])}
            )
            for k in kinds
        )
        counts = {(m.max_vehicles, int(m.n_avs)) for m in members}
        if len(counts) > 1:
            raise ConfigError(
                f"mixed: the kinds must have the same vehicle counts, got {sorted(counts)}"
            )
        object.__setattr__(self, "_members", members)

    @property
    def members(self) -> tuple[Scenario, ...]:
        return self._members  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> Any:  # fields shared by all members
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.members[0], name)

    @property
    def max_vehicles(self) -> int:
        return self.members[0].max_vehicles  # the same for every kind (checked)

    def bounds(self, name: str) -> tuple[float, float]:
        return self.members[0].bounds(name)

    def worst_case_length_m(self, params: SimParams) -> float:
        return max(m.worst_case_length_m(params) for m in self.members)

    def fields_dict(self) -> dict[str, Any]:
        return {"kinds": list(self.kinds), **{m.name: m.fields_dict() for m in self.members}}

    def build(self, rngs: list[np.random.Generator], params: SimParams) -> SimState:
        draws = EnvDraws(rngs)
        choice = np.minimum(
            (draws.unit()[:, 0] * len(self.kinds)).astype(np.int64), len(self.kinds) - 1
        )
        built = [m.build(rngs, params) for m in self.members]
        state = built[0]
        for k in range(1, len(built)):
            mask = choice == k
            state.assign(mask, built[k].select(mask))
        return state


def _field_names(cls: type[Scenario]) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def make_scenario(name: str, **fields: Any) -> Scenario | Mixed:
    """The named scenario with fields overridden; one clear error for a bad name or field."""
    if name == "mixed":
        kinds = fields.pop("kinds", MIXED_DEFAULT_KINDS)
        if isinstance(kinds, str):
            kinds = tuple(k.strip() for k in kinds.split(",") if k.strip())
        return Mixed(kinds=tuple(kinds), overrides=tuple(sorted(fields.items())))
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIO_NAMES)}")
    cls = SCENARIOS[name]
    valid = _field_names(cls)
    for key in fields:
        if key not in valid:
            raise ConfigError(f"{name}: unknown field {key!r}; valid: {', '.join(sorted(valid))}")
    return cls(**fields)
