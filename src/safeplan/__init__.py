"""safeplan: learning-based safety planning for autonomous vehicles in highway emergencies.

Layers (an import arrow only points down):

- :mod:`safeplan.sim` -- pure NumPy batched highway simulator (no gymnasium, no torch).
- :mod:`safeplan.cli` -- the ``safeplan`` command line.
"""

from safeplan.errors import ConfigError

__version__ = "0.1.0"

__all__ = ["ConfigError", "__version__"]
