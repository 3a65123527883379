"""Config -> the numerical core's arguments. The core takes arrays, scalars and its own
small dataclasses, never a :class:`~bayesbrt_cli.config.Config`: these functions are the
one place that reads config sections for it."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.config import Config, HumanConfig
from bayesbrt_cli.human.choice import ProfileTable, profile_table
from bayesbrt_cli.human.game import Model, robot_steer_limit
from bayesbrt_cli.human.game import horizon_steps as game_horizon_steps
from bayesbrt_cli.human.monitors import MonitorSettings, monitor_trace, replay_frames
from bayesbrt_cli.human.paths import route_hypothesis_paths
from bayesbrt_cli.human.reward import RewardParams
from bayesbrt_cli.interaction.kinematics import horizon_controls
from bayesbrt_cli.reach.brt import Footprints, ReachProblem
from bayesbrt_cli.reach.calibrate import CalibrationSettings
from bayesbrt_cli.reach.dynamics import RelativeDynamics
from bayesbrt_cli.reach.grid import relative_grid
from bayesbrt_cli.reach.lattice import Lattice
from bayesbrt_cli.reach.plan import BuildSpec
from bayesbrt_cli.reach.solver import SolverSettings
from bayesbrt_cli.vocab import ControlEstimate, Mixing, PruneRule, monitor_spec


def reach_problem(cfg: Config) -> ReachProblem:
    """The grid, dynamics, footprints, solver settings and numpy dtype of ``cfg``."""

    r, v = cfg.reach, cfg.vehicle
    grid = relative_grid(
        r.px_half_extent_m, r.py_half_extent_m, r.v_max_mps, (r.n_px, r.n_py, r.n_psi, r.n_v, r.n_v)
    )
    dyn = RelativeDynamics(
        lr_m=v.lr_m,
        lf_m=v.lf_m,
        beta_max_rad=r.beta_max_rad,
        a_r_lo=r.a_r_lo_mps2,
        a_r_hi=r.a_r_hi_mps2,
        v_min_mps=0.0,
        v_max_mps=r.v_max_mps,
    )
    feet = Footprints(v.length_m, v.width_m, v.length_m, v.width_m)
    settings = SolverSettings(scheme=r.scheme, integrator=r.integrator, cfl=r.cfl)
    return ReachProblem(grid, dyn, feet, settings, np.dtype(r.dtype))


def bank_spec(cfg: Config) -> BuildSpec:
    """What a bank build of ``cfg`` solves, stores and calibrates (``cfg.reach``, the
    vehicle's size through the footprints)."""
    r = cfg.reach
    calibration = CalibrationSettings(
        entries=r.calibration_entries,
        psi_factor=r.reference_psi_factor,
        pxy_factor=r.reference_pxy_factor,
        coverage=r.calibration_coverage,
        ring_m=r.level_field_ring_m,
        bin_coverage=r.level_field_bin_coverage,
        target_floor_m=r.level_target_floor_m,
    )
    lattice = Lattice(r.sub_horizon_levels, r.sub_horizon_boundaries_s, r.mirror_entries)
    return BuildSpec(
        reach_problem(cfg), lattice, r.full_box, r.storage, r.memory_budget_mb, calibration
    )


def reward_params(cfg_h: HumanConfig, robot: bool) -> RewardParams:
    """The human's (or with ``robot`` the robot's) reward weights and scales."""
    return RewardParams(
        weights=jnp.asarray(cfg_h.weight_vector(robot=robot), jnp.float32),
        speed_limit=jnp.float32(cfg_h.speed_limit_mps),
        speed_scale=jnp.float32(cfg_h.speed_scale_mps),
        accel_scale=jnp.float32(cfg_h.accel_scale_mps2),
        yaw_rate_scale=jnp.float32(cfg_h.yaw_rate_scale_radps),
        jerk_scale=jnp.float32(cfg_h.jerk_scale_mps3),
        deviation_scale=jnp.float32(cfg_h.deviation_scale_m),
        safety_margin=jnp.float32(cfg_h.safety_margin_m),
        safety_scale=jnp.float32(cfg_h.safety_scale_m),
    )


def human_model(cfg: Config, dt: float) -> Model:
    """The model's arrays from a :class:`~bayesbrt_cli.config.Config` (``cfg.human`` for the
    choice sets and rewards, ``cfg.reach`` for the boxes and v_max, ``cfg.vehicle`` for the
    robot's lr, lf). Deterministic for ``cfg.human.seed``."""
    h = cfg.human
    rng = np.random.default_rng(h.seed)
    tables = [
        profile_table(h.n_accel_profiles, h.accel_c1_max_mps3, h.accel_c2_max_mps4, rng),
        profile_table(
            h.n_yaw_rate_profiles, h.yaw_rate_c1_max_radps2, h.yaw_rate_c2_max_radps3, rng
        ),
        profile_table(h.n_robot_accel_profiles, h.accel_c1_max_mps3, h.accel_c2_max_mps4, rng),
        profile_table(h.n_robot_steer_profiles, h.steer_c1_max_radps, h.steer_c2_max_radps2, rng),
    ]
    tables = [ProfileTable(*(jnp.asarray(a, jnp.float32) for a in t)) for t in tables]
    steer = robot_steer_limit(cfg.vehicle.lr_m, cfg.vehicle.lf_m, cfg.reach.beta_max_rad)
    return Model(
        *tables,
        human_reward=reward_params(h, robot=False),
        robot_reward=reward_params(h, robot=True),
        human_box=jnp.asarray(cfg.reach.full_box, jnp.float32),
        robot_box=jnp.asarray(
            (cfg.reach.a_r_lo_mps2, cfg.reach.a_r_hi_mps2, -steer, steer), jnp.float32
        ),
        dt=jnp.float32(dt),
        v_max=jnp.float32(cfg.reach.v_max_mps),
        lr=jnp.float32(cfg.vehicle.lr_m),
        lf=jnp.float32(cfg.vehicle.lf_m),
    )


_MODELS: dict[tuple[str, float], Model] = {}


def cached_human_model(cfg: Config, dt: float) -> Model:
    """:func:`human_model`, built once per process for each (config hash, dt)."""
    key = (cfg.hash, float(dt))
    if key not in _MODELS:
        _MODELS[key] = human_model(cfg, dt)
    return _MODELS[key]


def monitor_settings(cfg: Config) -> MonitorSettings:
    """What the monitors read of ``cfg.human``, ``cfg.reach`` (the full box, the
    sub-horizons' boundaries [0, *sub_horizons_s, horizon_s])."""
    h, r = cfg.human, cfg.reach
    inner = tuple(float(b) for b in getattr(r, "sub_horizons_s", ()) or ())
    return MonitorSettings(
        horizon_s=h.horizon_s,
        betas=tuple(h.betas),
        lambda_only_beta=h.lambda_only_beta,
        causal_controls=h.control_estimate == ControlEstimate.CAUSAL,
        path_points=h.path_points,
        path_back_m=h.path_back_m,
        path_ahead_m=h.path_ahead_m,
        n_circles=h.n_circles,
        safety_stride=h.safety_stride,
        epsilon=h.epsilon,
        prune_cumulative=h.prune_rule == PruneRule.CUMULATIVE,
        cumulative_mass=h.cumulative_mass,
        mixing_weight=0.0 if h.mixing == Mixing.NONE else h.mixing_weight,
        mix_previous=h.mixing == Mixing.PREVIOUS,
        full_box=tuple(cfg.reach.full_box),
        sub_horizons_s=(0.0, *inner, float(r.horizon_s)) if inner else (),
    )


def horizon_steps(cfg: Config, frame_period_s: float) -> int:
    """H = round(human.horizon_s / frame period), at least 1."""
    return game_horizon_steps(cfg.human.horizon_s, frame_period_s)


def oracle_controls(traj, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The driver's acceleration (m/s^2) and yaw rate (rad/s) over every replay step's
    horizon, each (S, H + 1), from frames <= i + H with the ingest's smoothing
    (:func:`~bayesbrt_cli.interaction.kinematics.horizon_controls`): what the
    least-conservative oracle bounds."""
    n_steps = horizon_steps(cfg, traj.frame_period_s)
    return horizon_controls(
        traj.human_speed_mps,
        traj.human_psi_rad,
        replay_frames(traj.n_frames, n_steps),
        n_steps,
        traj.frame_period_s,
        cfg.ingest.smoothing_window_frames,
        cfg.ingest.smoothing_polyorder,
    )


def needs_oracle_controls(monitors) -> bool:
    """Whether any of ``monitors`` is an oracle (it bounds the driver's own controls)."""
    return any(monitor_spec(m).oracle for m in monitors)


def configured_monitor_trace(traj, cfg: Config, monitors: tuple[str, ...]):
    """:func:`~bayesbrt_cli.human.monitors.monitor_trace` of ``traj`` with the model and
    settings of ``cfg`` (the model built once per config and frame period), the oracle's
    controls estimated when it is asked for."""

    model = cached_human_model(cfg, traj.frame_period_s)
    oracle = oracle_controls(traj, cfg) if needs_oracle_controls(monitors) else None
    return monitor_trace(traj, model, monitor_settings(cfg), monitors, oracle)


def route_paths(data, cfg: Config) -> list[np.ndarray]:
    """:func:`~bayesbrt_cli.human.paths.route_hypothesis_paths` of an interaction (an
    :class:`~bayesbrt_cli.formats.ingest.InteractionData`: the human's lanelet, position
    and heading per frame and the route hypotheses of its lanelets), the paths sampled as
    ``cfg.human`` says: K arrays of (F, P, 2) m."""
    h, f = cfg.human, data.frames
    return route_hypothesis_paths(
        f["human_lanelet_id"],
        np.stack([f["human_x_m"], f["human_y_m"]], axis=1),
        f["human_psi_rad"],
        data.human_routes,
        h.path_points,
        h.path_back_m,
        h.path_ahead_m,
    )
