"""Shared fixtures: paths to the real data (skip with a reason where absent) and a small,
valid INTERACTION-format recording generated in code (two cars, one following the other,
and a third crossing), which the bad-input tests corrupt one way at a time."""

from __future__ import annotations

import fcntl
import math
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
TINY_CONFIG = REPO / "configs" / "tiny.toml"
REAL_DATA = REPO.parent / "shared" / "data" / "interaction"
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


DEV_DATA = REPO.parent / "shared" / "data" / "interaction_dev"


def dev_data_path(*parts: str) -> Path:
    """A path under ../shared/data/interaction_dev (eight locations), or skip the test."""
    path = DEV_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(
            f"the development set is not available at {path} (only CI and the team have it)"
        )
    return path


def real_data_path(*parts: str) -> Path:
    """A path under ../shared/data/interaction, or skip the test with the reason."""
    path = REAL_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real INTERACTION data not available at {path} (only CI and the team have it)")
    return path


def synthetic_rows(n_frames: int = 80) -> list[str]:
    """Rows (no header) of three cars: 1 leads at 6 m/s along +x, 2 follows 9 m behind,
    3 crosses along +y ahead of them. Sorted by (track_id, frame_id), 10 Hz."""
    rows = []
    for track, (x0, y0, heading, speed) in enumerate(
        [(1000.0, 1000.0, 0.0, 6.0), (991.0, 1000.0, 0.0, 6.0), (1030.0, 975.0, math.pi / 2, 5.0)],
        start=1,
    ):
        for f in range(1, n_frames + 1):
            t = (f - 1) * 0.1
            x = x0 + speed * t * math.cos(heading)
            y = y0 + speed * t * math.sin(heading)
            vx, vy = speed * math.cos(heading), speed * math.sin(heading)
            rows.append(
                f"{track},{f},{100 * f},car,{x:.3f},{y:.3f},{vx:.3f},{vy:.3f},{heading:.3f},4.6,1.8"
            )
    return rows


def write_csv(path: Path, rows: list[str], header: str = HEADER) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


@pytest.fixture
def good_csv(tmp_path: Path) -> Path:
    return write_csv(tmp_path / "SYN_Follow" / "vehicle_tracks_000.csv", synthetic_rows())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20221213)


@pytest.fixture(scope="session")
def tiny_bank_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bank of configs/tiny.toml, built once per test run and shared by every module
    (and every xdist worker of the run: the first to get the lock builds it) instead of
    once per module. It serves any config with tiny.toml's [vehicle] and [reach]: the
    bank's identity covers only those. Read it; a test that changes a bank copies it."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.stages.build_bank import build_bank

    run_root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # workers' base temps share this run's parent
        run_root = run_root.parent
    out, done = run_root / "shared_tiny_bank", run_root / "shared_tiny_bank.done"
    with open(run_root / "shared_tiny_bank.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.exists():
            build_bank(load_config(TINY_CONFIG), out, progress=False)
            done.touch()
    return out


@pytest.fixture(scope="session")
def dev_ingest_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole development set (eight locations, with their maps) ingested once per test
    run with the default config (whose [vehicle] and [ingest] tiny.toml shares), and shared
    like :func:`tiny_bank_dir` by every module and xdist worker. Skips where the set is
    absent. Read it; a test that changes an ingest copies it."""
    from bayesbrt_cli.config import Config
    from bayesbrt_cli.stages.ingest import ingest

    data = dev_data_path()
    run_root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        run_root = run_root.parent
    out, done = run_root / "shared_dev_ingest", run_root / "shared_dev_ingest.done"
    with open(run_root / "shared_dev_ingest.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            ingest([data / "recorded_trackfiles"], out, Config(), data / "maps", progress=False)
            done.touch()
    return out


def one_error_line(stderr: str) -> str:
    """The single ``error:`` line a refused command prints (and no traceback)."""
    assert "Traceback" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, stderr
    return errors[0]
