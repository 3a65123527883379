"""Synthetic humans simulated from the model itself, in a two-car crossing scene (tests and
benchmarks). Pure numpy/JAX, no I/O.

The robot drives along +x on y = 0, the human along +y on x = 0; both start ``start_m``
before the crossing. Every ``replan_steps`` frames the human samples a candidate from its
choice set, P ~ exp(beta R) under the follower or leader model, and executes its first
``replan_steps`` controls (a plan centred on the current controls starts with them, so
executing one control per frame would never change them). The robot either executes its
fixed ``robot_plan`` (the human follows it) or best-responds to the human's sampled plan
(the human leads). A ``distracted`` human holds constant controls whatever happens.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.adapters import human_model
from bayesbrt_cli.human.game import (
    FOLLOWER,
    LEADER,
    Frame,
    game,
    horizon_steps,
    human_candidates,
    robot_candidates,
)
from bayesbrt_cli.human.paths import local_paths
from bayesbrt_cli.simulate.loop import bicycle_step, unicycle_step

__all__ = [
    "crossing_paths",
    "one_game",
    "simulate_crossing",
]


def crossing_paths(start_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(robot path, human path), each (2, 2): straight lines through the crossing."""
    far = start_m + 200.0
    return (
        np.array([[-far, 0.0], [far, 0.0]]),
        np.array([[0.0, -far], [0.0, far]]),
    )


@partial(jax.jit, static_argnames=("n_steps", "n_circles", "stride"))
def one_game(frame, model, n_steps, n_circles, stride):
    """The game at one frame with both choice sets: (Game, the human's (K, H, 2) and the
    robot's (Kr, H, 2) candidate controls); compiled once per shape."""
    g = game(frame, model, n_steps, n_circles, stride)
    return g, human_candidates(frame, model, n_steps), robot_candidates(frame, model, n_steps)


def simulate_crossing(
    cfg,
    kind: str,
    beta: float = 20.0,
    n_frames: int = 80,
    seed: int = 0,
    start_m: float = 22.0,
    speed_mps: float = 8.0,
    robot_start_m: float | None = None,
    robot_accel_mps2: float = 0.0,
    replan_steps: int = 5,
    distracted_controls: tuple[float, float] = (0.0, 0.3),
    dt: float = 0.1,
) -> dict:
    """One synthetic interaction: the fields of ``human.monitors.PairTrajectory`` as a dict.

    Args:
      kind: "follower" (robot drives its fixed plan: ``robot_accel_mps2``, straight),
        "leader" (the robot best-responds to the human's plans) or "distracted" (the
        human holds ``distracted_controls`` (a, w); the robot drives its fixed plan).
      beta: the simulated human's rationality.
    """
    h = cfg.human
    n_steps = horizon_steps(h.horizon_s, dt)
    model = human_model(cfg, dt)
    rng = np.random.default_rng(seed)
    robot_path, human_path = crossing_paths(start_m)
    rs = -(start_m if robot_start_m is None else robot_start_m)
    robot = np.array([rs, 0.0, 0.0, speed_mps])
    human = np.array([0.0, -start_m, np.pi / 2, speed_mps])
    r_ctrl, h_ctrl = np.zeros(2), np.zeros(2)
    size = np.array([cfg.vehicle.length_m, cfg.vehicle.width_m], np.float32)
    rec = {k: [] for k in ("r", "rc", "h", "hc")}
    h_plan = r_plan = None
    fixed = np.tile([robot_accel_mps2, 0.0], (n_steps, 1))
    for f in range(n_frames):
        if kind == "distracted":
            h_ctrl = np.asarray(distracted_controls, dtype=np.float64)
        if f % replan_steps == 0 and kind != "distracted":
            frame = Frame(
                human_state=jnp.asarray(human, jnp.float32),
                human_control=jnp.asarray(h_ctrl, jnp.float32),
                human_path=jnp.asarray(
                    local_paths(
                        human_path,
                        human[None, :2],
                        human[None, 2],
                        h.path_points,
                        h.path_back_m,
                        h.path_ahead_m,
                    )[0],
                    jnp.float32,
                ),
                human_size=jnp.asarray(size),
                robot_state=jnp.asarray(robot, jnp.float32),
                robot_control=jnp.asarray(r_ctrl, jnp.float32),
                robot_path=jnp.asarray(
                    local_paths(
                        robot_path,
                        robot[None, :2],
                        robot[None, 2],
                        h.path_points,
                        h.path_back_m,
                        h.path_ahead_m,
                    )[0],
                    jnp.float32,
                ),
                robot_size=jnp.asarray(size),
                robot_plan=jnp.asarray(fixed, jnp.float32),
                observed_states=jnp.zeros((n_steps, 4), jnp.float32),
                observed_controls=jnp.zeros((n_steps, 2), jnp.float32),
            )
            g, uh, ur = jax.device_get(
                one_game(frame, model, n_steps, h.n_circles, h.safety_stride)
            )
            row = LEADER if kind == "leader" else FOLLOWER
            z = beta * np.asarray(g.rewards[row], np.float64)
            p = np.exp(z - z.max())
            k = int(rng.choice(len(p), p=p / p.sum()))
            h_plan = np.asarray(uh[k], np.float64)
            r_plan = np.asarray(ur[g.best_response[k]], np.float64) if kind == "leader" else fixed
        if kind != "distracted":
            j = f % replan_steps
            h_ctrl, r_ctrl = h_plan[j], r_plan[j]
        else:
            r_ctrl = fixed[0]
        rec["r"].append(robot.copy())
        rec["rc"].append(np.array(r_ctrl))
        rec["h"].append(human.copy())
        rec["hc"].append(np.array(h_ctrl))
        human = unicycle_step(human, h_ctrl, dt, cfg.reach.v_max_mps)
        robot = bicycle_step(
            robot, r_ctrl, dt, cfg.reach.v_max_mps, cfg.vehicle.lr_m, cfg.vehicle.lf_m
        )
    r, rc = np.array(rec["r"]), np.array(rec["rc"])
    hs, hc = np.array(rec["h"]), np.array(rec["hc"])
    lr, lf = cfg.vehicle.lr_m, cfg.vehicle.lf_m
    slip = np.arctan(lr / (lr + lf) * np.tan(rc[:, 1]))
    return dict(
        frame_period_s=dt,
        robot_x_m=r[:, 0],
        robot_y_m=r[:, 1],
        robot_psi_rad=r[:, 2],
        robot_speed_mps=r[:, 3],
        robot_accel_mps2=rc[:, 0],
        robot_yaw_rate_radps=r[:, 3] / lr * np.sin(slip),
        robot_steer_rad=rc[:, 1],
        human_x_m=hs[:, 0],
        human_y_m=hs[:, 1],
        human_psi_rad=hs[:, 2],
        human_speed_mps=hs[:, 3],
        human_accel_mps2=hc[:, 0],
        human_yaw_rate_radps=hc[:, 1],
        # the simulated controls are exact, not estimated: both estimates are them
        human_accel_causal_mps2=hc[:, 0],
        human_yaw_rate_causal_radps=hc[:, 1],
        robot_path_xy_m=robot_path,
        human_path_xy_m=human_path,
        robot_length_m=float(size[0]),
        robot_width_m=float(size[1]),
        human_length_m=float(size[0]),
        human_width_m=float(size[1]),
    )
