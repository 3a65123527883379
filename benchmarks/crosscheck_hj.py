"""Cross-check of our BRT solver against hj_reachability 0.7.0 on a small 5-D grid.

    pip install -e '.[hj]'      # the optional dependency group (hj-reachability 0.7.0)
    python benchmarks/crosscheck_hj.py [--shape 17 17 12 7 7]

The same problem (relative dynamics, footprint target, full human box, T = 2 s) solved by
hj_reachability at its highest accuracy ("very_high": WENO5, TVD-RK3, its own
Lax-Friedrichs dissipation from the partial-derivative bounds below) and by ours (every
scheme); ours is interpolated at hj_reachability's nodes. Reports sign agreement of V, the
BRT volume difference and the speed ratio (each solver's second run, after compilation).
"""

from __future__ import annotations

import argparse
import math
import time

import hj_reachability as hj
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.reach.brt import Footprints, solve_relative_brts
from bayesbrt_cli.reach.dynamics import RelativeDynamics, state_derivative
from bayesbrt_cli.reach.grid import relative_grid
from bayesbrt_cli.reach.query import interpolate
from bayesbrt_cli.reach.solver import SolverSettings
from bayesbrt_cli.reach.target import box_signed_distance

FULL = (-4.0, 3.0, -0.6, 0.6)


class RelativeDynamicsHJ(hj.Dynamics):
    """The paper's relative dynamics for hj_reachability: robot [aR, beta] maximises,
    human [aH, wH] minimises; speeds saturate at [0, v_max]."""

    def __init__(self, dyn: RelativeDynamics):
        self.dyn = dyn
        control = hj.sets.Box(
            jnp.array([dyn.a_r_lo, -dyn.beta_max_rad]), jnp.array([dyn.a_r_hi, dyn.beta_max_rad])
        )
        disturbance = hj.sets.Box(jnp.array([FULL[0], FULL[2]]), jnp.array([FULL[1], FULL[3]]))
        super().__init__("max", "min", control, disturbance)

    def __call__(self, state, control, disturbance, time):
        return state_derivative(
            tuple(state), control[0], control[1], disturbance[0], disturbance[1], self.dyn
        )

    def optimal_control_and_disturbance(self, state, time, grad_value):
        d = self.dyn
        px, py, psi, vr, vh = state
        p1, p2, p3, p4, p5 = grad_value
        a = vr / d.lr_m * (p1 * py - p2 * px - p3) - vr * p2
        b = -vr * p1
        phi = jnp.arctan2(a, b)
        beta = jnp.where(jnp.abs(phi) <= d.beta_max_rad, phi, jnp.sign(a) * d.beta_max_rad)
        a_r = jnp.where(p4 >= 0, d.a_r_hi, d.a_r_lo)
        a_h = jnp.where(p5 >= 0, FULL[0], FULL[1])
        w_h = jnp.where(p3 >= 0, FULL[2], FULL[3])
        return jnp.array([a_r, beta]), jnp.array([a_h, w_h])

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        d = self.dyn
        px, py, psi, vr, vh = state
        sb = math.sin(d.beta_max_rad)
        return jnp.array(
            [
                vr * jnp.sqrt(1.0 + (py / d.lr_m) ** 2) + vh * jnp.abs(jnp.cos(psi)),
                vr * sb * jnp.abs(px / d.lr_m + 1.0) + vh * jnp.abs(jnp.sin(psi)),
                0.6 + vr / d.lr_m * sb,
                max(abs(d.a_r_lo), abs(d.a_r_hi)),
                4.0,
            ]
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--shape", type=int, nargs=5, default=[17, 17, 12, 7, 7])
    args = parser.parse_args()
    shape = tuple(args.shape)
    dyn = RelativeDynamics(v_max_mps=14.0)
    lo = np.array([-20.0, -20.0, -math.pi, 0.0, 0.0])
    hi = np.array([20.0, 20.0, math.pi, 14.0, 14.0])
    hj_grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(lo, hi), shape, periodic_dims=2
    )
    states = np.asarray(hj_grid.states)
    target = box_signed_distance(states[..., 0], states[..., 1], states[..., 2], 4.6, 1.8, 4.6, 1.8)
    settings = hj.SolverSettings.with_accuracy(
        "very_high", value_postprocessor=lambda t, v: jnp.minimum(v, target)
    )
    hj_dyn = RelativeDynamicsHJ(dyn)
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        hj_values = hj.step(settings, hj_dyn, hj_grid, 0.0, target, -2.0, progress_bar=False)
        hj_values = np.asarray(hj_values.block_until_ready())
        times.append(time.perf_counter() - t0)
    hj_s = times[1]
    ours_grid = relative_grid(20.0, 20.0, 14.0, shape)
    print(
        f"grid {shape} ({int(np.prod(shape)):,} points); hj_reachability very_high: {hj_s:.1f} s, BRT share {float((hj_values <= 0).mean()):.4f}"
    )
    print("| our scheme | s per BRT | speed ratio | sign agreement | BRT volume difference |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for scheme, integrator in (("first_order", "euler"), ("eno2", "rk2"), ("weno5", "rk3")):
        run = []
        for _ in range(2):
            t0 = time.perf_counter()
            ours, _ = solve_relative_brts(
                ours_grid,
                dyn,
                np.array([FULL]),
                FULL,
                2.0,
                Footprints(),
                SolverSettings(scheme=scheme, integrator=integrator),
            )
            ours = np.asarray(ours)[0]
            run.append(time.perf_counter() - t0)
        at_hj = interpolate(ours, ours_grid, states.reshape(-1, 5)).reshape(hj_values.shape)
        agree = float(((at_hj <= 0) == (hj_values <= 0)).mean())
        vol = float(((at_hj <= 0).sum() - (hj_values <= 0).sum()) / max((hj_values <= 0).sum(), 1))
        print(
            f"| {scheme} + {integrator} | {run[1]:.2f} | {hj_s / run[1]:.0f}x | {agree:.4f} | {vol:+.1%} |"
        )


if __name__ == "__main__":
    main()
