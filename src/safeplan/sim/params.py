"""Simulator parameters: frozen dataclasses, checked in ``__post_init__``.

Every field carries its unit in its name or comment. A bad value raises
:class:`safeplan.errors.ConfigError` (a ``ValueError``) naming the field and the
allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from safeplan.errors import ConfigError

GRAVITY_MPS2 = 9.81


def check_range(owner: str, name: str, value: float, low: float, high: float) -> None:
    """Raise ConfigError unless ``low <= value <= high`` (and value is finite)."""
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ConfigError(f"{owner}.{name}: must be a number in [{low}, {high}], got {value!r}")
    if not math.isfinite(value) or not low <= value <= high:
        raise ConfigError(f"{owner}.{name}: must be in [{low}, {high}], got {value!r}")


def whole(owner: str, name: str, value) -> int:
    """A whole number given as int or float (2 or 2.0), as int; ConfigError otherwise
    (a fraction, NaN, infinity, a bool or not a number)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
        or int(value) != value
    ):
        raise ConfigError(f"{owner}.{name}: must be a whole number, got {value!r}")
    return int(value)


def check_choice(owner: str, name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{owner}.{name}: must be one of {', '.join(choices)}; got {value!r}")


@dataclass(frozen=True)
class RoadParams:
    """A straight highway; x runs along the road from 0 to ``length_m``, y across it
    from the right edge (0) to the left edge (``n_lanes * lane_width_m``)."""

    length_m: float = 886.0  # paper, III-B: "the road is approximately 886 m"
    n_lanes: int = 4
    lane_width_m: float = 3.75  # 4 x 3.75 m = the paper's 15 m width

    def __post_init__(self) -> None:
        check_range("road", "length_m", self.length_m, 50.0, 100_000.0)
        check_range("road", "n_lanes", self.n_lanes, 1, 16)
        object.__setattr__(self, "n_lanes", whole("road", "n_lanes", self.n_lanes))
        check_range("road", "lane_width_m", self.lane_width_m, 2.0, 6.0)

    @property
    def width_m(self) -> float:
        return self.n_lanes * self.lane_width_m


@dataclass(frozen=True)
class VehicleParams:
    """Defaults for every vehicle slot; the state holds them per vehicle so that
    scenarios may vary them."""

    length_m: float = 4.8
    width_m: float = 1.8
    wheelbase_m: float = 2.8
    mass_kg: float = 1500.0
    max_accel_mps2: float = 3.0  # full throttle
    friction_mu: float = 0.8  # tyre-road friction; full brake = mu * g
    max_steer_deg: float = 45.0  # the paper's steering range [-45, 45]

    def __post_init__(self) -> None:
        check_range("vehicle", "length_m", self.length_m, 1.0, 20.0)
        check_range("vehicle", "width_m", self.width_m, 0.5, 4.0)
        check_range("vehicle", "wheelbase_m", self.wheelbase_m, 0.5, self.length_m)
        check_range("vehicle", "mass_kg", self.mass_kg, 50.0, 60_000.0)
        check_range("vehicle", "max_accel_mps2", self.max_accel_mps2, 0.1, 15.0)
        check_range("vehicle", "friction_mu", self.friction_mu, 0.05, 1.5)
        check_range("vehicle", "max_steer_deg", self.max_steer_deg, 1.0, 80.0)

    @property
    def max_brake_mps2(self) -> float:
        """Full-brake deceleration, mu * g [m/s^2]."""
        return self.friction_mu * GRAVITY_MPS2


@dataclass(frozen=True)
class OVMParams:
    """Optimal Velocity Model, Bando et al., Phys. Rev. E 51, 1035 (1995), with their
    highway calibration: ``V(h) = 16.8 [tanh(0.086 (h - 25)) + 0.913]`` m/s, h the
    headway [m] (front to front), and sensitivity ``a = 2.0`` 1/s. safeplan scales V
    per vehicle so that ``V(inf)`` equals the vehicle's desired speed."""

    sensitivity_per_s: float = 2.0
    v_scale_mps: float = 16.8
    curvature_per_m: float = 0.086
    headway_offset_m: float = 25.0
    tanh_offset: float = 0.913

    def __post_init__(self) -> None:
        check_range("ovm", "sensitivity_per_s", self.sensitivity_per_s, 0.01, 20.0)
        check_range("ovm", "v_scale_mps", self.v_scale_mps, 0.1, 100.0)
        check_range("ovm", "curvature_per_m", self.curvature_per_m, 1e-4, 10.0)
        check_range("ovm", "headway_offset_m", self.headway_offset_m, 0.0, 200.0)
        check_range("ovm", "tanh_offset", self.tanh_offset, 0.0, 5.0)

    @property
    def v_inf_mps(self) -> float:
        """Bando's free-road speed V(inf) before per-vehicle scaling (32.14 m/s)."""
        return self.v_scale_mps * (1.0 + self.tanh_offset)


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model, Treiber, Hennecke and Helbing, Phys. Rev. E 62, 1805
    (2000); desired speed v0 is per vehicle."""

    time_headway_s: float = 1.5  # T
    min_gap_m: float = 2.0  # s0
    max_accel_mps2: float = 1.0  # a
    comfort_decel_mps2: float = 1.5  # b
    delta: float = 4.0  # acceleration exponent

    def __post_init__(self) -> None:
        check_range("idm", "time_headway_s", self.time_headway_s, 0.0, 10.0)
        check_range("idm", "min_gap_m", self.min_gap_m, 0.0, 50.0)
        check_range("idm", "max_accel_mps2", self.max_accel_mps2, 0.01, 15.0)
        check_range("idm", "comfort_decel_mps2", self.comfort_decel_mps2, 0.01, 15.0)
        check_range("idm", "delta", self.delta, 0.5, 20.0)


@dataclass(frozen=True)
class V2VParams:
    """Vehicle-to-vehicle messages and the collision warning (CW)."""

    comm_range_m: float = 80.0  # paper, III-B: communication range [0, 80] m
    cw_decel_threshold_mps2: float = 4.0  # braking harder than this broadcasts a CW
    cw_ttc_threshold_s: float = 2.6  # TTC to the leader below this broadcasts a CW
    crashed_broadcast: bool = True  # a crashed vehicle keeps warning those behind

    def __post_init__(self) -> None:
        check_range("v2v", "comm_range_m", self.comm_range_m, 1.0, 2000.0)
        check_range("v2v", "cw_decel_threshold_mps2", self.cw_decel_threshold_mps2, 0.0, 20.0)
        check_range("v2v", "cw_ttc_threshold_s", self.cw_ttc_threshold_s, 0.0, 100.0)


@dataclass(frozen=True)
class RSSParams:
    """Responsibility-Sensitive Safety minimum safe longitudinal distance,
    Shalev-Shwartz, Shammah and Shashua, arXiv:1708.06374 (2017), Definition 1."""

    response_time_s: float = 1.0  # rho
    accel_max_mps2: float = 3.5  # a_max,accel of the rear car during rho
    brake_min_mps2: float = 4.0  # a_min,brake the rear car is sure to apply
    brake_max_mps2: float = 8.0  # a_max,brake the front car may apply

    def __post_init__(self) -> None:
        check_range("rss", "response_time_s", self.response_time_s, 0.0, 10.0)
        check_range("rss", "accel_max_mps2", self.accel_max_mps2, 0.0, 20.0)
        check_range("rss", "brake_min_mps2", self.brake_min_mps2, 0.1, 20.0)
        check_range("rss", "brake_max_mps2", self.brake_max_mps2, self.brake_min_mps2, 30.0)


CV_MODELS = ("ovm", "idm")


@dataclass(frozen=True)
class SimParams:
    """Everything the step function needs besides the state."""

    dt_s: float = 0.1  # decision step: 10 Hz
    substeps: int = 1  # physics sub-steps per decision step (collisions use a swept test)
    cv_model: str = "ovm"  # car-following model of conventional vehicles: "ovm" or "idm"
    crash_decel_mps2: float = 0.8 * GRAVITY_MPS2  # a crashed car brakes to a stop at this
    ttc_cap_s: float = 100.0  # TTC and headway above this (or undefined) report as this
    road: RoadParams = field(default_factory=RoadParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    ovm: OVMParams = field(default_factory=OVMParams)
    idm: IDMParams = field(default_factory=IDMParams)
    v2v: V2VParams = field(default_factory=V2VParams)
    rss: RSSParams = field(default_factory=RSSParams)

    def __post_init__(self) -> None:
        check_range("sim", "dt_s", self.dt_s, 1e-3, 1.0)
        check_range("sim", "substeps", self.substeps, 1, 100)
        object.__setattr__(self, "substeps", whole("sim", "substeps", self.substeps))
        check_choice("sim", "cv_model", self.cv_model, CV_MODELS)
        check_range("sim", "crash_decel_mps2", self.crash_decel_mps2, 0.1, 30.0)
        check_range("sim", "ttc_cap_s", self.ttc_cap_s, 1.0, 1e6)

    @property
    def substep_s(self) -> float:
        return self.dt_s / self.substeps
