"""bayesbrt: confidence-aware game-theoretic HJ safety monitors evaluated on real traffic.

Stages (each a plain function under a thin Typer CLI, :mod:`bayesbrt_cli.cli`):
``ingest`` -> ``build-bank`` -> ``replay`` -> ``report``.

The Python API (docs/api.md) is the names of ``__all__``, imported on first use (PEP 562)
so that ``import bayesbrt_cli`` and ``bayesbrt --help`` load no JAX, pandas or
matplotlib::

    import bayesbrt_cli as bb

    bank = bb.load_bank("out/demo/bank")
    entry = bank.lookup((-2.0, 1.0, -0.2, 0.2))  # (a_lo, a_hi) m/s^2, (w_lo, w_hi) rad/s
    bank.area(entry, psi_rad=0.0, v_r=5.0, v_h=5.0)  # m^2 at the calibrated level
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bayesbrt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

# exported name -> the module that defines it (imported when the name is first read)
_EXPORTS = {
    # errors (every user error is a BayesbrtError; the CLI maps each kind to an exit code)
    "BayesbrtError": "bayesbrt_cli.errors",
    "BankError": "bayesbrt_cli.errors",
    "ConfigError": "bayesbrt_cli.errors",
    "InputError": "bayesbrt_cli.errors",
    "NothingUsableError": "bayesbrt_cli.errors",
    "OtherConfigError": "bayesbrt_cli.errors",
    "OutputError": "bayesbrt_cli.errors",
    "ReplayError": "bayesbrt_cli.errors",
    "UsageError": "bayesbrt_cli.errors",
    # configuration
    "Config": "bayesbrt_cli.config",
    "load_config": "bayesbrt_cli.config",
    "MONITORS": "bayesbrt_cli.vocab",
    # the stages as functions (what the commands run)
    "ingest": "bayesbrt_cli.stages.ingest",
    "build_bank": "bayesbrt_cli.stages.build_bank",
    "replay": "bayesbrt_cli.stages.replay",
    # a bank and its queries
    "Bank": "bayesbrt_cli.formats.bank",
    "load_bank": "bayesbrt_cli.formats.bank",
    "Grid": "bayesbrt_cli.reach.grid",
    "Level": "bayesbrt_cli.reach.levels",
    "interpolate": "bayesbrt_cli.reach.query",
    "slice_area": "bayesbrt_cli.reach.query",
    "slice_plane": "bayesbrt_cli.reach.query",
    # the human model and the monitors
    "InteractionData": "bayesbrt_cli.formats.ingest",
    "Model": "bayesbrt_cli.human.game",
    "MonitorSettings": "bayesbrt_cli.human.monitors",
    "MonitorTrace": "bayesbrt_cli.human.monitors",
    "PairTrajectory": "bayesbrt_cli.human.monitors",
    "monitor_trace": "bayesbrt_cli.human.monitors",
    "human_model": "bayesbrt_cli.adapters",
    "monitor_settings": "bayesbrt_cli.adapters",
    "oracle_controls": "bayesbrt_cli.adapters",
    "pair_trajectory": "bayesbrt_cli.formats.ingest",
    "trace_interaction": "bayesbrt_cli.api",
    # outputs
    "read_replay": "bayesbrt_cli.formats.replay",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    """An exported name, imported from its module on first use (then cached here)."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


# a worker process started by a stage watches that stage from here on (see .processes)
from bayesbrt_cli import processes as _processes  # noqa: E402, F401
