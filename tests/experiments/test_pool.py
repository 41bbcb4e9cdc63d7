"""The task pool's workers die with the runner that made them."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.experiments.processes import is_alive

RUNNER = """
import os, sys, time
from safeplan.experiments.pool import process_pool

def work(path):
    with open(path + ".tmp", "w") as f:
        f.write(str(os.getpid()))
    os.replace(path + ".tmp", path)
    time.sleep(120)

if __name__ == "__main__":
    with process_pool(1) as pool:
        pool.submit(work, sys.argv[1]).result()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
def test_a_killed_runner_leaves_no_worker_behind(tmp_path):
    script, pid_file = tmp_path / "runner.py", tmp_path / "worker.pid"
    script.write_text(RUNNER)
    # the killed runner's resource tracker reports the pool's semaphores that SIGKILL
    # left (5), on the runner's stderr and maybe after this test's output capture: to a
    # file, read if the runner fails
    stderr = tmp_path / "runner.err"
    with open(stderr, "w") as err:
        runner = subprocess.Popen([sys.executable, str(script), str(pid_file)], stderr=err)
    deadline = time.time() + 60
    while not pid_file.exists() and time.time() < deadline and runner.poll() is None:
        time.sleep(0.05)
    assert pid_file.exists(), f"the runner started no worker: {stderr.read_text()}"
    worker = int(pid_file.read_text())
    assert is_alive(worker)
    os.kill(runner.pid, signal.SIGKILL)  # the runner alone, as `kill -9 PID` does
    runner.wait()
    deadline = time.time() + 10
    while is_alive(worker) and time.time() < deadline:
        time.sleep(0.05)
    assert not is_alive(worker), "the worker went on after its runner was killed"
