"""How large ``ddpg.actor_smoothness_penalty`` must be to matter, read off a trained run:
on the states the run's learner drives through in training (its own actor with the
preset's exploration noise, as the states its buffer holds), how much its signed
acceleration command t = tanh(z1) changes from one step to the next, and how steeply
its critic's Q rises with t at the actor's action.

The smoothness term's gradient at t is 2 C (t - t'), the rest of the actor's loss
gives dQ/dt, so C about |dQ/dt| / (2 |t - t'|) makes the two comparable.

    python benchmarks/smoothness_scale.py --checkpoint RUN/seed_0/final.pt [--n-avs 1]
        [--steps 800] [--results FILE]

Training episodes (env seeds of seed 0's first copies), no validation or held-out
ones. Writes benchmarks/results/smoothness_scale.json, or ``--results``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from planner_target import N_CVS, SCENARIO  # noqa: E402
from report import header  # noqa: E402
from safeplan.agents.checkpoint import load_learner  # noqa: E402
from safeplan.agents.networks import signed_acceleration, signed_acceleration_gradient  # noqa: E402
from safeplan.agents.trainer import Trainer  # noqa: E402
from safeplan.envs import EnvConfig  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "smoothness_scale.json"
QUANTILES = (0.5, 0.9)


def driven_states(learner, n_avs: int, steps: int) -> np.ndarray:
    """(rows, steps, obs) the learner's inputs over ``steps`` training steps of one
    seed's four env copies, with its exploration noise (no learning)."""
    env = EnvConfig.make(SCENARIO, n_avs=n_avs, n_cvs=N_CVS)
    trainer = Trainer(env, [0], learner.config, envs_per_seed=4, sharing="leader-follower",
                      env_steps=steps)  # fmt: skip
    trainer.learner = learner  # the trained one in place of the fresh one it built
    states = []
    for _ in range(steps):
        states.append(trainer.layout.to_slots(trainer.obs)[0].copy())
        trainer.step()
    return np.stack(states, axis=1)


def command_and_slope(learner, states: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(t, dQ/dt) at the actor's action, each (rows, steps)."""
    rows, steps, dim = states.shape
    obs = learner.network_input(states.reshape(1, rows * steps, dim))
    with torch.no_grad():
        actor_pass = learner.actor.forward_cached(obs)
        q, critic_pass = learner.critic.forward_cached(obs, actor_pass.out, twins=1)
        d_action = learner.critic.action_gradient(critic_pass, torch.ones_like(q))
    t = signed_acceleration(actor_pass.out)
    slope = signed_acceleration_gradient(actor_pass.out, d_action)
    return t.reshape(rows, steps), slope.reshape(rows, steps)


def spread(x: torch.Tensor) -> dict:
    x = x.abs().flatten()
    return {"mean": float(x.mean()), **{str(q): float(x.quantile(q)) for q in QUANTILES}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a learner's final.pt (with critic)")
    parser.add_argument("--n-avs", type=int, choices=(1, 2), default=1)
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--results", help="where the result goes (default: see above)")
    args = parser.parse_args()
    learner = load_learner(args.checkpoint)
    t, slope = command_and_slope(learner, driven_states(learner, args.n_avs, args.steps))
    change, dq_dt = spread(t[:, 1:] - t[:, :-1]), spread(slope)
    report = {
        **header("smoothness_scale"),
        "checkpoint": args.checkpoint,
        "n_avs": args.n_avs,
        "steps": args.steps,
        "command_change_per_step": change,  # |t - t'|
        "dq_dt": dq_dt,  # |dQ/dt| at the actor's action
        # C at which the term's gradient 2 C |t - t'| equals |dQ/dt|, on the means
        "balancing_penalty": dq_dt["mean"] / (2.0 * change["mean"]),
    }
    results = Path(args.results) if args.results else RESULTS
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    print(f"|t - t'| {change}; |dQ/dt| {dq_dt}; balancing C {report['balancing_penalty']:.3f}")
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
