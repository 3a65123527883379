"""Run configuration: frozen dataclasses loaded from TOML, validated, hashed.

Built once at the CLI boundary; the numerical core receives arrays and scalars, never this
tree. Every numeric field declares its allowed range (:class:`Bounds`, in the field's
metadata: finite, an interval with its unit, whole or not, and for a list each element and
its order); :func:`check_bounds` checks them all in one loop as each section is built, and
``__post_init__`` then checks only what ties fields together. A bad value is one
ConfigError quoting the file, ``section.key``, the value and the allowed range. The hash
of the canonical JSON form of the whole config goes into every output's metadata.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar

from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.vocab import (
    FEATURES,
    MONITORS,
    ControlEstimate,
    Dtype,
    Feature,
    Integrator,
    Mixing,
    PairRule,
    PruneRule,
    Role,
    RouteSource,
    Scheme,
    Storage,
    monitor_names,
)
from bayesbrt_cli.vocab import values as choice_values


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _as_member(section: Any, name: str, choices: type[StrEnum]) -> None:
    """Field ``name`` of a config section as the member of ``choices`` its string names
    (a TOML string is parsed into it); else one ConfigError quoting the allowed ones. The
    member is its own string: hashes and serialized configs hold the plain value."""
    value, allowed = getattr(section, name), choice_values(choices)
    _require(
        isinstance(value, str) and value in allowed,
        f"{section.SECTION}.{name} must be one of {allowed}, got {value!r}",
    )
    object.__setattr__(section, name, choices(value))


def _show(value: Any) -> str:
    """``repr`` of a value, with a huge integer shortened to its first digits and length."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        try:
            text = str(value)
        except ValueError:  # beyond Python's digit limit for int -> str
            return "an integer of more than 4300 digits"
        return f"{text[:8]}... (an integer of {len(text.lstrip('-'))} digits)"
    if isinstance(value, tuple | list):
        return f"[{', '.join(_show(v) for v in value)}]"
    return repr(value)


def _fmt(x: float) -> str:
    if x == math.pi:
        return "pi"
    if x == math.pi / 2:
        return "pi/2"
    if isinstance(x, int) or float(x).is_integer():
        return f"{int(x):,}" if abs(x) >= 10_000 else str(int(x))
    return f"{x:g}"


@dataclass(frozen=True)
class Bounds:
    """The values a numeric setting (or each element of a list setting) may take: a finite
    number in the interval from ``lo`` to ``hi`` (each end closed unless ``lo_open`` /
    ``hi_open``), in ``unit``; an ``integer`` setting takes whole numbers only, never a
    bool. A list (``many``) holds at least ``min_len`` values, strictly ``increasing``
    ones or ``distinct`` ones where asked; a ``nested`` list is a list of such lists (any
    number of them, each checked so)."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    many: bool = False
    min_len: int = 0
    increasing: bool = False
    distinct: bool = False
    nested: bool = False

    def interval(self) -> str:
        text = (
            f"{'(' if self.lo_open else '['}{_fmt(self.lo)}, "
            f"{_fmt(self.hi)}{')' if self.hi_open else ']'}"
        )
        return f"{text} {self.unit}" if self.unit else text

    def _kind(self) -> str:
        return "an integer" if self.integer else "a number"

    def scalar_problem(self, value: Any) -> str | None:
        """Why ``value`` is not allowed (``must be ..., got ...``), or None."""
        allowed = f" (allowed: {self.interval()})"
        # a count's unit is a noun: stated with the interval only
        unit = f" {self.unit}" if self.unit and not self.integer else ""
        if isinstance(value, bool) or not isinstance(value, int if self.integer else int | float):
            return f"must be {self._kind()}, got {_show(value)}{allowed}"
        # an int compares exactly with the float ends: no overflow for a huge one
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be a finite number, got {_show(value)}{allowed}"
        if value < self.lo or (self.lo_open and value == self.lo):
            side = f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}{unit}"
            return f"must be {self._kind()} {side}, got {_show(value)}{allowed}"
        if value > self.hi or (self.hi_open and value == self.hi):
            side = f"{'<' if self.hi_open else '<='} {_fmt(self.hi)}{unit}"
            return f"must be {self._kind()} {side}, got {_show(value)}{allowed}"
        return None

    def problem(self, name: str, value: Any) -> str | None:
        """``name ...``: the sentence saying why ``value`` is not allowed, or None."""
        if not self.many:
            problem = self.scalar_problem(value)
            return None if problem is None else f"{name} {problem}"
        if not isinstance(value, tuple | list):
            return f"{name} must be a list, got {_show(value)}"
        if self.nested:
            inner = dataclasses.replace(self, nested=False)
            for i, item in enumerate(value):
                problem = inner.problem(f"{name}[{i}]", item)
                if problem is not None:
                    return problem
            return None
        for i, item in enumerate(value):
            problem = self.scalar_problem(item)
            if problem is not None:
                return f"{name}[{i}] {problem}; the list: {_show(value)}"
        if len(value) < self.min_len:
            return f"{name} must hold at least {self.min_len} values, got {_show(value)}"
        if self.increasing and any(b <= a for a, b in zip(value, value[1:], strict=False)):
            return f"{name} must be strictly increasing, got {_show(value)}"
        if self.distinct and len(set(value)) != len(value):
            return f"{name} must not repeat a value, got {_show(value)}"
        return None


def _num(
    default: float, lo: float, hi: float, unit: str = "", identity: bool = True, **kw: Any
) -> Any:
    """A numeric setting with its default and :class:`Bounds`. ``identity=False``: a
    resource knob that never changes an output (a memory budget, a work limit): the
    identity hashes (``formats/keys.py``) read it at its default (:func:`is_identity`)."""
    metadata: dict[str, Any] = {"bounds": Bounds(lo, hi, unit, **kw)}
    if not identity:
        metadata["identity"] = False
    return field(default=default, metadata=metadata)


def _int(default: int, lo: int, hi: int, unit: str = "", identity: bool = True, **kw: Any) -> Any:
    """A whole-number setting with its default and :class:`Bounds`."""
    return _num(default, lo, hi, unit, identity, integer=True, **kw)


def is_identity(f: dataclasses.Field) -> bool:
    """Whether a config field is part of what its outputs are (their hashes and keys);
    ``False`` for a field declared with ``identity=False``."""
    return f.metadata.get("identity", True)


def _nums(default: tuple[float, ...], lo: float, hi: float, unit: str = "", **kw: Any) -> Any:
    """A list setting whose every element has these :class:`Bounds`."""
    return _num(default, lo, hi, unit, many=True, **kw)


def check_bounds(section: Any) -> None:
    """Every field of a config section that declares :class:`Bounds` within them, in one
    loop (the section's ``SECTION`` names it): the first problem is one ConfigError."""
    for f in dataclasses.fields(section):
        bounds = f.metadata.get("bounds")
        if bounds is not None:
            problem = bounds.problem(f"{section.SECTION}.{f.name}", getattr(section, f.name))
            _require(problem is None, problem or "")


def bounds_of(section: type, name: str) -> Bounds:
    """The :class:`Bounds` the config section's field ``name`` declares (for a recipe's
    key that overrides that setting)."""
    return next(f for f in dataclasses.fields(section) if f.name == name).metadata["bounds"]


# seeds: what numpy's generators take and a Parquet int64 column holds
_SEED_MAX = 2**63 - 1
# speeds and accelerations of road vehicles, with room
_SPEED_MAX_MPS = 100.0  # 360 km/h
_ACCEL_MAX_MPS2 = 20.0  # about 2 g
# rationality coefficients: Boltzmann choices exp(beta * reward) of rewards ~ 1-100
_BETA_MAX = 1.0e6


@dataclass(frozen=True)
class VehicleConfig:
    """Car geometry shared by ingest (bicycle inversion) and reachability (footprints)."""

    SECTION: ClassVar[str] = "vehicle"
    lr_m: float = _num(1.738, 0, 10, "m", lo_open=True)  # centre of mass to rear axle
    lf_m: float = _num(1.058, 0, 10, "m", lo_open=True)  # to front axle (Li et al.; FACTS.md)
    length_m: float = _num(4.6, 0, 30, "m", lo_open=True)  # footprint of the collision target
    width_m: float = _num(1.8, 0, 5, "m", lo_open=True)
    # |delta_f| cap of the bicycle inversion
    max_steer_rad: float = _num(0.6, 0, math.pi / 2, "rad", lo_open=True, hi_open=True)

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class IngestConfig:
    """Thresholds of track cleaning, control estimation and pair extraction (units in names)."""

    SECTION: ClassVar[str] = "ingest"
    frame_period_s: float = _num(0.1, 0.001, 10, "s")  # the dataset's 10 Hz
    # Savitzky-Golay window (11 frames at 10 Hz)
    smoothing_window_s: float = _num(1.0, 0, 10, "s", lo_open=True)
    smoothing_polyorder: int = _int(2, 1, 4)
    # below: heading-vs-velocity checks are skipped
    moving_speed_mps: float = _num(1.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    # heading flip detection only above this speed
    flip_min_speed_mps: float = _num(2.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    # flipped on >= this share of moving frames: whole-track flip
    flip_track_fraction: float = _num(0.9, 0.5, 1)
    # a psi jump this big bounds an annotation flip segment
    flip_jump_rad: float = _num(2.5, 0, 2 * math.pi, "rad", lo_open=True)
    # below: steering angle is held (undefined at standstill)
    min_steer_speed_mps: float = _num(1.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    min_overlap_s: float = _num(4.0, 0, 3600, "s", lo_open=True)  # both cars present together
    # reachability domain |px|, |py| <= these (robot frame)
    domain_half_extent_x_m: float = _num(20.0, 0, 1000, "m", lo_open=True)
    domain_half_extent_y_m: float = _num(20.0, 0, 1000, "m", lo_open=True)
    min_in_domain_s: float = _num(4.0, 0, 3600, "s", lo_open=True)  # unbroken run inside it
    # closest centre distance during the run
    max_closest_distance_m: float = _num(10.0, 0, 1000, "m", lo_open=True)
    # frames kept before and after the window (replay history)
    frames_context_s: float = _num(2.0, 0, 60, "s")
    # "both" role assignments, or "lower_id_robot" (one per pair)
    pair_rule: PairRule = PairRule.BOTH
    # two paths "meet" where centres pass within this
    path_conflict_distance_m: float = _num(1.5, 0, 100, "m", lo_open=True)
    # same direction if within this
    path_parallel_angle_rad: float = _num(math.radians(30.0), 0, math.pi / 2, "rad", lo_open=True)
    # following/merging need a shared stretch this long
    path_shared_length_m: float = _num(8.0, 0, 1000, "m", lo_open=True)
    # Physical bounds of a row (reader): rows outside are rejected and counted. Generous
    # against the real recordings (FACTS.md; 11 files of interaction/ and interaction_dev/):
    # |x|, |y| <= 1100 m, within 91 m of the file's median position, speeds <= 19.3 m/s,
    # length 3.3-12.2 m, width 1.48-2.6 m, psi in [-pi, pi], steps <= 1.93 m per frame.
    # |x|, |y| in any metric map frame (UTM northing < 1e7)
    max_abs_position_m: float = _num(1.0e7, 0, 1.0e8, "m", lo_open=True)
    # |x - median x|, |y - median y|: one site
    max_offset_from_median_m: float = _num(10_000.0, 0, 1.0e6, "m", lo_open=True)
    # hypot(vx, vy): 360 km/h, beyond any road vehicle
    max_speed_mps: float = _num(100.0, 0, 1000, "m/s", lo_open=True)
    min_length_m: float = _num(1.0, 0, 100, "m", lo_open=True)
    # articulated buses and trucks are below 25 m
    max_length_m: float = _num(30.0, 0, 100, "m", lo_open=True)
    min_width_m: float = _num(0.5, 0, 20, "m", lo_open=True)
    # road vehicles are at most 2.6 m wide (wide loads < 5 m)
    max_width_m: float = _num(5.0, 0, 20, "m", lo_open=True)
    # wrapped [-pi, pi] or [0, 2 pi), one unwrapped lap; recordings write psi wrapped to
    # [-pi, pi]: a smaller bound rejects them
    max_abs_heading_rad: float = _num(4 * math.pi, math.pi, 100, "rad")
    # a track is cut where it moves farther between consecutive frames than
    # max_speed_mps * frame_period_s + this (annotation noise): 12 m at the defaults
    position_jump_slack_m: float = _num(2.0, 0, 1000, "m", lo_open=True)
    # the recordings' dataset layout (bayesbrt_cli/datasets/: reader, files, map names)
    layout: str = "interaction"

    def __post_init__(self) -> None:
        check_bounds(self)
        _require(
            isinstance(self.layout, str) and bool(self.layout),
            f"ingest.layout must name a dataset layout, got {self.layout!r}",
        )
        _as_member(self, "pair_rule", PairRule)
        _require(
            self.smoothing_window_frames > self.smoothing_polyorder,
            f"ingest.smoothing_window_s={self.smoothing_window_s!r} gives {self.smoothing_window_frames} frames, "
            f"not more than the polynomial order {self.smoothing_polyorder}",
        )
        for low, high in (("min_length_m", "max_length_m"), ("min_width_m", "max_width_m")):
            _require(
                getattr(self, low) < getattr(self, high),
                f"ingest.{low}={getattr(self, low)!r} must be below ingest.{high}="
                f"{getattr(self, high)!r}",
            )

    @property
    def smoothing_window_frames(self) -> int:
        """Odd number of frames in the smoothing window."""
        n = int(round(self.smoothing_window_s / self.frame_period_s))
        return n + 1 if n % 2 == 0 else n


@dataclass(frozen=True)
class ReachConfig:
    """The BRT bank: grid, horizon, solver, robot controls, the human box lattice.

    Robot controls from Li et al. 2020 (same relative dynamics; FACTS.md): acceleration in
    [-5, 3] m/s^2, slip angle |beta_r| <= 0.325 rad. The full human box spans the real
    data's smoothed controls (p0.1 / p99.9 about -3.0 / 3.1 m/s^2 and -0.53 / 0.55 rad/s,
    FACTS.md) with margin: a in [-4, 3], w in [-0.6, 0.6]. Defaults are the ``paper``
    preset (configs/paper.toml). The grid's node counts and the horizon are bounded
    loosely here: build-bank's estimate of memory and time steps is the finer bound.
    """

    SECTION: ClassVar[str] = "reach"
    px_half_extent_m: float = _num(20.0, 0, 1000, "m", lo_open=True)  # px in [-20, 20] m
    py_half_extent_m: float = _num(20.0, 0, 1000, "m", lo_open=True)
    n_px: int = _int(41, 3, 1_000_000, "nodes")
    n_py: int = _int(41, 3, 1_000_000, "nodes")
    n_psi: int = _int(24, 3, 1_000_000, "nodes")  # periodic: spacing 2 pi / n_psi
    # both speeds in [0, v_max]
    v_max_mps: float = _num(14.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    n_v: int = _int(12, 3, 1_000_000, "nodes")
    horizon_s: float = _num(2.0, 0, 1.0e6, "s", lo_open=True)
    scheme: Scheme = Scheme.ENO2
    integrator: Integrator = Integrator.RK2
    cfl: float = _num(0.75, 0, 1, lo_open=True)
    dtype: Dtype = Dtype.FLOAT32
    a_r_lo_mps2: float = _num(-5.0, -_ACCEL_MAX_MPS2, _ACCEL_MAX_MPS2, "m/s^2")
    a_r_hi_mps2: float = _num(3.0, 0, _ACCEL_MAX_MPS2, "m/s^2", lo_open=True)
    beta_max_rad: float = _num(0.325, 0, math.pi / 2, "rad", lo_open=True, hi_open=True)
    a_h_levels_mps2: tuple[float, ...] = _nums(
        (-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0),
        -_ACCEL_MAX_MPS2,
        _ACCEL_MAX_MPS2,
        "m/s^2",
        min_len=2,
        increasing=True,
    )
    w_h_levels_radps: tuple[float, ...] = _nums(
        (-0.6, -0.3, -0.1, 0.1, 0.3, 0.6), -5, 5, "rad/s", min_len=2, increasing=True
    )
    # per batch of bank entries solved together
    memory_budget_mb: float = _num(6000.0, 0, 1.0e7, "MB", identity=False, lo_open=True)
    # entries compared with a finer reference (0: none)
    calibration_entries: int = _int(3, 0, 1_000_000, "entries")
    reference_psi_factor: int = _int(2, 2, 16)  # the reference refines psi this many times
    # and px, py this many times (1: the bank's px, py nodes); 2 resolves the footprints'
    # corners that a coarse (px, py) spacing interpolates away, at ~8x the
    # reference's time
    reference_pxy_factor: int = _int(1, 1, 4)
    # {V <= delta} must hold this share of the reference BRT
    calibration_coverage: float = _num(0.995, 0.5, 1, hi_open=True)
    # storage of the entries: "float16" (exact sign, 2^-11 relative error) or "uint8"
    # (1/16 m steps rounded down, so stored <= solved: half the size, error on the safe side)
    storage: Storage = Storage.FLOAT16
    # with mirror-symmetric yaw-rate levels, solve and store only boxes with w_lo + w_hi >= 0;
    # the others are their mirror images (py -> -py, psi -> -psi): ~40 % less time and disk
    mirror_entries: bool = False
    # the calibrated level varies per ring of max(|px|, |py|) this wide (m) and per (vR, vH)
    # node pair (reach/levels.py): +17 % of volume instead of +112 % on the paper grid;
    # 0: one scalar delta for the whole bank
    level_field_ring_m: float = _num(2.5, 0, 1000, "m")
    # and in every one of those bins {V <= level} holds at least this share of the
    # reference BRT (no region left uncovered for the sake of the overall share)
    level_field_bin_coverage: float = _num(0.98, 0, 1)
    # > 0: the level field also holds the target itself inside {V <= level} for every
    # entry, sampled every 0.1 m in (px, py) where the footprints' signed distance is in
    # (-this, 0] m (the grid's interpolation lifts V above 0 there near the corners, which
    # the psi-refined reference cannot see); 0: off
    level_target_floor_m: float = _num(0.0, 0, 5, "m")
    # build-bank refuses a config whose solve takes more time steps than this (the CFL
    # rule's count, bank or calibration reference), before any work: the presets take
    # 83 (tiny) to 458 (paper reference); 10 000 is a 47 s horizon on the paper grid
    # (it bounds the work, it never changes a BRT: not part of a bank's identity)
    max_time_steps: int = _int(10_000, 1, 100_000_000, "steps", identity=False)
    # time-varying human bounds (docs/bank.md): the look-ahead boundaries b_1 < ... <
    # b_J-1 (s, inside (0, horizon_s)) that cut the horizon into J sub-horizons [0, b_1],
    # ..., [b_J-1, T], sub-horizon 0 the nearest, one box each; () = one sub-horizon, the
    # one-box bank
    sub_horizons_s: tuple[float, ...] = _nums((), 0, 1.0e6, "s", lo_open=True, increasing=True)
    # the lattice of each sub-horizon after the nearest (k = 1..J-1), one level list each,
    # holding the main lattice's two ends (so the full box is on it); () = the main
    # lattice (a_h_levels_mps2, w_h_levels_radps) on every sub-horizon
    far_a_h_levels_mps2: tuple[tuple[float, ...], ...] = _nums(
        (), -_ACCEL_MAX_MPS2, _ACCEL_MAX_MPS2, "m/s^2", min_len=2, increasing=True, nested=True
    )
    far_w_h_levels_radps: tuple[tuple[float, ...], ...] = _nums(
        (), -5, 5, "rad/s", min_len=2, increasing=True, nested=True
    )

    def __post_init__(self) -> None:
        check_bounds(self)
        _require(
            self.a_r_lo_mps2 < self.a_r_hi_mps2,
            f"reach.a_r_lo_mps2 ({self.a_r_lo_mps2!r}) must be below reach.a_r_hi_mps2 "
            f"({self.a_r_hi_mps2!r})",
        )
        for name, choices in (
            ("scheme", Scheme),
            ("integrator", Integrator),
            ("dtype", Dtype),
            ("storage", Storage),
        ):
            _as_member(self, name, choices)
        _require(
            isinstance(self.mirror_entries, bool),
            f"reach.mirror_entries must be true or false, got {self.mirror_entries!r}",
        )
        _require(
            self.level_target_floor_m == 0 or self.level_field_ring_m > 0,
            "reach.level_target_floor_m needs the level field (reach.level_field_ring_m > 0)",
        )
        _require(
            self.level_field_bin_coverage <= self.calibration_coverage,
            f"reach.level_field_bin_coverage must be in [0, calibration_coverage "
            f"{self.calibration_coverage!r}], got {self.level_field_bin_coverage!r}",
        )
        w = self.w_h_levels_radps
        _require(
            not self.mirror_entries
            or all(abs(lo + hi) <= 1e-9 for lo, hi in zip(w, reversed(w), strict=True)),
            f"reach.mirror_entries needs yaw-rate levels symmetric about 0, got {list(w)!r}",
        )
        self._check_sub_horizons()

    def _check_sub_horizons(self) -> None:
        """The sub-horizon boundaries inside the horizon; one far lattice per far
        sub-horizon, each on the full box with its ends (and mirror-symmetric in w with
        ``mirror_entries``)."""
        b = self.sub_horizons_s
        _require(
            all(x < self.horizon_s for x in b),
            f"reach.sub_horizons_s must lie strictly inside (0, horizon_s = "
            f"{self.horizon_s:g}) s, got {_show(b)}",
        )
        for name, main, unit in (
            ("far_a_h_levels_mps2", self.a_h_levels_mps2, "m/s^2"),
            ("far_w_h_levels_radps", self.w_h_levels_radps, "rad/s"),
        ):
            far = getattr(self, name)
            _require(
                not far or len(far) == len(b),
                f"reach.{name} needs one level list per sub-horizon after the nearest "
                f"({len(b)} with reach.sub_horizons_s = {_show(b)}), got {len(far)}",
            )
            for k, levels in enumerate(far):
                _require(
                    levels[0] == main[0] and levels[-1] == main[-1],
                    f"reach.{name}[{k}] must start and end on the main lattice's ends "
                    f"{_fmt(main[0])} and {_fmt(main[-1])} {unit} (the full box), got "
                    f"{_show(levels)}",
                )
        for k, w in enumerate(self.far_w_h_levels_radps):
            _require(
                not self.mirror_entries
                or all(abs(lo + hi) <= 1e-9 for lo, hi in zip(w, reversed(w), strict=True)),
                f"reach.mirror_entries needs every far yaw-rate lattice symmetric about 0, "
                f"got reach.far_w_h_levels_radps[{k}] = {_show(w)}",
            )

    @property
    def sub_horizon_boundaries_s(self) -> tuple[float, ...]:
        """(J + 1,) look-ahead boundaries 0 = b_0 < b_1 < ... < b_J = horizon_s, s."""
        return (0.0, *self.sub_horizons_s, self.horizon_s)

    @property
    def sub_horizon_levels(self) -> tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]:
        """(a levels, w levels) of each sub-horizon's lattice, the nearest first."""
        n_far = len(self.sub_horizons_s)
        a = self.far_a_h_levels_mps2 or (self.a_h_levels_mps2,) * n_far
        w = self.far_w_h_levels_radps or (self.w_h_levels_radps,) * n_far
        near = (self.a_h_levels_mps2, self.w_h_levels_radps)
        return (near, *zip(a, w, strict=True))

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

    SECTION: ClassVar[str] = "replay"
    # names of registered monitors (vocab.monitor_names: the built-in ones and any
    # registered at run time), kept as plain strings
    monitors: tuple[str, ...] = MONITORS
    # one steps/ shard (and one resumable unit) each
    interactions_per_shard: int = _int(16, 1, 100_000, "interactions")

    def __post_init__(self) -> None:
        check_bounds(self)
        known = monitor_names()
        _require(
            len(self.monitors) >= 1
            and all(isinstance(m, str) and m in known for m in self.monitors)
            and len(set(self.monitors)) == len(self.monitors),
            f"replay.monitors must be distinct names from {known}, got {list(self.monitors)!r}",
        )
        object.__setattr__(self, "monitors", tuple(str(m) for m in self.monitors))


@dataclass(frozen=True)
class ReportConfig:
    """Aggregation and figures of ``bayesbrt report``."""

    SECTION: ClassVar[str] = "report"
    # resamples of interactions for the confidence intervals
    bootstrap_samples: int = _int(2000, 1, 1_000_000, "resamples")
    bootstrap_seed: int = _int(0, 0, _SEED_MAX)
    confidence: float = _num(0.95, 0.5, 1, hi_open=True)
    slice_interactions: int = _int(3, 1, 1000, "interactions")  # drawn as BRT slices (fig. b)
    slice_times: int = _int(4, 1, 100, "times")  # times per drawn interaction

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class HumanConfig:
    """The confidence-aware game-theoretic human model (DESIGN.md section 5; docs/method.md).

    Rewards are weighted sums of bounded features (``bayesbrt_cli.human.reward``); weights
    are dimensionless, per second of horizon, one list for the human and one for the robot,
    parallel to ``features`` (a feature not listed has weight 0). Choice sets are products
    of acceleration and yaw-rate (robot: steering) polynomial profiles; the human's must
    hold fewer than 1 / epsilon candidates so that a flat distribution keeps them all.
    """

    SECTION: ClassVar[str] = "human"
    # T: observed window and prediction (20 frames at 0.1 s)
    horizon_s: float = _num(2.0, 0, 60, "s", lo_open=True)
    # rationality levels of the belief
    betas: tuple[float, ...] = _nums(
        (0.1, 1.0, 20.0), 0, _BETA_MAX, lo_open=True, min_len=1, distinct=True
    )
    lambda_only_beta: float = _num(20.0, 0, _BETA_MAX, lo_open=True)  # the ablation's beta
    epsilon: float = _num(0.001, 0, 1, lo_open=True, hi_open=True)  # prune marginal P <= this
    # or "cumulative": most likely first up to cumulative_mass
    prune_rule: PruneRule = PruneRule.THRESHOLD
    cumulative_mass: float = _num(0.85, 0, 1, lo_open=True)  # the authors' code's (FACTS.md)
    mixing: Mixing = Mixing.PRIOR  # after each update mix with the prior ("previous", "none")
    # weight of the prior (or previous belief) in the mix
    mixing_weight: float = _num(0.05, 0, 1, hi_open=True)
    # the human controls the monitors read: "causal" (one-sided filter, frames <= i: a
    # monitor online) or "centred" (also frames i+1..i+5: a non-causal upper bound)
    control_estimate: ControlEstimate = ControlEstimate.CAUSAL
    # the human's reference path: "map" (the successor chains the map allows from the
    # lanelet it is in, each a hypothesis; the box is the union over them: what a monitor
    # online can know) or "recorded" (its map-matched recorded route, which holds where it
    # will go: an upper bound)
    route_source: RouteSource = RouteSource.MAP
    seed: int = _int(0, 0, _SEED_MAX)  # draws of the polynomial coefficients
    # human choice set: 18 x 17 = 306 candidates; each >= 3 (low, high, hold)
    n_accel_profiles: int = _int(18, 3, 1000, "profiles")
    n_yaw_rate_profiles: int = _int(17, 3, 1000, "profiles")
    # robot choice set: 10 x 5 = 50 candidates
    n_robot_accel_profiles: int = _int(10, 3, 1000, "profiles")
    n_robot_steer_profiles: int = _int(5, 3, 1000, "profiles")
    # |c1|, |c2| of a(t) = a0 + c1 t + c2 t^2
    accel_c1_max_mps3: float = _num(3.0, 0, 100, "m/s^3")
    accel_c2_max_mps4: float = _num(1.5, 0, 100, "m/s^4")
    yaw_rate_c1_max_radps2: float = _num(0.5, 0, 100, "rad/s^2")
    yaw_rate_c2_max_radps3: float = _num(0.25, 0, 100, "rad/s^3")
    steer_c1_max_radps: float = _num(0.4, 0, 100, "rad/s")
    steer_c2_max_radps2: float = _num(0.2, 0, 100, "rad/s^2")
    # 36 km/h: urban roundabouts and intersections
    speed_limit_mps: float = _num(10.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    # each feature's residual is divided by its scale
    speed_scale_mps: float = _num(5.0, 0, 1000, "m/s", lo_open=True)
    accel_scale_mps2: float = _num(2.0, 0, 1000, "m/s^2", lo_open=True)
    yaw_rate_scale_radps: float = _num(0.3, 0, 1000, "rad/s", lo_open=True)
    jerk_scale_mps3: float = _num(2.0, 0, 1000, "m/s^3", lo_open=True)
    deviation_scale_m: float = _num(1.0, 0, 1000, "m", lo_open=True)
    # soft barrier: half penalty at this footprint distance (< 0: inside the footprint)
    safety_margin_m: float = _num(1.5, -10, 100, "m")
    safety_scale_m: float = _num(0.5, 0, 100, "m", lo_open=True)  # and its width
    features: tuple[Feature, ...] = tuple(Feature)
    weights: tuple[float, ...] = _nums((0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 1.0), 0, 1.0e6)
    robot_weights: tuple[float, ...] = _nums((0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 1.0), 0, 1.0e6)
    # local reference path per frame, resampled to this many points
    path_points: int = _int(25, 2, 10_000, "points")
    path_back_m: float = _num(10.0, 0, 1000, "m", lo_open=True)  # from this far behind the car
    # to this far ahead (>= v_max T = 28 m)
    path_ahead_m: float = _num(40.0, 0, 10_000, "m", lo_open=True)
    n_circles: int = _int(3, 1, 8, "circles")  # circles covering each footprint (safety)
    # safety sampled every 2nd step (0.2 s): the leader's cost
    safety_stride: int = _int(2, 1, 1000, "steps")

    def __post_init__(self) -> None:
        check_bounds(self)
        for name, choices in (
            ("prune_rule", PruneRule),
            ("mixing", Mixing),
            ("route_source", RouteSource),
            ("control_estimate", ControlEstimate),
        ):
            _as_member(self, name, choices)
        _require(
            self.n_candidates < 1.0 / self.epsilon,
            f"human choice set too large for epsilon: n_accel_profiles x n_yaw_rate_profiles = "
            f"{self.n_candidates} must be < 1 / epsilon = {1.0 / self.epsilon:.6g} "
            f"(a flat distribution must keep every candidate)",
        )
        unknown = [f for f in self.features if f not in FEATURES]
        _require(
            not unknown,
            f"human.features: unknown feature name(s) {unknown!r} (known: {', '.join(FEATURES)})",
        )
        _require(
            len(set(self.features)) == len(self.features),
            f"human.features must not repeat a name, got {list(self.features)!r}",
        )
        object.__setattr__(self, "features", tuple(Feature(f) for f in self.features))
        for name in ("weights", "robot_weights"):
            value = getattr(self, name)
            _require(
                len(value) == len(self.features),
                f"human.{name} must be {len(self.features)} numbers >= 0 (one per feature), got {list(value)!r}",
            )

    @property
    def n_candidates(self) -> int:
        """Human choice-set size."""
        return self.n_accel_profiles * self.n_yaw_rate_profiles

    @property
    def n_robot_candidates(self) -> int:
        return self.n_robot_accel_profiles * self.n_robot_steer_profiles

    def weight_vector(self, robot: bool = False) -> tuple[float, ...]:
        """Weights in the order of ``FEATURES`` (0 for a feature not listed)."""
        given = dict(zip(self.features, self.robot_weights if robot else self.weights, strict=True))
        return tuple(float(given.get(name, 0.0)) for name in FEATURES)


@dataclass(frozen=True)
class SimulationConfig:
    """The closed-loop simulated study (``bayesbrt simulate``; Tian et al. 2022, Sec. VI).

    Scenes are in metres and seconds; speeds must stay below ``reach.v_max_mps`` (they are
    clipped to the bank's speed range). The safety controller takes over while the state
    is in the monitor's BRT or its boundary layer, V(x) <= level + ``safety_band_m``.
    """

    SECTION: ClassVar[str] = "simulation"
    # per row (scene x human x monitor), the paper's 20
    interactions: int = _int(20, 1, 100_000, "interactions")
    seed: int = _int(0, 0, _SEED_MAX)  # initial conditions and the noisy human's draws
    # each interaction, in steps of ingest.frame_period_s (0.1 s)
    duration_s: float = _num(8.0, 0, 120, "s", lo_open=True)
    # the robot's MPC: predictions of a follower human at this beta
    planner_beta: float = _num(20.0, 0, _BETA_MAX, lo_open=True)
    # the robot's collision-avoidance feature: half penalty at this footprint distance (m;
    # the human model's is human.safety_margin_m). 0: a cost of contact only, the paper's
    # "collision-avoidance objective"; staying away from the BRT is the filter's job
    planner_safety_margin_m: float = _num(0.0, -10, 100, "m")
    # the modeled human samples its Boltzmann choice at this beta
    modeled_beta: float = _num(20.0, 0, _BETA_MAX, lo_open=True)
    noisy_beta: float = _num(1.0, 0, _BETA_MAX, lo_open=True)  # the noisy human's rationality
    human_role: Role = Role.FOLLOWER  # the modeled and noisy humans' Stackelberg role
    # they draw a new profile every 5 steps (0.5 s) and follow it
    human_replan_steps: int = _int(5, 1, 10_000, "steps")
    # the distracted driver's constant acceleration ~ U(lo, hi)
    unmodeled_accel_lo_mps2: float = _num(0.5, -_ACCEL_MAX_MPS2, _ACCEL_MAX_MPS2, "m/s^2")
    unmodeled_accel_hi_mps2: float = _num(1.5, -_ACCEL_MAX_MPS2, _ACCEL_MAX_MPS2, "m/s^2")
    # its yaw rate: the path's +- U(0.5, 1) x this
    unmodeled_yaw_rate_offset_radps: float = _num(0.05, 0, 5, "rad/s")
    # boundary layer of the BRT where the safety controller acts
    safety_band_m: float = _num(0.5, 0, 100, "m")
    calibrated_level: bool = True  # BRT = {V <= the bank's calibrated level}; False: {V <= 0}
    # the planner's control also stands only if one step of it, against each corner of the
    # monitor's human box, stays out of the boundary layer: the discrete-time switch, which
    # a 0.1 s held control otherwise crosses at the worst closing speeds
    filter_lookahead: bool = True
    roundabout_radius_m: float = _num(20.0, 8, 1000, "m")
    roundabout_speed_limit_mps: float = _num(8.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    highway_lane_width_m: float = _num(3.5, 0, 20, "m", lo_open=True)
    highway_speed_limit_mps: float = _num(11.0, 0, _SPEED_MAX_MPS, "m/s", lo_open=True)
    # interactions drawn per row (trajectories, belief traces)
    figure_interactions: int = _int(1, 1, 1000, "interactions")
    slice_times: int = _int(3, 1, 100, "times")  # BRT slices per drawn trajectory

    def __post_init__(self) -> None:
        check_bounds(self)
        for name in ("calibrated_level", "filter_lookahead"):
            _require(
                isinstance(getattr(self, name), bool),
                f"simulation.{name} must be true or false, got {getattr(self, name)!r}",
            )
        _as_member(self, "human_role", Role)
        _require(
            self.unmodeled_accel_lo_mps2 <= self.unmodeled_accel_hi_mps2,
            f"simulation.unmodeled_accel_lo_mps2 ({self.unmodeled_accel_lo_mps2!r}) must not exceed "
            f"unmodeled_accel_hi_mps2 ({self.unmodeled_accel_hi_mps2!r})",
        )


@dataclass(frozen=True)
class Config:
    """The whole method configuration. Later stages add their sections here."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    reach: ReachConfig = field(default_factory=ReachConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    human: HumanConfig = field(default_factory=HumanConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)

    def __post_init__(self) -> None:
        dx, dy = self.reach.spacing_m
        _require(
            max(dx, dy) <= self.vehicle.width_m,
            f"reach grid too coarse for the footprint: spacing {max(dx, dy):.3g} m exceeds the car width "
            f"{self.vehicle.width_m!r} m (raise reach.n_px / reach.n_py)",
        )

    def to_dict(self) -> dict[str, Any]:
        return {f.name: section_dict(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def section_hash(self, *sections: str) -> str:
        """Hash of the named sections only (a stage's outputs depend on these)."""
        payload = {}
        for name in sections:
            section = getattr(self, name)
            values = section_dict(section)
            defaults = type(section)()
            for key in _HASHED_ONLY_WHEN_SET.get(name, ()):
                if values[key] == getattr(defaults, key):
                    del values[key]
            payload[name] = values
        return _hash(payload)

    @property
    def hash(self) -> str:
        return _hash(self.to_dict())


# fields added after outputs were first written: at their defaults they stay out of the
# hash, so banks built before they existed keep their hash (and are not rebuilt)
_HASHED_ONLY_WHEN_SET = {
    "reach": (
        "storage",
        "mirror_entries",
        "level_field_ring_m",
        "level_field_bin_coverage",
        "level_target_floor_m",
        "reference_pxy_factor",
        "max_time_steps",
    )
}


# fields left out of a section's serialized form (and so of every hash) while at their
# defaults: outputs written before they existed keep their bytes and their hashes
_OMITTED_AT_DEFAULT = {
    "ingest": ("layout",),
    "reach": ("sub_horizons_s", "far_a_h_levels_mps2", "far_w_h_levels_radps"),
}


def section_dict(section: Any) -> dict[str, Any]:
    """A config section as a dict (``dataclasses.asdict``), without the fields of
    ``_OMITTED_AT_DEFAULT`` that are at their defaults; a choice (a StrEnum member) as
    its plain string."""
    values = {k: _plain(v) for k, v in dataclasses.asdict(section).items()}
    defaults = type(section)()
    for key in _OMITTED_AT_DEFAULT.get(getattr(section, "SECTION", ""), ()):
        if values[key] == getattr(defaults, key):
            del values[key]
    return values


def _plain(value: Any) -> Any:
    """A StrEnum member (or a tuple of them) as its plain string(s), anything else as is."""
    if isinstance(value, StrEnum):
        return str(value)
    if isinstance(value, tuple):
        return tuple(_plain(v) for v in value)
    return value


def _hash(payload: dict[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_SECTIONS = {f.name: f for f in dataclasses.fields(Config)}


def config_differences(
    stored: dict[str, Any], current: dict[str, Any], defaults: dict[str, Any] | None = None
) -> list[str]:
    """``section.key (X there, Y here)`` for every setting that differs between a config
    stored with an output (``stored``, as JSON gave it back) and the current one (both
    nested dicts, e.g. :meth:`Config.to_dict`), in sorted order: what every "made under
    another config" refusal names. A key the stored config predates is no difference when
    the current value is its default in ``defaults`` (same nesting)."""
    out = []
    for key in sorted(set(stored) | set(current)):
        a, b = stored.get(key), current.get(key)
        default = (defaults or {}).get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            sub = default if isinstance(default, dict) else None
            out += [f"{key}.{d}" for d in config_differences(a, b, sub)]
        elif key not in stored and defaults is not None and key in defaults and default == b:
            continue  # added after the output was written, at its default
        elif json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True, default=list):
            out.append(f"{key} ({a!r} there, {b!r} here)")
    return out


def _field_bounds(cls: type, name: str) -> Bounds | None:
    """The :class:`Bounds` field ``name`` of section class ``cls`` declares, or None."""
    return next(f for f in dataclasses.fields(cls) if f.name == name).metadata.get("bounds")


def _as_float(value: int | float) -> int | float:
    """A TOML number as a float; an integer too large for one stays an int, which the
    field's :class:`Bounds` then refuses, quoting it."""
    try:
        return float(value)
    except OverflowError:
        return value


def config_from_dict(data: dict[str, Any], source: str = "<config>") -> Config:
    """Build a validated :class:`Config`; unknown sections or keys are errors, not ignored."""
    kwargs: dict[str, Any] = {}
    for section, values in data.items():
        if section not in _SECTIONS:
            raise ConfigError(
                f"{source}: unknown section [{section}] (known: {', '.join(_SECTIONS)})"
            )
        cls = _SECTIONS[section].default_factory  # type: ignore[misc]
        defaults = cls()
        keys = {f.name: _toml_types(getattr(defaults, f.name)) for f in dataclasses.fields(cls)}
        check_table(source, section, values, keys, label=f"[{section}]")
        for key, value in values.items():
            default = getattr(defaults, key)
            if isinstance(default, float):
                values = {**values, key: _as_float(value)}
            elif isinstance(default, tuple):
                if _field_bounds(cls, key) is not None and _field_bounds(cls, key).nested:
                    if not all(
                        isinstance(inner, list | tuple)
                        and all(
                            isinstance(v, int | float) and not isinstance(v, bool) for v in inner
                        )
                        for inner in value
                    ):
                        raise ConfigError(
                            f"{source}: {section}.{key} must be a list of lists of numbers, "
                            f"got {_show(value)}"
                        )
                    values = {
                        **values,
                        key: tuple(tuple(_as_float(v) for v in inner) for inner in value),
                    }
                elif default and isinstance(default[0], str):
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
                    values = {**values, key: tuple(_as_float(v) for v in value)}
        try:
            kwargs[section] = cls(**values)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
    try:
        return Config(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """The TOML file's tables; one :class:`ConfigError` naming the file and ``what`` it is
    when it is missing, unreadable or not TOML (shared by configs and recipes)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder; give the {what} (a .toml file)") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(f"{path}: the {what} is UTF-16 text; save it as UTF-8 (TOML is UTF-8)")
    try:
        # a UTF-8 byte-order mark (Windows editors write one) is not part of the TOML
        text = data.removeprefix(b"\xef\xbb\xbf").decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: the {what} is not UTF-8 text (byte {err.start}: {data[err.start : err.start + 1]!r})"
        ) from None
    try:
        return tomllib.loads(text)
    except ValueError as err:  # TOMLDecodeError, or an integer beyond 4300 digits
        raise ConfigError(f"{path}: invalid TOML in the {what} ({err})") from None


def load_config(path: str | Path | None) -> Config:
    """Load a TOML config file (``None``: the defaults)."""
    if path is None:
        return Config()
    return config_from_dict(read_toml(path, "config file"), source=str(path))


def overlay(base: dict[str, Any], preset: dict[str, Any]) -> dict[str, Any]:
    """``base`` (a config's dict) with each of ``preset``'s sections' keys replacing it."""
    out = {k: dict(v) for k, v in base.items()}
    for section, values in preset.items():
        if not isinstance(values, dict):
            out[section] = values  # config_from_dict names the bad section
            continue
        out.setdefault(section, {}).update(values)
    return out


def _toml_types(default: Any) -> type | tuple[type, ...]:
    """The TOML value types a config field with this default accepts: a number for a
    float (an integer is read as one), a list for a tuple (or a tuple: a config's own
    ``to_dict``, overlaid by presets), a string for a choice (a StrEnum member), else the
    default's own type."""
    if isinstance(default, str):
        return str
    if isinstance(default, float):
        return (int, float)
    if isinstance(default, tuple):
        return (list, tuple)
    return type(default)


def check_table(
    path: Path | str, where: str, values: Any, keys: dict, label: str | None = None
) -> None:
    """The one validator of a TOML table (a config section, a recipe's table, a sweep's
    variant, a study's row): a table (``label`` names it, else ``where``), only ``keys``,
    each value of its type (a type or a tuple of types; a bool is never a number) or, for
    a number, within its :class:`Bounds`; one ConfigError naming the file and the key
    otherwise."""
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: {label or where} must be a table, got {values!r}")
    for key, value in values.items():
        if key not in keys:
            raise ConfigError(
                f"{path}: unknown key {where}.{key} (known: {', '.join(keys) or 'none'})"
            )
        spec = keys[key]
        bounds = spec if isinstance(spec, Bounds) else None
        if bounds is not None:
            spec = list if bounds.many else int if bounds.integer else (int, float)
        want = spec if isinstance(spec, tuple) else (spec,)
        if not isinstance(value, want) or (isinstance(value, bool) and bool not in want):
            name = want[0].__name__ if len(want) == 1 or want[0] is list else "a number"
            name = {"list": "a list", "dict": "a table"}.get(name, name)
            raise ConfigError(f"{path}: {where}.{key} must be {name}, got {_show(value)}")
        problem = bounds.problem(f"{where}.{key}", value) if bounds is not None else None
        if problem is not None:
            raise ConfigError(f"{path}: {problem}")


def with_presets(
    cfg: Config, presets: list, path: Path, where: str, what: str = "preset"
) -> Config:
    """``cfg`` with each preset file's sections overlaid in order (:func:`overlay`); a
    preset that is not a file name, missing, unreadable or invalid is one ConfigError
    naming the recipe, ``where`` it is listed and the preset's own problem."""
    for preset in presets:
        if not isinstance(preset, str):
            raise ConfigError(f"{path}: {where} must be a file or a list of files, got {preset!r}")
        try:
            cfg = config_from_dict(overlay(cfg.to_dict(), read_toml(preset, what)), source=preset)
        except ConfigError as err:
            raise ConfigError(f"{path}: {where}: {err}") from None
    return cfg
