"""The human's route: the monitors' traces with the recorded route and with the map's route
hypotheses, on the first N interactions per scenario of an ingest folder.

Each source is traced twice in one process: the first pass includes compilation, the
second is warm. All five monitors, configs/real.toml, one process. Run it from each
checkout to compare two versions of the code (``PYTHONPATH=CHECKOUT``)::

    .venv/bin/python benchmarks/bench_routes.py INGEST_DIR [N]

Prints one JSON line: seconds per source and pass, interactions and steps.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from bayesbrt_cli.config import load_config
from bayesbrt_cli.evaluate import interaction_trace
from bayesbrt_cli.formats.ingest import load_interactions, read_interaction_data

MONITORS = ("full", "least_conservative", "bayes", "lambda_only", "beta_no_game")


def main(ingest: Path, per_scenario: int) -> dict:
    base = load_config(Path(__file__).resolve().parents[1] / "configs" / "real.toml")
    out: dict = {"per_scenario": per_scenario}
    for source in ("recorded", "map"):
        cfg = dataclasses.replace(base, human=dataclasses.replace(base.human, route_source=source))
        rows, paths = load_interactions(ingest, cfg)
        data = read_interaction_data(ingest, rows.groupby("scenario").head(per_scenario), paths)
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            steps = sum(
                len(interaction_trace(d, cfg, MONITORS, cfg.ingest.frame_period_s).frames)
                for d in data
            )
            out[f"{source}_{label}_s"] = round(time.perf_counter() - t0, 2)
        out["interactions"], out["steps"] = len(data), steps
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 3)))
