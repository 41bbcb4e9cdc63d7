"""safeplan: learning-based safety planning for autonomous vehicles in highway emergencies.

Layers (an import arrow only points down):

- :mod:`safeplan.sim` -- pure NumPy batched highway simulator (no gymnasium, no torch).
- :mod:`safeplan.envs` -- Gymnasium / PettingZoo / batched vector views over it; the
  Gymnasium ids ``safeplan/SuddenSlowdown-v0`` ... are registered on import.
- :mod:`safeplan.cli` -- the ``safeplan`` command line.
"""

from safeplan.errors import ConfigError

__version__ = "0.1.0"


def parallel_env(
    scenario: str = "sudden-slowdown", n_avs: int = 2, mode: str = "cooperative", **fields
):
    """PettingZoo ParallelEnv of ``n_avs`` AVs in ``scenario`` (see safeplan.envs)."""
    from safeplan.envs.parallel_env import parallel_env as make

    return make(scenario=scenario, n_avs=n_avs, mode=mode, **fields)


def _register() -> None:
    try:
        from safeplan.envs.registration import register_envs
    except ImportError:  # gymnasium missing: the simulator still works
        return
    register_envs()


_register()

__all__ = ["ConfigError", "__version__", "parallel_env"]
