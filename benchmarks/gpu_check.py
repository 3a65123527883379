"""The GPU check: the same BRTs on the GPU and on the CPU, in one process.

Solves (1) a batch of the demo bank's boxes (configs/demo.toml) and (2) one box on the
paper grid (configs/paper.toml, 41 x 41 x 24 x 12 x 12) on the first GPU and on the CPU,
each compiled and then timed (the second call), and prints per case: seconds per BRT on
each device, the sign agreement of V (the share of nodes on the same side of 0: the BRT
itself), and the largest |V_gpu - V_cpu| in metres. Exit 1 if there is no GPU or a sign
agreement is below 99.9 %. Run it through benchmarks/gpu_check.sh.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from bayesbrt_cli.adapters import reach_problem
from bayesbrt_cli.config import load_config
from bayesbrt_cli.reach.brt import solve_relative_brts
from bayesbrt_cli.reach.query import lattice_boxes

REPO = Path(__file__).resolve().parents[1]


def solve_on(device, cfg, boxes) -> tuple[np.ndarray, float]:
    """(values (B, *grid), seconds per BRT of the second, compiled call) on ``device``."""
    p = reach_problem(cfg)
    grid, dyn, feet, settings, dtype = p.grid, p.dynamics, p.footprints, p.settings, p.dtype
    with jax.default_device(device):
        run = lambda: solve_relative_brts(  # noqa: E731
            grid, dyn, boxes, cfg.reach.full_box, cfg.reach.horizon_s, feet, settings, dtype=dtype
        )
        jax.block_until_ready(run()[0])  # compile
        t0 = time.perf_counter()
        values, _ = run()
        values = np.asarray(jax.block_until_ready(values))
    return values, (time.perf_counter() - t0) / len(boxes)


def compare(name: str, cfg, boxes, gpu, cpu) -> dict:
    v_gpu, s_gpu = solve_on(gpu, cfg, boxes)
    v_cpu, s_cpu = solve_on(cpu, cfg, boxes)
    result = {
        "case": name,
        "grid": list(v_cpu.shape[1:]),
        "brts": len(boxes),
        "gpu_s_per_brt": round(s_gpu, 3),
        "cpu_s_per_brt": round(s_cpu, 3),
        "speed_up": round(s_cpu / s_gpu, 2),
        "sign_agreement": float(np.mean((v_gpu <= 0) == (v_cpu <= 0))),
        "max_abs_difference_m": float(np.max(np.abs(v_gpu - v_cpu))),
    }
    print(json.dumps(result), flush=True)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-boxes", type=int, default=8, help="demo-bank boxes in the batch")
    parser.add_argument("--skip-paper", action="store_true", help="only the demo grid")
    parser.add_argument(
        "--dry-run", action="store_true", help="the CPU against itself (checks the script)"
    )
    args = parser.parse_args()
    try:
        gpu = jax.devices("cpu" if args.dry_run else "gpu")[0]
    except RuntimeError as err:
        print(f"gpu_check: no GPU visible to JAX ({err}); devices: {jax.devices()}")
        return 1
    cpu = jax.devices("cpu")[0]
    print(f"gpu_check: {gpu.device_kind} against {cpu}; jax {jax.__version__}", flush=True)
    demo = load_config(REPO / "configs" / "demo.toml")
    boxes = lattice_boxes(demo.reach.a_h_levels_mps2, demo.reach.w_h_levels_radps)
    results = [compare("demo", demo, boxes[: args.demo_boxes], gpu, cpu)]
    if not args.skip_paper:
        paper = load_config(REPO / "configs" / "paper.toml")
        paper = dataclasses.replace(paper, reach=dataclasses.replace(paper.reach, dtype="float32"))
        results.append(
            compare("paper grid, full box", paper, np.array([paper.reach.full_box]), gpu, cpu)
        )
    return 0 if all(r["sign_agreement"] >= 0.999 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
