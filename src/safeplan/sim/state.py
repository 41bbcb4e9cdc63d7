"""Simulator state: a structure of arrays shaped ``(num_envs, num_vehicles)``.

Conventions
-----------
- ``E`` env copies, ``V`` vehicle slots per env. A slot holds a vehicle where
  ``valid`` is True; invalid slots are ignored by every computation.
- The last ``n_avs`` slots of every env are the autonomous vehicles (AVs), in
  agent order; the others are conventional vehicles (CVs).
- Units are SI: m, s, m/s, m/s^2, rad, kg.
- Times that have not happened yet hold :data:`NEVER_S` (a large finite number)
  so that every array stays finite.
- Heading is the direction the car points; course is the direction it moves.
  They are equal except for a crashed car sliding after an impact.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import types
from numba.experimental import structref

from safeplan.sim.params import SimParams

NEVER_S = 1.0e9  # "not yet" for event times [s]
NO_VEHICLE = -1  # index meaning "none" in leader and reference arrays


@dataclass
class SimState:
    """All mutable simulation state. Fields are NumPy arrays; shapes in comments."""

    # per env, (E,)
    time_s: np.ndarray  # simulated time since reset [s]
    impact_count: np.ndarray  # impacts recorded since reset (int)
    time_limit_s: np.ndarray  # the scenario's duration for this copy [s]
    kind: np.ndarray  # int: index of the scenario kind in scenarios.SCENARIO_NAMES

    # per vehicle, (E, V): identity and size
    valid: np.ndarray  # bool: slot holds a vehicle
    is_av: np.ndarray  # bool
    length_m: np.ndarray
    width_m: np.ndarray
    wheelbase_m: np.ndarray
    mass_kg: np.ndarray
    max_accel_mps2: np.ndarray
    max_brake_mps2: np.ndarray

    # kinematics (E, V)
    x_m: np.ndarray  # centre, along the road
    y_m: np.ndarray  # centre, across the road (0 = right edge)
    heading_rad: np.ndarray
    course_rad: np.ndarray
    speed_mps: np.ndarray  # >= 0, along course
    vx_mps: np.ndarray  # velocity along the road = speed cos(course)
    vy_mps: np.ndarray  # velocity across the road = speed sin(course)
    accel_mps2: np.ndarray  # longitudinal acceleration over the last sub-step
    jerk_mps3: np.ndarray  # change of accel over the last decision step / dt
    yaw_rate_radps: np.ndarray
    lateral_accel_mps2: np.ndarray  # speed * yaw rate (AVs) or lane-change profile (CVs)
    desired_speed_mps: np.ndarray  # CV car-following target

    # scripted CV manoeuvres (E, V)
    brake_time_s: np.ndarray  # when hard braking starts (NEVER_S: never)
    brake_decel_mps2: np.ndarray
    brake_to_speed_mps: np.ndarray  # braking ends at this speed (0: to a stop)
    brake_after_lane_change: np.ndarray  # bool: braking starts when the lane change ends
    braking: np.ndarray  # bool: scripted braking in progress
    lc_to_y_m: np.ndarray  # lane-change target y (NaN-free: equals y when no script)
    lc_from_y_m: np.ndarray
    lc_has_script: np.ndarray  # bool
    lc_trigger_ref: np.ndarray  # int: start when the bumper gap to this vehicle ...
    lc_trigger_gap_m: np.ndarray  # ... falls to this [m]
    lc_latest_s: np.ndarray  # start at this time at the latest
    lc_start_s: np.ndarray  # when it started (NEVER_S: not yet)
    lc_duration_s: np.ndarray
    cruise: (
        np.ndarray
    )  # bool: hold the desired speed, ignoring the leader, until the lane change ends

    # outcomes (E, V)
    crashed: np.ndarray  # bool, sticky
    crash_time_s: np.ndarray
    n_impacts: np.ndarray  # int: impacts this vehicle took part in
    delta_v_mps: np.ndarray  # largest delta-v of this vehicle in one impact
    injury_risk: np.ndarray  # P(MAIS3+) combined over its impacts
    arrived: np.ndarray  # bool: front bumper passed the road's end; leaves the simulation
    arrival_time_s: np.ndarray
    off_road: np.ndarray  # bool: part of the box is outside the road now
    in_contact: np.ndarray  # (E, V, V) bool: boxes overlapping at the last sub-step

    # surroundings, refreshed at the end of every step (E, V)
    leader: np.ndarray  # int: nearest vehicle ahead sharing a lane (NO_VEHICLE: none)
    leader_flat: np.ndarray  # int: the leader as a flat index into (E, V) (own index: none)
    x_order: np.ndarray  # int: flat indices of each env's vehicles front to back (absent last)
    gap_m: np.ndarray  # bumper-to-bumper gap to the leader (capped at road length)
    ttc_s: np.ndarray  # time to collision with the leader (capped at params.ttc_cap_s)
    headway_s: np.ndarray  # time headway gap / speed (capped)
    drac_mps2: np.ndarray  # deceleration rate to avoid the crash (0 when not closing)
    rss_distance_m: np.ndarray  # RSS minimum safe longitudinal distance to the leader
    rss_violation: np.ndarray  # bool: gap < RSS distance
    cw_sender: np.ndarray  # bool: broadcasting a collision warning
    cw_received: np.ndarray  # bool: a CW from a vehicle ahead within range
    cw_range_m: np.ndarray  # centre distance to the nearest CW sender (0: none)

    def __setattr__(self, name: str, value) -> None:
        # a field bound to another array leaves the kernels' view on the old one
        if name in _FIELD_SET and self.__dict__.get(name) is not value:
            self.__dict__.pop("_kernel_view", None)
        object.__setattr__(self, name, value)

    def __getstate__(self) -> dict:
        return {name: getattr(self, name) for name in _FIELD_NAMES}

    def __setstate__(self, fields: dict) -> None:
        self.__dict__.update(fields)

    @property
    def arrays(self) -> StateArrays:
        """Every field under its name as one typed argument of the compiled kernels
        (a numba structref, built on first use). The kernels write through it into
        this state's own arrays; rebinding a field builds a new one."""
        view = self.__dict__.get("_kernel_view")
        if view is None:
            view = StateArrays(*(getattr(self, name) for name in _FIELD_NAMES))
            self.__dict__["_kernel_view"] = view
        return view

    @property
    def num_envs(self) -> int:
        return int(self.valid.shape[0])

    @property
    def num_vehicles(self) -> int:
        return int(self.valid.shape[1])

    @property
    def n_avs(self) -> int:
        """Number of AV slots: they are the last columns (same in every env)."""
        return int(np.count_nonzero(self.is_av[0])) if self.num_envs else 0

    @property
    def present(self) -> np.ndarray:
        """(E, V) bool: vehicles taking part in the simulation now."""
        return self.valid & ~self.arrived

    def copy(self) -> SimState:
        return SimState(**{f.name: getattr(self, f.name).copy() for f in dataclasses.fields(self)})

    def select(self, env_ids: np.ndarray | slice | list[int]) -> SimState:
        """A new state holding only the given env copies (copies of the data)."""
        out = SimState(
            **{f.name: getattr(self, f.name)[env_ids].copy() for f in dataclasses.fields(self)}
        )
        out.reindex_flat()
        return out

    def assign(self, env_mask: np.ndarray, other: SimState) -> None:
        """Overwrite the env copies where ``env_mask`` is True with ``other``'s rows
        (``other`` holds exactly ``env_mask.sum()`` envs)."""
        ids = np.flatnonzero(env_mask)  # integer rows: cheaper than a mask per field
        for name in _FIELD_NAMES:
            getattr(self, name)[ids] = getattr(other, name)
        self.reindex_flat()

    def copy_rows(self, env_ids: np.ndarray, source: SimState) -> None:
        """Overwrite rows ``env_ids`` with the same rows of ``source``, a state of the
        same shape (so flat indices need no re-indexing)."""
        if len(env_ids) <= 4:  # autoresets of a few rows: basic indexing, 4x cheaper a row
            for row in map(int, env_ids):
                for name in _FIELD_NAMES:
                    getattr(self, name)[row] = getattr(source, name)[row]
            return
        for name in _FIELD_NAMES:
            getattr(self, name)[env_ids] = getattr(source, name)[env_ids]

    @staticmethod
    def concatenate(states: list[SimState]) -> SimState:
        out = SimState(
            **{
                f.name: np.concatenate([getattr(s, f.name) for s in states], axis=0)
                for f in dataclasses.fields(SimState)
            }
        )
        out.reindex_flat()
        return out

    def reindex_flat(self) -> None:
        """Make the flat-index caches point into this state's own rows again (after
        rows were moved between states)."""
        num_vehicles = self.num_vehicles
        rows = num_vehicles * np.arange(self.num_envs)[:, None]
        for flat in (self.leader_flat, self.x_order):  # in place, as the kernels see them
            np.remainder(flat, num_vehicles, out=flat)
            flat += rows

    def float_fields(self) -> dict[str, np.ndarray]:
        """Every floating-point array, by name (for finiteness checks)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if np.issubdtype(value.dtype, np.floating):
                out[f.name] = value
        return out


_FIELD_NAMES = tuple(f.name for f in dataclasses.fields(SimState))
_FIELD_SET = frozenset(_FIELD_NAMES)


@structref.register
class StateArraysType(types.StructRef):
    """The numba type of :class:`StateArrays`: one field per ``SimState`` field."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class StateArrays(structref.StructRefProxy):
    """A ``SimState``'s arrays under their field names, passed to a kernel as one
    argument. numba reads its type from the instance, so a call costs less than the
    arrays passed one by one (benchmarks/results/kernel_arguments.json); a named
    tuple would be typed field by field at every call."""


structref.define_proxy(StateArrays, StateArraysType, list(_FIELD_NAMES))


def empty_state(num_envs: int, num_vehicles: int, n_avs: int, params: SimParams) -> SimState:
    """A state with every slot valid, vehicles at the origin at rest, no scripts.

    Scenarios fill in positions, speeds and manoeuvres; the last ``n_avs`` slots are AVs.
    """
    if not 0 <= n_avs <= num_vehicles:
        raise ValueError(f"n_avs must be in [0, {num_vehicles}], got {n_avs}")
    shape = (num_envs, num_vehicles)
    veh = params.vehicle

    def full(value: float) -> np.ndarray:
        return np.full(shape, value, dtype=np.float64)

    def zeros() -> np.ndarray:
        return np.zeros(shape, dtype=np.float64)

    def flags(value: bool = False) -> np.ndarray:
        return np.full(shape, value, dtype=bool)

    is_av = flags()
    is_av[:, num_vehicles - n_avs :] = True
    return SimState(
        time_s=np.zeros(num_envs),
        impact_count=np.zeros(num_envs, dtype=np.int64),
        time_limit_s=np.full(num_envs, NEVER_S),
        kind=np.zeros(num_envs, dtype=np.int64),
        valid=flags(True),
        is_av=is_av,
        length_m=full(veh.length_m),
        width_m=full(veh.width_m),
        wheelbase_m=full(veh.wheelbase_m),
        mass_kg=full(veh.mass_kg),
        max_accel_mps2=full(veh.max_accel_mps2),
        max_brake_mps2=full(veh.max_brake_mps2),
        x_m=zeros(),
        y_m=zeros(),
        heading_rad=zeros(),
        course_rad=zeros(),
        speed_mps=zeros(),
        vx_mps=zeros(),
        vy_mps=zeros(),
        accel_mps2=zeros(),
        jerk_mps3=zeros(),
        yaw_rate_radps=zeros(),
        lateral_accel_mps2=zeros(),
        desired_speed_mps=zeros(),
        brake_time_s=full(NEVER_S),
        brake_decel_mps2=zeros(),
        brake_to_speed_mps=zeros(),
        brake_after_lane_change=flags(),
        braking=flags(),
        lc_to_y_m=zeros(),
        lc_from_y_m=zeros(),
        lc_has_script=flags(),
        lc_trigger_ref=np.full(shape, NO_VEHICLE, dtype=np.int64),
        lc_trigger_gap_m=zeros(),
        lc_latest_s=full(NEVER_S),
        lc_start_s=full(NEVER_S),
        lc_duration_s=full(1.0),
        cruise=flags(),
        crashed=flags(),
        crash_time_s=full(NEVER_S),
        n_impacts=np.zeros(shape, dtype=np.int64),
        delta_v_mps=zeros(),
        injury_risk=zeros(),
        arrived=flags(),
        arrival_time_s=full(NEVER_S),
        off_road=flags(),
        in_contact=np.zeros((num_envs, num_vehicles, num_vehicles), dtype=bool),
        leader=np.full(shape, NO_VEHICLE, dtype=np.int64),
        leader_flat=np.arange(num_envs * num_vehicles, dtype=np.int64).reshape(shape),
        x_order=np.arange(num_envs * num_vehicles, dtype=np.int64).reshape(shape),
        gap_m=full(params.road.length_m),
        ttc_s=full(params.ttc_cap_s),
        headway_s=full(params.ttc_cap_s),
        drac_mps2=zeros(),
        rss_distance_m=zeros(),
        rss_violation=flags(),
        cw_sender=flags(),
        cw_received=flags(),
        cw_range_m=zeros(),
    )
