"""Time per BRT of our solver on the grid FACTS.md used for hj_reachability 0.7.0.

    python benchmarks/bench_reach.py [--batch 1] [--repeat 1] [--roofline]

Problem (FACTS.md): the relative dynamics, human box a in [-4, 2] m/s^2, w in [-0.6, 0.6]
rad/s, T = 2 s, grid 21 x 21 x 15 x 9 x 9 over px in [-20, 20], py in [-10, 10] m,
psi periodic, speeds [0, 15] m/s, float32. hj_reachability's highest-accuracy setting
(WENO5, TVD-RK3, global LF) took 172 s per BRT on a 2-core machine of this kind (measured
before this project existed; the cross-check run against it is not in this file yet).
Each configuration runs once with compilation, then ``--repeat`` more times: the table
gives the best timed run and the range (the machine is shared: compare within one run).

``--roofline`` adds, per scheme, XLA's cost analysis of one stage (flops, bytes accessed)
divided by the measured time per stage, against this machine's peaks measured here: a
large fp32 matmul (FMA units, all cores), a long fused chain of multiply-adds (what XLA's
elementwise code can reach) and a large array copy (streaming memory bandwidth).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.reach.brt import solve_relative_brts
from bayesbrt_cli.reach.dynamics import RelativeDynamics
from bayesbrt_cli.reach.grid import relative_grid
from bayesbrt_cli.reach.solver import SolverSettings

HJ_REACHABILITY_S = 172.0  # FACTS.md, same grid and horizon
CONFIGS = (
    ("first_order", "euler"),
    ("first_order", "rk2"),
    ("eno2", "rk2"),
    ("eno2", "rk3"),
    ("weno5", "rk3"),
)
STAGES = {"euler": 1, "rk2": 2, "rk3": 3}


def _best_of(fn, repeat: int) -> float:
    """Least wall time (s) of ``repeat`` calls of ``fn`` (after one warm-up call)."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def _kernel_bytes(hlo_text: str) -> float:
    """Bytes moved if every kernel of the entry computation read each of its operand
    buffers once and wrote its output once (no reuse across kernels): the streaming
    traffic. XLA's 'bytes accessed' instead counts every shifted read of a buffer inside
    a fused loop, most of which hit the cache."""
    import re

    entry = hlo_text[hlo_text.index("ENTRY") :]
    size = {}
    total = 0.0
    width = {"f32": 4, "f64": 8, "s32": 4, "pred": 1, "u32": 4, "s64": 8}
    for line in entry.splitlines()[1:]:
        m = re.match(r"\s*(?:ROOT )?%(\S+) = (\w+)\[([\d,]*)\]\S* (\S+)\((.*?)\)", line)
        if not m:
            continue
        name, dtype, dims, op, operands = m.groups()
        size[name] = width.get(dtype, 4) * int(np.prod([int(d) for d in dims.split(",") if d]))
        if op in ("parameter", "constant", "bitcast", "get-tuple-element", "tuple"):
            continue
        used = set(re.findall(r"%([\w.\-]+)", operands))
        total += size[name] + sum(size.get(u, 0) for u in used)
    return total


def cpu_description() -> str:
    """CPU model and the vector/matrix extensions that matter here, from /proc/cpuinfo."""
    try:
        info = open("/proc/cpuinfo").read().splitlines()
    except OSError:
        return platform.processor() or "unknown CPU"
    model = next((ln.split(":", 1)[1].strip() for ln in info if ln.startswith("model name")), "?")
    flags = next((ln.split(":", 1)[1].split() for ln in info if ln.startswith("flags")), [])
    wanted = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "amx_tile")
    return f"{model}; flags: {' '.join(f for f in wanted if f in flags)}"


def machine_peaks(repeat: int = 5) -> dict:
    """Measured peaks of this machine in float32: matmul GFLOP/s (4096^3, XLA's dot on all
    cores), fused elementwise GFLOP/s (64 dependent multiply-adds per element of a 4 M
    array, one XLA loop) and streaming GB/s (y = x + 1 over 64 M floats: 512 MB moved)."""
    n = 4096
    a = jnp.asarray(np.random.default_rng(0).normal(size=(n, n)), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    t_mm = _best_of(lambda: matmul(a), repeat)

    def chain(x):
        for k in range(64):
            x = x * (1.0 - 1e-3 * (k % 3)) + 1e-3  # 2 flops, kept apart by the constants
        return x

    x4 = jnp.ones((4 * 1024 * 1024,), jnp.float32)
    t_ew = _best_of(lambda: jax.jit(chain)(x4), repeat)
    big = jnp.ones((64 * 1024 * 1024,), jnp.float32)
    stream = jax.jit(lambda x: x + 1.0)
    t_bw = _best_of(lambda: stream(big), repeat)
    return {
        "matmul_gflops": 2 * n**3 / t_mm / 1e9,
        "elementwise_gflops": 128 * x4.size / t_ew / 1e9,
        "stream_gbs": 2 * big.nbytes / t_bw / 1e9,
    }


def stage_costs(grid, dyn, full, scheme: str) -> dict:
    """XLA's cost analysis of one forward-Euler stage of ``scheme`` (the solver's loop
    body, less the RK blend): flops, transcendentals, bytes accessed."""
    from bayesbrt_cli.reach.brt import Footprints, relative_target
    from bayesbrt_cli.reach.dynamics import (
        HumanBox,
        RelativeHamiltonian,
        dissipation_coefficients,
    )
    from bayesbrt_cli.reach.solver import euler_stage

    dtype = jnp.float32
    coords = tuple(jnp.asarray(c, dtype) for c in grid.axes_broadcast(np.float64))
    shape = (1,) + (1,) * grid.ndim
    box = HumanBox(*(jnp.asarray(np.full(shape, v), dtype) for v in full))
    alphas = dissipation_coefficients(coords, HumanBox(*(jnp.asarray(v, dtype) for v in full)), dyn)
    target = relative_target(grid, Footprints(), dtype)
    values = jnp.broadcast_to(target, (1, *grid.shape))
    compiled = euler_stage.lower(
        values, target, coords, box, alphas, jnp.asarray(1e-3, dtype),
        hamiltonian=RelativeHamiltonian(dyn), grid=grid, settings=SolverSettings(scheme=scheme),
    ).compile()  # fmt: skip
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    out = {k: float(cost.get(k, 0.0)) for k in ("flops", "transcendentals", "bytes accessed")}
    out["kernel bytes"] = _kernel_bytes(compiled.as_text())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch", type=int, default=1, help="boxes solved together")
    parser.add_argument("--repeat", type=int, default=1, help="timed runs per configuration")
    parser.add_argument("--roofline", action="store_true", help="flop and byte rates vs peaks")
    parser.add_argument(
        "--schemes", default="", help="comma-separated subset of schemes (default: all)"
    )
    args = parser.parse_args()
    grid = relative_grid(20.0, 10.0, 15.0, (21, 21, 15, 9, 9))
    dyn = RelativeDynamics(v_max_mps=15.0)
    full = (-4.0, 2.0, -0.6, 0.6)
    boxes = np.array([full] * args.batch)
    wanted = set(args.schemes.split(",")) if args.schemes else None
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores ({cpu_description()}), jax {jax.__version__} {jax.devices()}; grid {grid.shape} ({grid.size:,} points), batch {args.batch}"
    )
    print(
        "| scheme | integrator | steps | compile+run s | s per BRT (range) | point-stage updates/s | vs hj_reachability | CPU s / wall s |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    per_stage = {}
    for scheme, integrator in CONFIGS:
        if wanted and scheme not in wanted:
            continue
        settings = SolverSettings(scheme=scheme, integrator=integrator)
        times, cpu = [], []
        for _ in range(1 + args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            values, info = solve_relative_brts(grid, dyn, boxes, full, 2.0, settings=settings)
            values.block_until_ready()
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        timed = np.array(times[1:]) / args.batch
        per = float(timed.min())
        stages = info["n_steps"] * STAGES[integrator]
        rate = grid.size * args.batch * stages / (per * args.batch)
        per_stage[(scheme, integrator)] = per * args.batch / stages
        print(
            f"| {scheme} | {integrator} | {info['n_steps']} | {times[0]:.2f} | {per:.2f} ({timed.min():.2f}-{timed.max():.2f}) | {rate:.3g} | {HJ_REACHABILITY_S / per:.0f}x | {sum(cpu[1:]) / sum(times[1:]):.2f} |"
        )
    if args.roofline:
        roofline(grid, dyn, full, per_stage, args.batch)


def roofline(grid, dyn, full, per_stage: dict, batch: int) -> None:
    """Per scheme: flops and bytes of one stage (XLA cost analysis, batch 1) over the
    stage time measured above, as fractions of the machine's measured peaks."""
    peaks = machine_peaks()
    print(
        f"\npeaks (float32, measured now): matmul {peaks['matmul_gflops']:.0f} GFLOP/s, "
        f"fused elementwise {peaks['elementwise_gflops']:.0f} GFLOP/s, "
        f"stream (copy) {peaks['stream_gbs']:.1f} GB/s"
    )
    print(
        "| scheme + integrator | ms per stage | point-stage updates/s | flops per point | GFLOP/s | of matmul peak | of elementwise peak | kernel bytes per point | GB/s | of stream | XLA bytes accessed per point |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for (scheme, integrator), t in per_stage.items():
        if (scheme, integrator) not in (
            ("first_order", "euler"),
            ("eno2", "rk2"),
            ("weno5", "rk3"),
        ):
            continue
        cost = stage_costs(grid, dyn, full, scheme)
        t1 = t / batch  # one member's stage
        gflops = cost["flops"] / t1 / 1e9
        gbs = cost["kernel bytes"] / t1 / 1e9
        print(
            f"| {scheme} + {integrator} | {t1 * 1e3:.2f} | {grid.size / t1:.3g} | {cost['flops'] / grid.size:.0f} | {gflops:.1f} | {gflops / peaks['matmul_gflops']:.1%} | {gflops / peaks['elementwise_gflops']:.1%} | {cost['kernel bytes'] / grid.size:.0f} | {gbs:.1f} | {gbs / peaks['stream_gbs']:.1%} | {cost['bytes accessed'] / grid.size:.0f} |"
        )


if __name__ == "__main__":
    main()
