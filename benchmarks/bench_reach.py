"""Time per BRT of our solver on the grid FACTS.md used for hj_reachability 0.7.0.

    python benchmarks/bench_reach.py [--batch 1]

Problem (FACTS.md): the relative dynamics, human box a in [-4, 2] m/s^2, w in [-0.6, 0.6]
rad/s, T = 2 s, grid 21 x 21 x 15 x 9 x 9 over px in [-20, 20], py in [-10, 10] m,
psi periodic, speeds [0, 15] m/s, float32. hj_reachability's highest-accuracy setting
(WENO5, TVD-RK3, global LF) took 172 s per BRT on a 2-core machine of this kind (measured
before this project existed; the cross-check run against it is not in this file yet).
Each configuration is timed twice: the first run includes compilation.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import numpy as np

from bayesbrt_cli.reach.brt import solve_relative_brts
from bayesbrt_cli.reach.dynamics import RelativeDynamics
from bayesbrt_cli.reach.grid import relative_grid
from bayesbrt_cli.reach.solver import SolverSettings

HJ_REACHABILITY_S = 172.0  # FACTS.md, same grid and horizon


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch", type=int, default=1, help="boxes solved together")
    args = parser.parse_args()
    grid = relative_grid(20.0, 10.0, 15.0, (21, 21, 15, 9, 9))
    dyn = RelativeDynamics(v_max_mps=15.0)
    full = (-4.0, 2.0, -0.6, 0.6)
    boxes = np.array([full] * args.batch)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} {jax.devices()}; grid {grid.shape} ({grid.size:,} points), batch {args.batch}"
    )
    print(
        "| scheme | integrator | steps | compile+run s | s per BRT | point-stage updates/s | vs hj_reachability |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for scheme, integrator in (
        ("first_order", "euler"),
        ("first_order", "rk2"),
        ("eno2", "rk2"),
        ("eno2", "rk3"),
    ):
        settings = SolverSettings(scheme=scheme, integrator=integrator)
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            values, info = solve_relative_brts(grid, dyn, boxes, full, 2.0, settings=settings)
            values.block_until_ready()
            times.append(time.perf_counter() - t0)
        per = times[1] / args.batch
        stages = {"euler": 1, "rk2": 2, "rk3": 3}[integrator]
        rate = grid.size * info["n_steps"] * stages / per
        print(
            f"| {scheme} | {integrator} | {info['n_steps']} | {times[0]:.2f} | {per:.2f} | {rate:.3g} | {HJ_REACHABILITY_S / per:.0f}x |"
        )


if __name__ == "__main__":
    main()
