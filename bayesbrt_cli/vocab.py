"""Every choice list of the tool, once: the names a config, a CLI option or a file may
hold, and the registry of monitors (:class:`MonitorSpec`). JAX-free and import-free, so
that the config, the CLI, the formats, the figures and the numerical core all read the
same list.

Each is a :class:`~enum.StrEnum`: a member is its own string (``Scheme.ENO2 == "eno2"``),
so configs, Parquet columns and hashes hold plain strings and nothing changes on disk.
The tuples below are the members' values in their defined order, which is meaningful
where stated (the features' order is the weight vector's).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "closed_loop_monitors",
    "BACKENDS",
    "CONTROL_ESTIMATES",
    "DTYPES",
    "FEATURES",
    "HUMAN_KINDS",
    "INTEGRATORS",
    "MIXINGS",
    "MODEL_MONITORS",
    "MONITORS",
    "ORACLE_MONITOR",
    "PAIR_RULES",
    "PATH_CLASSES",
    "PROPOSED_MONITOR",
    "PRUNE_RULES",
    "REFERENCE_MONITOR",
    "ROLES",
    "ROUTE_SOURCES",
    "SCENES",
    "SCHEMES",
    "SIM_MONITORS",
    "STORAGES",
    "Backend",
    "ControlEstimate",
    "Dtype",
    "Feature",
    "GameRow",
    "HumanKind",
    "Integrator",
    "Mixing",
    "Monitor",
    "MonitorKind",
    "MonitorSpec",
    "PairRule",
    "PathClass",
    "PruneRule",
    "Role",
    "RouteSource",
    "SceneKind",
    "Scheme",
    "Storage",
    "monitor_names",
    "monitor_spec",
    "monitor_specs",
    "register_monitor",
    "unregister_monitor",
    "values",
]


def values(choices: type[StrEnum]) -> tuple[str, ...]:
    """The members' strings in their defined order."""
    return tuple(str(m) for m in choices)


class Scheme(StrEnum):
    """Spatial derivative of the HJ solver (``reach.scheme``)."""

    FIRST_ORDER = "first_order"
    ENO2 = "eno2"
    WENO5 = "weno5"


class Integrator(StrEnum):
    """Time integrator of the HJ solver (``reach.integrator``)."""

    EULER = "euler"
    RK2 = "rk2"
    RK3 = "rk3"


class Dtype(StrEnum):
    """Precision the bank is solved in (``reach.dtype``)."""

    FLOAT32 = "float32"
    FLOAT64 = "float64"


class Storage(StrEnum):
    """How a bank entry is stored on disk (``reach.storage``)."""

    FLOAT16 = "float16"
    UINT8 = "uint8"


class Feature(StrEnum):
    """Reward features, in the order of every weight vector (``human.features``)."""

    SPEED = "speed"
    ACCEL = "accel"
    YAW_RATE = "yaw_rate"
    JERK = "jerk"
    DEVIATION = "deviation"
    PROGRESS = "progress"
    SAFETY = "safety"


class Monitor(StrEnum):
    """The built-in monitors (``replay.monitors``), each registered below with its
    :class:`MonitorSpec`; the last is the oracle."""

    FULL = "full"
    BAYES = "bayes"
    LAMBDA_ONLY = "lambda_only"
    BETA_NO_GAME = "beta_no_game"
    LEAST_CONSERVATIVE = "least_conservative"


class MonitorKind(StrEnum):
    """What a monitor's human box is made of (``human.monitors.monitor_trace``)."""

    FULL = "full"  # the full human box at every step: the reference
    BELIEF = "belief"  # min/max of the candidates a belief over (game row, beta) keeps
    ORACLE = "oracle"  # the driver's own controls over the horizon: the yardstick
    BOXES = "boxes"  # a function of the recorded interaction (MonitorSpec.boxes)


class Role(StrEnum):
    """The human's Stackelberg role."""

    LEADER = "leader"
    FOLLOWER = "follower"


class GameRow(StrEnum):
    """The human models a belief monitor weighs: the game's rows of human rewards
    (``human.game``): the two Stackelberg roles, and the human in isolation."""

    LEADER = "leader"
    FOLLOWER = "follower"
    ISOLATED = "isolated"


class PairRule(StrEnum):
    """Which car of a pair is the robot (``ingest.pair_rule``)."""

    BOTH = "both"
    LOWER_ID_ROBOT = "lower_id_robot"


class PathClass(StrEnum):
    """How two cars' paths relate (ingest's ``path_relation``)."""

    FOLLOWING = "following"
    CROSSING = "crossing"
    MERGING = "merging"
    NONE = "none"


class PruneRule(StrEnum):
    """How the belief's unlikely hypotheses are pruned (``human.prune_rule``)."""

    THRESHOLD = "threshold"
    CUMULATIVE = "cumulative"


class Mixing(StrEnum):
    """What the belief update mixes back in each step (``human.mixing``)."""

    PRIOR = "prior"
    PREVIOUS = "previous"
    NONE = "none"


class ControlEstimate(StrEnum):
    """Which smoothed human controls the monitors read (``human.control_estimate``)."""

    CAUSAL = "causal"
    CENTRED = "centred"


class RouteSource(StrEnum):
    """Where the human's reference paths come from (``human.route_source``)."""

    RECORDED = "recorded"
    MAP = "map"


class Backend(StrEnum):
    """Where replay's (and the bank's) workers run (``--backend``)."""

    LOKY = "loky"  # processes on this machine
    DASK = "dask"  # a Dask cluster (``--scheduler``)


class SceneKind(StrEnum):
    """The simulated study's scenes (``bayesbrt simulate --scene``)."""

    ROUNDABOUT = "roundabout"
    HIGHWAY = "highway"


class HumanKind(StrEnum):
    """The simulated study's humans (``bayesbrt simulate --human``)."""

    MODELED = "modeled"
    NOISY = "noisy"
    UNMODELED = "unmodeled"


SCHEMES = values(Scheme)
INTEGRATORS = values(Integrator)
DTYPES = values(Dtype)
STORAGES = values(Storage)
FEATURES = values(Feature)
MONITORS = values(Monitor)
ORACLE_MONITOR = Monitor.LEAST_CONSERVATIVE  # the human's true future: an oracle
REFERENCE_MONITOR = Monitor.FULL  # the paired reference of every comparison
PROPOSED_MONITOR = Monitor.BAYES  # the paper's monitor: its findings, figures, RIP
ROLES = values(Role)
PAIR_RULES = values(PairRule)
PATH_CLASSES = values(PathClass)
PRUNE_RULES = values(PruneRule)
MIXINGS = values(Mixing)
CONTROL_ESTIMATES = values(ControlEstimate)
ROUTE_SOURCES = values(RouteSource)
SCENES = values(SceneKind)
HUMAN_KINDS = values(HumanKind)
BACKENDS = values(Backend)


# ------------------------------------------------------------------------ the monitors

_HEX_COLOUR = re.compile(r"#[0-9a-fA-F]{6}")


@dataclass(frozen=True)
class MonitorSpec:
    """One monitor: everything the replay, the closed loop, the report and the figures
    need to know of it besides its numerics (``human.monitors`` computes its boxes by
    ``kind``).

    - ``name``: its string in configs, tables and files (``replay.monitors``).
    - ``kind``: what its box is made of (:class:`MonitorKind`).
    - ``label``: its name in figures and the report's prose; ``table_label``: in the
      simulated study's tables (default: ``label``).
    - ``colour``: its colour in every figure, ``"#rrggbb"``.
    - ``rows`` (BELIEF): the game rows (:class:`GameRow`) its belief weighs, role-major.
    - ``betas`` (BELIEF): its rationality levels: the name of the
      ``human.monitors.MonitorSettings`` field holding them (``"betas"``, or
      ``"lambda_only_beta"``: one level), or the levels themselves.
    - ``boxes`` (BOXES): ``boxes(traj, frames, boundaries_s, settings) -> (S, J, 4)``
      [a_lo, a_hi, w_lo, w_hi] m/s^2, rad/s per step and sub-horizon, from the recorded
      ``human.monitors.PairTrajectory``, the steps' frame indices (S,), the sub-horizons'
      look-ahead boundaries (J + 1,) s and the ``MonitorSettings``; clipped to the full
      box by the caller.
    """

    name: str
    kind: MonitorKind
    label: str
    colour: str
    table_label: str = ""
    rows: tuple[str, ...] = ()
    betas: str | tuple[float, ...] = "betas"
    boxes: Callable | None = None

    def __post_init__(self) -> None:
        problems = []
        if not self.name or not isinstance(self.name, str) or not self.name.isidentifier():
            problems.append(f"a name must be a lowercase identifier, got {self.name!r}")
        elif self.name != self.name.lower():
            problems.append(f"a name must be a lowercase identifier, got {self.name!r}")
        if self.kind not in tuple(MonitorKind):
            problems.append(f"kind must be one of {values(MonitorKind)}, got {self.kind!r}")
        if not (isinstance(self.colour, str) and _HEX_COLOUR.fullmatch(self.colour)):
            problems.append(f"colour must be '#rrggbb', got {self.colour!r}")
        if self.kind == MonitorKind.BELIEF:
            if not self.rows or any(r not in values(GameRow) for r in self.rows):
                problems.append(f"rows must be names from {values(GameRow)}, got {self.rows!r}")
            if isinstance(self.betas, tuple):
                if not self.betas or not all(
                    isinstance(b, int | float) and not isinstance(b, bool) and b > 0
                    for b in self.betas
                ):
                    problems.append(f"betas must be numbers > 0, got {self.betas!r}")
            elif self.betas not in ("betas", "lambda_only_beta"):
                problems.append(
                    "betas must be 'betas', 'lambda_only_beta' or a tuple of numbers, "
                    f"got {self.betas!r}"
                )
        if self.kind == MonitorKind.BOXES and not callable(self.boxes):
            problems.append("a 'boxes' monitor needs its boxes function")
        if problems:
            raise ValueError(f"monitor {self.name!r}: " + "; ".join(problems))
        object.__setattr__(self, "name", str(self.name))  # a plain string in every file
        object.__setattr__(self, "kind", MonitorKind(self.kind))
        object.__setattr__(self, "rows", tuple(str(r) for r in self.rows))
        object.__setattr__(self, "table_label", self.table_label or self.label)

    @property
    def oracle(self) -> bool:
        """The driver's recorded future: the replay's yardstick, not a monitor online."""
        return self.kind == MonitorKind.ORACLE

    @property
    def closed_loop(self) -> bool:
        """Whether the simulated study can run it (it needs no recorded future)."""
        return self.kind in (MonitorKind.FULL, MonitorKind.BELIEF)


_REGISTRY: dict[str, MonitorSpec] = {}


def register_monitor(spec: MonitorSpec, replace: bool = False) -> MonitorSpec:
    """Add ``spec`` to the monitors every stage iterates (after those registered before
    it), or with ``replace`` put it in the place of the one of its name; a name taken, or
    a built-in one, is a ValueError. A monitor registered at run time exists in this
    process only: replay it with one worker (``--n-jobs 1``), or register it in a module
    the workers import."""
    if not isinstance(spec, MonitorSpec):
        raise TypeError(f"register_monitor takes a MonitorSpec, got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"monitor {spec.name!r} is registered already")
    if spec.name in values(Monitor) and spec.name in _REGISTRY:
        raise ValueError(f"monitor {spec.name!r} is built in")
    _REGISTRY[spec.name] = spec
    return spec


def unregister_monitor(name: str) -> None:
    """Remove a monitor registered at run time (a built-in one is a ValueError)."""
    if name in values(Monitor):
        raise ValueError(f"monitor {name!r} is built in")
    if name not in _REGISTRY:
        raise ValueError(f"no monitor {name!r} is registered")
    del _REGISTRY[name]


def monitor_spec(name: str) -> MonitorSpec:
    """The registered :class:`MonitorSpec` of ``name`` (ValueError naming the known ones)."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown monitor {name!r} (known: {', '.join(_REGISTRY)})") from None


def monitor_specs(kind: MonitorKind | None = None) -> tuple[MonitorSpec, ...]:
    """Every registered monitor (of ``kind``), in registration order (tables, figures)."""
    return tuple(s for s in _REGISTRY.values() if kind is None or s.kind == kind)


def monitor_names(kind: MonitorKind | None = None) -> tuple[str, ...]:
    """The names of :func:`monitor_specs`."""
    return tuple(s.name for s in monitor_specs(kind))


for _spec in (
    MonitorSpec(Monitor.FULL, MonitorKind.FULL, "full", "#d62728", "Full"),
    MonitorSpec(
        Monitor.BAYES,
        MonitorKind.BELIEF,
        "Bayesian",
        "#1f77b4",
        "Bayes",
        rows=(GameRow.LEADER, GameRow.FOLLOWER),
    ),
    MonitorSpec(
        Monitor.LAMBDA_ONLY,
        MonitorKind.BELIEF,
        "lambda-only",
        "#9467bd",
        rows=(GameRow.LEADER, GameRow.FOLLOWER),
        betas="lambda_only_beta",
    ),
    MonitorSpec(
        Monitor.BETA_NO_GAME,
        MonitorKind.BELIEF,
        "beta, no game",
        "#ff7f0e",
        "beta-no-game",
        rows=(GameRow.ISOLATED,),
    ),
    MonitorSpec(Monitor.LEAST_CONSERVATIVE, MonitorKind.ORACLE, "least-conservative", "#2ca02c"),
):
    register_monitor(_spec)

# the built-in ones (the registry may hold more: monitor_names)
MODEL_MONITORS = monitor_names(MonitorKind.BELIEF)


def closed_loop_monitors() -> tuple[str, ...]:
    """The registered monitors the closed-loop study can run (no oracle, no recorded
    future), those registered at run time included."""
    return tuple(spec.name for spec in monitor_specs() if spec.closed_loop)


SIM_MONITORS = tuple(s.name for s in monitor_specs() if s.closed_loop)  # no oracle
