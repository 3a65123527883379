"""Closed-loop simulation cost: one interaction through all four monitors, and the full
set of tables.

    python benchmarks/bench_simulate.py [--config FILE] [--bank DIR] [--tables]

Uses configs/simulation.toml and its bank (out/simulation/bank, built if absent). Prints
the seconds of one roundabout interaction (modeled human, simulation.duration_s) under each of
full, bayes, lambda_only and beta_no_game, cold (JAX compiling) and warm. With
``--tables``: the whole recipe pipelines/simulation.toml into a fresh folder under
benchmarks/_work/, timed (targets: <= 10 s per interaction, <= 30 min for the tables).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
from pathlib import Path

from bayesbrt_cli.config import load_config
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.simulate import human_type, make_scene, run_interaction
from bayesbrt_cli.stages.build_bank import build_bank

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "benchmarks" / "_work"
MONITORS = ("full", "bayes", "lambda_only", "beta_no_game")


def one_interaction(cfg, bank) -> float:
    scene = make_scene("roundabout", cfg.simulation, 0)
    human = human_type("modeled", cfg.simulation)
    t0 = time.perf_counter()
    for m in MONITORS:
        run_interaction(scene, human, m, bank, cfg, (0, 0))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "simulation.toml")
    ap.add_argument("--bank", type=Path, default=REPO / "out" / "simulation" / "bank")
    ap.add_argument("--tables", action="store_true")
    args = ap.parse_args()
    cfg = load_config(args.config)
    if not (args.bank / "manifest.json").exists():
        build_bank(cfg, args.bank, progress=True)
    bank = load_bank(args.bank, cfg)
    print(
        f"machine: {platform.platform()}, {os.cpu_count()} cpus, python {platform.python_version()}"
    )
    cold = one_interaction(cfg, bank)
    warm = min(one_interaction(cfg, bank) for _ in range(2))
    steps = round(cfg.simulation.duration_s / cfg.ingest.frame_period_s)
    print(
        f"one interaction, {len(MONITORS)} monitors x {steps} steps: cold {cold:.1f} s, warm {warm:.1f} s "
        f"({1000 * warm / (len(MONITORS) * steps):.1f} ms per closed-loop step)"
    )
    if args.tables:
        from bayesbrt_cli.stages.simulate import run_study

        out = WORK / "simulation_tables"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        run_study(REPO / "pipelines" / "simulation.toml", out=out, progress=False)
        print(
            f"tables (pipelines/simulation.toml, fresh): {(time.perf_counter() - t0) / 60:.1f} min"
        )


if __name__ == "__main__":
    main()
