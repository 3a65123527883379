"""bayesbrt: confidence-aware game-theoretic HJ safety monitors evaluated on real traffic.

Stages (each a plain function under a thin Typer CLI, :mod:`bayesbrt_cli.cli`):
``ingest`` -> ``build-bank`` -> ``replay`` -> ``report``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bayesbrt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

# a worker process started by a stage watches that stage from here on (see .processes)
from bayesbrt_cli import processes as _processes  # noqa: E402, F401
