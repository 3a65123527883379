"""Run configuration: frozen dataclasses loaded from TOML, validated, hashed.

Built once at the CLI boundary; the numerical core receives arrays and scalars, never this
tree. Every section validates itself in ``__post_init__`` and quotes the bad value. The
hash of the canonical JSON form of the whole config goes into every output's metadata.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bayesbrt_cli.errors import ConfigError

PAIR_RULES = ("both", "lower_id_robot")


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _positive(name: str, value: float) -> None:
    _require(
        isinstance(value, int | float) and math.isfinite(value) and value > 0,
        f"{name} must be a positive number, got {value!r}",
    )


@dataclass(frozen=True)
class VehicleConfig:
    """Car geometry shared by ingest (bicycle inversion) and reachability (footprints)."""

    lr_m: float = 1.738  # centre of mass to rear axle (Li et al.; FACTS.md)
    lf_m: float = 1.058  # centre of mass to front axle
    length_m: float = 4.6  # footprint used by the collision target
    width_m: float = 1.8
    max_steer_rad: float = 0.6  # |delta_f| cap of the bicycle inversion

    def __post_init__(self) -> None:
        for name in ("lr_m", "lf_m", "length_m", "width_m", "max_steer_rad"):
            _positive(f"vehicle.{name}", getattr(self, name))
        _require(
            self.max_steer_rad < math.pi / 2,
            f"vehicle.max_steer_rad must be < pi/2, got {self.max_steer_rad!r}",
        )


@dataclass(frozen=True)
class IngestConfig:
    """Thresholds of track cleaning, control estimation and pair extraction (units in names)."""

    frame_period_s: float = 0.1  # the dataset's 10 Hz
    smoothing_window_s: float = 1.0  # Savitzky-Golay window (11 frames at 10 Hz)
    smoothing_polyorder: int = 2
    moving_speed_mps: float = 1.0  # below: heading-vs-velocity checks are skipped
    flip_min_speed_mps: float = 2.0  # heading flip detection only above this speed
    flip_track_fraction: float = 0.9  # flipped on >= this share of moving frames: whole-track flip
    flip_jump_rad: float = 2.5  # a psi jump this big bounds an annotation flip segment
    min_steer_speed_mps: float = 1.0  # below: steering angle is held (undefined at standstill)
    min_overlap_s: float = 4.0  # both cars present together
    domain_half_extent_x_m: float = 20.0  # reachability domain |px| <= this (robot frame)
    domain_half_extent_y_m: float = 20.0  # |py| <= this
    min_in_domain_s: float = 4.0  # unbroken run inside the domain
    max_closest_distance_m: float = 10.0  # closest centre distance during the run
    frames_context_s: float = 2.0  # frames kept before and after the window (replay history)
    pair_rule: str = "both"  # "both" role assignments, or "lower_id_robot" (one per pair)
    path_conflict_distance_m: float = 1.5  # two paths "meet" where centres pass within this
    path_parallel_angle_rad: float = math.radians(30.0)  # same direction if within this
    path_shared_length_m: float = 8.0  # following/merging need a shared stretch this long

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "pair_rule":
                _require(
                    value in PAIR_RULES,
                    f"ingest.pair_rule must be one of {PAIR_RULES}, got {value!r}",
                )
            elif f.name == "frames_context_s":
                _require(
                    isinstance(value, float) and 0 <= value <= 60,
                    f"ingest.frames_context_s must be in [0, 60] s, got {value!r}",
                )
            elif f.name == "smoothing_polyorder":
                _require(
                    isinstance(value, int) and 1 <= value <= 4,
                    f"ingest.smoothing_polyorder must be an integer in [1, 4], got {value!r}",
                )
            else:
                _positive(f"ingest.{f.name}", value)
        _require(
            0.5 <= self.flip_track_fraction <= 1.0,
            f"ingest.flip_track_fraction must be in [0.5, 1], got {self.flip_track_fraction!r}",
        )
        _require(
            self.smoothing_window_frames > self.smoothing_polyorder,
            f"ingest.smoothing_window_s={self.smoothing_window_s!r} gives {self.smoothing_window_frames} frames, "
            f"not more than the polynomial order {self.smoothing_polyorder}",
        )

    @property
    def smoothing_window_frames(self) -> int:
        """Odd number of frames in the smoothing window."""
        n = int(round(self.smoothing_window_s / self.frame_period_s))
        return n + 1 if n % 2 == 0 else n


SCHEMES = ("first_order", "eno2", "weno5")
INTEGRATORS = ("euler", "rk2", "rk3")
DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class ReachConfig:
    """The BRT bank: grid, horizon, solver, robot controls, the human box lattice.

    Robot controls from Li et al. 2020 (same relative dynamics; FACTS.md): acceleration in
    [-5, 3] m/s^2, slip angle |beta_r| <= 0.325 rad. The full human box spans the real
    data's smoothed controls (p0.1 / p99.9 about -3.0 / 3.1 m/s^2 and -0.53 / 0.55 rad/s,
    FACTS.md) with margin: a in [-4, 3], w in [-0.6, 0.6]. Defaults are the ``paper``
    preset (configs/paper.toml).
    """

    px_half_extent_m: float = 20.0  # px in [-20, 20] m
    py_half_extent_m: float = 20.0
    n_px: int = 41
    n_py: int = 41
    n_psi: int = 24  # periodic: spacing 2 pi / n_psi
    v_max_mps: float = 14.0  # both speeds in [0, v_max]
    n_v: int = 12
    horizon_s: float = 2.0
    scheme: str = "eno2"
    integrator: str = "rk2"
    cfl: float = 0.75
    dtype: str = "float32"
    a_r_lo_mps2: float = -5.0
    a_r_hi_mps2: float = 3.0
    beta_max_rad: float = 0.325
    a_h_levels_mps2: tuple[float, ...] = (-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)
    w_h_levels_radps: tuple[float, ...] = (-0.6, -0.3, -0.1, 0.1, 0.3, 0.6)
    memory_budget_mb: float = 6000.0  # per batch of bank entries solved together
    calibration_entries: int = 3  # entries compared with a finer reference (0: none)
    reference_psi_factor: int = 2  # the reference refines psi this many times
    calibration_coverage: float = 0.995  # {V <= delta} must hold this share of the reference BRT

    def __post_init__(self) -> None:
        for name in (
            "px_half_extent_m",
            "py_half_extent_m",
            "v_max_mps",
            "horizon_s",
            "cfl",
            "a_r_hi_mps2",
            "beta_max_rad",
            "memory_budget_mb",
        ):
            _positive(f"reach.{name}", getattr(self, name))
        _require(
            isinstance(self.calibration_entries, int) and self.calibration_entries >= 0,
            f"reach.calibration_entries must be an integer >= 0, got {self.calibration_entries!r}",
        )
        _require(
            isinstance(self.reference_psi_factor, int) and self.reference_psi_factor >= 2,
            f"reach.reference_psi_factor must be an integer >= 2, got {self.reference_psi_factor!r}",
        )
        _require(
            0.5 <= self.calibration_coverage < 1.0,
            f"reach.calibration_coverage must be in [0.5, 1), got {self.calibration_coverage!r}",
        )
        for name in ("n_px", "n_py", "n_psi", "n_v"):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and value >= 3,
                f"reach.{name} must be an integer >= 3, got {value!r}",
            )
        _require(
            self.scheme in SCHEMES, f"reach.scheme must be one of {SCHEMES}, got {self.scheme!r}"
        )
        _require(
            self.integrator in INTEGRATORS,
            f"reach.integrator must be one of {INTEGRATORS}, got {self.integrator!r}",
        )
        _require(self.dtype in DTYPES, f"reach.dtype must be one of {DTYPES}, got {self.dtype!r}")
        _require(self.cfl <= 1.0, f"reach.cfl must be <= 1, got {self.cfl!r}")
        _require(
            self.a_r_lo_mps2 < 0,
            f"reach.a_r_lo_mps2 must be negative (braking), got {self.a_r_lo_mps2!r}",
        )
        _require(
            self.beta_max_rad < math.pi / 2,
            f"reach.beta_max_rad must be < pi/2, got {self.beta_max_rad!r}",
        )
        for name in ("a_h_levels_mps2", "w_h_levels_radps"):
            levels = getattr(self, name)
            _require(
                len(levels) >= 2 and all(b > a for a, b in zip(levels, levels[1:], strict=False)),
                f"reach.{name} must be at least two strictly increasing levels (lo < hi), got {list(levels)!r}",
            )

    @property
    def full_box(self) -> tuple[float, float, float, float]:
        """(a_lo, a_hi, w_lo, w_hi): the first and last levels."""
        a, w = self.a_h_levels_mps2, self.w_h_levels_radps
        return (a[0], a[-1], w[0], w[-1])

    @property
    def spacing_m(self) -> tuple[float, float]:
        return (
            2 * self.px_half_extent_m / (self.n_px - 1),
            2 * self.py_half_extent_m / (self.n_py - 1),
        )


@dataclass(frozen=True)
class ReplayConfig:
    """How recorded interactions are replayed through the monitors."""

    monitors: tuple[str, ...] = (
        "full",
        "bayes",
        "lambda_only",
        "beta_no_game",
        "least_conservative",
    )
    interactions_per_shard: int = 16  # one steps/ shard (and one resumable unit) each

    def __post_init__(self) -> None:
        from bayesbrt_cli.replay_format import MONITORS

        _require(
            len(self.monitors) >= 1
            and all(m in MONITORS for m in self.monitors)
            and len(set(self.monitors)) == len(self.monitors),
            f"replay.monitors must be distinct names from {MONITORS}, got {list(self.monitors)!r}",
        )
        _require(
            isinstance(self.interactions_per_shard, int) and self.interactions_per_shard >= 1,
            f"replay.interactions_per_shard must be an integer >= 1, got {self.interactions_per_shard!r}",
        )


@dataclass(frozen=True)
class ReportConfig:
    """Aggregation and figures of ``bayesbrt report``."""

    bootstrap_samples: int = 2000  # resamples of interactions for the confidence intervals
    bootstrap_seed: int = 0
    confidence: float = 0.95
    slice_interactions: int = 3  # interactions drawn as BRT slices (figure b)
    slice_times: int = 4  # times per drawn interaction

    def __post_init__(self) -> None:
        for name in ("bootstrap_samples", "slice_interactions", "slice_times"):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and value >= 1,
                f"report.{name} must be an integer >= 1, got {value!r}",
            )
        _require(
            isinstance(self.bootstrap_seed, int) and self.bootstrap_seed >= 0,
            f"report.bootstrap_seed must be an integer >= 0, got {self.bootstrap_seed!r}",
        )
        _require(
            isinstance(self.confidence, float) and 0.5 <= self.confidence < 1.0,
            f"report.confidence must be in [0.5, 1), got {self.confidence!r}",
        )


@dataclass(frozen=True)
class Config:
    """The whole method configuration. Later stages add their sections here."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    reach: ReachConfig = field(default_factory=ReachConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    report: ReportConfig = field(default_factory=ReportConfig)

    def __post_init__(self) -> None:
        dx, dy = self.reach.spacing_m
        _require(
            max(dx, dy) <= self.vehicle.width_m,
            f"reach grid too coarse for the footprint: spacing {max(dx, dy):.3g} m exceeds the car width "
            f"{self.vehicle.width_m!r} m (raise reach.n_px / reach.n_py)",
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def section_hash(self, *sections: str) -> str:
        """Hash of the named sections only (a stage's outputs depend on these)."""
        payload = {name: dataclasses.asdict(getattr(self, name)) for name in sections}
        return _hash(payload)

    @property
    def hash(self) -> str:
        return _hash(self.to_dict())


def _hash(payload: dict[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_SECTIONS = {f.name: f for f in dataclasses.fields(Config)}


def config_from_dict(data: dict[str, Any], source: str = "<config>") -> Config:
    """Build a validated :class:`Config`; unknown sections or keys are errors, not ignored."""
    kwargs: dict[str, Any] = {}
    for section, values in data.items():
        if section not in _SECTIONS:
            raise ConfigError(
                f"{source}: unknown section [{section}] (known: {', '.join(_SECTIONS)})"
            )
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: [{section}] must be a table, got {values!r}")
        cls = _SECTIONS[section].default_factory  # type: ignore[misc]
        known = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in values.items():
            if key not in known:
                raise ConfigError(
                    f"{source}: unknown key {section}.{key} (known: {', '.join(known)})"
                )
            default = getattr(cls(), key)
            if (
                isinstance(default, float)
                and isinstance(value, int)
                and not isinstance(value, bool)
            ):
                values = {**values, key: float(value)}
            elif isinstance(default, tuple) and isinstance(value, list):
                if default and isinstance(default[0], str):
                    if not all(isinstance(v, str) for v in value):
                        raise ConfigError(
                            f"{source}: {section}.{key} must be a list of strings, got {value!r}"
                        )
                    values = {**values, key: tuple(value)}
                elif not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                    raise ConfigError(
                        f"{source}: {section}.{key} must be a list of numbers, got {value!r}"
                    )
                else:
                    values = {**values, key: tuple(float(v) for v in value)}
            elif type(default) is not type(value):
                raise ConfigError(
                    f"{source}: {section}.{key} must be {type(default).__name__}, got {value!r}"
                )
        try:
            kwargs[section] = cls(**values)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
    try:
        return Config(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def load_config(path: str | Path | None) -> Config:
    """Load a TOML config file (``None``: the defaults)."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read config file ({err})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML ({err})") from None
    return config_from_dict(data, source=str(path))
