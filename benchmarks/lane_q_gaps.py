"""What a lane change is worth to a lane-keeping run's critic, one step at a time: on
the states its deployed actor drives through on validation episodes (seeds 50000+,
never the held-out ones), where the actor aims at its own lane, the critic's Q at
the centre of the lane to the left or right (the better of the two, with the actor's
acceleration) less its Q at the actor's own action.

The states are split into those where the car waits (below 2 m/s, a stopped car
within 100 m ahead in its lane, and a lane beside with the gap the safety layer's
lateral check asks for) and all others. ``ddpg.lane_search_weight`` pulls the actor
toward the lane beside where this gap passes ``lane_search_margin``: it can free a
waiting car only if the gap is larger where the car waits than elsewhere.

    python benchmarks/lane_q_gaps.py --run FOLDER [--n-avs 1] [--seeds 0-9]
        [--episodes 200] [--results FILE]

The run's seed folders must hold the learner's ``final.pt`` (with its critic), not
only an exported actor. Writes benchmarks/results/lane_q_gaps.json, or ``--results``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from planner_failures import N_CVS, SCENARIO, behind_stopped_car, lane_beside_open  # noqa: E402
from report import header, validation_record  # noqa: E402
from safeplan.agents.checkpoint import load_learner_with_layout  # noqa: E402
from safeplan.agents.policies import make_policy  # noqa: E402
from safeplan.agents.policy import Policy  # noqa: E402
from safeplan.envs.observation import learner_observation  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.experiments.evaluate import run_policy  # noqa: E402
from safeplan.experiments.train import parse_seeds  # noqa: E402
from safeplan.seeds import VALIDATION_SEED  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "lane_q_gaps.json"
WAITING_BELOW_MPS = 2.0  # slower than this behind a stopped car: waiting, or about to
QUANTILES = (0.5, 0.9, 0.99, 0.999)


class Recorder(Policy):
    """A deployed learned policy that keeps each state its learner takes in, and
    whether the car waits there."""

    needs_view = True

    def __init__(self, deployed):
        self.deployed, self.name = deployed, deployed.name
        self.learner = getattr(deployed, "base", deployed).learner  # under its layer, or bare
        self.states: list[np.ndarray] = []
        self.waiting: list[np.ndarray] = []

    def reset(self, obs, env_mask=None, view=None) -> None:
        self.deployed.reset(obs, env_mask, view=view)

    def act(self, obs: np.ndarray, view=None) -> np.ndarray:
        taken_in = learner_observation(obs, view, self.learner.config.observation)
        slow = view.vx_mps < WAITING_BELOW_MPS
        waiting = behind_stopped_car(view) & lane_beside_open(view) & slow
        self.states.append(taken_in.reshape(-1, taken_in.shape[-1]).copy())
        self.waiting.append(waiting.ravel())
        return self.deployed.act(obs, view=view)


def lane_change_gaps(learner, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gap, Q at the actor's action, aims at its own lane) for each state (N, obs):
    the better lane beside's Q less the actor's own, as the lane search computes it."""
    obs = torch.as_tensor(states, dtype=torch.float32)[None]
    with torch.no_grad():
        actor_pass = learner.actor.forward_cached(obs)
        q_own, critic_pass = learner.critic.forward_cached(obs, actor_pass.out, twins=1)
        best = torch.full_like(q_own[0], -torch.inf)
        for lane in (-1.0, 1.0):
            proposal = learner.lane_proposal(actor_pass, lane)
            best = torch.maximum(best, learner.critic.requery(critic_pass, proposal)[0])
    _, staying = learner.lane_aim(actor_pass)
    return (best - q_own[0])[0].numpy(), q_own[0, 0].numpy(), staying[0].numpy()


def summary(gaps: np.ndarray, q_own: np.ndarray) -> dict:
    if gaps.size == 0:
        return {"states": 0}
    return {"states": int(gaps.size), "q_own_median": float(np.median(q_own)),
            "gap_quantiles": {str(q): float(np.quantile(gaps, q)) for q in QUANTILES},
            "share_above_0": float(np.mean(gaps > 0.0))}  # fmt: skip


def seed_gaps(folder: Path, episodes: int, n_avs: int) -> dict:
    if not (folder / "final.pt").is_file():
        raise SystemExit(f"{folder}: no final.pt (an exported actor has no critic)")
    recorder = Recorder(make_policy(str(folder)))
    run_policy(recorder, SCENARIO, episodes, VALIDATION_SEED, n_avs=n_avs, n_cvs=N_CVS)
    learner, _ = load_learner_with_layout(folder / "final.pt")
    gaps, q_own, staying = lane_change_gaps(learner, np.concatenate(recorder.states))
    waiting = np.concatenate(recorder.waiting) & staying
    other = ~np.concatenate(recorder.waiting) & staying
    return {"seed": int(folder.name.removeprefix("seed_")),
            "waiting": summary(gaps[waiting], q_own[waiting]),
            "other": summary(gaps[other], q_own[other])}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a multi-seed lane-keeping run folder")
    parser.add_argument("--n-avs", type=int, choices=(1, 2), default=1)
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    start = time.perf_counter()
    seeds = [seed_gaps(Path(args.run) / f"seed_{s}", args.episodes, args.n_avs)
             for s in parse_seeds(args.seeds)]  # fmt: skip
    report = {
        **header("lane_q_gaps"),
        "validation": validation_record(SCENARIO, args.n_avs, N_CVS, args.episodes),
        "waiting_below_mps": WAITING_BELOW_MPS,
        "seeds": seeds,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    results = Path(args.results) if args.results else RESULTS
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    for row in seeds:
        for kind in ("waiting", "other"):
            s = row[kind]
            gaps = " ".join(f"{q} {v:+.3f}" for q, v in s.get("gap_quantiles", {}).items())
            print(f"seed {row['seed']} {kind}: {s['states']} states; gap quantiles {gaps}")
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
