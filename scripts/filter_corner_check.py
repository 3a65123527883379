"""The grid-artefact check of issue 16, as a measurement (not yet a passing test).

From states just outside a bank's calibrated set near the footprints' corners (level <
V <= level + 0.25 m, footprints apart), run the least-restrictive filter for 2 s in 0.1 s
decisions (the study's; ``--decision-s``) against the worst-case human of the full box (the optimal
disturbance for the bank's value gradient), the relative dynamics integrated in 0.01 s
substeps, and count the starts that end in a collision (exact box signed distance <= 0).
The planner would drive at the human at full throttle. ``--min-target`` tests the inside
test on min(V, l) (the true value never exceeds the target l).

    .venv/bin/python scripts/filter_corner_check.py configs/simulation.toml out/simulation/bank
"""

from __future__ import annotations

import argparse
import math

import jax
import numpy as np

from bayesbrt_cli.bank import load_bank
from bayesbrt_cli.config import load_config
from bayesbrt_cli.reach.dynamics import state_derivative
from bayesbrt_cli.reach.query import interpolate, safe_control, value_gradient
from bayesbrt_cli.reach.target import box_signed_distance


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("bank")
    ap.add_argument("--starts", type=int, default=150)
    ap.add_argument("--band", type=float, default=None, help="default simulation.safety_band_m")
    ap.add_argument("--min-target", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--decision-s", type=float, default=0.1, help="how often the filter decides (s)"
    )
    args = ap.parse_args()
    cfg = load_config(args.config)
    bank = load_bank(args.bank, cfg)
    grid, dyn = bank.grid, bank.dynamics
    box = np.asarray(cfg.reach.full_box, float)
    values = bank.values(bank.lookup(box))
    band = cfg.simulation.safety_band_m if args.band is None else args.band
    sizes = (cfg.vehicle.length_m, cfg.vehicle.width_m) * 2
    half_l, half_w = cfg.vehicle.length_m / 2, cfg.vehicle.width_m / 2

    signed_distance = jax.jit(lambda px, py, psi: box_signed_distance(px, py, psi, *sizes))
    derivative = jax.jit(
        lambda x, a_r, beta, a_h, w_h: state_derivative(x, a_r, beta, a_h, w_h, dyn)
    )

    def distance(x) -> float:
        return float(signed_distance(x[0], x[1], x[2]))

    def value(x) -> float:
        v = float(interpolate(values, grid, x[None])[0])
        return min(v, distance(x)) if args.min_target else v

    rng = np.random.default_rng(args.seed)
    starts = collided = 0
    worst = math.inf
    while starts < args.starts:
        corner = rng.choice([-1, 1]) * half_l, rng.choice([-1, 1]) * half_w
        x = np.array(
            [
                corner[0] + rng.uniform(-5, 5),
                corner[1] + rng.uniform(-5, 5),
                rng.uniform(-math.pi, math.pi),
                rng.uniform(0, 12),
                rng.uniform(0, 12),
            ]
        )
        level = float(bank.level.at(grid, x[None])[0])
        if not (level < value(x) <= level + 0.25) or distance(x) <= 0:
            continue
        starts += 1
        hit = False
        substeps = max(1, round(args.decision_s / 0.01))
        for _ in range(round(2.0 / (0.01 * substeps))):
            level = float(bank.level.at(grid, x[None])[0])
            if value(x) <= level + band:
                a_r, steer = safe_control(values, grid, x, dyn)
            else:
                a_r, steer = 3.0, float(np.clip(math.atan2(x[1], x[0]), -0.5, 0.5))
            grad = value_gradient(values, grid, x)
            a_h = box[0] if grad[4] > 0 else box[1]
            w_h = box[2] if grad[2] > 0 else box[3]
            beta = math.atan(dyn.lr_m / (dyn.lr_m + dyn.lf_m) * math.tan(steer))
            for _ in range(substeps):
                x = x + 0.01 * np.asarray(derivative(tuple(x), a_r, beta, a_h, w_h))
                x[2] = (x[2] + math.pi) % (2 * math.pi) - math.pi
                x[3:] = np.clip(x[3:], 0.0, dyn.v_max_mps)
                d = distance(x)
                worst = min(worst, d)
                if d <= 0:
                    hit = True
                    break
            if hit:
                break
        collided += hit
    print(
        f"{collided} of {starts} starts just outside the calibrated set collide "
        f"(band {band:g} m, decisions every {args.decision_s:g} s, min(V, l): "
        f"{args.min_target}); smallest distance {worst:.3f} m"
    )


if __name__ == "__main__":
    main()
