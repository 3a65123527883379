"""The monitors: for every replay step of one interaction, the human control box each
monitor guards against (docs/method.md). Which monitors exist, and of which kind, is the
registry's (``vocab.monitor_specs``); this module computes each kind's boxes:

- a ``full`` monitor: the full box; a ``belief`` monitor: the belief over its
  ``MonitorSpec.rows`` x ``betas`` below; an ``oracle``: the driver's controls; a
  ``boxes`` monitor: its own function of the recorded interaction (``MonitorSpec.boxes``).

The built-in ones:

- ``full``: the full human box (``reach.full_box``) at every step.
- ``bayes``: the confidence-aware game-theoretic model: belief over role {leader,
  follower} x beta, updated on the observed window [i - H, i], marginal over the choice
  set from frame i, candidates with P <= epsilon pruned, min/max of the survivors.
- ``lambda_only``: the same with beta fixed (``human.lambda_only_beta``, 20).
- ``beta_no_game``: the human in isolation (no robot terms in the reward), beta inferred.
- ``least_conservative``: an ORACLE, not a monitor: min/max of the human's true
  acceleration and yaw rate at frames [i, i + H], clipped to the full box, the controls
  estimated from the recorded speeds and headings of frames up to i + H only
  (``interaction.kinematics.horizon_controls``): its window is exactly the BRT's horizon.

Sub-horizons: the horizon's look-ahead is split at ``MonitorSettings.sub_horizons_s``
(boundaries [0, b_1, ..., T], sub-horizon 0 the nearest); every monitor gives one box per
sub-horizon (``MonitorTrace.sub_boxes``, (S, J, 4)): the model monitors the min/max of
the same surviving candidates over that sub-horizon's steps, the oracle the driver's
controls inside it (the time-varying oracle), ``full`` the full box on each.
``MonitorTrace.boxes`` is the box over the whole horizon, the hull of the sub-boxes (one
sub-horizon: the same box). Which samples a sub-horizon holds:
:func:`~bayesbrt_cli.human.game.sub_horizon_steps`.

Causality: the model monitors read the human's controls as one-sided estimates
(``human_*_causal_*``, from frames <= i), so the belief and the candidates' anchor at
step i use nothing recorded after frame i (``human.control_estimate = "centred"`` reads
the centred estimates instead: a non-causal upper bound, labelled so). The robot's
recorded future controls are its own plan, which the robot knows.

Every box lies inside the full box. Two compiled programs serve every interaction: the
games (both choice sets, the robot's best responses, the rewards) of a chunk of
``GAME_CHUNK`` frames, batched with ``lax.map`` (one program per route-hypothesis count,
whatever the interaction's length), and the beliefs: the update a ``lax.scan``, the
predictions for all steps at once. The beliefs' number of steps is padded to a few
lengths (a bucket: at most a third more) and the reference paths are resampled to a fixed
number of points, so an interaction of a new length reuses the compiled programs.

Replay convention: the follower model's robot plan at frame i is the robot's recorded
controls (accel, steer) over [i, i + H]; the observed window [i - H, i] is scored with the
robot's recorded controls over that window (rolled out from its state at i - H).
Frames with a NaN anywhere are filled by holding the nearest valid frame; a step whose
observed window contains such a frame skips its belief update (the belief carries over).

The functions take a built :class:`~bayesbrt_cli.human.game.Model` and
:class:`MonitorSettings`, never a config (``bayesbrt_cli.adapters`` builds both from one).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.human import belief as bl
from bayesbrt_cli.human.game import (
    FOLLOWER,
    ISOLATED,
    LEADER,
    Frame,
    Model,
    game,
    horizon_steps,
    sub_horizon_steps,
)
from bayesbrt_cli.human.paths import local_paths
from bayesbrt_cli.vocab import (
    MODEL_MONITORS,
    MONITORS,
    GameRow,
    MonitorKind,
    MonitorSpec,
    monitor_names,
    monitor_spec,
    monitor_specs,
)

__all__ = [
    "MODEL_MONITORS",
    "MONITORS",
    "MonitorTrace",
    "PairTrajectory",
    "belief_settings",
    "MonitorSettings",
    "belief_betas",
    "belief_labels",
    "frames_of",
    "model_specs",
    "belief_step",
    "monitor_step",
    "prediction",
    "monitor_trace",
    "predicted_boxes",
    "replay_frames",
    "sub_horizon_boundaries",
]

GAME_BATCH = 4  # games evaluated together inside lax.map (bounds memory)
GAME_CHUNK = 8  # games per compiled call: one program per route-hypothesis count


@dataclass(frozen=True)
class MonitorSettings:
    """What the monitors need besides the model (``adapters.monitor_settings`` reads them
    from ``human`` and ``reach``): the horizon (s), the belief's betas and pruning, the
    paths' resampling (points, m), the safety feature's circles, the full box (m/s^2,
    rad/s)."""

    horizon_s: float
    betas: tuple[float, ...]
    lambda_only_beta: float
    causal_controls: (
        bool  # one-sided control estimates (a monitor); False: centred (an upper bound)
    )
    path_points: int
    path_back_m: float
    path_ahead_m: float
    n_circles: int
    safety_stride: int
    epsilon: float
    prune_cumulative: bool
    cumulative_mass: float
    mixing_weight: float  # 0: no mixing
    mix_previous: bool
    full_box: tuple[float, float, float, float]
    # look-ahead boundaries [0, b_1, ..., T] s of the sub-horizons (J + 1 of them);
    # (): one sub-horizon [0, horizon_s]
    sub_horizons_s: tuple[float, ...] = ()
    # the oracle's control estimate: Savitzky-Golay window (frames, odd) and order, the
    # ingest's smoothing


@dataclass(frozen=True, eq=False)
class PairTrajectory:
    """One interaction's recorded frames at a fixed period (float64 arrays of shape (F,)),
    dataset frame, m, rad, m/s, m/s^2, rad/s."""

    frame_period_s: float
    robot_x_m: np.ndarray
    robot_y_m: np.ndarray
    robot_psi_rad: np.ndarray
    robot_speed_mps: np.ndarray
    robot_accel_mps2: np.ndarray
    robot_yaw_rate_radps: np.ndarray
    robot_steer_rad: np.ndarray
    human_x_m: np.ndarray
    human_y_m: np.ndarray
    human_psi_rad: np.ndarray
    human_speed_mps: np.ndarray
    # centred estimates (they see 0.5 s ahead): the monitors' non-causal upper bound
    # (control_estimate = "centred"); the oracle's come from frames <= i + H (monitor_trace's oracle_controls)
    human_accel_mps2: np.ndarray
    human_yaw_rate_radps: np.ndarray
    human_accel_causal_mps2: np.ndarray  # one-sided estimates: what a monitor can know
    human_yaw_rate_causal_radps: np.ndarray
    robot_path_xy_m: np.ndarray  # (M, 2) reference path polyline of the robot car (M >= 2)
    human_path_xy_m: np.ndarray  # (M', 2) the human's
    robot_length_m: float
    robot_width_m: float
    human_length_m: float
    human_width_m: float
    # m, dataset frame: the human's local reference path at every frame, given directly:
    # (F, P, 2) one route hypothesis per frame, or (S, F, P, 2) S of them (the model
    # monitors guard the union of their boxes); None: cut from human_path_xy_m
    human_local_paths: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(np.asarray(self.human_x_m).shape[0])


@dataclass(frozen=True, eq=False)
class MonitorTrace:
    """Per-step outputs of :func:`monitor_trace` (S steps)."""

    frames: np.ndarray  # (S,) frame index of each step
    # monitor -> (S, 4) [a_lo, a_hi, w_lo, w_hi] m/s^2, rad/s over the whole horizon T
    boxes: dict[str, np.ndarray]
    beliefs: dict[str, np.ndarray | None]  # monitor -> (S, K) posterior after each update
    n_kept: dict[str, np.ndarray | None]  # monitor -> (S,) candidates surviving pruning
    belief_labels: dict[str, list[str]]  # monitor -> labels of its K belief components
    # monitor -> (S, J, 4) one box per sub-horizon (nearest first); their hull is boxes[m]
    sub_boxes: dict[str, np.ndarray]
    boundaries_s: np.ndarray  # (J + 1,) the sub-horizons' look-ahead boundaries s


def sub_horizon_boundaries(settings: MonitorSettings) -> np.ndarray:
    """(J + 1,) float64 look-ahead boundaries [0, b_1, ..., T] s of the sub-horizons
    (``settings.sub_horizons_s``; empty: [0, horizon_s], one sub-horizon)."""
    b = settings.sub_horizons_s or (0.0, settings.horizon_s)
    return np.asarray(b, dtype=np.float64)


def replay_frames(n_frames: int, horizon_steps: int) -> np.ndarray:
    """Frame indices of the replay steps: from the first with T of history (index H) to the
    last with T of future (F - 1 - H); empty if none."""
    return np.arange(horizon_steps, n_frames - horizon_steps, dtype=np.int64)


def belief_betas(spec: MonitorSpec, settings: MonitorSettings) -> tuple[float, ...]:
    """A belief monitor's rationality levels: its own, or the settings' field it names
    (``MonitorSpec.betas``; a single number is one level)."""
    if isinstance(spec.betas, tuple):
        return tuple(float(b) for b in spec.betas)
    value = getattr(settings, spec.betas)
    return tuple(value) if isinstance(value, tuple) else (value,)


def belief_labels(settings: MonitorSettings) -> dict[str, list[str]]:
    """Labels of each registered belief monitor's components ("row/beta=b"), row-major."""
    return {
        spec.name: [f"{r}/beta={b:g}" for r in spec.rows for b in belief_betas(spec, settings)]
        for spec in monitor_specs(MonitorKind.BELIEF)
    }


# ----------------------------------------------------------------------------- numpy side


def _filled(columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(F, C) the columns with NaN frames filled from the nearest valid frame before (else
    after); (F,) bool, the frames that were valid in every column."""
    data = np.stack([np.asarray(c, dtype=np.float64) for c in columns], axis=1)
    valid = np.all(np.isfinite(data), axis=1)
    if not valid.any():
        return np.zeros_like(data), valid
    idx = np.where(valid, np.arange(len(valid)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid))
    idx[idx < 0] = first
    return data[idx], valid


def _bucket(n: int) -> int:
    """The smallest of 16, 24, 32, 48, 64, 96, ... (powers of two and 1.5 times them) >= n:
    at most a third of the games are padding, and few distinct shapes compile."""
    size = 16
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


def _frame_major(paths: np.ndarray) -> np.ndarray:
    """(F, P, 2) as it is; (S, F, P, 2) route hypotheses as (F, S, P, 2)."""
    return np.moveaxis(paths, 0, 1) if paths.ndim == 4 else paths


def frames_of(traj: PairTrajectory, settings: MonitorSettings, n_steps: int):
    """The batched :class:`Frame` of every game (padded to a bucket) and which observed
    windows hold only valid frames."""
    h = settings
    causal = settings.causal_controls
    human, valid_h = _filled(
        [
            traj.human_x_m,
            traj.human_y_m,
            traj.human_psi_rad,
            traj.human_speed_mps,
            traj.human_accel_causal_mps2 if causal else traj.human_accel_mps2,
            traj.human_yaw_rate_causal_radps if causal else traj.human_yaw_rate_radps,
        ]
    )
    robot, valid_r = _filled(
        [
            traj.robot_x_m,
            traj.robot_y_m,
            traj.robot_psi_rad,
            traj.robot_speed_mps,
            traj.robot_accel_mps2,
            traj.robot_steer_rad,
        ]
    )
    valid = valid_h & valid_r
    n_frames = human.shape[0]
    origin = robot[0, :2].copy()
    human[:, :2] -= origin
    robot[:, :2] -= origin
    human[:, 3] = np.maximum(human[:, 3], 0.0)
    robot[:, 3] = np.maximum(robot[:, 3], 0.0)
    paths = [
        local_paths(
            np.asarray(p, dtype=np.float64).reshape(-1, 2) - origin,
            car[:, :2],
            car[:, 2],
            h.path_points,
            h.path_back_m,
            h.path_ahead_m,
        )
        if given is None
        else _frame_major(np.asarray(given, dtype=np.float64) - origin)
        for p, car, given in (
            (traj.human_path_xy_m, human, traj.human_local_paths),
            (traj.robot_path_xy_m, robot, None),
        )
    ]
    n_games = n_frames - n_steps
    g = np.minimum(np.arange(_bucket(n_games)), n_frames - 1)
    window = np.minimum(g[:, None] + np.arange(n_steps)[None, :], n_frames - 1)  # (G, H)
    after = np.minimum(window + 1, n_frames - 1)
    f32 = np.float32
    frame = Frame(
        human_state=human[g][:, :4].astype(f32),
        human_control=human[g][:, 4:6].astype(f32),
        human_path=paths[0][g].astype(f32),
        human_size=np.broadcast_to(
            np.array([traj.human_length_m, traj.human_width_m], f32), (len(g), 2)
        ),
        robot_state=robot[g][:, :4].astype(f32),
        robot_control=robot[g][:, 4:6].astype(f32),
        robot_path=paths[1][g].astype(f32),
        robot_size=np.broadcast_to(
            np.array([traj.robot_length_m, traj.robot_width_m], f32), (len(g), 2)
        ),
        robot_plan=robot[window][..., 4:6].astype(f32),
        observed_states=human[after][..., :4].astype(f32),
        observed_controls=human[window][..., 4:6].astype(f32),
    )
    window_ok = np.all(valid[np.minimum(g[:, None] + np.arange(n_steps + 1), n_frames - 1)], axis=1)
    return frame, window_ok


# ------------------------------------------------------------------------------- JAX side


def belief_step(log_b, past, settings, rows, betas):
    """(C,) the belief after the update on the past game's observed window (``past`` =
    its rewards, the observed window's rewards, whether the window is valid)."""
    past_rewards, past_obs, valid = past
    log_lik = bl.log_likelihoods(past_rewards[rows], past_obs[rows], betas)
    log_prior = jnp.full_like(log_b, -jnp.log(log_b.shape[0]))
    return bl.update(
        log_b, log_lik, log_prior, settings["mixing_weight"], settings["mix_previous"], valid
    )


def predicted_boxes(log_b, now, settings, rows, betas):
    """The boxes from a belief and the present game (``now`` = its rewards and candidate
    bounds (K, J, 4)): marginal, pruning, bounds of the same kept candidates on each
    sub-horizon. Returns (boxes (J, 4), belief (C,), number kept)."""
    now_rewards, now_bounds = now
    log_p = bl.log_marginal(log_b, now_rewards[rows], betas)
    kept = bl.prune(log_p, settings["epsilon"], settings["cumulative"], settings["mass"])
    boxes = bl.bounds_of(now_bounds, kept, settings["full_box"])
    return boxes, jnp.exp(log_b), jnp.sum(kept)


def prediction(log_b, now, settings, rows, betas):
    """The box over the whole horizon from a belief and the present game (``now`` = its
    rewards and candidate bounds, (K, J, 4) or (K, 4)): the hull of
    :func:`predicted_boxes`. Returns (box (4,), belief (C,), number kept)."""
    boxes, b, k = predicted_boxes(log_b, now, settings, rows, betas)
    return (boxes if boxes.ndim == 1 else bl.hull(boxes)), b, k


def monitor_step(log_b, past, now, settings, rows, betas):
    """One online step: :func:`belief_step` on the past game, then :func:`prediction`
    from the present one. Returns (belief, (box, belief, number kept))."""
    log_b = belief_step(log_b, past, settings, rows, betas)
    return log_b, prediction(log_b, now, settings, rows, betas)


@partial(jax.jit, static_argnames=("n_steps", "n_circles", "stride", "sub_steps"))
def _games(frames: Frame, model: Model, n_steps: int, n_circles: int, stride: int, sub_steps):
    """The games of a chunk of :data:`GAME_CHUNK` frames (``lax.map``, batched)."""
    return jax.lax.map(
        lambda f: game(f, model, n_steps, n_circles, stride, sub_steps),
        frames,
        batch_size=GAME_BATCH,
    )


def _all_games(
    frames: Frame, n_games: int, model: Model, n_steps, n_circles, stride, sub_steps=None
):
    """The games of the first ``n_games`` frames of ``frames`` (G padded frames), in chunks
    of :data:`GAME_CHUNK`: the chunks share one compiled program whatever the
    interaction's length. The G - n_games padding games repeat the last one computed: only
    steps the trace drops read them (a step reads games up to its own frame + H)."""
    n_padded = frames.human_state.shape[0]
    chunks = [
        _games(
            jax.tree.map(lambda a, i=i: a[i : i + GAME_CHUNK], frames),
            model,
            n_steps=n_steps,
            n_circles=n_circles,
            stride=stride,
            sub_steps=sub_steps,
        )
        for i in range(0, min(n_games, n_padded), GAME_CHUNK)
    ]
    # joined and padded on the host: eager JAX ops would compile for every new length
    games = jax.tree.map(lambda *parts: np.concatenate(parts), *jax.device_get(chunks))
    n_pad = n_padded - games.rewards.shape[0]
    return jax.tree.map(lambda a: np.concatenate([a, np.repeat(a[-1:], n_pad, axis=0)]), games)


@partial(jax.jit, static_argnames=("n_steps", "specs"))
def _beliefs(games, window_ok, settings, n_steps: int, specs: tuple[MonitorSpec, ...]):
    """The belief monitors' beliefs and boxes (one per sub-horizon: (steps, J, 4))
    from the games at every (padded) frame. With S route hypotheses (``frames.human_path``
    (G, S, P, 2)) each hypothesis has its own belief and boxes, and a step's box on each
    sub-horizon is their union (beliefs and kept counts: hypothesis 0). Only the belief is sequential (a ``lax.scan`` of :func:`belief_step`);
    the predictions, which need nothing from the next step, run for all steps at once."""
    hypotheses = games.rewards.ndim == 4  # (G, S, 3, K)
    n_games = games.rewards.shape[0]
    n_scan = n_games - n_steps
    past_r, past_o, ok = games.rewards[:n_scan], games.observed[:n_scan], window_ok[:n_scan]
    now_r, now_b = games.rewards[n_steps:], games.bounds[n_steps:]
    out = {}
    for name, (rows, betas) in model_specs(settings, specs).items():
        n_comp = rows.shape[0] * betas.shape[0]
        init = jnp.full((n_comp,), -jnp.log(float(n_comp)))

        def update(log_b, past, rows=rows, betas=betas):
            log_b = belief_step(log_b, past, settings, rows, betas)
            return log_b, log_b

        def predict(log_b, rewards, bounds, rows=rows, betas=betas):
            return predicted_boxes(log_b, (rewards, bounds), settings, rows, betas)

        if not hypotheses:
            _, log_bs = jax.lax.scan(update, init, (past_r, past_o, ok))
            out[name] = jax.vmap(predict)(log_bs, now_r, now_b)
            continue
        n_hyp = games.rewards.shape[1]
        # (steps, S, C): one belief per hypothesis, all updated on the same windows
        _, log_bs = jax.lax.scan(
            lambda lb, xs: jax.vmap(update, in_axes=(0, (0, 0, None)))(lb, xs),
            jnp.broadcast_to(init, (n_hyp, n_comp)),
            (past_r, past_o, ok),
        )
        box, b, k = jax.vmap(jax.vmap(predict, in_axes=(0, 0, None)))(log_bs, now_r, now_b)
        union = bl.hull(jnp.moveaxis(box, 1, -2))  # (steps, S, J, 4) -> (steps, J, 4)
        out[name] = (union, b[:, 0], k[:, 0])
    return out


GAME_ROWS = {GameRow.LEADER: LEADER, GameRow.FOLLOWER: FOLLOWER, GameRow.ISOLATED: ISOLATED}
# the traced arrays of belief_settings holding each MonitorSettings field of betas
_BETA_ARRAYS = {"betas": "betas", "lambda_only_beta": "lambda_beta"}


def model_specs(settings, specs: tuple[MonitorSpec, ...] | None = None) -> dict:
    """Each belief monitor's game rows and beta set: monitor -> (rows (R,) int32, betas
    (B,) float32); ``settings`` as :func:`belief_settings` gives them, ``specs`` the
    belief monitors (default: every registered one; a compiled caller passes them as a
    static argument, so that a monitor registered later is traced too)."""
    out = {}
    for spec in monitor_specs(MonitorKind.BELIEF) if specs is None else specs:
        rows = jnp.asarray(tuple(GAME_ROWS[r] for r in spec.rows))
        if isinstance(spec.betas, tuple):
            betas = jnp.asarray(spec.betas, jnp.float32)
        else:
            betas = settings[_BETA_ARRAYS[spec.betas]]
        out[spec.name] = (rows, betas)
    return out


def belief_settings(settings: MonitorSettings) -> dict:
    """The belief's and the pruning's settings as JAX scalars and arrays (traced values)."""
    return {
        "betas": jnp.asarray(settings.betas, jnp.float32),
        "lambda_beta": jnp.asarray([settings.lambda_only_beta], jnp.float32),
        "epsilon": jnp.float32(settings.epsilon),
        "cumulative": jnp.bool_(settings.prune_cumulative),
        "mass": jnp.float32(settings.cumulative_mass),
        "mixing_weight": jnp.float32(settings.mixing_weight),
        "mix_previous": jnp.bool_(settings.mix_previous),
        "full_box": jnp.asarray(settings.full_box, jnp.float32),
    }


# ------------------------------------------------------------------------------ the trace


def _least_conservative(accel, yaw_rate, sub_steps, full_box) -> np.ndarray:
    """(S, J, 4) the min/max of the driver's controls (S, H + 1) at the frames of each
    sub-horizon (``sub_steps``: first and last sample), clipped to the full box; an axis
    with no finite value gets the full box's range."""
    a = np.asarray(accel, dtype=np.float64)
    w = np.asarray(yaw_rate, dtype=np.float64)
    out = np.tile(np.asarray(full_box, dtype=np.float64), (a.shape[0], len(sub_steps), 1))
    with np.errstate(invalid="ignore"):
        for k, (lo, hi) in enumerate(sub_steps):
            for j, values in ((0, a[:, lo : hi + 1]), (2, w[:, lo : hi + 1])):
                ok = np.isfinite(values).any(axis=1)
                out[ok, k, j] = np.nanmin(values[ok], axis=1)
                out[ok, k, j + 1] = np.nanmax(values[ok], axis=1)
    return _clip_to(out, full_box)


def _clip_to(boxes: np.ndarray, full_box: np.ndarray) -> np.ndarray:
    """(..., 4) boxes cut to the full box (each bound within its own axis's range)."""
    lo = np.array([full_box[0], full_box[0], full_box[2], full_box[2]])
    hi = np.array([full_box[1], full_box[1], full_box[3], full_box[3]])
    return np.clip(boxes, lo, hi)


def monitor_trace(
    traj: PairTrajectory,
    model: Model,
    settings: MonitorSettings,
    monitors: tuple[str, ...],
    oracle_controls: tuple[np.ndarray, np.ndarray] | None = None,
) -> MonitorTrace:
    """Every requested monitor's human box at every replay step of one interaction.

    Args:
      traj: the interaction's frames (F of them) at ``traj.frame_period_s``.
      model: the game's model built for ``traj.frame_period_s``
        (``adapters.cached_human_model``).
      settings: the monitors' settings (``adapters.monitor_settings``).
      monitors: names of registered monitors (``vocab.monitor_names``).
      oracle_controls: the driver's acceleration (m/s^2) and yaw rate (rad/s) at frames
        i, ..., i + H of every step i, each (S, H + 1), estimated from frames <= i + H
        (``interaction.kinematics.horizon_controls``, via ``adapters.oracle_controls``);
        needed for an oracle (``least_conservative``) only.
    Returns:
      A :class:`MonitorTrace` over the S = max(0, F - 2H) steps of
      :func:`replay_frames`, H = round(settings.horizon_s / frame_period_s): each
      monitor's boxes per sub-horizon (S, J, 4) and their hull over T (S, 4). Beliefs
      are the posterior after each step's update, role-major over roles x betas (None
      for every monitor but a belief one, which also have ``n_kept`` None).
    """
    known = monitor_names()
    unknown = [m for m in monitors if m not in known]
    if unknown:
        raise ValueError(f"unknown monitor(s) {unknown!r} (known: {', '.join(known)})")
    specs = {m: monitor_spec(m) for m in monitors}
    dt = traj.frame_period_s
    n_steps = horizon_steps(settings.horizon_s, dt)
    frames = replay_frames(traj.n_frames, n_steps)
    n = len(frames)
    boundaries = sub_horizon_boundaries(settings)
    n_sub = boundaries.size - 1
    # static: one compiled game program per sub-horizon split
    candidate_steps = sub_horizon_steps(boundaries, n_steps, dt)
    full_box = np.asarray(settings.full_box, dtype=np.float64)
    labels = belief_labels(settings)
    sub_boxes: dict[str, np.ndarray] = {}
    beliefs: dict[str, np.ndarray | None] = {}
    kept: dict[str, np.ndarray | None] = {}
    out_labels: dict[str, list[str]] = {}
    wanted_models = [m for m in monitors if specs[m].kind == MonitorKind.BELIEF]
    results = None
    if wanted_models and n > 0:
        frame, window_ok = frames_of(traj, settings, n_steps)
        # frames are padded to few lengths (the scans' shapes); only the real games run
        games = _all_games(
            frame,
            traj.n_frames - n_steps,
            model,
            n_steps,
            settings.n_circles,
            settings.safety_stride,
            candidate_steps,
        )
        results = _beliefs(
            games,
            window_ok,
            belief_settings(settings),
            n_steps=n_steps,
            specs=monitor_specs(MonitorKind.BELIEF),
        )
        results = jax.device_get(results)
    for m in monitors:
        kind = specs[m].kind
        if kind == MonitorKind.FULL:
            sub_boxes[m] = np.tile(full_box, (n, n_sub, 1))
            beliefs[m], kept[m], out_labels[m] = None, None, []
        elif kind == MonitorKind.BOXES:
            given = np.asarray(specs[m].boxes(traj, frames, boundaries, settings), np.float64)
            if given.shape != (n, n_sub, 4):
                raise ValueError(
                    f"monitor {m!r}: boxes must be ({n}, {n_sub}, 4), got {given.shape}"
                )
            sub_boxes[m] = _clip_to(given, full_box)
            beliefs[m], kept[m], out_labels[m] = None, None, []
        elif kind == MonitorKind.ORACLE:
            if oracle_controls is None:
                raise ValueError(f"{m} needs oracle_controls (S, H + 1) each")
            accel, yaw_rate = (np.asarray(c, dtype=np.float64) for c in oracle_controls)
            if accel.shape != (n, n_steps + 1) or yaw_rate.shape != accel.shape:
                raise ValueError(
                    f"oracle_controls must be ({n}, {n_steps + 1}) each, got "
                    f"{accel.shape} and {yaw_rate.shape}"
                )
            sub_boxes[m] = _least_conservative(
                accel, yaw_rate, sub_horizon_steps(boundaries, n_steps + 1, dt), full_box
            )
            beliefs[m], kept[m], out_labels[m] = None, None, []
        else:
            out_labels[m] = labels[m]
            if results is None:
                sub_boxes[m] = np.zeros((0, n_sub, 4))
                beliefs[m] = np.zeros((0, len(labels[m])))
                kept[m] = np.zeros((0,), dtype=np.int64)
            else:
                box, b, k = results[m]
                # float32 in the model: clip in float64 so that 0.6 stays <= 0.6
                sub_boxes[m] = _clip_to(np.asarray(box[:n], dtype=np.float64), full_box)
                beliefs[m] = np.asarray(b[:n], dtype=np.float64)
                kept[m] = np.asarray(k[:n], dtype=np.int64)
    # the box over T: the hull of the sub-horizons' boxes (one sub-horizon: that box)
    boxes = {m: _hull(v) for m, v in sub_boxes.items()}
    return MonitorTrace(
        frames=frames,
        boxes=boxes,
        beliefs=beliefs,
        n_kept=kept,
        belief_labels=out_labels,
        sub_boxes=sub_boxes,
        boundaries_s=boundaries,
    )


def _hull(boxes: np.ndarray) -> np.ndarray:
    """(S, 4) float64 hull over the sub-horizons of (S, J, 4) boxes (numpy, exact)."""
    return np.stack(
        [
            boxes[..., 0].min(axis=-1, initial=np.inf),
            boxes[..., 1].max(axis=-1, initial=-np.inf),
            boxes[..., 2].min(axis=-1, initial=np.inf),
            boxes[..., 3].max(axis=-1, initial=-np.inf),
        ],
        axis=-1,
    )
