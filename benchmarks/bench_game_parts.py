"""Where one game's time goes: its parts timed apart, on one core.

    XLA_FLAGS="--xla_force_host_platform_device_count=1 --xla_cpu_multi_thread_eigen=false" \\
        taskset -c 0 .venv/bin/python benchmarks/bench_game_parts.py [--batch 4] [--repeat 30]

The game (``human.game.game``) at ``--batch`` frames of one synthetic crossing
(``bench_monitor.synthetic_pair``), vmapped as replay batches them inside ``lax.map``
(``--batch 1``: one game alone and not vmapped, as one monitor step computes it).
Parts: the candidates' control profiles, the human's and the robot's rollouts, the
leader's safety matrix (human x robot candidates), the human's own rewards along one
route, and the whole game.
Each part is compiled on its own, so the parts need not add up to the whole (XLA fuses
across them there). Medians and minima of ``--repeat`` calls, in ms per game.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_monitor import synthetic_pair

from bayesbrt_cli.adapters import cached_human_model, horizon_steps, monitor_settings
from bayesbrt_cli.config import Config
from bayesbrt_cli.human.choice import bicycle_rollout, circle_cover, unicycle_rollout
from bayesbrt_cli.human.game import game, human_candidates, robot_candidates
from bayesbrt_cli.human.monitors import frames_of
from bayesbrt_cli.human.reward import own_rewards, pairwise_safety


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4, help="games evaluated together")
    parser.add_argument("--repeat", type=int, default=30, help="timed calls per part")
    args = parser.parse_args()

    cfg = Config()
    n_steps = horizon_steps(cfg, 0.1)
    model, settings = cached_human_model(cfg, 0.1), monitor_settings(cfg)
    frames, _ = frames_of(synthetic_pair(80, np.random.default_rng(0)), settings, n_steps)
    batch = jax.tree.map(lambda a: jnp.asarray(a[n_steps : n_steps + args.batch]), frames)
    n, stride = settings.n_circles, settings.safety_stride

    def human_rollouts(f):
        u = human_candidates(f, model, n_steps)
        x = jax.vmap(unicycle_rollout, in_axes=(None, 0, None, None))(
            f.human_state, u, model.dt, model.v_max
        )
        return x, u

    def robot_rollouts(f):
        u = robot_candidates(f, model, n_steps)
        return jax.vmap(bicycle_rollout, in_axes=(None, 0, None, None, None, None))(
            f.robot_state, u, model.dt, model.v_max, model.lr, model.lf
        )[0]

    def safety(xh, xr, f):
        hc = circle_cover(f.human_size[0], f.human_size[1], n)
        rc = circle_cover(f.robot_size[0], f.robot_size[1], n)
        return pairwise_safety(xh, hc, xr, rc, model.human_reward, model.dt, stride)

    def own(xh, uh, f):
        return own_rewards(
            f.human_state[:2],
            xh,
            uh[..., 0],
            uh[..., 1],
            f.human_control[0],
            f.human_path,
            model.human_reward,
            model.dt,
        )

    xh, uh = jax.vmap(human_rollouts)(batch)
    xr = jax.vmap(robot_rollouts)(batch)
    parts = [
        (
            "candidates' profiles",
            lambda f: (human_candidates(f, model, n_steps), robot_candidates(f, model, n_steps)),
            (batch,),
        ),
        ("human rollouts", human_rollouts, (batch,)),
        ("robot rollouts", robot_rollouts, (batch,)),
        (f"safety matrix {xh.shape[1]} x {xr.shape[1]}", safety, (xh, xr, batch)),
        ("human's own rewards, one route", own, (xh, uh, batch)),
        ("whole game", lambda f: game(f, model, n_steps, n, stride), (batch,)),
    ]
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus visible, "
        f"jax {jax.__version__}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; "
        f"{args.batch} games per call, {args.repeat} calls"
    )
    for name, fn, fn_args in parts:
        if args.batch == 1:  # one game, no batch axis
            fn_args = jax.tree.map(lambda a: a[0], fn_args)
        compiled = jax.jit(fn if args.batch == 1 else jax.vmap(fn))
        jax.block_until_ready(compiled(*fn_args))
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*fn_args))
            times.append(time.perf_counter() - t0)
        per_game = np.asarray(times) / args.batch * 1e3
        print(f"{name}: {np.median(per_game):.3f} ms per game median, {per_game.min():.3f} min")


if __name__ == "__main__":
    main()
