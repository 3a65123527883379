"""Every choice list of the tool, once: the names a config, a CLI option or a file may
hold. JAX-free and import-free, so that the config, the CLI, the formats and the
numerical core all read the same list.

Each is a :class:`~enum.StrEnum`: a member is its own string (``Scheme.ENO2 == "eno2"``),
so configs, Parquet columns and hashes hold plain strings and nothing changes on disk.
The tuples below are the members' values in their defined order, which is meaningful
where stated (the features' order is the weight vector's).
"""

from __future__ import annotations

from enum import StrEnum

__all__ = [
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
    "HumanKind",
    "Integrator",
    "Mixing",
    "Monitor",
    "PairRule",
    "PathClass",
    "PruneRule",
    "Role",
    "RouteSource",
    "SceneKind",
    "Scheme",
    "Storage",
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
    """The replayed monitors (``replay.monitors``); the last is the oracle."""

    FULL = "full"
    BAYES = "bayes"
    LAMBDA_ONLY = "lambda_only"
    BETA_NO_GAME = "beta_no_game"
    LEAST_CONSERVATIVE = "least_conservative"


class Role(StrEnum):
    """The human's Stackelberg role."""

    LEADER = "leader"
    FOLLOWER = "follower"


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
ORACLE_MONITOR = str(Monitor.LEAST_CONSERVATIVE)  # the human's true future: an oracle
REFERENCE_MONITOR = str(Monitor.FULL)
MODEL_MONITORS = (str(Monitor.BAYES), str(Monitor.LAMBDA_ONLY), str(Monitor.BETA_NO_GAME))
SIM_MONITORS = (str(Monitor.FULL), *MODEL_MONITORS)  # the closed loop has no oracle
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
