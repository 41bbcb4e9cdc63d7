"""Hostile use: what must never lose or expose anything. Each case is a regression
test of a failure an outside hostile test found."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TINY = ["--scenario", "sudden-slowdown", "--ddpg", "hidden=16,16", "--ddpg", "warmup_steps=20",
        "--envs-per-seed", "1", "--no-progress"]  # fmt: skip


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "safeplan.cli", *args], capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "safeplan.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip


def wait_for_lock_holder(lock: Path, pid: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if lock.is_file() and lock.read_text().strip() == str(pid):
            return
        time.sleep(0.1)
    raise AssertionError(f"{lock} never named PID {pid}")


def one_line(out: subprocess.CompletedProcess) -> str:
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    return lines[0]


@pytest.mark.slow
def test_a_second_train_on_the_same_folder_is_refused_and_a_killed_holder_blocks_no_resume(
    tmp_path,
):
    out = tmp_path / "run"
    first = start("train", *TINY, "--episodes", "100000", "--out", str(out))
    try:
        wait_for_lock_holder(out / ".lock", first.pid)
        line = one_line(cli("train", *TINY, "--episodes", "3", "--out", str(out)))
        assert f"PID {first.pid}" in line and str(out) in line
        line = one_line(cli("train", "--resume", str(out), "--no-progress"))
        assert f"PID {first.pid}" in line
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    # the dead holder's lock file is still there, and blocks nothing
    assert (out / ".lock").read_text().strip() == str(first.pid)
    resumed = start("train", "--resume", str(out), "--no-progress")
    try:
        wait_for_lock_holder(out / ".lock", resumed.pid)
    finally:
        resumed.send_signal(signal.SIGKILL)
        resumed.wait()


@pytest.mark.slow
def test_a_second_reproduce_on_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "grid"
    first = start(
        "reproduce", "--quick", "--no-ppo", "--no-planner", "--no-gifs", "--out", str(out)
    )
    try:
        wait_for_lock_holder(out / ".lock", first.pid)
        line = one_line(cli("reproduce", "--quick", "--no-ppo", "--no-planner", "--out", str(out)))
        assert f"PID {first.pid}" in line
    finally:
        assert first.poll() is None  # still running: it held the lock throughout
        first.send_signal(signal.SIGKILL)
        first.wait()


def test_train_into_a_file_is_one_line(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    assert "is a file" in one_line(cli("train", *TINY, "--episodes", "1", "--out", str(target)))
    assert target.read_text() == "x"


def test_render_into_a_folder_is_one_line(tmp_path):
    folder = tmp_path / "out.gif"
    folder.mkdir()
    assert "is a folder" in one_line(cli("render", "--out", str(folder)))


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--seeds", "0-1000000000", "--episodes", "1"],
        ["simulate", "--episodes", "99999999999999999999"],
        ["evaluate", "--policy", "no-op", "--episodes", "100000000000"],
    ],
    ids=["train-seeds", "simulate-episodes", "evaluate-episodes"],
)
def test_a_huge_count_is_refused_before_anything_is_allocated(args, tmp_path):
    """Under a 3 GB address-space limit (the interpreter, numba and torch need about
    2), a count that would allocate before its check fails with MemoryError or is
    killed; checked first, it is one line."""
    limit = 3 * 1024**3
    command = [sys.executable, "-m", "safeplan.cli", *args]
    if args[0] == "train":
        command += ["--out", str(tmp_path / "run")]
    out = subprocess.run(
        ["bash", "-c", f"ulimit -v {limit // 1024} && exec \"$@\"", "--", *command],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    line = one_line(out)
    assert "must be in" in line or "outside" in line


def test_a_full_disk_is_one_line_naming_the_folder_and_the_last_checkpoint_resumes(
    tmp_path, monkeypatch, capsys
):
    """torch reports a full disk as RuntimeError('[enforce fail at inline_container.cc
    ...]'); simulated here at the second checkpoint's tensor write, with no free space."""
    import shutil as shutil_module
    from collections import namedtuple

    import torch

    from safeplan import cli

    real_save, calls = torch.save, []

    def failing_save(payload, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            Path(path).write_bytes(b"partial")
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 4 vs 0")
        return real_save(payload, path, *args, **kwargs)

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(torch, "save", failing_save)
    monkeypatch.setattr(shutil_module, "disk_usage", lambda _path: usage(10**9, 10**9, 0))
    out = tmp_path / "run"
    code = cli.main(
        ["train", *TINY, "--episodes", "4", "--checkpoint-every", "1", "--out", str(out)]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "no space left on" in err[0] and str(out / "checkpoints") in err[0]
    checkpoints = out / "checkpoints"
    assert not list(checkpoints.glob(".*.tmp"))  # the failed write's space is given back
    latest = (checkpoints / "LATEST").read_text().strip()
    assert (checkpoints / latest / "learner.pt").is_file()
    monkeypatch.undo()
    assert cli.main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert (out / "seed_0" / "final.pt").is_file()


def test_ctrl_c_is_one_line_saying_how_to_resume(monkeypatch, capsys, tmp_path):
    from safeplan import cli
    from safeplan.experiments import train

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train, "run_training", interrupted)
    out = tmp_path / "run"
    assert cli.main(["train", *TINY, "--episodes", "2", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"safeplan: interrupted; continue with: safeplan train --resume {out}"]


def test_an_unwritable_output_folder_is_one_line(tmp_path):
    if os.geteuid() == 0:
        locked = tmp_path / "immutable"
        locked.mkdir()
        made = subprocess.run(["chattr", "+i", str(locked)], capture_output=True)
        if made.returncode != 0:
            pytest.skip("root ignores permissions and chattr is unavailable here")
        try:
            line = one_line(cli("train", *TINY, "--episodes", "1", "--out", str(locked / "run")))
        finally:
            subprocess.run(["chattr", "-i", str(locked)], capture_output=True)
    else:
        locked = tmp_path / "readonly"
        locked.mkdir(mode=0o500)
        line = one_line(cli("train", *TINY, "--episodes", "1", "--out", str(locked / "run")))
    assert str(locked / "run") in line and ("not permitted" in line or "denied" in line)


def _trained_run(tmp_path: Path) -> Path:
    out = tmp_path / "run"
    done = cli("train", *TINY, "--episodes", "2", "--checkpoint-every", "1", "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.parametrize(
    "latest",
    [b"\xff\xfe\x00binary", b"../../../../etc\n", b"step_1/../../x\n"],
    ids=["binary", "outside", "traversal"],
)
def test_a_damaged_or_escaping_latest_pointer_is_one_line(tmp_path, latest):
    from safeplan.agents.checkpoint import CheckpointError
    from safeplan.experiments.train import latest_checkpoint

    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "LATEST").write_bytes(latest)
    with pytest.raises(CheckpointError, match="damaged"):
        latest_checkpoint(tmp_path)


def test_a_deeply_nested_train_json_is_one_line(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "train.json").write_text("[" * 100_000 + "]" * 100_000)
    assert "damaged" in one_line(cli("train", "--resume", str(out)))


def test_gymnasium_env_refuses_a_step_after_the_episode_ended_until_reset():
    import gymnasium as gym
    import numpy as np

    import safeplan  # noqa: F401

    env = gym.make("safeplan/SuddenSlowdown-v0")
    env.reset(seed=0)
    for _ in range(1000):
        *_, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        if terminated or truncated:
            break
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(3, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(3, dtype=np.float32))  # fine again


def test_complex_actions_and_bad_env_counts_are_refused():
    import gymnasium as gym
    import numpy as np

    from safeplan.envs import BatchedEmergencyEnv
    from safeplan.envs.spaces import InvalidActionError
    from safeplan.errors import ConfigError

    env = gym.make("safeplan/SuddenSlowdown-v0")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="complex"):
        env.step(np.zeros(3, dtype=complex))
    for bad in (0, -1, 2.5):
        with pytest.raises(ConfigError, match="num_envs"):
            BatchedEmergencyEnv(bad)


def test_smaller_inconsistencies(tmp_path):
    assert "n_avs" in one_line(cli("simulate", "--set", "n_avs=0", "--episodes", "2"))
    assert "ddpg.hidden" in one_line(
        cli("train", "--ddpg", "hidden=9,9,9", "--out", str(tmp_path / "a"))
    )
    from safeplan.agents.policies import make_policy
    from safeplan.agents.rule_based import RSSShield

    out = _trained_run(tmp_path)
    shielded = make_policy(f"rss-shield:{out / 'seed_0' / 'final.pt'}")
    assert isinstance(shielded, RSSShield)
    # every JSON file a run writes is strict (no bare NaN)
    for name in ("train.json", "done.json", "seed_0/config.json"):
        assert "NaN" not in (out / name).read_text() and "Infinity" not in (out / name).read_text()


@pytest.mark.parametrize("hidden", [[16384, 16384], [64, 64]], ids=["huge", "mismatched"])
def test_a_checkpoint_declaring_a_model_it_does_not_hold_is_refused_before_building_it(
    tmp_path, hidden
):
    """A small final.pt whose meta claims other layer widths: refused with one line, and
    under a 3 GB address-space limit (a 16384-wide model would need 4.6 GB first)."""
    import json

    import torch

    out = _trained_run(tmp_path)
    payload = torch.load(out / "seed_0" / "final.pt", weights_only=True)
    meta = json.loads(payload["meta"])
    meta["config"]["hidden"] = hidden
    payload["meta"] = json.dumps(meta)
    hostile = tmp_path / "hostile.pt"
    torch.save(payload, hostile)
    limit_kb = 3 * 1024**2
    command = [
        sys.executable,
        "-m",
        "safeplan.cli",
        "evaluate",
        "--policy",
        str(hostile),
        "--episodes",
        "2",
    ]
    out = subprocess.run(["bash", "-c", f'ulimit -v {limit_kb} && exec "$@"', "--", *command],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert "declares" in one_line(out)


@pytest.mark.parametrize(
    "damage",
    [
        ("timings/ddpg_cooperative_2av.json", b'{"wall_s": 1'),
        ("timings/invocations.json", b"[1, 2"),
        ("protocol.json", b"\xff\xfe"),
        ("runs/ddpg_cooperative_2av/train.json", b"{"),
    ],
    ids=["torn-timing", "torn-invocations", "binary-protocol", "torn-train-json"],
)
def test_reproduce_refuses_a_damaged_file_before_any_work(tmp_path, damage):
    name, content = damage
    out = tmp_path / "grid"
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    (out / name).write_bytes(content)
    started = time.monotonic()
    line = one_line(
        cli("reproduce", "--quick", "--no-ppo", "--no-planner", "--no-gifs", "--out", str(out))
    )
    assert time.monotonic() - started < 60 and not (out / "runs" / "ddpg_cooperative_1av").exists()
    assert Path(name).name in line


def test_an_address_without_the_ray_backend_is_refused():
    assert "--address" in one_line(cli("reproduce", "--quick", "--address", "127.0.0.1:6379"))


def test_a_train_json_edited_to_another_worker_count_is_refused_not_retrained(tmp_path):
    import json

    out = tmp_path / "run"
    first = start(
        "train", *TINY, "--episodes", "100000", "--checkpoint-every", "1", "--out", str(out)
    )
    try:
        latest = out / "checkpoints" / "LATEST"
        deadline = time.monotonic() + 60
        while not latest.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert latest.is_file()
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    spec = json.loads((out / "train.json").read_text())
    (out / "train.json").write_text(json.dumps({**spec, "workers": 2, "seeds": [0, 1]}))
    line = one_line(cli("train", "--resume", str(out), "--no-progress"))
    assert "workers=2" in line and "one group's checkpoints" in line
    assert not (out / "parts").exists()


def test_a_ray_address_is_checked_in_bounded_time_and_ray_client_urls_are_refused():
    started = time.monotonic()
    line = one_line(cli("reproduce", "--quick", "--backend", "ray", "--address", "127.0.0.1:1"))
    assert "no Ray cluster answers" in line and time.monotonic() - started < 30
    assert "ray://" in one_line(
        cli("reproduce", "--quick", "--backend", "ray", "--address", "ray://127.0.0.1:10001")
    )
    assert "HOST:PORT" in one_line(
        cli("reproduce", "--quick", "--backend", "ray", "--address", "nowhere")
    )


def test_a_split_run_killed_before_every_share_started_still_resumes(tmp_path):
    """Only part_0 of a 2-worker run may exist when it is killed: that is its own layout."""
    from safeplan.errors import ConfigError
    from safeplan.experiments.train import TrainSpec, check_layout_matches

    out = tmp_path / "run"
    (out / "parts" / "part_0").mkdir(parents=True)
    spec = TrainSpec(seeds=(0, 1), workers=2)
    check_layout_matches(out, spec)  # fine
    (out / "parts" / "part_2").mkdir()
    with pytest.raises(ConfigError, match="workers=2"):
        check_layout_matches(out, spec)


# a fresh process (Ray reads its cluster mode when imported) starts the local cluster,
# runs a task so a worker is up, and prints every listening socket of its process tree
RAY_LISTENERS = r"""
import os, socket, struct
from safeplan.experiments.reproduce import start_local_ray

def tree(root):
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            parent = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(parent, []).append(int(entry))
    found, todo = set(), [root]
    while todo:
        pid = todo.pop()
        found.add(pid)
        todo += children.get(pid, [])
    return found

def socket_inodes(pids):
    inodes = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            pass
    return inodes

def address(hex_ip):
    raw = bytes.fromhex(hex_ip)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    words = struct.unpack("<4I", raw)
    return socket.inet_ntop(socket.AF_INET6, struct.pack(">4I", *words))

ray = start_local_ray(1)
print(ray.get(ray.remote(lambda: "task ran").remote()))
ours = socket_inodes(tree(os.getpid()))
for table in ("/proc/net/tcp", "/proc/net/tcp6", "/proc/net/udp", "/proc/net/udp6"):
    for line in open(table).read().splitlines()[1:]:
        fields = line.split()
        listening = fields[3] == "0A" or table.startswith("/proc/net/udp")
        if listening and fields[9] in ours:
            ip, port = fields[1].split(":")
            print("listener", address(ip), int(port, 16))
ray.shutdown()
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads Linux's socket tables")
@pytest.mark.parametrize("imported_first", [False, True], ids=["fresh", "ray-imported-first"])
def test_a_local_ray_cluster_listens_on_the_loopback_address_only(imported_first):
    pytest.importorskip("ray")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    script = ("import ray\n" if imported_first else "") + RAY_LISTENERS
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "task ran" in done.stdout
    listeners = [
        line.split()[1] for line in done.stdout.splitlines() if line.startswith("listener")
    ]
    assert len(listeners) >= 4, done.stdout  # GCS, raylet, object manager, driver, worker...
    assert set(listeners) <= {"127.0.0.1", "::ffff:127.0.0.1", "::1"}, done.stdout


def test_a_local_cluster_on_another_address_is_shut_down_and_refused(monkeypatch):
    from safeplan.errors import ConfigError
    from safeplan.experiments import reproduce

    class FakeRay:  # a Ray that puts its node on the machine's address whatever it is told
        shut = False

        def init(self, **_kwargs):
            pass

        def nodes(self):
            return [{"NodeManagerAddress": "192.0.2.2"}]

        def shutdown(self):
            FakeRay.shut = True

    monkeypatch.setattr(reproduce, "import_ray", FakeRay)
    with pytest.raises(ConfigError, match=r"would listen on 192\.0\.2\.2, not 127\.0\.0\.1 only"):
        reproduce.start_local_ray(1)
    assert FakeRay.shut
