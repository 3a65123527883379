"""One simulated interaction in closed loop: robot planner, simulated human, one monitor
and its safety filter, collision detection. Pure numpy/JAX (no I/O).

Every 0.1 s step ``i`` (the human model's step; state x_i of both cars):

1. one compiled call (:func:`_decide`): the robot's plan (:func:`~bayesbrt_cli.simulate.
   robot.plan`); the game at x_i with that plan (every model monitor's prediction); the
   game at x_{i-H} with what both cars then did over [i - H, i] (the belief update on
   the observed window, skipped while i < H); every registered belief monitor's belief,
   marginal, pruning and box (as in :mod:`bayesbrt_cli.human.monitors`, online);
2. the active monitor's box -> the bank entry (outward lookup) -> V at the relative state
   (on a bank of J > 1 sub-horizons, ``Bank.sub_horizons_s``: one box per sub-horizon,
   the same kept candidates' min/max over that sub-horizon's steps, and the entry of
   that schedule; see "Sub-horizons" below);
   the safety filter replaces the planner's control by the optimal safe control while
   V <= level + band (the bank's calibrated level at the state, or 0), or (look-ahead,
   ``simulation.filter_lookahead``) while one step of the planned control against a
   corner of the monitor's box would lead there;
3. the modeled / noisy human's Boltzmann draw (:func:`~bayesbrt_cli.simulate.humans.
   human_choice`), against the robot's plan or, where the filter acts, its safe control;
4. both cars move one step (forward Euler, the rollouts' equations: bicycle for the robot,
   unicycle for the human, speeds in [0, v_max]); a collision is recorded at the first
   step where the footprints overlap. The interaction then runs on to its end, so that
   every monitor's executed reward covers the same time.

Controls and anchors: an agent's choice set is anchored at the control it is applying
(every polynomial profile starts there). The robot replans every step: it applies its
plan's first entry and anchors the next step at the plan's second. The modeled / noisy
human draws a profile every ``simulation.human_replan_steps`` steps (0.5 s, a reaction
time) and follows it in between: replanning every step from profiles that all start at
the current control procrastinates (the best plan starts by holding, so holding is all
that is ever executed) and leaves the executed window worse than the best candidate in
hindsight, which a rational human's should not be. When the safety controller acts, the
robot's anchor is the safe control it applied.

Sub-horizons: with ``reach.sub_horizons_s`` set (look-ahead boundaries [0, b_1, ..., T],
sub-horizon 0 the nearest) the present game gives each candidate's bounds per
sub-horizon (:func:`~bayesbrt_cli.human.game.sub_horizon_steps`), each model monitor the
min/max of its kept candidates on each (:func:`~bayesbrt_cli.human.monitors.
predicted_boxes`; ``full``: the full box on each), and the entry is the bank's schedule
around them (``Bank.lookup_many`` of (1, J, 4)). ``Interaction.boxes`` stays the box over
the whole horizon (their hull); ``Interaction.sub_boxes`` holds them. The filter's one-step
look-ahead reads the nearest sub-horizon's box: the step lies inside it. The bank must be
solved over the same sub-horizons (:func:`check_bank_sub_horizons`). One sub-horizon (the
default) runs the program of a plain bank, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.adapters import cached_human_model, horizon_steps, monitor_settings
from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.formats.bank import check_sub_horizons
from bayesbrt_cli.human.belief import hull
from bayesbrt_cli.human.choice import circle_cover
from bayesbrt_cli.human.game import (
    FOLLOWER,
    LEADER,
    Frame,
    Model,
    game,
    sub_horizon_steps,
)
from bayesbrt_cli.human.monitors import belief_labels as monitor_belief_labels
from bayesbrt_cli.human.monitors import (
    belief_settings,
    belief_step,
    model_specs,
    monitor_step,
    predicted_boxes,
    sub_horizon_boundaries,
)
from bayesbrt_cli.human.reward import SAFETY, own_rewards, pairwise_safety
from bayesbrt_cli.interaction.geometry import world_to_relative
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.simulate.humans import HumanType, human_choice, unmodeled_controls
from bayesbrt_cli.simulate.robot import box_corners, plan, safety_filter
from bayesbrt_cli.simulate.scenes import Scene, local_path
from bayesbrt_cli.vocab import (
    SIM_MONITORS,
    MonitorKind,
    closed_loop_monitors,
    monitor_spec,
    monitor_specs,
)

__all__ = [
    "SIM_MONITORS",
    "Interaction",
    "bicycle_step",
    "check_bank_sub_horizons",
    "closed_loop_monitors",
    "executed_reward",
    "footprints_overlap",
    "one_step_ahead",
    "relative_state",
    "run_interaction",
    "scene_model",
    "unicycle_step",
]


@dataclass(frozen=True, eq=False)
class Interaction:
    """One closed-loop interaction (N steps; world frame, m, rad, m/s, m/s^2)."""

    monitor: str
    robot_states: np.ndarray  # (N + 1, 4) x, y, psi, v
    human_states: np.ndarray  # (N + 1, 4)
    robot_controls: np.ndarray  # (N, 2) applied acceleration, front steering rad
    human_controls: np.ndarray  # (N, 2) applied acceleration, yaw rate rad/s
    relative_states: np.ndarray  # (N, 5) px, py, psi_rel, vR, vH at each step
    values: np.ndarray  # (N,) V of the monitor's BRT at the relative state
    overrides: np.ndarray  # (N,) bool, the safety controller acted
    boxes: np.ndarray  # (N, 4) the monitor's human box a_lo, a_hi, w_lo, w_hi, over T
    sub_boxes: np.ndarray  # (N, J, 4) its box per sub-horizon, the nearest first (J = 1: boxes)
    entries: np.ndarray  # (N,) its bank entry
    n_kept: np.ndarray  # (N,) candidates kept by the monitor (choice-set size for full)
    beliefs: np.ndarray  # (N, C) the Bayesian monitor's belief after each step's update
    belief_labels: tuple[str, ...]
    collision_step: int  # first step whose footprints overlap, -1 if none
    level: float  # the BRT's level (m; a level field's maximum)
    reward: float  # R_R of the executed trajectory (executed_reward)

    @property
    def collided(self) -> bool:
        return self.collision_step >= 0

    @property
    def override_rate(self) -> float:
        """Share of steps on which the safety controller was active."""
        return float(np.mean(self.overrides)) if len(self.overrides) else 0.0


# ----------------------------------------------------------------------------- kinematics


def relative_state(robot, human) -> np.ndarray:
    """(5,) px, py (the human's centre in the robot's frame), psi_rel, vR, vH from the cars'
    world states (4,) each: the reach bank's state (geometry.world_to_relative)."""
    return np.array(world_to_relative(*robot, *human), dtype=np.float64)


def unicycle_step(state, control, dt: float, v_max: float) -> np.ndarray:
    """One forward-Euler step of the human's unicycle (choice.unicycle_rollout's step)."""
    x, y, psi, v = state
    return np.array(
        [
            x + dt * v * math.cos(psi),
            y + dt * v * math.sin(psi),
            psi + dt * control[1],
            min(max(v + dt * control[0], 0.0), v_max),
        ]
    )


def bicycle_step(state, control, dt: float, v_max: float, lr: float, lf: float) -> np.ndarray:
    """One forward-Euler step of the robot's kinematic bicycle (choice.bicycle_rollout's)."""
    x, y, psi, v = state
    beta = math.atan(lr / (lr + lf) * math.tan(control[1]))
    return np.array(
        [
            x + dt * v * math.cos(psi + beta),
            y + dt * v * math.sin(psi + beta),
            psi + dt * v / lr * math.sin(beta),
            min(max(v + dt * control[0], 0.0), v_max),
        ]
    )


def one_step_ahead(robot, human, robot_control, human_box, dt: float, v_max: float,
                   lr: float, lf: float) -> np.ndarray:  # fmt: skip
    """(4, 5) the relative states one step later (the loop's own Euler steps) with the
    robot applying ``robot_control`` and the human each corner (a, w) of ``human_box``
    (a_lo, a_hi, w_lo, w_hi): the safety filter's look-ahead. Speeds are clipped to the
    bank's range as the loop's relative states are."""
    robot_next = bicycle_step(robot, robot_control, dt, v_max, lr, lf)
    out = np.empty((4, 5))
    for k, corner in enumerate(box_corners(human_box)):
        out[k] = relative_state(robot_next, unicycle_step(human, corner, dt, v_max))
    out[:, 3:] = np.clip(out[:, 3:], 0.0, v_max)
    return out


def _clip_to_box(boxes: np.ndarray, full_box: np.ndarray) -> np.ndarray:
    """(..., 4) boxes cut to the full box (each bound within its own axis's range)."""
    lo = np.array([full_box[0], full_box[0], full_box[2], full_box[2]])
    hi = np.array([full_box[1], full_box[1], full_box[3], full_box[3]])
    return np.clip(boxes, lo, hi)


def footprints_overlap(robot, human, length_r, width_r, length_h, width_h) -> bool:
    """Whether two oriented rectangles overlap (touching counts), by the separating-axis
    test on the four edge normals: exact for rectangles.

    Args:
      robot, human: (x, y, psi, ...) world poses of the footprints' centres.
    """
    d = np.array([human[0] - robot[0], human[1] - robot[1]])
    axes_r = np.array([[math.cos(robot[2]), math.sin(robot[2])]])
    axes_r = np.concatenate([axes_r, [[-axes_r[0, 1], axes_r[0, 0]]]])
    axes_h = np.array([[math.cos(human[2]), math.sin(human[2])]])
    axes_h = np.concatenate([axes_h, [[-axes_h[0, 1], axes_h[0, 0]]]])
    half_r = np.array([length_r, width_r]) / 2
    half_h = np.array([length_h, width_h]) / 2
    for n in np.concatenate([axes_r, axes_h]):
        reach_r = np.sum(half_r * np.abs(axes_r @ n))
        reach_h = np.sum(half_h * np.abs(axes_h @ n))
        if abs(d @ n) > reach_r + reach_h:
            return False
    return True


# ---------------------------------------------------------------------------- compiled step


def scene_model(cfg, scene: Scene) -> Model:
    """The human model's arrays with the scene's speed limit in both rewards (traced, so
    scenes share one compiled program)."""
    model = cached_human_model(cfg, cfg.ingest.frame_period_s)
    limit = jnp.float32(scene.speed_limit_mps)
    return model._replace(
        human_reward=model.human_reward._replace(speed_limit=limit),
        robot_reward=model.robot_reward._replace(
            speed_limit=limit,
            safety_margin=jnp.float32(cfg.simulation.planner_safety_margin_m),
        ),
    )


def _settings(cfg, human: HumanType) -> dict:
    """The monitors' belief settings plus the planner's and the simulated human's."""
    return {
        **belief_settings(monitor_settings(cfg)),
        "planner_beta": jnp.float32(cfg.simulation.planner_beta),
        "human_row": jnp.int32(FOLLOWER if human.row is None else human.row),
        "human_beta": jnp.float32(human.beta),
    }


def initial_beliefs(cfg) -> dict[str, np.ndarray]:
    """Uniform log beliefs of every registered belief monitor (row-major components)."""
    n = {k: len(v) for k, v in monitor_belief_labels(monitor_settings(cfg)).items()}
    return {k: np.full(v, -math.log(v), np.float32) for k, v in n.items()}


@partial(jax.jit, static_argnames=("n_steps", "n_circles", "stride", "sub_steps", "specs"))
def _decide(
    now: Frame,
    past: Frame,
    past_valid,
    log_beliefs,
    model,
    settings,
    n_steps,
    n_circles,
    stride,
    sub_steps=None,
    specs=None,
):
    """The robot's plan, the leader's rewards and each model monitor's (box over T,
    belief, number kept, boxes per sub-horizon (J, 4)); ``specs``: the belief monitors
    (static; None: every registered one). ``sub_steps`` None: one
    sub-horizon, today's program (its boxes per sub-horizon: the box, (1, 4))."""
    _, robot_plan, _ = plan(now, model, settings["planner_beta"], n_steps, n_circles, stride)
    now = now._replace(robot_plan=robot_plan)
    g_now = game(now, model, n_steps, n_circles, stride, sub_steps)
    g_past = game(past, model, n_steps, n_circles, stride)
    out = {}
    past_game = (g_past.rewards, g_past.observed, past_valid)
    now_game = (g_now.rewards, g_now.bounds)
    for name, (rows, betas) in model_specs(settings, specs).items():
        if sub_steps is None:
            log_b, (box, _, n_kept) = monitor_step(
                log_beliefs[name], past_game, now_game, settings, rows, betas
            )
            out[name] = (box, log_b, n_kept, box[None])
        else:
            log_b = belief_step(log_beliefs[name], past_game, settings, rows, betas)
            boxes, _, n_kept = predicted_boxes(log_b, now_game, settings, rows, betas)
            out[name] = (hull(boxes), log_b, n_kept, boxes)
    return robot_plan, g_now.rewards[LEADER], out


_human_choice = jax.jit(human_choice, static_argnames=("n_steps", "n_circles", "stride"))


# ------------------------------------------------------------------------------ the loop


def _frame(cfg, scene, robot, robot_ctrl, human, human_ctrl, plan_, obs_states, obs_ctrls):
    h, v = cfg.human, cfg.vehicle
    f32 = np.float32

    def path(p, xy):
        return local_path(p, xy, h.path_points, h.path_back_m, h.path_ahead_m).astype(f32)

    size = np.array([v.length_m, v.width_m], f32)
    return Frame(
        human_state=np.asarray(human, f32),
        human_control=np.asarray(human_ctrl, f32),
        human_path=path(scene.human_path, human[:2]),
        human_size=size,
        robot_state=np.asarray(robot, f32),
        robot_control=np.asarray(robot_ctrl, f32),
        robot_path=path(scene.robot_path, robot[:2]),
        robot_size=size,
        robot_plan=np.asarray(plan_, f32),
        observed_states=np.asarray(obs_states, f32),
        observed_controls=np.asarray(obs_ctrls, f32),
    )


def check_bank_sub_horizons(bank, boundaries_s) -> int:
    """J, once the bank's sub-horizons are checked against the study's monitors'
    (:func:`~bayesbrt_cli.formats.bank.check_sub_horizons`, as replay checks them)."""
    return check_sub_horizons(bank, boundaries_s, "the study's")


def belief_labels(cfg, monitor: str) -> tuple[str, ...]:
    """Labels of ``monitor``'s belief components (none for ``full``), as replay's."""
    return tuple(monitor_belief_labels(monitor_settings(cfg)).get(monitor, ()))


def run_interaction(
    scene: Scene, human: HumanType, monitor: str, bank, cfg, seed: tuple[int, ...]
) -> Interaction:
    """Simulate one interaction of ``cfg.simulation.duration_s`` with ``monitor``'s safety
    filter (module docstring).

    Args:
      scene: the scene and its initial condition (:func:`~bayesbrt_cli.simulate.scenes.
        make_scene`).
      human: the simulated human (:func:`~bayesbrt_cli.simulate.humans.human_type`).
      monitor: one of :func:`closed_loop_monitors` (the built-in :data:`SIM_MONITORS`).
      bank: a loaded :class:`~bayesbrt_cli.formats.bank.Bank` built under ``cfg`` (its
        sub-horizons those of ``cfg``: else BankError, :func:`check_bank_sub_horizons`).
      cfg: the :class:`~bayesbrt_cli.config.Config`.
      seed: integers seeding the noisy draws and the unmodeled human's controls (the same
        for every monitor of an initial condition: common random numbers).
    """
    known = closed_loop_monitors()
    if monitor not in known:
        raise UsageError(f"unknown monitor {monitor!r} for simulate (known: {', '.join(known)})")
    full_only = monitor_spec(monitor).kind == MonitorKind.FULL
    sim, h, v = cfg.simulation, cfg.human, cfg.vehicle
    dt = cfg.ingest.frame_period_s
    n = max(1, int(round(sim.duration_s / dt)))
    horizon = horizon_steps(cfg, dt)
    v_max = float(cfg.reach.v_max_mps)
    lr, lf = v.lr_m, v.lf_m
    model, settings = scene_model(cfg, scene), _settings(cfg, human)
    grid, dyn = bank.grid, bank.dynamics
    level = bank.level if sim.calibrated_level else Level.constant(0.0)
    full_box = np.asarray(cfg.reach.full_box, dtype=np.float64)
    boundaries = sub_horizon_boundaries(monitor_settings(cfg))
    n_sub = check_bank_sub_horizons(bank, boundaries)
    # static in the compiled step: None keeps a plain bank's program (bit for bit)
    sub_steps = sub_horizon_steps(boundaries, horizon, dt) if n_sub > 1 else None
    rng = np.random.default_rng(list(seed))
    key = jax.random.PRNGKey(int(rng.integers(0, 2**31 - 1)))
    constant = None
    if human.row is None:
        constant = unmodeled_controls(sim, scene.human_path_yaw_rate_radps, rng)

    robot_states = np.zeros((n + 1, 4))
    human_states = np.zeros((n + 1, 4))
    robot_states[0] = np.clip(
        scene.robot_start, [-np.inf, -np.inf, -np.inf, 0.0], [np.inf, np.inf, np.inf, v_max]
    )
    human_states[0] = np.clip(
        scene.human_start, [-np.inf, -np.inf, -np.inf, 0.0], [np.inf, np.inf, np.inf, v_max]
    )
    robot_ctrls, human_ctrls = np.zeros((n, 2)), np.zeros((n, 2))
    rel, values = np.zeros((n, 5)), np.zeros(n)
    overrides = np.zeros(n, bool)
    boxes, entries, n_kept = np.zeros((n, 4)), np.zeros(n, np.int64), np.zeros(n, np.int64)
    sub_boxes = np.zeros((n, n_sub, 4))
    labels = belief_labels(cfg, monitor)
    beliefs = np.zeros((n, len(labels)))
    log_beliefs = {k: jnp.asarray(b) for k, b in initial_beliefs(cfg).items()}
    robot_anchor = np.zeros(2)
    human_anchor = (
        constant if constant is not None else np.array([0.0, scene.human_path_yaw_rate_radps])
    )
    collision = -1
    zeros_plan = np.zeros((horizon, 2))
    for i in range(n):
        xr, xh = robot_states[i], human_states[i]
        now = _frame(
            cfg,
            scene,
            xr,
            robot_anchor,
            xh,
            human_anchor,
            zeros_plan,
            np.zeros((horizon, 4)),
            zeros_plan,
        )
        if i >= horizon:
            g = i - horizon
            past = _frame(
                cfg, scene, robot_states[g], robot_ctrls[g], human_states[g], human_ctrls[g],
                robot_ctrls[g:i], human_states[g + 1 : i + 1], human_ctrls[g:i],
            )  # fmt: skip
        else:
            past = now
        robot_plan, leader_rewards, out = _decide(
            now,
            past,
            jnp.bool_(i >= horizon),
            log_beliefs,
            model,
            settings,
            n_steps=horizon,
            n_circles=h.n_circles,
            stride=h.safety_stride,
            sub_steps=sub_steps,
            specs=monitor_specs(MonitorKind.BELIEF),
        )
        log_beliefs = {k: o[1] for k, o in out.items()}
        robot_plan = np.asarray(robot_plan, np.float64)
        if full_only:
            box, kept = full_box, h.n_candidates
            sub = np.tile(full_box, (n_sub, 1))
        else:
            box = np.asarray(out[monitor][0], np.float64)
            kept = int(out[monitor][2])
            beliefs[i] = np.exp(np.asarray(out[monitor][1], np.float64))
            sub = box[None]
        if n_sub > 1:
            if not full_only:
                # float32 in the model: clipped in float64 (0.6 stays <= 0.6); their hull
                # is the box over T (clipping commutes with min and max)
                sub = _clip_to_box(np.asarray(out[monitor][3], np.float64), full_box)
                box = np.array([sub[:, 0].min(), sub[:, 1].max(), sub[:, 2].min(), sub[:, 3].max()])
            entry = int(bank.lookup_many(sub[None])[0])
        else:
            entry = bank.lookup(box)
        rel[i] = relative_state(xr, xh)
        rel[i, 3:] = np.clip(rel[i, 3:], 0.0, v_max)
        level_here = float(level.at(grid, rel[i][None])[0])
        ahead = ahead_levels = None
        if sim.filter_lookahead:
            # the step ahead lies in the nearest sub-horizon: its box (J = 1: the box)
            ahead = one_step_ahead(xr, xh, robot_plan[0], sub[0], dt, v_max, lr, lf)
            ahead_levels = level.at(grid, ahead)
        u_r, active, values[i] = safety_filter(
            bank.values(entry), grid, dyn, rel[i], level_here, sim.safety_band_m, robot_plan[0],
            ahead, ahead_levels,
        )  # fmt: skip
        if constant is None and i % sim.human_replan_steps == 0:
            # the human responds to what the robot will do: its plan, or the safe control
            seen = np.tile(u_r, (horizon, 1)) if active else robot_plan
            human_plan = np.asarray(
                _human_choice(
                    now._replace(robot_plan=seen.astype(np.float32)),
                    leader_rewards,
                    jax.random.fold_in(key, i),
                    model,
                    settings["human_row"],
                    settings["human_beta"],
                    n_steps=horizon,
                    n_circles=h.n_circles,
                    stride=h.safety_stride,
                ),
                np.float64,
            )
            offset = 0
        if constant is None:
            u_h = human_plan[min(offset, horizon - 1)]
            offset += 1
        else:
            u_h = constant
        robot_ctrls[i], human_ctrls[i], overrides[i] = u_r, u_h, active
        boxes[i], entries[i], n_kept[i] = box, entry, kept
        sub_boxes[i] = sub
        robot_anchor = u_r if active else robot_plan[1 % horizon]
        if constant is None:
            human_anchor = human_plan[min(offset, horizon - 1)]
        robot_states[i + 1] = bicycle_step(xr, u_r, dt, v_max, lr, lf)
        human_states[i + 1] = unicycle_step(xh, u_h, dt, v_max)
        if collision < 0 and footprints_overlap(
            robot_states[i + 1], human_states[i + 1], v.length_m, v.width_m, v.length_m, v.width_m
        ):
            collision = i + 1
    if collision < 0 and footprints_overlap(
        robot_states[0], human_states[0], v.length_m, v.width_m, v.length_m, v.width_m
    ):
        collision = 0
    reward = executed_reward(robot_states, robot_ctrls, human_states, scene, model, cfg)
    return Interaction(
        monitor=monitor,
        robot_states=robot_states,
        human_states=human_states,
        robot_controls=robot_ctrls,
        human_controls=human_ctrls,
        relative_states=rel,
        values=values,
        overrides=overrides,
        boxes=boxes,
        sub_boxes=sub_boxes,
        entries=entries,
        n_kept=n_kept,
        beliefs=beliefs,
        belief_labels=labels,
        collision_step=collision,
        level=level.max_m,
        reward=reward,
    )


@partial(jax.jit, static_argnames=("n_circles",))
def _reward(robot_states, accels, yaw_rates, human_states, path, model, length, width, n_circles):
    rp = model.robot_reward
    own = own_rewards(
        robot_states[0, :2],
        robot_states[None, 1:],
        accels[None],
        yaw_rates[None],
        0.0,
        path,
        rp,
        model.dt,
    )[0]
    cover = circle_cover(length, width, n_circles)
    pen = pairwise_safety(
        robot_states[None, 1:],
        cover,
        human_states[None, 1:],
        cover,
        rp,
        model.dt,
        1,
    )[0, 0]
    return own - rp.weights[SAFETY] * pen


def executed_reward(
    robot_states, robot_controls, human_states, scene: Scene, model: Model, cfg
) -> float:
    """R_R of the executed trajectory: the robot's reward (its features and weights, its
    whole reference path) summed over the interaction, safety against the human's executed
    trajectory sampled every step. The quantity RIP compares (Sec. VI "Metrics")."""
    v = cfg.vehicle
    beta = np.arctan(v.lr_m / (v.lr_m + v.lf_m) * np.tan(robot_controls[:, 1]))
    yaw_rates = robot_states[:-1, 3] / v.lr_m * np.sin(beta)
    f32 = np.float32
    return float(
        _reward(
            robot_states.astype(f32),
            robot_controls[:, 0].astype(f32),
            yaw_rates.astype(f32),
            human_states.astype(f32),
            scene.robot_path.astype(f32),
            model,
            f32(v.length_m),
            f32(v.width_m),
            n_circles=cfg.human.n_circles,
        )
    )
