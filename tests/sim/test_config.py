"""Bad configuration values give one clear error naming the field."""

import dataclasses

import pytest

from safeplan.errors import ConfigError
from safeplan.sim import RoadParams, SimParams, Simulator, VehicleParams, make_scenario
from safeplan.sim.scenarios import SCENARIOS, Mixed


@pytest.mark.parametrize(
    ("build", "names"),
    [
        (lambda: RoadParams(length_m=-5.0), ["road.length_m", "-5.0"]),
        (lambda: RoadParams(n_lanes=2.5), ["road.n_lanes", "whole"]),
        (lambda: VehicleParams(friction_mu=0.0), ["vehicle.friction_mu", "0.05"]),
        (lambda: VehicleParams(mass_kg=float("nan")), ["vehicle.mass_kg"]),
        (lambda: SimParams(dt_s=5.0), ["sim.dt_s", "[0.001, 1.0]"]),
        (lambda: SimParams(cv_model="krauss"), ["sim.cv_model", "ovm", "idm"]),
        (lambda: SimParams(substeps=0), ["sim.substeps"]),
    ],
)
def test_params_reject_bad_values_naming_field_and_range(build, names):
    with pytest.raises(ConfigError) as err:
        build()
    message = str(err.value)
    assert "\n" not in message
    for name in names:
        assert name in message


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SimParams().dt_s = 0.2  # type: ignore[misc]


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(ConfigError, match=r"unknown scenario 'pileup'.*sudden-slowdown.*mixed"):
        make_scenario("pileup")


def test_unknown_field_lists_valid_fields():
    with pytest.raises(ConfigError, match=r"unknown field 'spead'.*speed"):
        make_scenario("sudden-slowdown", spead=3.0)


@pytest.mark.parametrize(
    ("fields", "pattern"),
    [
        ({"gap": -1.0}, r"sudden-slowdown.gap: must be in \[0.5, 500.0\] m"),
        ({"speed": (30.0, 20.0)}, "low must not exceed high"),
        ({"speed": (1.0, 2.0, 3.0)}, r"\(low, high\)"),
        ({"n_cvs": 2.5}, "n_cvs: must be a whole number"),
        ({"n_avs": (1, 2)}, "agent count is fixed"),
        ({"n_cvs": 0}, "n_cvs: must be at least 1"),
        ({"brake_decel": "hard"}, "brake_decel: must be a number"),
        ({"duration": float("inf")}, "duration"),
    ],
)
def test_scenario_field_errors(fields, pattern):
    with pytest.raises(ConfigError, match=pattern):
        make_scenario("sudden-slowdown", **fields)


def test_every_scenario_has_the_public_fields():
    common = {"n_cvs", "n_avs", "speed", "gap", "duration"}
    names = {cls.name: {f.name for f in dataclasses.fields(cls)} for cls in SCENARIOS.values()}
    for fields in names.values():
        assert common <= fields
    assert {"brake_decel", "brake_time", "brake_to_speed"} <= names["sudden-slowdown"]
    assert {"cut_in_gap", "cut_in_speed", "cut_in_duration", "brake_decel"} <= names[
        "sudden-lane-change"
    ]
    assert "obstacle_distance" in names["stalled-vehicle"]


def test_number_or_range_is_kept_as_given():
    scenario = make_scenario("sudden-slowdown", speed=25, gap=(20, 30))
    assert scenario.speed == 25.0
    assert scenario.gap == (20.0, 30.0)
    assert scenario.bounds("speed") == (25.0, 25.0)
    assert scenario.fields_dict()["gap"] == [20.0, 30.0]


def test_mixed_applies_overrides_to_kinds_that_have_them():
    mixed = make_scenario("mixed", cut_in_gap=10.0, n_cvs=3)
    assert isinstance(mixed, Mixed)
    slowdown, lane_change = mixed.members
    assert lane_change.cut_in_gap == 10.0
    assert slowdown.n_cvs == lane_change.n_cvs == 3
    with pytest.raises(ConfigError, match="mixed: unknown field 'obstacle_distance'"):
        make_scenario("mixed", obstacle_distance=50.0)
    with pytest.raises(ConfigError, match=r"mixed.kinds: unknown scenario"):
        make_scenario("mixed", kinds="sudden-slowdown,tornado")


def test_lane_outside_the_road_is_an_error():
    with pytest.raises(ConfigError, match=r"lane: the road has lanes 0..1"):
        Simulator("sudden-slowdown", params=SimParams(road=RoadParams(n_lanes=2)), lane=3)


def test_simulator_rejects_bad_seed_and_env_count():
    with pytest.raises(ConfigError, match="num_envs"):
        Simulator("sudden-slowdown", num_envs=0)
    with pytest.raises(ConfigError, match="seed"):
        Simulator("sudden-slowdown", num_envs=2, seed=[1])


def test_ranges_are_checked_against_the_road_on_their_worst_case():
    # most draws of 2..18 CVs would fit, some would not: refused up front, not at a later reset
    with pytest.raises(ConfigError, match=r"may need .* m and do not fit on the 886.0 m road"):
        Simulator("sudden-slowdown", seed=0, n_cvs=(2, 18))


def test_lane_range_beyond_the_road_and_braking_beyond_grip_are_errors():
    with pytest.raises(ConfigError, match=r"lane: the road has lanes 0..1, got \(0, 3\)"):
        Simulator("sudden-slowdown", params=SimParams(road=RoadParams(n_lanes=2)))
    with pytest.raises(ConfigError, match=r"brake_decel: at most the tyres. grip mu g = 7.85"):
        Simulator("sudden-slowdown", brake_decel=15.0)


def test_whole_number_params_accept_floats_and_numpy_ints():
    import numpy as np

    assert SimParams(substeps=2.0).substeps == 2 and isinstance(
        SimParams(substeps=2.0).substeps, int
    )
    assert RoadParams(n_lanes=np.int64(3)).n_lanes == 3
    sim = Simulator("sudden-slowdown", params=SimParams(substeps=2.0))
    sim.step(np.zeros((1, 1, 3)))


def test_zero_communication_range_is_refused():
    from safeplan.sim import V2VParams

    with pytest.raises(ConfigError, match=r"v2v.comm_range_m"):
        V2VParams(comm_range_m=0.0)


def test_seeded_partial_reset_keeps_the_s_plus_e_convention():
    import numpy as np

    sim = Simulator("sudden-slowdown", num_envs=3, seed=0)
    sim.reset(seed=10, env_mask=np.array([False, False, True]))
    alone = Simulator("sudden-slowdown", num_envs=1, seed=12)
    assert np.array_equal(sim.state.x_m[2], alone.state.x_m[0])
