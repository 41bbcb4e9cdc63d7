"""safeplan.sim: the batched highway emergency simulator (pure NumPy).

No gymnasium and no torch here: this layer knows nothing of learning. See
``docs/architecture.md`` for the state layout and the order of operations in a step.
"""

from safeplan.sim.collisions import ImpactEvents
from safeplan.sim.geometry import rectangles_overlap
from safeplan.sim.params import (
    IDMParams,
    OVMParams,
    RoadParams,
    RSSParams,
    SimParams,
    V2VParams,
    VehicleParams,
)
from safeplan.sim.scenarios import SCENARIO_NAMES, Mixed, Scenario, make_scenario
from safeplan.sim.simulator import Simulator, env_generators
from safeplan.sim.state import NEVER_S, NO_VEHICLE, SimState, empty_state
from safeplan.sim.step import InvalidActionError, refresh_surroundings, step

__all__ = [
    "NEVER_S",
    "NO_VEHICLE",
    "SCENARIO_NAMES",
    "IDMParams",
    "ImpactEvents",
    "InvalidActionError",
    "Mixed",
    "OVMParams",
    "RSSParams",
    "RoadParams",
    "Scenario",
    "SimParams",
    "SimState",
    "Simulator",
    "V2VParams",
    "VehicleParams",
    "empty_state",
    "env_generators",
    "make_scenario",
    "rectangles_overlap",
    "refresh_surroundings",
    "step",
]
