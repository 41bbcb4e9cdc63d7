"""Write docs/benchmarks.md from benchmarks/results/*.json: each measured figure with
its date, its machine and the peer it is compared with. The date is the file's own
``date`` field, else the date of the last commit that changed the file.

    python benchmarks/docs_benchmarks.py
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
OUT = ROOT / "docs" / "benchmarks.md"


def committed_date(path: Path) -> str:
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%cs", "--", str(path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=30)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "not committed yet"


def machine_of(data: dict) -> str:
    meta = data.get("meta", {}) if isinstance(data.get("meta"), dict) else {}
    return str(data.get("machine") or meta.get("machine") or "not recorded")


def f(x: float, digits: int = 1) -> str:
    return f"{x:,.{digits}f}"


def cell(m: dict) -> str:
    """A value with its 95% interval."""
    return f"{f(m['value'], 3)} [{f(m['low'], 3)}, {f(m['high'], 3)}]"


def sim_throughput(d: dict) -> list[str]:
    return [f"- {c['num_envs']} envs x {c['num_vehicles']} vehicles: {f(c['vehicle_steps_per_s'], 0)} "
            "vehicle-steps/s" for c in d["cases"]]  # fmt: skip


def env_throughput(d: dict) -> list[str]:
    lines = [f"- one Gymnasium env, {r['vehicles']} vehicles: {f(r['safeplan_steps_per_s'], 0)} steps/s, "
             f"highway-env `highway-v0` {f(r['highway_env_steps_per_s'], 0)}: **{f(r['ratio'])}x**"
             for r in d["single"]]  # fmt: skip
    lines += [f"- vector env, {r['num_envs']} copies: {f(r['agent_steps_per_s'], 0)} agent-steps/s"
              for r in d["vector"]]  # fmt: skip
    return lines


def ddpg_vs_sb3(d: dict) -> list[str]:
    lines = []
    for r in d["rows"]:
        lines.append(
            f"- {r['env']}, batch {r['batch']}, {r['steps']} steps: SB3 {f(r['sb3_env_steps_per_s'])} "
            f"env steps/s; safeplan one run **{f(r['single_run_speedup_vs_sb3'], 2)}x**, 10 seeds at once "
            f"**{f(r['ten_seeds_speedup_vs_one_sb3_run'], 2)}x** SB3's one run; held-out return "
            f"safeplan {f(r['safeplan_eval_return_mean'])} against SB3 {f(r['sb3_eval_return_mean'])}"
        )
    return lines


def ppo_seeds(d: dict) -> list[str]:
    return [f"- SB3 PPO one seed at a time {f(d['sb3']['transitions_per_s'], 0)} transitions/s; "
            f"{d['seed_batched']['seeds']} seeds batched {f(d['seed_batched']['transitions_per_s'], 0)}: "
            f"**{f(d['speedup'], 2)}x**"]  # fmt: skip


def train_workers(d: dict) -> list[str]:
    return [f"- {name}: {f(d['median_wall_s'][name])} s, {f(d['speedup_over_one_process'][name], 2)}x one process"
            for name in d["median_wall_s"]]  # fmt: skip


def feasibility(d: dict) -> list[str]:
    lines = [f"- every scenario feasible: **{d['every_scenario_feasible']}** "
             f"({d['held_out']['episodes']} held-out episodes per row, {d['held_out']['duration_s']} s episodes)"]  # fmt: skip
    for r in d["rows"]:
        strong = r["rss-idm-mobil-120"]
        lines.append(f"- {r['scenario']}, {r['n_avs']} AV: strong rule arrives {f(strong['arrival_rate'][0], 3)}, "
                     f"collides {f(strong['collision_rate'][0], 4)}; no-op collides {f(r['no-op']['collision_rate'][0], 3)}")  # fmt: skip
    return lines


def learning_curve(d: dict) -> list[str]:
    lines = []
    for name, preset in d["presets"].items():
        per_seed = lambda key, seeds=preset["seeds"]: ", ".join(f(s[key], 2) for s in seeds)  # noqa: E731
        lines.append(
            f"- `{name}` ({preset['budget']}): {f(preset['wall_s'])} s; held-out per seed: collision "
            f"{per_seed('eval_collision_rate')}, off-road {per_seed('eval_off_road_rate')}, "
            f"arrival {per_seed('eval_arrival_rate')}"
        )
    return lines


def validation(v: dict) -> str:
    """A validation block: how many episodes of which scenario, from which seed, with how
    many AVs and CVs."""
    return (f"{v['episodes']} episodes of `{v['scenario']}` from seed {v['first_seed']}, "
            f"{v['n_avs']} AV, {v['n_cvs']} CVs")  # fmt: skip


def deployed_comfort(comfort: dict | None) -> str:
    """A comfort limit set at deployment (``deployed_comfort_mps3``), or "" for none."""
    if not comfort:
        return ""
    return f"deployed with the comfort limit {comfort['jerk']:g} m/s^3 (release {comfort['release']:g})"


def planner_ablation(d: dict) -> list[str]:
    v = d["validation"]
    lines = [f"- validation: {validation(v)}; pooled over the seeds' episodes, 95% intervals"]  # fmt: skip
    for r in d["rows"]:
        p = r["pooled"]
        against = f" (against {r['against']})" if r["against"] else ""
        shield = (
            f", safety layer acted on {f(p['interventions']['value'], 3)} of AV steps"
            if "interventions" in p
            else ""
        )
        lines.append(f"- `{r['name']}`{against}: success {cell(p['success_rate'])}, collision "
                     f"{cell(p['collision_rate'])}, off-road {cell(p['off_road_rate'])}, arrival "
                     f"{cell(p['arrival_rate'])}{shield}; {r['change']}")  # fmt: skip
    for name in (k for k in d if k.startswith(("rss-", "safety:"))):
        rule = d[name]
        lines.append(f"- reference `{name}`: success {cell(rule['success_rate'])}, "
                     f"collision {cell(rule['collision_rate'])}, arrival {cell(rule['arrival_rate'])}")  # fmt: skip
    return lines


def planner_saturation(d: dict) -> list[str]:
    v = d["validation"]
    lines = [f"- `{d['actors']}` on the first state of {v['episodes']} validation episodes of "
             f"`{v['scenario']}` from seed {v['first_seed']}; saturated: |z| > {d['saturated_beyond']}"]  # fmt: skip
    for row in d["seeds"]:
        a = row["accel_preactivation"]
        lines.append(f"- seed {row['seed']}: training success {f(row['training_success_last_50'], 2)} "
                     f"(last 50 episodes), acceleration pre-activation {a['mean']:+.1f} "
                     f"[{a['min']:+.1f}, {a['max']:+.1f}], saturated on "
                     f"{f(row['accel_saturated_share'], 2)} of the states")  # fmt: skip
    return lines


def paired(test: dict) -> str:
    """A paired difference with its interval; none where one side never arrived."""
    return "none (no arrivals to pair)" if test["value"] is None else cell(test)


def planner_target(d: dict) -> list[str]:
    h = d["held_out"]
    lines = [f"- held out: {h['episodes']} episodes of `{h['scenario']}` from seed {h['first_seed']}, "
             f"{h['n_cvs']} CVs; differences are learned minus `rss-idm-mobil-120`, paired per episode, "
             f"95% intervals; target met: **{d['target_met']}**"]  # fmt: skip
    for row in d["rows"]:
        rule = row["rss-idm-mobil-120"]
        lines.append(f"- {row['n_avs']} AV, `rss-idm-mobil-120`: success {cell(rule['success_rate'])}, "
                     f"collision {cell(rule['collision_rate'])}")  # fmt: skip
        for name in (k for k in row if k.startswith("planner")):
            entry, tests = row[name], row[name]["against_rule"]
            held = entry["held_out"]
            verdict = ", ".join(f"{k} {paired(t)} {'holds' if t['holds'] else 'fails'}"
                                for k, t in tests.items())  # fmt: skip
            fall = entry["training_failures_fall"]
            lines.append(f"- {row['n_avs']} AV, `{name}`: success {cell(held['success_rate'])}, collision "
                         f"{cell(held['collision_rate'])}, off-road {cell(held['off_road_rate'])}; against the "
                         f"rule: {verdict}; training failures last - first block {cell(fall)} "
                         f"{'falls' if fall['holds'] else 'does not fall'}")  # fmt: skip
        for scenario, entry in row.get("every_scenario", {}).items():
            rule, planner = entry["rss-idm-mobil-120"], entry["planner"]
            verdict = ", ".join(f"{k} {f(t['value'], 3)} {'holds' if t['holds'] else 'fails'}"
                                for k, t in entry["against_rule"].items())  # fmt: skip
            lines.append(f"- {row['n_avs']} AV, `planner` on `{scenario}`: success {cell(planner['success_rate'])} "
                         f"(rule {f(rule['success_rate']['value'], 3)}), collision {cell(planner['collision_rate'])} "
                         f"(rule {f(rule['collision_rate']['value'], 3)}); against the rule: {verdict}")  # fmt: skip
    return lines


def planner_jerk(d: dict) -> list[str]:
    v = d["validation"]
    lines = [f"- validation: {validation(v)}, the {v['seeds']} actors of {d['policies']} pooled"]  # fmt: skip
    for r in d["rows"]:
        limit = (
            "the actor's own command"
            if r["command_jerk_mps3"] is None
            else f"comfort limit {r['command_jerk_mps3']:g} m/s^3 "
            f"(release {r.get('command_release_mps3') or r['command_jerk_mps3']:g})"
        )
        layer = f"{r.get('longitudinal', 'reactive')} layer"
        lines.append(f"- {layer}, {limit}: jerk {f(r['jerk']['value'], 2)} m/s^3, success {f(r['success_rate']['value'], 3)}, "
                     f"arrival {f(r['time_of_arrival']['value'])} s, safety layer acting on "
                     f"{f(r['interventions']['value'], 3)} of AV steps")  # fmt: skip
    for form, checks in d.get("switching", {}).items():
        lines.append(f"- {form} layer, steps where a check switched on or off (share of AV steps, "
                     "share of the jerk): " + ", ".join(
                         f"{name} {f(c['steps'], 3)}, {f(c['jerk'], 3)}" for name, c in checks.items()))  # fmt: skip
    rule = d["rss-idm-mobil-120"]
    lines.append(f"- `rss-idm-mobil-120`: jerk {f(rule['jerk']['value'], 2)} m/s^3, success "
                 f"{f(rule['success_rate']['value'], 3)}")  # fmt: skip
    return lines


def planner_check(d: dict) -> list[str]:
    v = d["validation"]
    lines = [f"- validation: {validation(v)}, every seed on the same episodes"]  # fmt: skip

    def tests(against: dict) -> str:
        return ", ".join(f"{k} {cell(t)}" for k, t in against.items())

    for role in ("candidate", "against"):
        run, m = d[role], d[role]["validation"]
        comfort = run.get("deployed_comfort_mps3")
        deployed = f", {deployed_comfort(comfort)}" if comfort else ""
        lines.append(f"- {role} `{run['folder']}` ({len(run['seeds'])} seeds, {run['ddpg']}{deployed}): success "
                     f"{cell(m['success_rate'])}, by seed {' '.join(f(x, 2) for x in run['success_by_seed'])}; "
                     f"collision {f(m['collision_rate']['value'], 3)}, arrival {f(m['time_of_arrival']['value'])} s, "
                     f"jerk {f(m['jerk']['value'], 2)} m/s^3; against the rule: {tests(run['against_rule'])}")  # fmt: skip
    lines.append(f"- candidate against the other: {tests(d['candidate_against'])}")
    rule = d["rss-idm-mobil-120"]
    lines.append(f"- `rss-idm-mobil-120`: success {f(rule['success_rate']['value'], 3)}, arrival "
                 f"{f(rule['time_of_arrival']['value'])} s, jerk {f(rule['jerk']['value'], 2)} m/s^3")  # fmt: skip
    return lines


def planner_failures(d: dict) -> list[str]:
    v = d["validation"]
    lines = [f"- validation: {validation(v)}; shares of each AV's episodes, averaged over "
             f"{len(d['seeds'])} seeds; stopped: below {d['stopped_below_mps']} m/s at the end, "
             f"at full brake: acceleration pre-activation below -{d['saturated_beyond']}"]  # fmt: skip
    if d.get("deployed_comfort_mps3"):
        lines.append(f"- {deployed_comfort(d['deployed_comfort_mps3'])}")
    for av, row in enumerate(d["pooled_by_av"]):
        lines.append(f"- AV {av}: success {f(row['success'], 3)}, collision {f(row['collision'], 3)}, "
                     f"off-road {f(row['off_road'], 3)}, stopped {f(row['stopped'], 3)} (behind a stopped "
                     f"car {f(row['stopped_behind_stopped_car'], 3)}, at full brake "
                     f"{f(row['stopped_at_full_brake'], 3)}), moving but not arrived {f(row['moving'], 3)}")  # fmt: skip
        if "blocked_gaps_by_av" in d and d["blocked_gaps_by_av"][av]["stops"]:
            lines.append(
                f"  - {blocked_stops(row, d['blocked_gaps_by_av'][av], *pass_geometry(d))}"
            )
    return lines


def pass_geometry(d: dict) -> tuple[float, str]:
    """(pass distance [m], whose steering) of a planner_failures file: its run's head
    at its widest, or, in a file written before it said so, the planner head's 3 deg."""
    if "pass_distance_m" not in d:  # whatever head the run had
        return d["planner_pass_distance_m"], "the planner head's +-3 deg (whatever the run's head)"
    return d["pass_distance_m"], f"the {d['action_head']} head's {f(d['pass_steer_deg'])} deg"


def blocked_stops(row: dict, gaps: dict, pass_m: float, steering: str) -> str:
    """The stops behind a stopped car: room beside, gap and the actor's command."""
    q, c = gaps["quantiles_m"], gaps["accel_command_quantiles"]
    below = gaps.get("below_pass_distance", gaps.get("below_planner_pass_distance"))
    return (f"behind a stopped car: a lane beside open to the layer in "
            f"{f(row['stopped_behind_stopped_car_side_open'], 3)}; gap to it {f(q['0.1'], 1)}, "
            f"{f(q['0.5'], 1)}, {f(q['0.9'], 1)} m (10th, 50th, 90th percentile), "
            f"{f(below, 2)} of the stops closer than the {f(pass_m, 1)} m {steering} "
            f"of wheel need to pass; the actor's "
            f"acceleration command {f(c['0.1'], 2)}, {f(c['0.5'], 2)}, {f(c['0.9'], 2)}")  # fmt: skip


def generic(d: dict) -> list[str]:
    """Top-level numbers of a file without a summary of its own."""
    lines = []
    for key, value in d.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            lines.append(f"- {key}: {value:,.4g}")
        elif isinstance(value, dict) and all(isinstance(v, (int, float)) for v in value.values()):
            lines.append(f"- {key}: " + ", ".join(f"{k} {v:,.4g}" for k, v in value.items()))
    return lines or ["- (see the file: no top-level figures)"]


def lane_q_gaps(d: dict) -> list[str]:
    lines = [f"- validation: {validation(d['validation'])}; states where the actor aims at its own lane; "
             f"waiting: below {f(d['waiting_below_mps'])} m/s behind a stopped car, a lane beside open; "
             "gap: the critic's Q at the better lane beside less at the actor's own action"]  # fmt: skip
    for row in d["seeds"]:
        parts = []
        for kind in ("waiting", "other"):
            s = row[kind]
            if s["states"]:
                q = s["gap_quantiles"]
                parts.append(f"{kind} {s['states']} states, own Q {f(s['q_own_median'], 2)}, gap "
                             f"{f(q['0.5'], 3)} / {f(q['0.99'], 3)} (median / 99th)")  # fmt: skip
            else:
                parts.append(f"{kind}: none")
        lines.append(f"- seed {row['seed']}: " + "; ".join(parts))
    return lines


def training_compare(d: dict) -> list[str]:
    first, last = d["episodes"]
    differ = ", ".join(f"{k} {v[0]} (against {v[1]})" for k, v in d["settings_that_differ"].items())
    lines = [f"- candidate `{d['candidate']}` ({differ or 'the same settings'}) against `{d['against']}`, "
             f"training episodes {first}-{last}, "
             f"{len(d['seeds'])} seeds paired; success by seed "
             + " ".join(f(v, 2) for v in d["success_by_seed"]["candidate"]) + " against "
             + " ".join(f(v, 2) for v in d["success_by_seed"]["against"])]  # fmt: skip
    for column, row in d["columns"].items():
        lines.append(f"- {column}: {f(row['candidate'], 3)} against {f(row['against'], 3)}, "
                     f"difference {cell(row['difference'])}")  # fmt: skip
    return lines


SUMMARIES = {
    "sim_throughput": ("Batched simulator throughput", "python benchmarks/sim_throughput.py", "", sim_throughput),
    "env_throughput": ("Environment throughput", "python benchmarks/env_throughput.py", "highway-env", env_throughput),
    "ddpg_vs_sb3": ("DDPG against Stable-Baselines3", "python benchmarks/ddpg_vs_sb3.py", "SB3 DDPG", ddpg_vs_sb3),
    "ppo_seeds": ("Seed-batched PPO against SB3", "python benchmarks/ppo_seeds.py", "SB3 PPO", ppo_seeds),
    "train_workers": ("Training on both cores", "python benchmarks/train_workers.py", "one process", train_workers),
    "feasibility": ("Is the task well posed?", "python benchmarks/feasibility.py", "no-op", feasibility),
    "planner_ablation": ("The planner's ablation", "python benchmarks/planner_ablation.py", "the strong rule reference", planner_ablation),
    "planner_target": ("The planner against the strong rule", "python benchmarks/planner_target.py", "rss-idm-mobil-120", planner_target),
    "planner_saturation": ("Where the planner's actors sit on their squash", "python benchmarks/planner_saturation.py", "", planner_saturation),
    "planner_check": ("A candidate planner configuration on validation episodes", "python benchmarks/planner_check.py", "the strong rule reference", planner_check),
    "planner_failures": ("How the planner's AVs fail", "python benchmarks/planner_failures.py", "", planner_failures),
    "planner_jerk": ("Where the planner's jerk comes from", "python benchmarks/planner_jerk.py", "rss-idm-mobil-120", planner_jerk),
    "lane_q_gaps": ("What a one-step lane change is worth to the critic", "python benchmarks/lane_q_gaps.py", "", lane_q_gaps),
    "training_compare": ("A candidate's training against a reference run's", "python benchmarks/training_compare.py", "", training_compare),
    "learning_curve": ("Learning curves of the presets", "python benchmarks/learning_curve.py", "no-op", learning_curve),
}  # fmt: skip


# files read over results/paper/runs/planner_* while it held an earlier preset's
# shipped actors: running their commands again reads the current preset's
def earlier_preset_note(preset: str) -> str:
    return (f"Its `results/paper/runs/planner_*` were an earlier `planner` preset's actors ({preset}); "
            "run again, the command reads the current preset's.")  # fmt: skip


RSS_PRESET_NOTE = earlier_preset_note(
    "`shield=rss`, the env's observation, no pre-activation penalty"
)
PLANNER_HEAD_PRESET_NOTE = earlier_preset_note(
    "`action_head=planner`, steer over +-3 deg; otherwise the current preset"
)
LANE_KEEPING_0005_PRESET_NOTE = earlier_preset_note(
    "`noise_sigma_steer=0.005` on the lane-keeping head; otherwise the current preset"
)
EARLIER_PRESET_NOTES = {
    **{f"{stem}.json": RSS_PRESET_NOTE for stem in (
        "planner_jerk", "planner_jerk_2av", "planner_saturation", "planner_check", "planner_check_2av",
        "planner_check_preact", "planner_check_preact_2av", "planner_check_preact_comfort1-5",
        "planner_check_preact_comfort2-10", "planner_check_preact_comfort2-10_2av",
    )},
    **{f"{stem}.json": PLANNER_HEAD_PRESET_NOTE for stem in (
        "planner_check_followers_2av", "planner_check_penalty001", "planner_check_penalty001_2av",
        "planner_check_screen_lane-keeping", "planner_check_lane-keeping", "planner_check_lane-keeping_2av",
    )},
    **{f"{stem}.json": LANE_KEEPING_0005_PRESET_NOTE for stem in (
        "planner_check_lane-keeping_comfort1-5", "planner_check_lane-keeping_excursions_2av",
        "planner_check_lane-keeping_followers_2av", "planner_check_lane-keeping_steer-noise-0.05",
        "planner_check_lane-keeping_steer-noise-0.05_2av",
    )},
    # a form of the code since replaced (the note says at which commit, so it can be rerun)
    **{f"training_compare_lane-search-both-ways_{n}av.json": (
        "Its candidate was trained at commit f8ff8ce, with the lane search's first form: from any aim, "
        "toward whichever of the three lane centres the critic rated highest, the own lane's included, "
        "with no margin. The current code pulls only a car that aims at its own lane (`lane_search_margin`)."
    ) for n in (1, 2)},
}  # fmt: skip


def section(path: Path) -> list[str]:
    data = json.loads(path.read_text())
    family = next((k for k in SUMMARIES if path.stem.startswith(k)), None)
    title, command, peer, summarize = SUMMARIES.get(
        family, (path.stem, f"python benchmarks/{path.stem}.py", "", generic)
    )
    try:
        body = summarize(data)
    except (KeyError, TypeError, AttributeError):
        body = generic(data)
    date = data.get("date") or committed_date(path)
    command = data.get("command", command)  # the file's own, with its arguments
    return [
        f"## {title} (`{path.name}`)",
        "",
        f"Measured {date} on {machine_of(data)}. Command: `{command}`."
        + (f" Peer: {peer}." if peer else "")
        + (f" {EARLIER_PRESET_NOTES[path.name]}" if path.name in EARLIER_PRESET_NOTES else ""),
        "",
        *body,
        "",
    ]


def main() -> None:
    lines = [
        "# Benchmarks",
        "",
        "Generated by `python benchmarks/docs_benchmarks.py` from `benchmarks/results/*.json`; do not",
        "edit by hand. Machines here are shared and noisy, so speed is compared side by side in one",
        "run, as ratios; a figure holds for the machine and date it names.",
        "",
    ]
    for path in sorted(RESULTS.glob("*.json")):
        lines += section(path)
    OUT.write_text("\n".join(lines))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
