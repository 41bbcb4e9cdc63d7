"""How a run's AVs fail on validation episodes (seeds 50000+, never the held-out ones):
each AV-episode that does not succeed is a collision, off the road, or a car that
never arrives. A car that never arrives is either stopped at the end of the episode
(below 0.5 m/s) or still moving, too slow to reach the road's end in time. For the
stopped ones the report says whether the actor's acceleration pre-activation on its
last state sat beyond tanh's saturation toward braking (z < -3.8, where tanh's
slope is below 1e-3): a car held at full brake where the critic's gradient can hardly
move it (``benchmarks/planner_saturation.py`` reads the same on first states); and
whether a stopped car sits in its own lane within 100 m ahead of it (a car that would
have to change lanes to go on) or its lane ahead is clear. For the stops behind a
stopped car it also says whether a lane beside offered the gap the safety layer's
lateral check asks for, and how far back the car stopped, against the least gap in
which the run's action head can take a car around another at its widest steering
(``pass_distance_m``: 13.8 m for the planner head's +-3 deg of wheel, 2.6 m for the
45 deg the lane-keeping controller may command).

Each seed of the run folder is read as it is deployed (under the layer it was trained
with, if any), and each AV by its index (with leader-follower sharing, AV 0 is the
first leader chosen and AV 1 drives behind it at the start).

    python benchmarks/planner_failures.py --run FOLDER [--n-avs 1] [--episodes 1000]
        [--comfort J,R] [--results FILE]

``--comfort J,R`` deploys each seed with the layer's comfort limit
(``ddpg.shield_jerk_deployed_only``), as ``planner_check.py --candidate-comfort`` does.

Writes benchmarks/results/planner_failures.json (planner_failures_2av.json with
--n-avs 2), or ``--results``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from planner_check import parse_comfort, with_comfort  # noqa: E402
from planner_saturation import SATURATED, preactivations  # noqa: E402
from report import header, validation_record  # noqa: E402
from safeplan.agents.networks import PLANNER_STEER_DEG  # noqa: E402
from safeplan.agents.policies import make_policy  # noqa: E402
from safeplan.agents.policy import Policy  # noqa: E402
from safeplan.agents.safety import SafetyParams, gap_acceptable  # noqa: E402
from safeplan.envs.observation import learner_observation  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.experiments.evaluate import run_policy, seed_folders  # noqa: E402
from safeplan.seeds import VALIDATION_SEED  # noqa: E402
from safeplan.sim.params import VehicleParams  # noqa: E402

RESULTS = Path(__file__).parent / "results"  # planner_failures.json, planner_failures_2av.json
SCENARIO, N_CVS = "mixed", 2
STOPPED_MPS = 0.5  # below this at the end of the episode, a car that never arrived is stopped
BLOCKED_WITHIN_M = 100.0  # a stopped leader this close in the own lane blocks the lane
ACCEL = 1  # the planner head's acceleration output (0: steer; the third is unused)
GAP_QUANTILES = (0.1, 0.5, 0.9)
LATERAL_CHECK = SafetyParams()  # the gap a lane beside must offer for the layer to allow a change
VEHICLE = VehicleParams()  # the AVs' default vehicle


def pass_distance_m(steer_deg: float, vehicle: VehicleParams = VEHICLE) -> float:
    """How far a car driving straight must go forward to move one car width sideways
    with its wheel at ``steer_deg`` (the kinematic bicycle's circle of radius
    wheelbase / tan(steer)): the least gap, at any speed, in which it can steer around
    a stopped car in its lane."""
    radius = vehicle.wheelbase_m / math.tan(math.radians(steer_deg))
    side = vehicle.width_m
    return math.sqrt(2.0 * radius * side - side * side)


def widest_steer_deg(ddpg: dict, vehicle: VehicleParams = VEHICLE) -> float:
    """The widest wheel angle [deg] a run's action head (its config's ``ddpg``) commands:
    the planner head's 3 deg, the low-speed head's widest range, or the vehicle's."""
    head = ddpg.get("action_head", "driving")
    if head == "planner":
        return PLANNER_STEER_DEG
    if head == "planner-low-speed-steer":
        return float(ddpg.get("low_speed_steer_max_deg", vehicle.max_steer_deg))
    return vehicle.max_steer_deg


def behind_stopped_car(view) -> np.ndarray:
    """(E, A) bool: a stopped car within BLOCKED_WITHIN_M ahead in the own lane."""
    return view.has_leader & (view.gap_m < BLOCKED_WITHIN_M) & (view.leader_speed_mps < STOPPED_MPS)


def lane_beside_open(view) -> np.ndarray:
    """(E, A) bool: a lane beside offers the gap the layer's lateral check asks for."""
    return gap_acceptable(view.left, view.vx_mps, LATERAL_CHECK) | gap_acceptable(
        view.right, view.vx_mps, LATERAL_CHECK
    )


class LastState(Policy):
    """A deployed learned policy that also keeps, for each AV, its speed and its
    actor's acceleration pre-activation on the last step it drove (``run_policy``'s
    ``on_step`` says which AVs drove)."""

    needs_view = True

    def __init__(self, deployed, episodes: int, n_avs: int):
        self.deployed = deployed
        self.learner = getattr(deployed, "base", deployed).learner  # under its layer, or bare
        self.name = deployed.name
        self.speed_mps = np.zeros((episodes, n_avs))
        self.accel_z = np.zeros((episodes, n_avs))
        self.blocked = np.zeros((episodes, n_avs), dtype=bool)
        self.gap_m = np.full((episodes, n_avs), np.inf)  # to the car ahead in the own lane
        self.side_open = np.zeros((episodes, n_avs), dtype=bool)  # a lane beside has room
        self._now: tuple[np.ndarray, ...] | None = None

    def reset(self, obs, env_mask=None, view=None) -> None:
        self.deployed.reset(obs, env_mask, view=view)

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        taken_in = learner_observation(obs, view, self.learner.config.observation)
        flat = taken_in.reshape(-1, taken_in.shape[-1])
        z = preactivations(self.learner, flat)[:, ACCEL].reshape(obs.shape[:2])
        gap = np.where(view.has_leader, view.gap_m, np.inf)
        self._now = (view.vx_mps.copy(), z, behind_stopped_car(view), gap, lane_beside_open(view))
        return self.deployed.act(obs, view=view)

    def on_step(self, active: np.ndarray, info: dict) -> None:
        speed, z, blocked, gap, side_open = self._now
        self.speed_mps = np.where(active, speed, self.speed_mps)
        self.gap_m = np.where(active, gap, self.gap_m)
        self.side_open = np.where(active, side_open, self.side_open)
        self.accel_z = np.where(active, z, self.accel_z)
        self.blocked = np.where(active, blocked, self.blocked)


def shares(counts: dict[str, int], total: int) -> dict[str, float]:
    return {name: count / total for name, count in counts.items()}


def seed_failures(seed_folder: Path, episodes: int, n_avs: int, deploy=make_policy) -> dict:
    """Each AV index's AV-episodes by outcome, as shares of its episodes, the seed's
    policy as ``deploy`` builds it from its folder."""
    policy = LastState(deploy(str(seed_folder)), episodes, n_avs)
    outcomes = run_policy(policy, SCENARIO, episodes, VALIDATION_SEED, on_step=policy.on_step,
                          n_avs=n_avs, n_cvs=N_CVS)  # fmt: skip
    collided = outcomes.collided.astype(bool)
    off_road = outcomes.off_road & ~collided
    arrived = np.isfinite(outcomes.arrival_s) & ~collided & ~off_road
    never = ~arrived & ~collided & ~off_road
    stopped = never & (policy.speed_mps < STOPPED_MPS)
    held = stopped & (policy.accel_z < -SATURATED)
    blocked = stopped & policy.blocked
    by_av = []
    for av in range(n_avs):
        counts = {"success": arrived[:, av].sum(), "collision": collided[:, av].sum(),
                  "off_road": off_road[:, av].sum(), "stopped": stopped[:, av].sum(),
                  "stopped_behind_stopped_car": blocked[:, av].sum(),
                  "stopped_behind_stopped_car_side_open": (blocked & policy.side_open)[:, av].sum(),
                  "stopped_at_full_brake": held[:, av].sum(),
                  "moving": (never & ~stopped)[:, av].sum()}  # fmt: skip
        by_av.append(shares({k: int(v) for k, v in counts.items()}, episodes))
    gaps = [policy.gap_m[:, av][blocked[:, av]].tolist() for av in range(n_avs)]
    commands = [np.tanh(policy.accel_z[:, av][blocked[:, av]]).tolist() for av in range(n_avs)]
    return {"seed": int(seed_folder.name.removeprefix("seed_")), "by_av": by_av,
            "blocked_gaps_m": gaps, "blocked_accel_commands": commands}  # fmt: skip


def quantiles(values: np.ndarray) -> dict[str, float]:
    """GAP_QUANTILES of ``values`` (none of an empty array)."""
    return {str(q): float(np.quantile(values, q)) for q in GAP_QUANTILES} if values.size else {}


def blocked_gaps(seeds: list[dict], n_avs: int, pass_m: float) -> list[dict]:
    """Each AV index's gaps to the stopped car ahead, over every seed's stops behind
    one: quantiles, and the share shorter than the head's pass distance ``pass_m``; and
    the quantiles of the actor's acceleration command there (tanh of its
    pre-activation: -1 full brake, +1 full throttle, before the layer)."""
    table = []
    for av in range(n_avs):
        gaps = np.array([g for s in seeds for g in s["blocked_gaps_m"][av]])
        commands = np.array([c for s in seeds for c in s["blocked_accel_commands"][av]])
        share = float(np.mean(gaps < pass_m)) if gaps.size else math.nan
        table.append({"stops": int(gaps.size), "quantiles_m": quantiles(gaps),
                      "below_pass_distance": share,
                      "accel_command_quantiles": quantiles(commands)})  # fmt: skip
    return table


def pooled(seeds: list[dict], n_avs: int) -> list[dict]:
    """Each AV index's shares averaged over the seeds (each seed the same episodes)."""
    keys = seeds[0]["by_av"][0]
    return [{k: float(np.mean([s["by_av"][av][k] for s in seeds])) for k in keys}
            for av in range(n_avs)]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a multi-seed DDPG run folder")
    parser.add_argument("--n-avs", type=int, choices=(1, 2), default=1)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument(
        "--comfort",
        metavar="J,R",
        help="deploy with the layer's comfort limit J m/s^3, releasing at R (a shielded run)",
    )
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    folders = seed_folders(args.run)
    if folders is None:
        parser.error(f"--run {args.run}: not a multi-seed run folder")
    comfort = parse_comfort(parser, "--comfort", args.comfort)
    deploy = with_comfort(comfort) if comfort else make_policy
    ddpg = json.loads((Path(folders[0]) / "config.json").read_text())["ddpg"]
    steer_deg = widest_steer_deg(ddpg)
    pass_m = pass_distance_m(steer_deg)
    start = time.perf_counter()
    seeds = [seed_failures(folder, args.episodes, args.n_avs, deploy) for folder in folders]
    report = {
        **header("planner_failures"),
        "validation": validation_record(SCENARIO, args.n_avs, N_CVS, args.episodes),
        "deployed_comfort_mps3": comfort,
        "stopped_below_mps": STOPPED_MPS,
        "saturated_beyond": SATURATED,
        # shares of each AV index's AV-episodes, averaged over the seeds
        "pooled_by_av": pooled(seeds, args.n_avs),
        # the gap to the stopped car ahead at each stop behind one, against the least gap
        # in which the run's head, at its widest steering, can take the car around it
        "action_head": ddpg.get("action_head", "driving"),
        "pass_steer_deg": steer_deg,
        "pass_distance_m": pass_m,
        "blocked_gaps_by_av": blocked_gaps(seeds, args.n_avs, pass_m),
        "seeds": seeds,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    name = "planner_failures.json" if args.n_avs == 1 else f"planner_failures_{args.n_avs}av.json"
    results = Path(args.results) if args.results else RESULTS / name
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    for av, row in enumerate(report["pooled_by_av"]):
        print(f"AV {av}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
        print(f"  gaps behind a stopped car: {report['blocked_gaps_by_av'][av]}")
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
