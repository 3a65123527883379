"""Latency of the queries replay makes per step: outward lookup + value at the state, the
same with the calibrated level at the state (the inside test V <= level(x)), and the
BRT's (px, py) area at the calibrated level.

    python benchmarks/bench_query.py BANK_DIR      # e.g. out/demo/bank from `make demo`
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bayesbrt_cli.formats.bank import load_bank


def main() -> None:
    bank = load_bank(sys.argv[1])
    box = (-1.2, 0.7, -0.1, 0.12)
    state = np.array([[3.0, 1.0, 0.2, 5.0, 6.0]])
    bank.value_at(bank.lookup(box), state)  # first use: checksum and memory map
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        bank.value_at(bank.lookup(box), state)
    per_query = (time.perf_counter() - t0) / n
    level, grid = bank.level, bank.grid
    t0 = time.perf_counter()
    for _ in range(n):
        _inside = bank.value_at(bank.lookup(box), state) <= level.at(grid, state)
    per_inside = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(100):
        bank.area(bank.lookup(box), 0.2, 5.0, 6.0)
    per_area = (time.perf_counter() - t0) / 100
    print(
        f"grid {bank.manifest['grid']['shape']}, level {level.describe()}: lookup + value "
        f"{per_query * 1e6:.0f} us, lookup + value + level {per_inside * 1e6:.0f} us, "
        f"lookup + slice area {per_area * 1e3:.2f} ms"
    )


if __name__ == "__main__":
    main()
