"""Shared pieces of the PPO group checkpoint tests."""

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch


class Killed(Exception):
    """Stands for the process being killed right after a checkpoint was written."""


@contextmanager
def killed_after_first_checkpoint() -> Iterator[None]:
    """Inside, the PPO run writer dies (raises ``Killed``) right after writing its first
    checkpoint; the block must get there."""
    from safeplan.experiments import train

    real_save = train.save_checkpoint

    def save_then_die(*args, **kwargs):
        real_save(*args, **kwargs)
        raise Killed

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "save_checkpoint", save_then_die)
        with pytest.raises(Killed):
            yield


def assert_same_ppo_runs(want: list[Path], got: list[Path]) -> None:
    """Seed folders with the same progress files and final policies, bit for bit."""
    from safeplan.agents.long2018 import load_long2018

    for want_folder, got_folder in zip(want, got, strict=True):
        assert (got_folder / "progress.csv").read_text() == (
            want_folder / "progress.csv"
        ).read_text()
        a, b = (load_long2018(f / "final.pt") for f in (want_folder, got_folder))
        for name, tensor in a.policy.items():
            assert torch.equal(b.policy[name], tensor), name


class _WritesMarker:
    """Unpickled, it would write the file ``marker``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import builtins

        return (builtins.exec, (f"open({str(self.marker)!r}, 'w').write('x')",))


def hostile_pickles(folder: Path, format_tag: str) -> tuple[list[Path], Path]:
    """Two checkpoint-looking files (``pickle.dump`` and ``torch.save``) tagged
    ``format_tag`` whose payload writes a marker file when unpickled; returns (the
    files, the marker)."""
    import pickle

    marker = folder / "pwned.txt"
    payload = {"format": format_tag, "version": 1, "payload": _WritesMarker(marker)}
    with open(folder / "evil.pt", "wb") as fh:
        pickle.dump(payload, fh)
    torch.save(payload, folder / "evil2.pt")
    return [folder / "evil.pt", folder / "evil2.pt"], marker
