"""The planner's ablation: each design change against the configuration without it,
on validation episodes (seeds 50000+, apart from training and held-out ones), in
success, collision, off-road and arrival, with 95% intervals (pooled over the seeds'
episodes, an episode one cluster), beside the strong rule reference.

Each configuration is trained first (10 seeds x 500 episodes of ``mixed`` by default,
into ``--out/NAME``; a finished run folder is reused when the row's
protocol and DDPG settings are what its seeds were trained with), then evaluated.

    python benchmarks/planner_ablation.py [--seeds 0-4] [--episodes 500] [--eval-episodes 1000]

``--rows NAME,...`` takes only those rows; ``--train-only`` trains and stops (to train
rows side by side in several processes; a later run reuses the finished folders);
``--results FILE`` writes the result elsewhere (a comparison on other seeds beside
the committed one).
With ``--n-avs 2`` the result goes to planner_ablation_2av.json and the rows about
followers apply.

Writes benchmarks/results/planner_ablation.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import fields
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from report import header, validation_record  # noqa: E402
from safeplan.agents.ddpg import DDPGConfig  # noqa: E402
from safeplan.agents.policies import STRONG_RULE  # noqa: E402
from safeplan.experiments import jsonio  # noqa: E402
from safeplan.experiments.evaluate import evaluate  # noqa: E402
from safeplan.experiments.train import TrainSpec, load_spec, parse_seeds, run_training  # noqa: E402
from safeplan.seeds import VALIDATION_SEED  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "planner_ablation.json"
SCENARIO, N_CVS = "mixed", 2
METRICS = (
    "success_rate",
    "collision_rate",
    "off_road_rate",
    "arrival_rate",
    "time_of_arrival",
    "jerk",
)
# the planner preset's settings on the +-3 deg head, before the lane-keeping head took its place
PRESET_PLANNER_HEAD = {
    "action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
    "shield_store": "both", "observation": "planner-v1", "actor_preactivation_penalty": 1e-3,
    "shield_jerk_mps3": 2.0, "shield_release_mps3": 10.0, "shield_jerk_deployed_only": True,
}  # fmt: skip
# each row: (name, what it changes, the row it is compared against, DDPG overrides;
# "td3" and "reward", the learner's reward weights, go to the training spec)
CONFIGURATIONS = (
    ("paper-head", "the paper's actor head: tanh steer over +-45 deg, sigmoid throttle and brake", None, {}),
    ("planner-head", "steer over +-3 deg and one signed acceleration; steering noise scaled with it",
     "paper-head", {"action_head": "planner", "noise_sigma_steer": 0.005}),
    ("planner-head-td3", "TD3's twin critics, delayed actor and target smoothing (in each output's range)",
     "planner-head", {"action_head": "planner", "noise_sigma_steer": 0.005, "td3": True}),
    ("planner-head-gamma", "gamma 0.998: a 50 s horizon at 10 Hz, the episode's length (0.99 sees 10 s)",
     "planner-head", {"action_head": "planner", "noise_sigma_steer": 0.005, "gamma": 0.998}),
    ("planner-head-decay", "exploration decays linearly to a tenth over a seed's first 250 episodes",
     "planner-head", {"action_head": "planner", "noise_sigma_steer": 0.005, "noise_decay_episodes": 250}),
    ("planner-shield", "the safety layer (RSS, speed limit, lateral gap and road edge) in training and deployment",
     "planner-head", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss"}),
    ("planner-shield-obs", "the planner's observation: gaps, closing speeds and TTC lane by lane (planner-v1)",
     "planner-shield", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss",
                        "observation": "planner-v1"}),
    ("planner-shield-penalty", "each AV step the safety layer intervenes costs the learner 0.05 of reward",
     "planner-shield", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss", "shield_penalty": 0.05}),
    ("planner-shield-both", "where the layer acted, the buffer also keeps the actor's own action, charged the penalty "
     "(Alshiekh et al. 2018)", "planner-shield-penalty",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss", "shield_penalty": 0.05,
      "shield_store": "both"}),
    ("lane-keeping-both", "the actor sets a target line up to 1.5 lanes either side and a lane-keeping controller "
     "steers to it (the default steering noise, 0.05)", "planner-shield-both",
     {"action_head": "lane-keeping", "shield": "rss", "shield_penalty": 0.05, "shield_store": "both"}),
    ("planner-obs-both", "the planner's observation (planner-v1) in the preset: the lanes beside it, gaps and TTC",
     "planner-shield-both", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss",
                             "shield_penalty": 0.05, "shield_store": "both", "observation": "planner-v1"}),
    ("planner-comfort", "the preset learning from a comfort weight ten times the task's (w_comfort 0.02)",
     "planner-shield-both", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss",
                             "shield_penalty": 0.05, "shield_store": "both", "reward": {"w_comfort": 0.02}}),
    ("planner-gamma-both", "the preset with gamma 0.995: a 20 s horizon at 10 Hz, from an emergency to the road's end "
     "(0.99 sees 10 s)", "planner-shield-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss", "shield_penalty": 0.05,
      "shield_store": "both", "gamma": 0.995}),
    ("planner-norm-both", "the preset with running observation normalisation (each feature less its running "
     "mean, over its running standard deviation)", "planner-shield-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss", "shield_penalty": 0.05,
      "shield_store": "both", "normalize_obs": True}),
    ("planner-preact-both", "the preset with the actor's pre-activations charged 1e-3 times their mean square "
     "(a tanh held saturated, full brake from the first state, gets a gradient back)", "planner-shield-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss", "shield_penalty": 0.05,
      "shield_store": "both", "actor_preactivation_penalty": 1e-3}),
    ("planner-barrier-both", "the preset with the safety layer's control-barrier caps: the car is kept from "
     "crossing the RSS distance and the speed limit, not only brought back once it has", "planner-shield-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both"}),
    ("planner-barrier-gamma", "the barrier row with gamma 0.995", "planner-barrier-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both", "gamma": 0.995}),
    ("planner-barrier-obs", "the barrier row with the planner's observation (planner-v1): the lanes beside it, "
     "gaps and TTC", "planner-barrier-both",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both", "observation": "planner-v1"}),
    ("planner-barrier-obs-comfort", "the barrier and planner-v1 row with the layer's comfort limit in the loop: "
     "the actor's command builds up at most 1 m/s^3 from the car's acceleration, and releases at most 5 m/s^3",
     "planner-barrier-obs",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both", "observation": "planner-v1", "shield_jerk_mps3": 1.0, "shield_release_mps3": 5.0}),
    ("planner-barrier-obs-preact", "the barrier and planner-v1 row with the actor's pre-activations charged 1e-3 "
     "times their mean square (a seed held at full brake from the first state gets a gradient back)",
     "planner-barrier-obs",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both", "observation": "planner-v1", "actor_preactivation_penalty": 1e-3}),
    ("planner-barrier-obs-preact-followers", "the barrier, planner-v1 and penalty row with the leader also "
     "learning from its followers' transitions, each with its own reward (the follower stops behind stopped "
     "cars about twice as often as the leader: planner_failures)", "planner-barrier-obs-preact",
     {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss-barrier", "shield_penalty": 0.05,
      "shield_store": "both", "observation": "planner-v1", "actor_preactivation_penalty": 1e-3,
      "learn_from_followers": True}),
    ("planner-barrier-obs-preact-low-speed-steer", "the barrier, planner-v1 and penalty row with the steering "
     "range widening below 10 m/s (tan(range) = tan(3 deg) (10 m/s / v)^2, up to 45 deg): a car behind a stopped "
     "one can steer around it in a few metres at walking pace, where 3 deg needs 13.8 m (planner_failures)",
     "planner-barrier-obs-preact",
     {"action_head": "planner-low-speed-steer", "noise_sigma_steer": 0.005, "shield": "rss-barrier",
      "shield_penalty": 0.05, "shield_store": "both", "observation": "planner-v1",
      "actor_preactivation_penalty": 1e-3}),
    *((f"planner-barrier-obs-preact-low-speed-steer-{deg}", f"the low-speed steering row with its range "
       f"widening no further than {deg} deg (45 deg turns a slow car off the road)",
       "planner-barrier-obs-preact",
       {"action_head": "planner-low-speed-steer", "low_speed_steer_max_deg": float(deg), "noise_sigma_steer": 0.005,
        "shield": "rss-barrier", "shield_penalty": 0.05, "shield_store": "both", "observation": "planner-v1",
        "actor_preactivation_penalty": 1e-3}) for deg in (10, 20)),
    # the preset's later steps, each against the preset before it
    ("preset-planner-head", "the barrier, planner-v1 and penalty row deployed with the safety layer's comfort limit "
     "(commands build up at most 2 m/s^3 from the car's acceleration and release at most 10 m/s^3)",
     "planner-barrier-obs-preact", {**PRESET_PLANNER_HEAD}),
    ("preset-lane-keeping", "the lane-keeping head in place of +-3 deg: the actor sets a target line up to 1.5 "
     "lanes either side and the rules' lane-keeping controller steers to it over +-45 deg (steering noise 0.005)",
     "preset-planner-head", {**PRESET_PLANNER_HEAD, "action_head": "lane-keeping"}),
    ("preset-lane-keeping-noise", "steering noise 0.05 in place of 0.005 on the lane-keeping head: a held offset "
     "moves the car about a fifth of a lane, where 0.005 moved it 0.02 of one", "preset-lane-keeping",
     {**PRESET_PLANNER_HEAD, "action_head": "lane-keeping", "noise_sigma_steer": 0.05}),
    ("planner-shield-followers", "the leader also learns from its followers' transitions, each with its own reward",
     "planner-shield-both", {"action_head": "planner", "noise_sigma_steer": 0.005, "shield": "rss",
                             "shield_penalty": 0.05, "shield_store": "both", "learn_from_followers": True}),
)  # fmt: skip
# rows that mean something with 2 AVs or more
NEEDS_FOLLOWERS = {"planner-shield-followers", "planner-barrier-obs-preact-followers"}
# the rules every row is read against: the strong rule reference, and the same driver
# under this project's full safety layer
REFERENCES = (STRONG_RULE, "safety:idm-mobil@desired_speed_kmh=120")


def train(name: str, overrides: dict, args, out: Path) -> Path:
    ddpg = dict(overrides)
    spec = TrainSpec(
        scenario=SCENARIO, mode="cooperative", n_avs=args.n_avs, episodes=args.episodes,
        seeds=tuple(parse_seeds(args.seeds)), sharing="leader-follower",
        fields={"n_cvs": N_CVS}, td3=bool(ddpg.pop("td3", False)),
        reward=dict(ddpg.pop("reward", {})), ddpg=ddpg,
    )  # fmt: skip
    folder = out / (name if args.n_avs == 1 else f"{name}_{args.n_avs}av")
    resume = (folder / "train.json").is_file()
    if resume:
        check_holds(folder, spec)
    run_training(folder, spec, resume=resume)
    return folder


def protocol(spec: TrainSpec) -> dict:
    """A training spec less its learner settings (``preset``, ``ddpg``, ``td3``)."""
    return {k: v for k, v in spec.to_json().items() if k not in ("preset", "ddpg", "td3")}


def trained_settings(folder: Path, held: TrainSpec) -> DDPGConfig:
    """What a folder's first seed was trained with; a run not finished yet has no
    ``config.json`` and resumes with its ``train.json`` as this safeplan reads it."""
    config = folder / f"seed_{held.seeds[0]}" / "config.json"
    if not config.is_file():
        return held.ddpg_config()
    return DDPGConfig(**json.loads(config.read_text())["ddpg"])  # it makes hidden a tuple


def check_holds(folder: Path, spec: TrainSpec) -> None:
    """A run folder reused for a row must hold the row's training: the same protocol
    (scenario, AVs, seeds, episodes, sharing) and the same DDPG settings, read from
    what its seeds were trained with (``config.json``; a setting newer than the run at
    its default), not from its ``train.json``, whose preset may have changed since."""
    held = load_spec(folder)
    mine, theirs = protocol(spec), protocol(held)
    differ = [k for k in mine if mine[k] != theirs.get(k)]
    if differ:
        raise SystemExit(f"{folder}: holds another protocol ({differ[0]} {theirs.get(differ[0])!r}, "
                         f"the row's {mine[differ[0]]!r}); use another --out")  # fmt: skip
    trained = trained_settings(folder, held)
    wanted = spec.ddpg_config()
    differ = [
        f.name for f in fields(DDPGConfig) if getattr(trained, f.name) != getattr(wanted, f.name)
    ]
    if differ:
        k = differ[0]
        raise SystemExit(f"{folder}: was trained with ddpg.{k}={getattr(trained, k)!r}, the row wants "
                         f"{getattr(wanted, k)!r}; use another --out")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--n-avs", type=int, default=1)
    parser.add_argument("--eval-episodes", type=int, default=1000)
    parser.add_argument("--out", default="runs/planner_ablation", help="run folders")
    parser.add_argument("--rows", help="comma-separated rows (default: every row that applies)")
    parser.add_argument("--train-only", action="store_true", help="train the rows, then stop")
    parser.add_argument(
        "--results",
        help="where the result goes (default: benchmarks/results/"
        "planner_ablation.json, or planner_ablation_2av.json with --n-avs 2)",
    )
    args = parser.parse_args()
    out = Path(args.out)
    start = time.perf_counter()
    known = [name for name, *_ in CONFIGURATIONS]
    applies = [name for name in known if args.n_avs > 1 or name not in NEEDS_FOLLOWERS]
    chosen = args.rows.split(",") if args.rows else applies
    unknown = sorted(set(chosen) - set(applies))
    if unknown:
        parser.error(f"row {unknown[0]!r} does not apply here; valid: {', '.join(applies)}")
    configurations = [row for row in CONFIGURATIONS if row[0] in chosen]
    folders = {name: train(name, overrides, args, out) for name, _, _, overrides in configurations}
    if args.train_only:
        return
    result = evaluate([*map(str, folders.values()), *REFERENCES], SCENARIO, args.eval_episodes,
                      VALIDATION_SEED, n_avs=args.n_avs, n_cvs=N_CVS)  # fmt: skip
    rows = []
    for name, change, against, overrides in configurations:
        group = result["groups"][str(folders[name])]
        rows.append({
            "name": name, "change": change, "against": against, "ddpg": overrides,
            "pooled": {k: group["pooled"][k] for k in (*METRICS, "interventions") if k in group["pooled"]},
            "across_seeds": {k: group["across_seeds"][k] for k in (*METRICS, "interventions")
                             if k in group["across_seeds"]},
        })  # fmt: skip
    report = {
        **header("planner_ablation"),
        "validation": validation_record(SCENARIO, args.n_avs, N_CVS, args.eval_episodes),
        "rows": rows,
        **{name: {k: result["policies"][name][k] for k in METRICS} for name in REFERENCES},
        "wall_s": round(time.perf_counter() - start, 1),
    }  # fmt: skip
    results = (
        Path(args.results)
        if args.results
        else (
            RESULTS
            if args.n_avs == 1
            else RESULTS.with_name(f"planner_ablation_{args.n_avs}av.json")
        )
    )
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(jsonio.dumps(report, indent=2) + "\n")
    for row in rows:
        pooled = row["pooled"]
        print(f"{row['name']:14s} success {pooled['success_rate']['value']:.3f} collision "
              f"{pooled['collision_rate']['value']:.3f} off-road {pooled['off_road_rate']['value']:.3f} "
              f"arrival {pooled['arrival_rate']['value']:.3f}")  # fmt: skip
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
