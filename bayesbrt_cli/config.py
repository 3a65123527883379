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


@dataclass(frozen=True)
class Config:
    """The whole method configuration. Later stages add their sections here."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)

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
            elif type(default) is not type(value):
                raise ConfigError(
                    f"{source}: {section}.{key} must be {type(default).__name__}, got {value!r}"
                )
        try:
            kwargs[section] = cls(**values)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
    return Config(**kwargs)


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
