"""The grid-artefact check of issue 16 on a built bank, as a measurement.

From states just outside the bank's calibrated set near the footprints (level < V <= level
+ 0.25 m, footprints 0 < d <= ``--max-distance`` m apart, within 5 m of a corner of the
robot's footprint), run the least-restrictive filter for the BRT's horizon (reach.horizon_s), deciding every
``--decision-s`` (the study's 0.1 s), against the worst-case human of the full box, and
count the starts that end in a collision (bayesbrt_cli/simulate/escape.py; the suite runs
the same check on a small bank in tests/test_simulate.py).

    .venv/bin/python scripts/filter_corner_check.py configs/simulation.toml out/simulation/bank
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from bayesbrt_cli.config import load_config
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.simulate.escape import corner_starts, escape_trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("bank")
    ap.add_argument("--starts", type=int, default=200)
    ap.add_argument("--band", type=float, default=None, help="default simulation.safety_band_m")
    ap.add_argument("--decision-s", type=float, default=0.1, help="how often the filter decides")
    ap.add_argument("--max-distance", type=float, default=1.0, help="footprints at most (m)")
    ap.add_argument("--no-lookahead", action="store_true", help="the filter without look-ahead")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = load_config(args.config)
    bank = load_bank(args.bank, cfg)
    box = np.asarray(cfg.reach.full_box, float)
    values = bank.values(bank.lookup(box))
    band = cfg.simulation.safety_band_m if args.band is None else args.band
    sizes = (cfg.vehicle.length_m, cfg.vehicle.width_m) * 2
    starts = corner_starts(
        values,
        bank.grid,
        bank.level,
        sizes,
        args.starts,
        np.random.default_rng(args.seed),
        max_distance_m=args.max_distance,
    )
    trials = escape_trials(
        values,
        bank.grid,
        bank.level,
        bank.dynamics,
        sizes,
        box,
        starts,
        band,
        decision_s=args.decision_s,
        duration_s=cfg.reach.horizon_s,
        lookahead=not args.no_lookahead,
    )
    worst = float(trials.min_distance_m.min()) if len(starts) else math.nan
    print(
        f"{trials.n_collided} of {len(starts)} starts just outside the calibrated set collide "
        f"(footprints <= {args.max_distance:g} m apart, band {band:g} m, decisions every "
        f"{args.decision_s:g} s, look-ahead {not args.no_lookahead}); smallest distance "
        f"{worst:.3f} m"
    )


if __name__ == "__main__":
    main()
