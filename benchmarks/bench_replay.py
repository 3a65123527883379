"""Replay throughput: interaction-steps per second through all five monitors.

    python benchmarks/bench_replay.py [--data DIR] [--bank DIR] [--config FILE]
        [--limit N] [--n-jobs N] [--warm-passes N]

Ingests DIR (default: the shared real recordings if present, else the embedded sample),
builds or reuses the bank of FILE (default configs/demo.toml) under benchmarks/_work/, and
replays up to N interactions per scenario: cold (fresh processes, JAX compiling), then
``--warm-passes`` times warm (rerun into a fresh folder, the same workers), each timed
alone; then once more to measure the peak resident memory of all processes together and
of the largest (sampled every 0.2 s with psutil, which the dask extra installs; the
sampler's own cost is why that pass is not timed). Prints interaction-steps per second
and seconds per 200 interactions of each pass and the warm passes' median.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import shutil
import statistics
import threading
import time
from pathlib import Path

import pandas as pd

from bayesbrt_cli.config import load_config
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "benchmarks" / "_work"
REAL = REPO.parent / "shared" / "data" / "interaction"


class PeakMemory:
    """Samples the resident memory of this process and all its descendants (the loky
    workers stay alive between runs, so getrusage cannot see them) every 0.2 s."""

    def __init__(self) -> None:
        self.total = 0.0  # RSS summed: shared pages (the memory-mapped bank) counted twice
        self.largest = 0.0
        self.pss = 0.0  # proportional set size summed: shared pages split between processes
        self.anonymous = 0.0  # USS summed: memory private to the processes
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            import psutil  # installed with the dask extra (distributed needs it)
        except ImportError:
            return
        me = psutil.Process()
        while not self._stop.wait(0.2):
            rss, pss, uss = [], [], []
            for p in [me, *me.children(recursive=True)]:
                try:
                    info = p.memory_full_info()
                except psutil.Error:
                    continue
                rss.append(info.rss / 2**30)
                pss.append(getattr(info, "pss", info.rss) / 2**30)
                uss.append(getattr(info, "uss", info.rss) / 2**30)
            self.total = max(self.total, sum(rss))
            self.largest = max(self.largest, max(rss, default=0.0))
            self.pss = max(self.pss, sum(pss))
            self.anonymous = max(self.anonymous, sum(uss))

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--bank", type=Path, default=None)
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "demo.toml")
    ap.add_argument("--limit", type=int, default=100)
    ap.add_argument("--n-jobs", type=int, default=2)
    ap.add_argument("--warm-passes", type=int, default=2, help="timed passes after the cold one")
    args = ap.parse_args()
    if args.warm_passes < 1:
        ap.error(f"--warm-passes must be at least 1, got {args.warm_passes}")
    cfg = load_config(args.config)
    if args.data is None:
        real = REAL / "recorded_trackfiles"
        data, maps = (
            (real, REAL / "maps")
            if real.exists()
            else (
                REPO / "data" / "sample" / "recorded_trackfiles",
                REPO / "data" / "sample" / "maps",
            )
        )
    else:
        data, maps = (
            args.data,
            (args.data.parent / "maps" if (args.data.parent / "maps").exists() else None),
        )
    WORK.mkdir(parents=True, exist_ok=True)
    ing = WORK / f"replay_ingest_{data.parent.name}"
    ingest([data], ing, cfg, maps_dir=maps, n_jobs=2, progress=False)
    bank = args.bank or WORK / f"bank_{args.config.stem}"
    if args.bank is None:
        build_bank(cfg, bank, progress=True)

    def run(label: str, sample_memory: bool) -> dict:
        out = WORK / f"replay_{label}"
        shutil.rmtree(out, ignore_errors=True)
        peak = PeakMemory() if sample_memory else contextlib.nullcontext()
        t0 = time.perf_counter()
        with peak:
            s = replay(ing, bank, out, cfg, n_jobs=args.n_jobs, limit=args.limit, progress=False)
        seconds = time.perf_counter() - t0
        results = pd.read_parquet(out / "results.parquet")
        steps = int(results.drop_duplicates("interaction_id")["n_steps_available"].sum())
        row = {
            "seconds": round(seconds, 2),
            "interactions": s.n_replayed,
            "skipped": s.n_skipped,
            "interaction_steps": steps,
            "interaction_steps_per_s": round(steps / seconds, 1),
            "seconds_per_200_interactions": round(seconds / max(s.n_replayed, 1) * 200, 1),
        }
        if sample_memory:
            row |= {
                "peak_rss_all_processes_gib": round(peak.total, 2),
                "peak_rss_largest_process_gib": round(peak.largest, 2),
                "peak_pss_all_processes_gib": round(peak.pss, 2),
                "peak_uss_all_processes_gib": round(peak.anonymous, 2),
            }
        return row

    # the timed passes run without the memory sampler (it reads every process's smaps five
    # times a second, CPU taken from the workers); the memory is measured in a pass of its
    # own after them
    timings = {"cold": run("cold", False)}
    for k in range(args.warm_passes):
        timings[f"warm_{k + 1}"] = run(f"warm_{k + 1}", False)
    warm = [timings[f"warm_{k + 1}"]["interaction_steps_per_s"] for k in range(args.warm_passes)]
    timings["warm_median_interaction_steps_per_s"] = round(statistics.median(warm), 1)
    timings["memory_pass"] = run("memory", True)
    print(
        json.dumps(
            {
                "data": str(data),
                "bank": str(bank),
                "config": str(args.config),
                "n_jobs": args.n_jobs,
                "limit_per_scenario": args.limit,
                **timings,
                "machine": platform.platform(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
