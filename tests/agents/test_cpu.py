"""CPU set-up shared by the learners."""

import platform
import subprocess
import sys

import pytest


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt only")
def test_trainers_keep_freed_memory_for_reuse_on_glibc():
    # in a fresh process: the setting holds for the whole process it is made in
    code = (
        "import torch\n"
        "from safeplan.agents import cpu\n"
        "applied = []\n"
        "real = cpu.keep_freed_memory\n"
        "cpu.keep_freed_memory = lambda: applied.append(real()) or applied[-1]\n"
        "cpu.configure_cpu()\n"
        "assert applied == [True], applied\n"
        "assert torch.get_num_threads() == 1\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
