"""Accuracy of each scheme against the reference, per preset: what `build-bank` calibrates.

    python benchmarks/bench_accuracy.py [--preset configs/demo.toml] [--schemes ...]
        [--psi-factor 2] [--coverage 0.995]

For the preset's grid and its full human box: the reference is WENO5 + TVD-RK3 on the same
grid with psi refined ``--psi-factor`` times (cached under benchmarks/_work/accuracy/, keyed
by the grid); each scheme is solved on the preset's grid and compared at the reference's
nodes (bayesbrt_cli/reach/calibrate.py): sign agreement of V, raw BRT volume error, the
false-safe share (reference-BRT nodes the scheme calls safe), the calibrated level delta
(99.5 % coverage) and the volume {V <= delta} over-approximates the reference by, then
the same at the level field that ``build-bank`` fits (reach/levels.py; 2.5 m rings if the
preset sets none).
Prints one Markdown table (paste into RESULTS.md) and the machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from bayesbrt_cli.adapters import reach_problem
from bayesbrt_cli.config import load_config
from bayesbrt_cli.formats.bank import SOLVER_REVISION
from bayesbrt_cli.reach.brt import solve_relative_brts
from bayesbrt_cli.reach.calibrate import accuracy_against_reference
from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.solver import SolverSettings

WORK = Path(__file__).resolve().parent / "_work" / "accuracy"
SCHEMES = ("first_order:euler", "eno2:rk2", "weno5:rk3")


def _solve(grid, dyn, feet, r, scheme: str, integrator: str) -> tuple[np.ndarray, float]:
    t0 = time.perf_counter()
    values, _ = solve_relative_brts(
        grid, dyn, np.array([r.full_box]), r.full_box, r.horizon_s, feet,
        SolverSettings(scheme=scheme, integrator=integrator, cfl=r.cfl),
    )  # fmt: skip
    values = np.asarray(values)[0]
    return values, time.perf_counter() - t0


def _field_over_approximation(values, grid, reference, ref_grid, r, coverage) -> float:
    """Over-approximation at the level field ``build-bank`` would fit to this entry alone
    (:func:`~bayesbrt_cli.reach.levels.fit_level_field`, the preset's ring width and bin
    coverage)."""
    from bayesbrt_cli.reach.calibrate import values_at_reference_nodes
    from bayesbrt_cli.reach.levels import fit_level_field

    coarse = values_at_reference_nodes(values, grid, ref_grid)
    ring_m = r.level_field_ring_m or 2.5
    _, report = fit_level_field(
        [coarse], [reference.ravel() <= 0], ref_grid, grid, ring_m, coverage,
        r.level_field_bin_coverage,
    )  # fmt: skip
    return report[0]["over_approximation"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="configs/demo.toml")
    parser.add_argument("--schemes", nargs="+", default=list(SCHEMES), help="scheme:integrator")
    parser.add_argument("--psi-factor", type=int, default=2)
    parser.add_argument("--coverage", type=float, default=0.995)
    args = parser.parse_args()

    cfg = load_config(args.preset)
    r = cfg.reach
    problem = reach_problem(cfg)
    grid, dyn, feet = problem.grid, problem.dynamics, problem.footprints
    shape = list(grid.shape)
    shape[2] *= args.psi_factor
    ref_grid = Grid(grid.lo, grid.hi, tuple(shape), grid.periodic)
    key = hashlib.sha256(
        json.dumps(
            [
                list(ref_grid.shape),
                list(ref_grid.lo),
                list(ref_grid.hi),
                r.horizon_s,
                list(r.full_box),
                r.cfl,
                cfg.section_hash("vehicle"),
                SOLVER_REVISION,
            ]
        ).encode()
    ).hexdigest()[:12]
    WORK.mkdir(parents=True, exist_ok=True)
    cached = WORK / f"reference_{key}.npy"
    if cached.is_file():
        reference, ref_seconds = np.load(cached), float("nan")
    else:
        reference, ref_seconds = _solve(ref_grid, dyn, feet, r, "weno5", "rk3")
        np.save(cached, reference.astype(np.float32))
    print(
        f"# {args.preset}: grid {'x'.join(map(str, grid.shape))}, T = {r.horizon_s} s, full box "
        f"{r.full_box}; reference WENO5 + RK3 on {'x'.join(map(str, ref_grid.shape))} "
        f"({ref_seconds:.1f} s; nan: cached)"
    )
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        "| scheme | s per BRT | sign agreement | volume error | false-safe share | delta (m) "
        "| over-approximation at delta | at the level field |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for spec in args.schemes:
        scheme, integrator = spec.split(":")
        _solve(grid, dyn, feet, r, scheme, integrator)  # compile
        values, seconds = _solve(grid, dyn, feet, r, scheme, integrator)
        acc = accuracy_against_reference(values, grid, reference, ref_grid, args.coverage)
        field = _field_over_approximation(values, grid, reference, ref_grid, r, args.coverage)
        print(
            f"| {scheme} + {integrator} | {seconds:.1f} | {acc['sign_agreement']:.2%} | "
            f"{acc['volume_error']:+.1%} | {acc['false_safe_share']:.1%} | {acc['delta']:.2f} | "
            f"{acc['over_approximation']:+.0%} | {field:+.1%} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
