"""Human model and monitors: one ``bayes`` monitor step, and replay throughput.

1. One step as an online monitor makes it: the game at the present frame (306 human and
   50 robot candidates, rollouts, rewards, the robot's best response to every human
   candidate), the belief update with the observed window scored on the game from T ago
   (kept from then), the marginal, pruning and the bounds. Median of 200 calls.
2. ``monitor_trace`` over a batch of synthetic interactions (lengths 80-160 frames), all
   five monitors: interaction-steps per second, compile time excluded (reported apart).

One core, one XLA thread:

    XLA_FLAGS="--xla_force_host_platform_device_count=1 --xla_cpu_multi_thread_eigen=false" \\
        taskset -c 0 .venv/bin/python benchmarks/bench_monitor.py
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.adapters import (
    cached_human_model,
    configured_monitor_trace,
    horizon_steps,
    monitor_settings,
)
from bayesbrt_cli.config import Config
from bayesbrt_cli.human.game import game
from bayesbrt_cli.human.monitors import (
    PairTrajectory,
    belief_settings,
    frames_of,
    model_specs,
    monitor_step,
)
from bayesbrt_cli.vocab import MONITORS


def synthetic_pair(n_frames: int, rng: np.random.Generator) -> PairTrajectory:
    """Robot along +x, human crossing along +y, random speeds and noisy controls."""
    t = np.arange(n_frames) * 0.1
    z = np.zeros(n_frames)
    vr, vh = rng.uniform(3, 10, 2)
    robot_accel, robot_steer = rng.normal(0, 0.5, n_frames), rng.normal(0, 0.02, n_frames)
    human_x = z + rng.uniform(-3, 3)
    accel, yaw_rate = rng.normal(0, 1.0, n_frames), rng.normal(0, 0.2, n_frames)
    return PairTrajectory(
        frame_period_s=0.1,
        robot_x_m=-vr * 3 + vr * t,
        robot_y_m=z,
        robot_psi_rad=z,
        robot_speed_mps=z + vr,
        robot_accel_mps2=robot_accel,
        robot_yaw_rate_radps=z,
        robot_steer_rad=robot_steer,
        human_x_m=human_x,
        human_y_m=-vh * 3 + vh * t,
        human_psi_rad=z + np.pi / 2,
        human_speed_mps=z + vh,
        human_accel_mps2=accel,
        human_yaw_rate_radps=yaw_rate,
        human_accel_causal_mps2=accel,
        human_yaw_rate_causal_radps=yaw_rate,
        robot_path_xy_m=np.array([[-100.0, 0.0], [100.0, 0.0]]),
        human_path_xy_m=np.array([[0.0, -100.0], [0.0, 100.0]]),
        robot_length_m=4.6,
        robot_width_m=1.8,
        human_length_m=4.6,
        human_width_m=1.8,
    )


def bench_step(cfg: Config) -> float:
    h = cfg.human
    n_steps = horizon_steps(cfg, 0.1)
    traj = synthetic_pair(80, np.random.default_rng(0))
    frames, _ = frames_of(traj, monitor_settings(cfg), n_steps)
    model, settings = cached_human_model(cfg, 0.1), belief_settings(monitor_settings(cfg))
    past_game = jax.jit(lambda f: game(f, model, n_steps, h.n_circles, h.safety_stride))(
        jax.tree.map(lambda a: jnp.asarray(a[0]), frames)
    )

    rows, betas = model_specs(settings)["bayes"]

    @jax.jit
    def step(frame, past, log_b):
        now = game(frame, model, n_steps, h.n_circles, h.safety_stride)
        log_b, (box, _, _) = monitor_step(
            log_b,
            (past.rewards, past.observed, jnp.bool_(True)),
            (now.rewards, now.bounds),
            settings,
            rows,
            betas,
        )
        return log_b, box, now

    frame = jax.tree.map(lambda a: jnp.asarray(a[n_steps]), frames)
    n_comp = rows.shape[0] * betas.shape[0]
    log_b = jnp.full(n_comp, -jnp.log(float(n_comp)))
    jax.block_until_ready(step(frame, past_game, log_b))
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        jax.block_until_ready(step(frame, past_game, log_b))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_trace(cfg: Config, n_interactions: int = 24) -> tuple[float, float, int]:
    rng = np.random.default_rng(1)
    pairs = [synthetic_pair(int(rng.integers(80, 161)), rng) for _ in range(n_interactions)]
    t0 = time.perf_counter()
    for n in (80, 100, 130, 160):  # one per shape bucket: compile outside the timing
        configured_monitor_trace(synthetic_pair(n, rng), cfg, MONITORS)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    steps = sum(len(configured_monitor_trace(p, cfg, MONITORS).frames) for p in pairs)
    return steps / (time.perf_counter() - t0), compile_s, steps


def main() -> None:
    cfg = Config()
    h = cfg.human
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus visible, "
        f"jax {jax.__version__}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )
    print(
        f"choice sets: {h.n_candidates} human x {h.n_robot_candidates} robot candidates, "
        f"H = {horizon_steps(cfg, 0.1)} steps"
    )
    print(
        f"one bayes step (game + update + prediction + pruning + bounds): {bench_step(cfg) * 1e3:.2f} ms median"
    )
    rate, compile_s, steps = bench_trace(cfg)
    print(
        f"monitor_trace, all five monitors: {rate:.0f} interaction-steps/s over {steps} steps (compile {compile_s:.1f} s)"
    )


if __name__ == "__main__":
    main()
