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
from bayesbrt_cli.vocab import (
    CONTROL_ESTIMATES,
    DTYPES,
    FEATURES,
    INTEGRATORS,
    MIXINGS,
    MONITORS,
    PAIR_RULES,
    PRUNE_RULES,
    ROLES,
    ROUTE_SOURCES,
    SCHEMES,
    STORAGES,
)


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
    # Physical bounds of a row (reader): rows outside are rejected and counted. Generous
    # against the real recordings (FACTS.md; 11 files of interaction/ and interaction_dev/):
    # |x|, |y| <= 1100 m, within 91 m of the file's median position, speeds <= 19.3 m/s,
    # length 3.3-12.2 m, width 1.48-2.6 m, psi in [-pi, pi], steps <= 1.93 m per frame.
    max_abs_position_m: float = 1.0e7  # |x|, |y| in any metric map frame (UTM northing < 1e7)
    max_offset_from_median_m: float = 10_000.0  # |x - median x|, |y - median y|: one site
    max_speed_mps: float = 100.0  # hypot(vx, vy): 360 km/h, beyond any road vehicle
    min_length_m: float = 1.0
    max_length_m: float = 30.0  # articulated buses and trucks are below 25 m
    min_width_m: float = 0.5
    max_width_m: float = 5.0  # road vehicles are at most 2.6 m wide (wide loads < 5 m)
    max_abs_heading_rad: float = 4 * math.pi  # wrapped [-pi, pi] or [0, 2 pi), one unwrapped lap
    # a track is cut where it moves farther between consecutive frames than
    # max_speed_mps * frame_period_s + this (annotation noise): 12 m at the defaults
    position_jump_slack_m: float = 2.0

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
        for low, high in (("min_length_m", "max_length_m"), ("min_width_m", "max_width_m")):
            _require(
                getattr(self, low) < getattr(self, high),
                f"ingest.{low}={getattr(self, low)!r} must be below ingest.{high}="
                f"{getattr(self, high)!r}",
            )
        _require(  # recordings write psi wrapped to [-pi, pi]: a smaller bound rejects them
            self.max_abs_heading_rad >= math.pi,
            f"ingest.max_abs_heading_rad must be >= pi, got {self.max_abs_heading_rad!r}",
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
    # and px, py this many times (1: the bank's px, py nodes); 2 resolves the footprints'
    # corners that a coarse (px, py) spacing interpolates away (issue 16), at ~8x the
    # reference's time
    reference_pxy_factor: int = 1
    calibration_coverage: float = 0.995  # {V <= delta} must hold this share of the reference BRT
    # storage of the entries: "float16" (exact sign, 2^-11 relative error) or "uint8"
    # (1/16 m steps rounded down, so stored <= solved: half the size, error on the safe side)
    storage: str = "float16"
    # with mirror-symmetric yaw-rate levels, solve and store only boxes with w_lo + w_hi >= 0;
    # the others are their mirror images (py -> -py, psi -> -psi): ~40 % less time and disk
    mirror_entries: bool = False
    # the calibrated level varies per ring of max(|px|, |py|) this wide (m) and per (vR, vH)
    # node pair (reach/levels.py): +17 % of volume instead of +112 % on the paper grid;
    # 0: one scalar delta for the whole bank
    level_field_ring_m: float = 2.5
    # and in every one of those bins {V <= level} holds at least this share of the
    # reference BRT (no region left uncovered for the sake of the overall share)
    level_field_bin_coverage: float = 0.98
    # > 0: the level field also holds the target itself inside {V <= level} for every
    # entry, sampled every 0.1 m in (px, py) where the footprints' signed distance is in
    # (-this, 0] m (the grid's interpolation lifts V above 0 there near the corners, which
    # the psi-refined reference cannot see); 0: off (issue 16)
    level_target_floor_m: float = 0.0
    # build-bank refuses a config whose solve takes more time steps than this (the CFL
    # rule's count, bank or calibration reference), before any work: the presets take
    # 83 (tiny) to 458 (paper reference); 10 000 is a 47 s horizon on the paper grid
    max_time_steps: int = 10_000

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
            isinstance(self.max_time_steps, int)
            and not isinstance(self.max_time_steps, bool)
            and self.max_time_steps >= 1,
            f"reach.max_time_steps must be an integer >= 1, got {self.max_time_steps!r}",
        )
        _require(
            isinstance(self.reference_psi_factor, int) and self.reference_psi_factor >= 2,
            f"reach.reference_psi_factor must be an integer >= 2, got {self.reference_psi_factor!r}",
        )
        _require(
            isinstance(self.reference_pxy_factor, int)
            and not isinstance(self.reference_pxy_factor, bool)
            and 1 <= self.reference_pxy_factor <= 4,
            f"reach.reference_pxy_factor must be an integer in [1, 4], "
            f"got {self.reference_pxy_factor!r}",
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
        _require(
            self.storage in STORAGES,
            f"reach.storage must be one of {STORAGES}, got {self.storage!r}",
        )
        _require(
            isinstance(self.mirror_entries, bool),
            f"reach.mirror_entries must be true or false, got {self.mirror_entries!r}",
        )
        _require(
            isinstance(self.level_field_ring_m, int | float)
            and not isinstance(self.level_field_ring_m, bool)
            and math.isfinite(self.level_field_ring_m)
            and self.level_field_ring_m >= 0,
            f"reach.level_field_ring_m must be a width in m >= 0 (0: one scalar delta), "
            f"got {self.level_field_ring_m!r}",
        )
        _require(
            isinstance(self.level_target_floor_m, int | float)
            and not isinstance(self.level_target_floor_m, bool)
            and math.isfinite(self.level_target_floor_m)
            and 0 <= self.level_target_floor_m <= 5,
            f"reach.level_target_floor_m must be a depth in m in [0, 5] (0: off), "
            f"got {self.level_target_floor_m!r}",
        )
        _require(
            self.level_target_floor_m == 0 or self.level_field_ring_m > 0,
            "reach.level_target_floor_m needs the level field (reach.level_field_ring_m > 0)",
        )
        _require(
            0.0 <= self.level_field_bin_coverage <= self.calibration_coverage,
            f"reach.level_field_bin_coverage must be in [0, calibration_coverage "
            f"{self.calibration_coverage!r}], got {self.level_field_bin_coverage!r}",
        )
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
        w = self.w_h_levels_radps
        _require(
            not self.mirror_entries
            or all(abs(lo + hi) <= 1e-9 for lo, hi in zip(w, reversed(w), strict=True)),
            f"reach.mirror_entries needs yaw-rate levels symmetric about 0, got {list(w)!r}",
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
class HumanConfig:
    """The confidence-aware game-theoretic human model (DESIGN.md section 5; docs/method.md).

    Rewards are weighted sums of bounded features (``bayesbrt_cli.human.reward``); weights
    are dimensionless, per second of horizon, one list for the human and one for the robot,
    parallel to ``features`` (a feature not listed has weight 0). Choice sets are products
    of acceleration and yaw-rate (robot: steering) polynomial profiles; the human's must
    hold fewer than 1 / epsilon candidates so that a flat distribution keeps them all.
    """

    horizon_s: float = 2.0  # T: observed window and prediction (20 frames at 0.1 s)
    betas: tuple[float, ...] = (0.1, 1.0, 20.0)  # rationality levels of the belief
    lambda_only_beta: float = 20.0  # the lambda_only ablation's fixed beta
    epsilon: float = 0.001  # prune candidates with marginal P <= epsilon
    prune_rule: str = "threshold"  # or "cumulative": most likely first up to cumulative_mass
    cumulative_mass: float = 0.85  # the authors' released code's rule (FACTS.md)
    mixing: str = "prior"  # after each update mix with the prior ("previous", "none")
    mixing_weight: float = 0.05  # weight of the prior (or previous belief) in the mix
    # the human controls the monitors read: "causal" (one-sided filter, frames <= i: a
    # monitor online) or "centred" (also frames i+1..i+5: a non-causal upper bound)
    control_estimate: str = "causal"
    # the human's reference path: "map" (the successor chains the map allows from the
    # lanelet it is in, each a hypothesis; the box is the union over them: what a monitor
    # online can know) or "recorded" (its map-matched recorded route, which holds where it
    # will go: an upper bound)
    route_source: str = "map"
    seed: int = 0  # draws of the polynomial coefficients
    n_accel_profiles: int = 18  # human choice set: 18 x 17 = 306 candidates
    n_yaw_rate_profiles: int = 17
    n_robot_accel_profiles: int = 10  # robot choice set: 10 x 5 = 50 candidates
    n_robot_steer_profiles: int = 5
    accel_c1_max_mps3: float = 3.0  # |c1|, |c2| of a(t) = a0 + c1 t + c2 t^2
    accel_c2_max_mps4: float = 1.5
    yaw_rate_c1_max_radps2: float = 0.5
    yaw_rate_c2_max_radps3: float = 0.25
    steer_c1_max_radps: float = 0.4
    steer_c2_max_radps2: float = 0.2
    speed_limit_mps: float = 10.0  # 36 km/h: urban roundabouts and intersections
    speed_scale_mps: float = 5.0  # each feature's residual is divided by its scale
    accel_scale_mps2: float = 2.0
    yaw_rate_scale_radps: float = 0.3
    jerk_scale_mps3: float = 2.0
    deviation_scale_m: float = 1.0
    safety_margin_m: float = 1.5  # soft barrier: half penalty at this footprint distance
    safety_scale_m: float = 0.5  # and its width
    features: tuple[str, ...] = FEATURES
    weights: tuple[float, ...] = (0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 1.0)
    robot_weights: tuple[float, ...] = (0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 1.0)
    path_points: int = 25  # local reference path per frame, resampled to this many points
    path_back_m: float = 10.0  # from this far behind the car
    path_ahead_m: float = 40.0  # to this far ahead (>= v_max T = 28 m)
    n_circles: int = 3  # circles covering each footprint (safety distance)
    safety_stride: int = 2  # safety sampled every 2nd step (0.2 s): the leader's cost

    def __post_init__(self) -> None:
        _require(
            isinstance(self.betas, tuple)
            and len(self.betas) >= 1
            and all(isinstance(b, int | float) and math.isfinite(b) and b > 0 for b in self.betas)
            and len(set(self.betas)) == len(self.betas),
            f"human.betas must be a non-empty list of distinct positive numbers, got {list(self.betas)!r}",
        )
        _positive("human.lambda_only_beta", self.lambda_only_beta)
        _require(
            isinstance(self.epsilon, float) and 0.0 < self.epsilon < 1.0,
            f"human.epsilon must be in (0, 1), got {self.epsilon!r}",
        )
        _require(
            self.prune_rule in PRUNE_RULES,
            f"human.prune_rule must be one of {PRUNE_RULES}, got {self.prune_rule!r}",
        )
        _require(
            isinstance(self.cumulative_mass, float) and 0.0 < self.cumulative_mass <= 1.0,
            f"human.cumulative_mass must be in (0, 1], got {self.cumulative_mass!r}",
        )
        _require(
            self.mixing in MIXINGS, f"human.mixing must be one of {MIXINGS}, got {self.mixing!r}"
        )
        _require(
            self.route_source in ROUTE_SOURCES,
            f"human.route_source must be one of {ROUTE_SOURCES}, got {self.route_source!r}",
        )
        _require(
            self.control_estimate in CONTROL_ESTIMATES,
            f"human.control_estimate must be one of {CONTROL_ESTIMATES}, got {self.control_estimate!r}",
        )
        _require(
            isinstance(self.mixing_weight, float) and 0.0 <= self.mixing_weight < 1.0,
            f"human.mixing_weight must be in [0, 1), got {self.mixing_weight!r}",
        )
        _require(
            isinstance(self.seed, int) and self.seed >= 0,
            f"human.seed must be an integer >= 0, got {self.seed!r}",
        )
        for name in (
            "n_accel_profiles",
            "n_yaw_rate_profiles",
            "n_robot_accel_profiles",
            "n_robot_steer_profiles",
        ):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and value >= 3,
                f"human.{name} must be an integer >= 3 (low, high, hold), got {value!r}",
            )
        _require(
            self.n_candidates < 1.0 / self.epsilon,
            f"human choice set too large for epsilon: n_accel_profiles x n_yaw_rate_profiles = "
            f"{self.n_candidates} must be < 1 / epsilon = {1.0 / self.epsilon:.6g} "
            f"(a flat distribution must keep every candidate)",
        )
        for name in (
            "horizon_s",
            "speed_limit_mps",
            "speed_scale_mps",
            "accel_scale_mps2",
            "yaw_rate_scale_radps",
            "jerk_scale_mps3",
            "deviation_scale_m",
            "safety_scale_m",
            "path_back_m",
            "path_ahead_m",
        ):
            _positive(f"human.{name}", getattr(self, name))
        for name in (
            "accel_c1_max_mps3",
            "accel_c2_max_mps4",
            "yaw_rate_c1_max_radps2",
            "yaw_rate_c2_max_radps3",
            "steer_c1_max_radps",
            "steer_c2_max_radps2",
        ):
            value = getattr(self, name)
            _require(
                isinstance(value, int | float) and math.isfinite(value) and value >= 0,
                f"human.{name} must be a number >= 0, got {value!r}",
            )
        _require(
            isinstance(self.safety_margin_m, float) and math.isfinite(self.safety_margin_m),
            f"human.safety_margin_m must be a finite number, got {self.safety_margin_m!r}",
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
        for name in ("weights", "robot_weights"):
            value = getattr(self, name)
            _require(
                len(value) == len(self.features)
                and all(isinstance(w, int | float) and math.isfinite(w) and w >= 0 for w in value),
                f"human.{name} must be {len(self.features)} numbers >= 0 (one per feature), got {list(value)!r}",
            )
        _require(
            isinstance(self.path_points, int) and self.path_points >= 2,
            f"human.path_points must be an integer >= 2, got {self.path_points!r}",
        )
        _require(
            isinstance(self.n_circles, int) and 1 <= self.n_circles <= 8,
            f"human.n_circles must be an integer in [1, 8], got {self.n_circles!r}",
        )
        _require(
            isinstance(self.safety_stride, int) and self.safety_stride >= 1,
            f"human.safety_stride must be an integer >= 1, got {self.safety_stride!r}",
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

    interactions: int = 20  # per row (scene x human x monitor), the paper's 20
    seed: int = 0  # initial conditions and the noisy human's draws
    duration_s: float = 8.0  # each interaction, in steps of ingest.frame_period_s (0.1 s)
    planner_beta: float = 20.0  # the robot's MPC: predictions of a follower human at this beta
    # the robot's collision-avoidance feature: half penalty at this footprint distance (m;
    # the human model's is human.safety_margin_m). 0: a cost of contact only, the paper's
    # "collision-avoidance objective"; staying away from the BRT is the filter's job
    planner_safety_margin_m: float = 0.0
    modeled_beta: float = 20.0  # the modeled human samples its Boltzmann choice at this beta
    noisy_beta: float = 1.0  # the noisy human's (suboptimal) rationality
    human_role: str = "follower"  # the modeled and noisy humans' Stackelberg role
    human_replan_steps: int = 5  # they draw a new profile every 5 steps (0.5 s) and follow it
    unmodeled_accel_lo_mps2: float = (
        0.5  # the distracted driver's constant acceleration ~ U(lo, hi)
    )
    unmodeled_accel_hi_mps2: float = 1.5
    unmodeled_yaw_rate_offset_radps: float = 0.05  # its yaw rate: the path's +- U(0.5, 1) x this
    safety_band_m: float = 0.5  # boundary layer of the BRT where the safety controller acts
    calibrated_level: bool = True  # BRT = {V <= the bank's calibrated level}; False: {V <= 0}
    # the planner's control also stands only if one step of it, against each corner of the
    # monitor's human box, stays out of the boundary layer: the discrete-time switch, which
    # a 0.1 s held control otherwise crosses at the worst closing speeds (issue 16)
    filter_lookahead: bool = True
    roundabout_radius_m: float = 20.0
    roundabout_speed_limit_mps: float = 8.0
    highway_lane_width_m: float = 3.5
    highway_speed_limit_mps: float = 11.0
    figure_interactions: int = 1  # interactions drawn per row (trajectories, belief traces)
    slice_times: int = 3  # BRT slices per drawn trajectory

    def __post_init__(self) -> None:
        for name in ("interactions", "figure_interactions", "slice_times", "human_replan_steps"):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                f"simulation.{name} must be an integer >= 1, got {value!r}",
            )
        _require(
            isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
            f"simulation.seed must be an integer >= 0, got {self.seed!r}",
        )
        for name in ("calibrated_level", "filter_lookahead"):
            _require(
                isinstance(getattr(self, name), bool),
                f"simulation.{name} must be true or false, got {getattr(self, name)!r}",
            )
        for name in (
            "duration_s",
            "planner_beta",
            "modeled_beta",
            "noisy_beta",
            "roundabout_radius_m",
            "roundabout_speed_limit_mps",
            "highway_lane_width_m",
            "highway_speed_limit_mps",
        ):
            _positive(f"simulation.{name}", getattr(self, name))
        _require(
            self.duration_s <= 120.0,
            f"simulation.duration_s must be at most 120 s, got {self.duration_s!r}",
        )
        _require(
            self.human_role in ROLES,
            f"simulation.human_role must be one of {ROLES}, got {self.human_role!r}",
        )
        for name in (
            "unmodeled_accel_lo_mps2",
            "unmodeled_accel_hi_mps2",
            "unmodeled_yaw_rate_offset_radps",
            "safety_band_m",
            "planner_safety_margin_m",
        ):
            value = getattr(self, name)
            _require(
                isinstance(value, float) and math.isfinite(value),
                f"simulation.{name} must be a finite number, got {value!r}",
            )
        _require(
            self.unmodeled_accel_lo_mps2 <= self.unmodeled_accel_hi_mps2,
            f"simulation.unmodeled_accel_lo_mps2 ({self.unmodeled_accel_lo_mps2!r}) must not exceed "
            f"unmodeled_accel_hi_mps2 ({self.unmodeled_accel_hi_mps2!r})",
        )
        _require(
            self.safety_band_m >= 0.0,
            f"simulation.safety_band_m must be >= 0, got {self.safety_band_m!r}",
        )
        _require(
            self.unmodeled_yaw_rate_offset_radps >= 0.0,
            f"simulation.unmodeled_yaw_rate_offset_radps must be >= 0, got "
            f"{self.unmodeled_yaw_rate_offset_radps!r}",
        )
        _require(
            self.roundabout_radius_m >= 8.0,
            f"simulation.roundabout_radius_m must be at least 8 m, got {self.roundabout_radius_m!r}",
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
        return dataclasses.asdict(self)

    def section_hash(self, *sections: str) -> str:
        """Hash of the named sections only (a stage's outputs depend on these)."""
        payload = {}
        for name in sections:
            section = getattr(self, name)
            values = dataclasses.asdict(section)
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
                values = {**values, key: float(value)}
            elif isinstance(default, tuple):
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
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the {what} ({err})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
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
    ``to_dict``, overlaid by presets), else the default's own type."""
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
    each value of its type (a type or a tuple of types; a bool is never a number); one
    ConfigError naming the file and the key otherwise."""
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: {label or where} must be a table, got {values!r}")
    for key, value in values.items():
        if key not in keys:
            raise ConfigError(
                f"{path}: unknown key {where}.{key} (known: {', '.join(keys) or 'none'})"
            )
        want = keys[key] if isinstance(keys[key], tuple) else (keys[key],)
        if not isinstance(value, want) or (isinstance(value, bool) and bool not in want):
            name = want[0].__name__ if len(want) == 1 or want[0] is list else "a number"
            name = {"list": "a list", "dict": "a table"}.get(name, name)
            raise ConfigError(f"{path}: {where}.{key} must be {name}, got {value!r}")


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
