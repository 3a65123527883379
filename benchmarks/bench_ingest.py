"""Ingest throughput and peak memory on the real FT recording and on large repeats of it.

    python benchmarks/bench_ingest.py [--copies 20 200] [--files 200] [--maps] [--n-jobs 2]
                                      [--repeat 3]

Inputs, all made from the shared ``DR_USA_Roundabout_FT/vehicle_tracks_000.csv``
(26,216 rows, 5 minutes):

* ``FT``: the file itself;
* ``one file xN``: N repeats in ONE recording, each copy with track ids shifted by 1000
  and frames shifted past the previous copy (a longer recording, not overlapping
  duplicates); 200 copies are 5.2 M rows, the size of the whole INTERACTION recorded set;
* ``N files``: N copies as separate recordings of the scenario, ids shifted (the layout of
  the real dataset: many files of one recording each), same total for N = 200.

Each run is the real command line (``bayesbrt ingest``) in a fresh process with a fresh
output folder, so the time is end to end (start-up, reading, cleaning, pairing, writing)
and the peak memory is the largest summed resident set of the process and its workers
(psutil, sampled every 20 ms). Inputs are cached under ``benchmarks/_work/``.

Each input runs ``--repeat`` times in turn (FT, the repeats, the folders; then again): the
table gives the median time and the range. On this project's virtual machine a run's time
depends on the memory it is given (pages the host has reclaimed cost several times more
to touch the first time), so one run alone says little.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "interaction"
SCENARIO = "DR_USA_Roundabout_FT"
FT = SHARED / "recorded_trackfiles" / SCENARIO / "vehicle_tracks_000.csv"
WORK = REPO / "benchmarks" / "_work"


def make_repeated(copies: int) -> Path:
    """``copies`` time-shifted, id-shifted repeats of FT in one file (cached)."""
    out = WORK / f"x{copies}" / SCENARIO / "vehicle_tracks_000.csv"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    raw = pd.read_csv(FT)
    span = int(raw["frame_id"].max()) + 100
    tmp = out.with_suffix(".tmp")
    with tmp.open("w") as f:
        f.write(",".join(raw.columns) + "\n")
        for k in range(copies):
            part = raw.copy()
            part["track_id"] += 1000 * k
            part["frame_id"] += span * k
            part["timestamp_ms"] = 100 * part["frame_id"]
            part.to_csv(f, header=False, index=False, float_format="%.3f")
    os.replace(tmp, out)
    return out


def make_files(copies: int) -> Path:
    """``copies`` separate recordings of the scenario, ids shifted (cached)."""
    folder = WORK / f"files{copies}" / SCENARIO
    done = folder / ".complete"
    if not done.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        raw = pd.read_csv(FT)
        for k in range(copies):
            part = raw.copy()
            part["track_id"] += 1000 * k
            part.to_csv(folder / f"vehicle_tracks_{k:03d}.csv", index=False, float_format="%.3f")
        done.touch()
    return folder


def _watch_tree_rss(proc: subprocess.Popen) -> int:
    """Peak of the summed resident memory of a process and all its children (bytes)."""
    import psutil

    root = psutil.Process(proc.pid)
    peak = 0
    while proc.poll() is None:
        try:
            total = sum(p.memory_info().rss for p in [root, *root.children(recursive=True)])
        except psutil.Error:
            total = 0
        peak = max(peak, total)
        time.sleep(0.02)
    return peak


def run_cli(label: str, inputs: Path, maps: bool, n_jobs: int) -> dict:
    out = WORK / "out" / label.replace(" ", "_")
    shutil.rmtree(out, ignore_errors=True)  # no reuse of cached parts: measure the real work
    cmd = [sys.executable, "-m", "bayesbrt_cli", "ingest", str(inputs), "--out", str(out)]
    cmd += ["--quiet", "--workers", str(n_jobs)]
    if maps:
        cmd += ["--maps", str(SHARED / "maps")]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = _watch_tree_rss(proc)
    _, stderr = proc.communicate()
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"ingest failed ({proc.returncode}):\n{stderr[-2000:]}")
    totals = json.loads((out / "ingest_report.json").read_text())["totals"]
    return {
        "input": label,
        "rows": totals["rows_read"],
        "interactions": totals["interactions"],
        "seconds": round(seconds, 2),
        "rows_per_s": int(totals["rows_read"] / seconds),
        "peak_rss_mib": round(peak / 2**20),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--copies", type=int, nargs="*", default=[20, 200], help="one-file repeats")
    parser.add_argument("--files", type=int, nargs="*", default=[200], help="separate-file copies")
    parser.add_argument("--maps", action="store_true", help="match cars to the FT lanelet map")
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=3, help="runs of each input (median)")
    args = parser.parse_args()
    if not FT.is_file():
        raise SystemExit(f"benchmark input not found: {FT}")
    inputs = [("FT", FT)]
    inputs += [(f"one file x{c}", make_repeated(c)) for c in args.copies]
    inputs += [(f"{c} files", make_files(c)) for c in args.files]
    runs: dict[str, list[dict]] = {label: [] for label, _ in inputs}
    for _ in range(max(args.repeat, 1)):  # rounds over all inputs, not one input N times
        for label, path in inputs:
            runs[label].append(run_cli(label, path, args.maps, args.n_jobs))
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}; maps: {args.maps}; "
        f"--n-jobs {args.n_jobs}; {args.repeat} run(s) of each input"
    )
    print(
        "| input | rows | interactions | seconds (median) | rows/s (median) "
        "| seconds (range) | peak RSS (MiB, max) |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, rs in runs.items():
        seconds = sorted(r["seconds"] for r in rs)
        median = float(np.median(seconds))
        print(
            f"| {label} | {rs[0]['rows']:,} | {rs[0]['interactions']:,} | {median:.2f} "
            f"| {int(rs[0]['rows'] / median):,} | {seconds[0]:.2f}-{seconds[-1]:.2f} "
            f"| {max(r['peak_rss_mib'] for r in rs)} |"
        )


if __name__ == "__main__":
    main()
