"""``safeplan reproduce``: the paper's experiments (section IV) in one command.

The grid: modes {cooperative, competitive} x AVs {1, 2}, 2 CVs, on the ``mixed``
emergency (sudden slow-down and sudden lane change), S seeds x E training episodes
each (paper: 10 x 500), DDPG ``default`` preset (``paper`` by flag), plus the
``long2018-ppo`` baseline for each AV count under the same protocol. Each DDPG group
trains its seeds at once (seed-batched), so the grid is a handful of tasks. After
training every final policy, and the rule-based baselines, run on the same held-out
episodes (seeds ``EVAL_SEED + e``; training envs use seeds below it).

Two things keep the grid short without changing a number:

- With one AV the modes coincide (``envs.reward``: no other AV to share with or to
  beat), so the 1-AV group of the first mode is trained once and the other modes'
  1-AV groups read its runs (``Task.runs``); training both would give the same
  weights bit for bit (tested).
- The PPO baseline trains its seeds at once too (``agents.ppo``: per seed,
  SB3's PPO algorithm, with the seeds' weights stacked), one task per AV count; the
  2-AV tasks run first (``work_units``), so the pool's two workers finish close
  together.

Outputs in ``OUT`` (see ``write_report``): ``runs/`` (every run folder),
``evaluation/*.json``, ``fig5_rewards.png``, ``fig6_collisions.png``,
``claims.{md,json}``, ``evaluation.md``, ``episode_*.gif``, ``report.md``.

Rerunning resumes: a finished task is skipped, an interrupted training group (DDPG
or PPO) resumes from its last checkpoint (written every 50 episodes of its slowest
seed) and ends as if never stopped; every task is deterministic, so the numbers do
not depend on the backend or the worker count. A PPO group killed before its first
checkpoint keeps the seeds it finished (each is written as it ends) and retrains the
others together; those can differ from the uninterrupted run by float rounding (the
batched kernels round differently for another group size).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from safeplan.errors import ConfigError
from safeplan.experiments.locks import folder_lock
from safeplan.experiments.pool import process_pool
from safeplan.experiments.timings import record_invocation
from safeplan.seeds import ENV_SEED_STRIDE, EVAL_SEED, MAX_TRAINING_SEEDS
from safeplan.sim.params import check_choice, check_range

BASELINES = (
    "no-op", "constant", "full-stop", "staged-braking", "rss-shield:staged-braking",
    "idm-mobil", "idm-mobil@desired_speed_kmh=120", "rss-idm-mobil-120",
)  # fmt: skip
PLANNER_PRESET, PLANNER_RUNS = "planner", "planner_"  # the planner's preset, its runs' prefix
RAY_OBJECT_STORE_BYTES = 256 * 1024**2  # a local Ray on a small machine: the tasks pass paths
STATUS_EVERY_S = 10.0


@dataclass(frozen=True)
class Protocol:
    """What ``reproduce`` runs; ``quick()`` is the reduced grid."""

    modes: tuple[str, ...] = ("cooperative", "competitive")
    n_avs: tuple[int, ...] = (1, 2)
    n_cvs: int = 2
    scenario: str = "mixed"
    seeds: int = 10
    episodes: int = 500
    preset: str = "default"
    envs_per_seed: int = 4
    eval_episodes: int = 2000  # 200 cannot tell a collision rate of 0.000 from 0.005
    sharing: str = "leader-follower"  # the paper's parameter distribution
    ppo: bool = True
    # the learned planner (--preset planner, cooperative, leader-follower) beside the
    # paper's rows; the protocol's ddpg overrides are the paper rows' and not its
    planner: bool = True
    ddpg: dict[str, Any] = field(default_factory=dict)  # overrides of the preset
    reward: dict[str, Any] = field(default_factory=dict)  # overrides of RewardConfig

    def __post_init__(self) -> None:
        """Every check that can fail, before anything is written (a protocol that
        fails later would pin its folder: ``protocol.json``)."""
        from safeplan.agents.ddpg import preset  # here: a bad preset or override fails now
        from safeplan.agents.trainer import SHARING_MODES
        from safeplan.envs.reward import reward_config

        # seeds 0..S-1 train on env seeds 1000 s + k, all below the validation episodes
        check_range("reproduce", "seeds", self.seeds, 1, MAX_TRAINING_SEEDS)
        check_range("reproduce", "episodes", self.episodes, 1, 10**6)
        check_range("reproduce", "eval_episodes", self.eval_episodes, 1, 10**6)
        check_range("reproduce", "envs_per_seed", self.envs_per_seed, 1, ENV_SEED_STRIDE - 1)
        if "td3" in self.ddpg:
            raise ConfigError("--ddpg td3: the grid is the paper's DDPG; td3 is not a setting here")
        preset(self.preset, **self.ddpg)
        reward_config(self.reward)
        check_choice("reproduce", "sharing", self.sharing, SHARING_MODES)

    @staticmethod
    def quick(**overrides) -> Protocol:
        return replace(Protocol(seeds=2, episodes=50, eval_episodes=50), **overrides)

    @property
    def block(self) -> int:
        """Episodes per point of Figure 6 (paper: 50 of 500)."""
        return max(self.episodes // 10, 1)

    def fields(self, n_avs: int) -> dict[str, Any]:
        return {"n_avs": n_avs, "n_cvs": self.n_cvs}


@dataclass(frozen=True)
class Task:
    """A configuration of the grid, or one unit of work of it: plain data, so it
    travels to a process or a Ray worker."""

    kind: str  # "ddpg", "long2018-ppo" or "evaluate"
    name: str  # folder or file name under OUT
    args: dict[str, Any]

    @property
    def runs(self) -> str:
        """The folder under ``OUT/runs`` holding this configuration's runs: its own,
        or (``args["runs_of"]``) the one of a configuration it coincides with."""
        return self.args.get("runs_of", self.name)

    @property
    def is_planner(self) -> bool:
        """The learned planner's configuration, not one of the paper's rows (which may
        use the planner's preset too: ``reproduce --preset planner``)."""
        return self.kind == "ddpg" and self.name.startswith(PLANNER_RUNS)

    @property
    def key(self) -> str:
        """The unit's name, unique in the grid (its time and status files)."""
        return self.name


def grid(protocol: Protocol) -> tuple[list[Task], list[Task]]:
    """(training configurations, evaluation tasks). ``work_units`` splits the first
    into what runs."""
    seeds = list(range(protocol.seeds))
    train: list[Task] = []

    def ddpg_spec(mode: str, n: int, preset: str, ddpg: dict) -> dict:
        return {
            "scenario": protocol.scenario, "mode": mode, "n_avs": n,
            "episodes": protocol.episodes, "seeds": seeds, "preset": preset,
            "envs_per_seed": protocol.envs_per_seed, "sharing": protocol.sharing,
            "fields": {"n_cvs": protocol.n_cvs}, "ddpg": dict(ddpg),
            "reward": dict(protocol.reward),
        }  # fmt: skip

    for n in protocol.n_avs:
        for mode in protocol.modes:
            spec = ddpg_spec(mode, n, protocol.preset, protocol.ddpg)
            if n == 1 and mode != protocol.modes[0]:  # one AV: the modes coincide
                spec["runs_of"] = f"ddpg_{protocol.modes[0]}_1av"
            train.append(Task("ddpg", f"ddpg_{mode}_{n}av", spec))
        if protocol.planner:
            planner = ddpg_spec("cooperative", n, PLANNER_PRESET, {})
            train.append(Task("ddpg", f"{PLANNER_RUNS}{n}av", planner))
        if protocol.ppo:
            train.append(Task("long2018-ppo", f"long2018-ppo_{n}av", {
                "algo": "long2018-ppo", "scenario": protocol.scenario,
                "mode": protocol.modes[0], "n_avs": n, "episodes": protocol.episodes,
                "seeds": seeds, "envs_per_seed": protocol.envs_per_seed,
                "fields": {"n_cvs": protocol.n_cvs},
            }))  # fmt: skip
    evaluate = [
        Task(
            "evaluate",
            f"{n}av",
            {
                "scenario": protocol.scenario,
                "episodes": protocol.eval_episodes,
                "seed": EVAL_SEED,
                "fields": protocol.fields(n),
                "reward": dict(protocol.reward),
                "seeds": seeds,
                "policies": list(  # each runs folder once: evaluate expands it to its seeds
                    dict.fromkeys(f"runs/{t.runs}" for t in train if t.args["n_avs"] == n)
                )
                + list(BASELINES),
            },
        )
        for n in protocol.n_avs
    ]
    return train, evaluate


def work_units(configurations: list[Task]) -> list[Task]:
    """What runs for the training configurations (a configuration reading another's
    runs runs nothing), in the order the pool starts them: more AVs first, and within
    an AV count the planner (its shielded episodes run the full 45 s), then the DDPG
    groups, then the PPO one (longest first). So the 2-AV
    training, the longest, is done first and its evaluation runs beside the 1-AV
    training's end. With DDPG first across AV counts, both PPO groups ran last, one
    after the other on one worker, and the other worker sat idle at the end
    (``benchmarks/grid_schedule.py``)."""
    units = [task for task in configurations if task.runs == task.name]
    return sorted(units, key=lambda t: (-t.args["n_avs"], not t.is_planner, t.kind != "ddpg"))


def evaluation_needs(units: list[Task], evaluations: list[Task]) -> dict[str, set[str]]:
    """What each evaluation waits for: its AV count's training units. So it starts as
    soon as those are done, beside the other AV count's last training task."""
    return {e.key: {u.key for u in units if u.args["n_avs"] == e.args["fields"]["n_avs"]}
            for e in evaluations}  # fmt: skip


# -- running one task -------------------------------------------------------------
def run_task(task: Task, out: str) -> str:
    """Run (or resume, or skip when finished) one task; returns its key. The time it
    took goes to ``OUT/timings/<key>.json``: added to the time already there when a
    training group resumes from its checkpoint, in
    place of it when the task starts from scratch (a record left by other runs, e.g.
    one committed with the results, is not this run's time)."""
    from safeplan.agents.cpu import configure_cpu

    root = Path(out)
    if task_done(task, root):
        return task.key
    start = time.perf_counter()
    started = root / "timings" / f"{task.key}.started"  # for the status line
    started.parent.mkdir(parents=True, exist_ok=True)
    started.touch()
    folder = root / "runs" / task.name
    resumes = (folder / "train.json").is_file()  # then the earlier invocation's time counts too
    if not resumes:
        (root / "timings" / f"{task.key}.json").unlink(missing_ok=True)
    # one thread: a task has one core. The trainers set it themselves; an evaluation
    # did not, and with a fresh worker's default (a thread per core) the grid's two
    # evaluations side by side took 155 and 176 s, against 27 and 57 s on one thread
    configure_cpu()
    _run_task_body(task, root)
    add_task_time(root, task.key, time.perf_counter() - start)
    return task.key


def add_task_time(root: Path, name: str, seconds: float) -> None:
    """One file per task: tasks run in parallel processes and never share one."""
    path = root / "timings" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    spent = json.loads(path.read_text())["wall_s"] if path.is_file() else 0.0
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"wall_s": spent + seconds}))
    tmp.replace(path)


def _run_task_body(task: Task, root: Path) -> None:
    if task.kind in ("ddpg", "long2018-ppo"):
        from safeplan.experiments.train import TrainSpec, run_training

        spec = TrainSpec.from_json({**TrainSpec().to_json(), **task.args})
        folder = root / "runs" / task.name
        resume = (folder / "train.json").is_file()
        wanted = json.loads(json.dumps(spec.to_json()))
        if resume and json.loads((folder / "train.json").read_text()) != wanted:
            raise ConfigError(f"{folder}: holds a run of another protocol; use another --out")
        run_training(folder, spec, resume=resume)
    elif task.kind == "evaluate":
        from safeplan.experiments import jsonio
        from safeplan.experiments.evaluate import evaluate

        target = root / "evaluation" / f"{task.name}.json"
        if not task_done(task, root):
            args = task.args
            policies = [str(root / p) if p.startswith("runs/") else p for p in args["policies"]]
            result = evaluate(policies, args["scenario"], args["episodes"], args["seed"],
                              reward=args["reward"], **args["fields"])  # fmt: skip
            result = relative_names(result, root)
            result["policy_files"] = policy_digests(task, root)
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_suffix(".tmp")
            tmp.write_text(jsonio.dumps(result, indent=2))
            tmp.replace(target)
    else:
        raise ConfigError(f"unknown task kind {task.kind!r}")


def relative_names(result: dict[str, Any], root: Path) -> dict[str, Any]:
    """An evaluation result with its run folders named relative to ``root`` (``runs/...``),
    so that the file reads the same wherever the grid ran."""
    prefix = str(root) + os.sep
    short = lambda name: name.removeprefix(prefix)  # noqa: E731
    result["policies"] = {short(k): v for k, v in result["policies"].items()}
    result["groups"] = {
        short(k): {**v, "seeds": [short(m) for m in v["seeds"]]}
        for k, v in result["groups"].items()
    }
    return result


def policy_digests(task: Task, out: Path) -> dict[str, str | None]:
    """sha256 of every trained policy an evaluation task reads (None: not there yet)."""
    digests = {}
    for name in task.args["policies"]:
        if name.startswith("runs/"):
            for seed in task.args["seeds"]:
                file = out / name / f"seed_{seed}" / "final.pt"
                digests[f"{name}/seed_{seed}"] = (
                    hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else None
                )
    return digests


def _evaluation_current(task: Task, out: Path) -> bool:
    """An evaluation is done when its file exists and was made from the policies in the
    run folders now; one made from other (e.g. earlier, retrained) policies is redone."""
    path = out / "evaluation" / f"{task.name}.json"
    if not path.is_file():
        return False
    try:
        recorded = json.loads(path.read_text()).get("policy_files")
    except (OSError, ValueError):
        return False  # a torn or foreign file: evaluate again
    return recorded == policy_digests(task, out)


def task_done(task: Task, out: Path) -> bool:
    if task.kind == "ddpg":
        return (out / "runs" / task.runs / "done.json").is_file()
    if task.kind == "long2018-ppo":  # a group of before train.json has no done.json
        folder = out / "runs" / task.runs
        return (folder / "done.json").is_file() or all(
            (folder / f"seed_{s}" / "final.pt").is_file() for s in task.args["seeds"]
        )
    return _evaluation_current(task, out)


def task_progress(task: Task, out: Path) -> str | None:
    """``name ep K/N`` (the slowest seed's finished episodes), or None while the task
    has not started."""
    started = (out / "timings" / f"{task.key}.started").is_file()
    if task.kind == "evaluate":
        return f"evaluation {task.name}" if started else None
    folder = out / "runs" / task.name
    counts = []
    for seed in task.args["seeds"]:
        csv_path = folder / f"seed_{seed}" / "progress.csv"
        if csv_path.is_file():
            counts.append(max(csv_path.read_text().count("\n") - 1, 0))
    if not counts:
        return f"{task.name} started" if started else None
    return f"{task.name} ep {min(counts)}/{task.args['episodes']}"


# -- backends ---------------------------------------------------------------------
def run_local(tasks: list[Task], out: Path, workers: int, status: Callable,
              needs: dict[str, set[str]] | None = None) -> None:  # fmt: skip
    """A process pool (``pool.process_pool``: spawned, dying with the runner). A task starts once
    the tasks it ``needs`` (keys) have finished; ready tasks start in list order."""
    if workers == 1:  # in list order, which puts what a task needs before it
        for k, task in enumerate(tasks):
            run_task(task, str(out))
            status(tasks[k + 1 :], tasks)  # the tasks still to run
        return
    with process_pool(workers) as pool:
        run_when_ready(
            tasks, needs or {}, workers, lambda task: pool.submit(run_task, task, str(out)),
            lambda futures: wait(futures, timeout=STATUS_EVERY_S, return_when=FIRST_COMPLETED)[0],
            lambda future: future.result(),  # a failed task stops the run with its error
            status,
        )  # fmt: skip


def run_when_ready(tasks, needs, limit, start, wait_some, result, status) -> None:
    """Keep up to ``limit`` tasks running, each started (``start(task)`` -> handle) once
    every task it needs has finished; ``wait_some(handles)`` returns the finished ones
    (or none after a while), ``result(handle)`` raises a task's error. ``status(pending,
    tasks)`` after each wait. Tasks not in ``tasks`` count as finished."""
    queue, running = list(tasks), {}
    unfinished = {task.key for task in tasks}
    while queue or running:
        for task in list(queue):
            if len(running) >= limit:
                break
            if not needs.get(task.key, set()) & unfinished:
                queue.remove(task)
                running[start(task)] = task
        for handle in wait_some(list(running)):
            result(handle)
            unfinished.discard(running.pop(handle).key)
        status(queue + list(running.values()), tasks)


RAY_CONNECT_TIMEOUT_S = 10.0  # a cluster that does not answer by then is reported, not retried


def check_cluster_address(address: str) -> None:
    """``HOST:PORT`` of a Ray cluster's head (its GCS) that answers within
    RAY_CONNECT_TIMEOUT_S. Ray Client addresses (``ray://``) are refused: their results
    come back as pickles from whatever answers there. A cluster runs the tasks it is
    given with the rights of its workers and has no authentication: give the address
    of one you trust (docs/reproduction.md)."""
    import socket

    if "://" in address:
        raise ConfigError(
            f"--address {address}: give the head's HOST:PORT; Ray Client (ray://) addresses are not accepted"
        )
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            f"--address {address}: must be HOST:PORT (the cluster head's GCS address)"
        )
    try:
        with socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as err:
        raise ConfigError(
            f"--address {address}: no Ray cluster answers there within {RAY_CONNECT_TIMEOUT_S:.0f} s "
            f"({err.strerror or type(err).__name__})"
        ) from None


def import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--backend ray needs Ray: pip install 'safeplan[ray]' (or pip install 'ray>=2.9')"
        ) from None
    return ray


# Ray binds its servers (GCS, raylet, object manager, every worker's gRPC server) to
# the node's IP, and to every interface unless that IP is the loopback one. With its
# multi-machine mode off (this variable "0", read when ray is imported) the node IP of
# a local cluster is 127.0.0.1; Ray has no authentication, so nothing else may reach it.
RAY_CLUSTER_MODE_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
LOOPBACK = "127.0.0.1"


def start_local_ray(workers: int):
    """A Ray cluster of ``workers`` CPUs on this machine whose processes all listen on
    127.0.0.1 only; refused (one line) when Ray would listen on another address."""
    before = os.environ.get(RAY_CLUSTER_MODE_ENV)
    os.environ[RAY_CLUSTER_MODE_ENV] = "0"  # for an import to come, and Ray's processes
    constants = sys.modules.get("ray._private.ray_constants")  # Ray imported already:
    mode = getattr(constants, "ENABLE_RAY_CLUSTER", None)  # the switch it read then
    try:
        ray = import_ray()
        if constants is not None:
            constants.ENABLE_RAY_CLUSTER = False
        ray.init(num_cpus=workers, object_store_memory=RAY_OBJECT_STORE_BYTES,
                 include_dashboard=False, log_to_driver=False)  # fmt: skip
    finally:
        if before is None:
            os.environ.pop(RAY_CLUSTER_MODE_ENV, None)
        else:
            os.environ[RAY_CLUSTER_MODE_ENV] = before
        if constants is not None and mode is not None:
            constants.ENABLE_RAY_CLUSTER = mode
    addresses = {node["NodeManagerAddress"] for node in ray.nodes()}
    if addresses != {LOOPBACK}:
        ray.shutdown()
        raise ConfigError(
            f"--backend ray: the local Ray cluster would listen on {', '.join(sorted(addresses))}, "
            f"not {LOOPBACK} only (this Ray chooses its address another way; use --backend local)"
        )
    return ray


def run_ray(tasks: list[Task], out: Path, workers: int, address: str | None, status,
            needs: dict[str, set[str]] | None = None) -> None:  # fmt: skip
    """Each task a Ray task (retried on worker failure), started once the tasks it
    ``needs`` have finished; Ray places them by their CPU. ``out`` must be a path every
    node sees (a shared file system) when the cluster has several machines."""
    if address is None:  # a local cluster sized for this machine
        ray = start_local_ray(workers)
    else:
        ray = import_ray()
        ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=3)(run_task)
        run_when_ready(
            tasks, needs or {}, len(tasks), lambda task: remote.remote(task, str(out.resolve())),
            lambda refs: ray.wait(refs, num_returns=1, timeout=STATUS_EVERY_S)[0], ray.get,
            status,
        )  # fmt: skip
    finally:
        ray.shutdown()


def reproduce(
    out: Path, protocol: Protocol, workers: int | None = None, backend: str = "local",
    address: str | None = None, gifs: bool = True, log=print,
) -> dict[str, Any]:  # fmt: skip
    """Run the grid (resuming), evaluate, and write every output; returns the claims."""
    out = Path(out)
    if workers is None:
        workers = os.cpu_count() or 1
    check_range("reproduce", "workers", workers, 1, 4096)
    if backend not in ("local", "ray"):
        raise ConfigError(f"--backend: must be local or ray, got {backend!r}")
    if address is not None and backend != "ray":
        raise ConfigError("--address: only with --backend ray (a local pool has no address)")
    if address is not None:
        check_cluster_address(address)
    with folder_lock(out):
        return _reproduce_locked(out, protocol, workers, backend, address, gifs, log)


def _reproduce_locked(out, protocol, workers, backend, address, gifs, log) -> dict[str, Any]:
    _check_protocol_file(out, protocol)
    check_files_read_back(out)
    for marker in (out / "timings").glob("*.started"):  # "started" means in this invocation
        marker.unlink()
    train_tasks, eval_tasks = grid(protocol)
    started = time.perf_counter()
    units = work_units(train_tasks)
    needs = evaluation_needs(units, eval_tasks)
    todo_units = [t for t in units if not task_done(t, out)]
    todo_evals = [t for t in eval_tasks
                  if not task_done(t, out) or needs[t.key] & {u.key for u in todo_units}]  # fmt: skip
    for stage, tasks, todo in (("training", units, todo_units),
                               ("evaluation", eval_tasks, todo_evals)):  # fmt: skip
        log(f"{stage}: {len(tasks) - len(todo)}/{len(tasks)} done already, {len(todo)} to run")
    todo = todo_units + todo_evals
    if len(todo) == len(units) + len(eval_tasks):  # from scratch: earlier walls are not this run's
        (out / "timings" / "invocations.json").unlink(missing_ok=True)
    if todo:

        def status(pending: list[Task], all_tasks: list[Task] = todo) -> None:
            shown = [task_progress(t, out) for t in pending]
            running = ", ".join(p for p in shown if p is not None)
            queued = sum(p is None for p in shown)
            done = len(all_tasks) - len(pending)
            log(f"  {done}/{len(all_tasks)} done" + (f"; running: {running}" if running else "")
                + (f"; {queued} queued" if queued else ""))  # fmt: skip

        if backend == "ray":
            run_ray(todo, out, workers, address, status, needs)
        else:
            run_local(todo, out, workers, status, needs)
    from safeplan.experiments.report import write_report

    if todo:
        record_invocation(out, time.perf_counter() - started)
    return write_report(out, protocol, train_tasks, gifs=gifs, log=log)


def load_protocol(out: Path) -> Protocol:
    """The protocol a results folder was made with (``OUT/protocol.json``)."""
    path = out / "protocol.json"
    try:
        data = json.loads(path.read_text())
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        data.setdefault("planner", False)  # a folder from before the planner's rows has none
        return Protocol(**data)
    except FileNotFoundError:
        raise ConfigError(f"{path}: not there; is {out} a reproduce results folder?") from None
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{path}: damaged or foreign ({error})") from None


def report_only(out: Path, log=print) -> dict[str, Any]:
    """Recompute the claims, the evaluation table, the figures and report.md from the
    files a results folder keeps (``protocol.json``, each run's ``progress.csv``,
    ``evaluation/*.json``, ``timings/``): no training, no evaluation, no GIFs."""
    from safeplan.experiments.report import write_report

    out = Path(out)
    protocol = load_protocol(out)
    train_tasks, _ = grid(protocol)
    with folder_lock(out):
        return write_report(out, protocol, train_tasks, gifs=False, log=log)


def check_files_read_back(out: Path) -> None:
    """Every file the grid reads back later (task times, invocation records, each run
    folder's train.json), checked before any work: a damaged one is refused now,
    naming it, not after an hour of training."""
    from safeplan.experiments.timings import read_invocations
    from safeplan.experiments.train import read_train_json

    read_invocations(out)
    for path in sorted((out / "timings").glob("*.json")):
        if path.name == "invocations.json":
            continue
        try:
            wall = json.loads(path.read_text()).get("wall_s")
        except (ValueError, UnicodeDecodeError, AttributeError):
            wall = None
        if not isinstance(wall, (int, float)):
            raise ConfigError(
                f"{path}: damaged (not a task time); delete it and the task's time is measured anew"
            )
    for train_json in sorted((out / "runs").glob("*/train.json")):
        read_train_json(train_json.parent)


def _check_protocol_file(out: Path, protocol: Protocol) -> None:
    """``OUT/protocol.json`` pins what the folder holds; a different protocol in the same
    folder is refused rather than mixed."""
    path = out / "protocol.json"
    wanted = json.dumps(asdict(protocol), indent=2, sort_keys=True) + "\n"
    if path.is_file() and path.read_bytes() != wanted.encode():
        raise ConfigError(
            f"--out {out}: holds results of another protocol ({path}); use another --out"
        )
    path.write_text(wanted)
