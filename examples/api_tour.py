"""A tour of bayesbrt's Python API (docs/api.md) on the embedded synthetic sample.

    python examples/api_tour.py [--out DIR] [--bank DIR]

Ingests data/sample, builds the tiny test bank (configs/tiny.toml: seconds, coarse, not
for conclusions) unless ``--bank`` names one built with it, replays one interaction per scenario,
then uses the API on what they wrote: loads the bank and queries a BRT slice and its area,
reads the replay into pandas, and runs the first replayed interaction's monitor trace
again on its own, checking it against the replay's step records. Everything lands in
``--out`` (default: a new temporary folder).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

import bayesbrt_cli as bb

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"


def tour_config() -> bb.Config:
    """configs/tiny.toml with smaller choice sets: the human model's cost shrinks, not its
    logic. A Config is a frozen dataclass: change it with dataclasses.replace."""
    cfg = bb.load_config(REPO / "configs" / "tiny.toml")
    human = dataclasses.replace(
        cfg.human,
        n_accel_profiles=8,
        n_yaw_rate_profiles=7,
        n_robot_accel_profiles=5,
        n_robot_steer_profiles=3,
    )
    return dataclasses.replace(cfg, human=human)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument("--bank", type=Path, default=None, help="a bank of configs/tiny.toml")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="bayesbrt_tour_"))
    cfg = tour_config()

    # 1. the pipeline's stages as functions: ingest, bank, replay
    bb.ingest(
        [SAMPLE / "recorded_trackfiles"],
        out / "ingest",
        cfg,
        maps_dir=SAMPLE / "maps",
        progress=False,
    )
    bank_dir = args.bank
    if bank_dir is None:
        bank_dir = out / "bank"
        bb.build_bank(cfg, bank_dir, progress=False)
    bb.replay(out / "ingest", bank_dir, out / "replay", cfg, limit=1, progress=False)

    # 2. a bank: one BRT per box of human controls, V on a 5-D grid
    bank = bb.load_bank(bank_dir, cfg)  # cfg: refuse a bank built under another config
    grid = bank.grid
    print(
        f"bank: {len(bank.boxes)} entries, grid {grid.shape} over (px m, py m, psi_rel rad, "
        f"vR m/s, vH m/s), level {bank.level.describe()}"
    )

    # 3. a BRT slice: the (px, py) plane at one (psi_rel, vR, vH), and its area
    box = (-3.0, -0.5, -0.4, 0.4)  # a_lo, a_hi m/s^2, w_lo, w_hi rad/s: braking
    entry = bank.lookup(box)  # the smallest lattice box containing it (outward)
    psi_rel, v_r, v_h = 0.0, 2.0, 8.0  # rad, m/s: the human faster than the robot
    plane = bb.slice_plane(bank.values(entry), grid, psi_rel, v_r, v_h)  # (n_px, n_py) m
    level = bank.level.plane(grid, v_r, v_h)  # (n_px, n_py) m, or a number
    inside = plane <= level  # the BRT: the human's centre there can force a collision
    area = bank.area(entry, psi_rel, v_r, v_h)  # m^2 of that set
    full = bank.area(0, psi_rel, v_r, v_h)  # entry 0 is the full box
    print(
        f"slice: box {box} -> entry {entry} {bank.boxes[entry].tolist()}; at psi_rel "
        f"{psi_rel} rad, vR {v_r} m/s, vH {v_h} m/s: V plane {plane.shape}, "
        f"{int(inside.sum())} nodes inside, area {area:.1f} m^2 (full box {full:.1f} m^2)"
    )

    # 4. a replay into pandas: one row per interaction and monitor; steps one per
    # (interaction, step, monitor)
    manifest, results, skipped, shards = bb.read_replay(out / "replay")
    steps = pd.concat([pd.read_parquet(p) for p in shards], ignore_index=True)
    print(
        f"replay: {results['interaction_id'].nunique()} interactions, results "
        f"{results.shape}, steps {steps.shape}, skipped {len(skipped)}"
    )
    table = results.pivot_table(
        index="monitor", values=["violated", "mean_area_m2"], aggfunc="mean"
    )
    print(table.round(2).to_string())

    # 5. one interaction's monitor trace, on its own
    interaction = str(results["interaction_id"].iloc[0])
    data, trace = bb.trace_interaction(out / "ingest", interaction, cfg, ("full", "bayes"))
    bayes = trace.boxes["bayes"]  # (S, 4) a_lo, a_hi m/s^2, w_lo, w_hi rad/s
    narrower = (bayes[:, 1] - bayes[:, 0]) < (trace.boxes["full"][:, 1] - trace.boxes["full"][:, 0])
    k = int(np.argmax(narrower))  # the first step whose acceleration bounds are narrower
    top = int(np.argmax(trace.beliefs["bayes"][k]))  # (S, K): K = roles x betas
    print(
        f"trace: {interaction}: {len(trace.frames)} steps from frame "
        f"{data.frames['frame_id'][trace.frames[0]]}; bayes narrower than full on "
        f"{int(narrower.sum())}; at step {k} box {np.round(bayes[k], 3).tolist()}, "
        f"belief's mode {trace.belief_labels['bayes'][top]} ({trace.beliefs['bayes'][k, top]:.2f})"
    )
    recorded = steps[(steps["interaction_id"] == interaction) & (steps["monitor"] == "bayes")]
    recorded = recorded.sort_values("step")
    asked = recorded[["a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps"]].to_numpy()
    same = np.allclose(asked, bayes[: len(asked)])
    print(f"trace vs replay: {len(asked)} steps, the same boxes: {same}")


if __name__ == "__main__":
    main()
