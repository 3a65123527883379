"""The ingest stage's output formats, shared by ``ingest`` (writer) and the stages that read
it (``replay``, ``fit-reward``, ``run``).

An ingest folder holds (see docs/ingest.md, "Outputs")::

    interactions.parquet     one row per ordered (robot, human) interaction: INTERACTIONS_SCHEMA
    frames.parquet/          one row per interaction and frame, both cars: FRAMES_SCHEMA
    reference_paths.parquet  one row per paired track, its reference path: PATHS_SCHEMA
    route_hypotheses.parquet the map's successor chains from every lanelet a human is
                             matched to: ROUTES_SCHEMA (empty without maps)

Every table carries ``schema_version`` (:data:`VERSION`), the config hash and the config
in its metadata (:func:`table_metadata`).

The per-file cache under ``OUT/_parts/`` (:data:`PARTS_FOLDER`, :data:`PART_VERSION`): one
folder per recording, keyed by :func:`part_key`, holding its frames as Parquet files, its
small tables as Arrow IPC (:func:`write_arrow`, :func:`read_arrow`) and its report, written
last (:func:`save_part`, :func:`load_part`).

The writer of a part's frames (:func:`write_parquet_parts`) and of the published set
(:func:`write_tables`, :data:`PUBLISHED_NAMES`, :func:`owned`; a nothing-usable run's
report is :data:`FAILED_REPORT`).

The reader (:func:`ingest_generation`, :func:`load_interactions`,
:func:`read_interaction_data`) lives here too, so that every stage that reads an ingest
folder (replay, fit-reward) reads it one way and refuses one made under another ingest
config with one message.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.ipc  # noqa: F401  (pa.ipc)
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.config import Config, config_differences, section_dict
from bayesbrt_cli.errors import InputError, OtherConfigError, OutputError, ReplayError, UsageError
from bayesbrt_cli.formats.files import (
    current_generation,
    describe_os_error,
    link_or_copy,
    sha256_file,
    temporary_name,
    write_atomic,
    write_json,
    write_parquet,
)
from bayesbrt_cli.formats.keys import ingest_config_hash, ingest_part_key
from bayesbrt_cli.processes import thread_pool

__all__ = [
    "CAR_COLUMNS",
    "FAILED_REPORT",
    "FRAMES_DATASET",
    "FRAMES_SCHEMA",
    "FRAME_COLUMNS",
    "INTERACTIONS_SCHEMA",
    "PATHS_SCHEMA",
    "PARTS_FOLDER",
    "PART_VERSION",
    "PUBLISHED_NAMES",
    "ROUTES_SCHEMA",
    "UNITS",
    "VERSION",
    "InteractionData",
    "ingest_generation",
    "load_interactions",
    "load_part",
    "map_files",
    "owned",
    "pair_trajectory",
    "parquet_options",
    "part_key",
    "read_arrow",
    "read_interaction_data",
    "save_part",
    "table_metadata",
    "write_arrow",
    "write_parquet_parts",
    "write_table",
    "write_tables",
]

# 2: causal (one-sided) estimates of acceleration and yaw rate beside the centred ones;
# 3: the human's lanelet per frame and the map's route hypotheses from each lanelet
VERSION = "3"

PARTS_FOLDER = "_parts"  # the per-file cache
# how a part is kept under _parts/: 2 = its frame files inside the part's own folder
# (they were written into the published frames.parquet/ folder before generations);
# 3 = keyed by the recording's name too, its report with map fit and flagged rows
PART_VERSION = "3"

INTERACTIONS_SCHEMA = pa.schema(
    [
        ("interaction_id", pa.string()),
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("case_id", pa.int64()),
        ("robot_track_id", pa.int64()),
        ("human_track_id", pa.int64()),
        ("start_time_s", pa.float64()),
        ("end_time_s", pa.float64()),
        ("duration_s", pa.float64()),
        ("overlap_start_time_s", pa.float64()),
        ("overlap_end_time_s", pa.float64()),
        ("min_distance_m", pa.float64()),
        ("min_distance_time_s", pa.float64()),
        ("path_class", pa.string()),
        ("pet_s", pa.float64()),
        ("robot_length_m", pa.float64()),
        ("robot_width_m", pa.float64()),
        ("human_length_m", pa.float64()),
        ("human_width_m", pa.float64()),
        ("robot_path_source", pa.string()),
        ("human_path_source", pa.string()),
        ("n_frames", pa.int64()),
    ]
)

CAR_COLUMNS = (
    ("x_m", pa.float64()),
    ("y_m", pa.float64()),
    ("psi_rad", pa.float64()),
    ("speed_mps", pa.float64()),
    ("accel_mps2", pa.float64()),
    ("yaw_rate_radps", pa.float64()),
    ("accel_causal_mps2", pa.float64()),
    ("yaw_rate_causal_radps", pa.float64()),
    ("steer_rad", pa.float64()),
    ("arc_length_m", pa.float64()),
    ("lateral_offset_m", pa.float64()),
)

FRAMES_SCHEMA = pa.schema(
    [
        ("interaction_id", pa.string()),
        ("frame_id", pa.int64()),
        ("time_s", pa.float64()),
        ("in_window", pa.bool_()),
        *[(f"robot_{n}", t) for n, t in CAR_COLUMNS],
        *[(f"human_{n}", t) for n, t in CAR_COLUMNS],
        # the lanelet the human is in at this frame, matched from this frame's position and
        # heading alone (-1: none, or no map); its route hypotheses: ROUTES_SCHEMA
        ("human_lanelet_id", pa.int64()),
        ("px_m", pa.float64()),
        ("py_m", pa.float64()),
        ("psi_rel_rad", pa.float64()),
        ("v_r_mps", pa.float64()),
        ("v_h_mps", pa.float64()),
        ("distance_m", pa.float64()),
    ]
)

PATHS_SCHEMA = pa.schema(
    [
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("case_id", pa.int64()),
        ("track_id", pa.int64()),
        ("path_source", pa.string()),
        ("route_lanelet_ids", pa.list_(pa.int64())),
        ("x_m", pa.list_(pa.float64())),
        ("y_m", pa.list_(pa.float64())),
    ]
)

ROUTES_SCHEMA = pa.schema(
    [
        ("scenario", pa.string()),
        ("source_file", pa.string()),
        ("lanelet_id", pa.int64()),  # the lanelet a hypothesis starts from
        ("hypothesis", pa.int32()),  # 0, 1, ...: the successor chains in map order
        ("lanelet_ids", pa.list_(pa.int64())),  # the chain, starting with lanelet_id
        ("x_m", pa.list_(pa.float64())),  # its centreline, m
        ("y_m", pa.list_(pa.float64())),
    ]
)

UNITS = {
    "time_s": "s",
    "x_m": "m (dataset's local frame)",
    "psi_rad": "rad, unwrapped per track",
    "speed_mps": "m/s",
    "accel_mps2": "m/s^2 (Savitzky-Golay derivative of speed)",
    "yaw_rate_radps": "rad/s (Savitzky-Golay derivative of unwrapped psi)",
    "accel_causal_mps2, yaw_rate_causal_radps": (
        "the same from the frame and the window before it only (one-sided: what a monitor "
        "running online can know); the centred columns also use the next half window"
    ),
    "steer_rad": "rad, kinematic-bicycle front steering angle",
    "px_m, py_m": "m, human centre in the robot's frame (x along robot heading)",
    "psi_rel_rad": "rad in [-pi, pi), human heading minus robot heading",
    "arc_length_m, lateral_offset_m": "m along / left of the car's reference path",
}


# ---------------------------------------------------------------------------------------
# the writer: table metadata, Parquet options, the per-file cache
# ---------------------------------------------------------------------------------------


def table_metadata(cfg: Config, kind: str) -> dict[bytes, bytes]:
    """The metadata of an ingest table ``kind`` (``interactions``, ``frames``...): the
    format's version, the config hash and JSON of ``[vehicle]`` and ``[ingest]``, units."""
    config_hash, config_json = _config_metadata(cfg)
    meta = {
        "bayesbrt_version": __version__,
        "schema_version": VERSION,
        "table": kind,
        "config_hash": config_hash,
        "config": config_json,
        "units": json.dumps(UNITS),
    }
    return {k.encode(): v.encode() for k, v in meta.items()}


@lru_cache(maxsize=8)
def _config_metadata(cfg: Config) -> tuple[str, str]:
    """The hash and JSON of the config sections the ingest depends on, once per config
    (every file's frames carry them: the whole config's ``to_dict`` was ~0.4 ms a file)."""
    sections = {"vehicle": section_dict(cfg.vehicle), "ingest": section_dict(cfg.ingest)}
    return ingest_config_hash(cfg), json.dumps(sections)


def parquet_options(schema: pa.Schema) -> dict:
    """zstd, dictionary encoding only for string columns (ids, classes): dictionary-encoding
    the float columns too made frames 1.6x smaller on disk but writing 2x slower."""
    return {
        "compression": "zstd",
        "use_dictionary": [f.name for f in schema if pa.types.is_string(f.type)],
    }


def write_table(table: pa.Table, path: Path, metadata: dict[bytes, bytes]) -> None:
    """One ingest table as Parquet (:func:`parquet_options`), written atomically."""
    write_parquet(path, table, metadata, **parquet_options(table.schema))


def write_arrow(path: Path, table: pa.Table) -> None:
    """Arrow IPC for the small per-file caches: an order of magnitude cheaper than Parquet."""

    def write(tmp: Path) -> None:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)

    write_atomic(path, write)


def read_arrow(path: Path) -> pa.Table:
    """A part's Arrow IPC file (memory-mapped), as one table."""
    with pa.memory_map(str(path)) as source:
        return pa.ipc.open_file(source).read_all()


def part_key(path: Path, map_digest: str | None, config_hash: str, recording: str = "") -> str:
    """The cache key of one file's part (:func:`~bayesbrt_cli.formats.keys.ingest_part_key`):
    its content, name and recording name (the interaction ids), the map's checksum, the
    config. An unreadable file is keyed by its state (size, times, inode), so that it is
    read again once that changes (a chmod changes its ctime)."""
    try:
        content = sha256_file(path)
    except OSError as err:
        try:
            st = path.stat()
            state = f"{st.st_ino}:{st.st_size}:{st.st_mtime_ns}:{st.st_ctime_ns}"
        except OSError:
            state = str(time.time_ns())  # never reused
        content = f"unreadable:{path}:{state}:{err.errno}"
    return ingest_part_key(
        content, path.name, recording, map_digest, config_hash, (VERSION, PART_VERSION)
    )


def load_part(part_dir: Path) -> dict | None:
    """The report of a finished part, or ``None`` (missing or damaged: redo it)."""
    try:
        report = json.loads((part_dir / "report.json").read_text())
        for name in report.get("_frames_files", []):
            pq.read_metadata(part_dir / name)
        for name in report.get("_tables", []):
            read_arrow(part_dir / f"{name}.arrow")
    except (OSError, ValueError, pa.ArrowException):
        return None
    return report


def save_part(
    part_dir: Path, report: dict, tables: dict[str, pa.Table | None], frames_files: list[str]
) -> dict:
    """Write one file's small tables (``interactions``, ``paths``, ``routes``; ``None``:
    none) into its part folder beside its frame files, then its report last: the report
    marks the part finished. Returns the report as written."""
    written = []
    for name, table in tables.items():
        if table is not None:
            write_arrow(part_dir / f"{name}.arrow", table)
            written.append(name)
    report = {**report, "_tables": written, "_frames_files": frames_files}
    write_json(part_dir / "report.json", report, indent=2, allow_nan=False)
    return report


# ---------------------------------------------------------------------------------------
# the writer: a part's frame files, the published set
# ---------------------------------------------------------------------------------------


def write_parquet_parts(
    tables: Iterator[pa.Table | Callable[[], pa.Table]],
    schema: pa.Schema,
    folder: Path,
    stem: str,
    metadata: dict[bytes, bytes] | None = None,
    max_files: int = 2,
    threads: bool = True,
) -> list[str]:
    """Write tables as row groups of up to ``max_files`` Parquet files ``stem-K.parquet``,
    chunks dealt round-robin and encoded by one thread per file (Parquet encoding releases
    the GIL, so a large recording's frames are written on both cores). A chunk may be a
    function that builds the table: it is then built in the encoding thread too (numpy's
    gathers release the GIL as well). Each file is written to a temporary name and renamed
    into place. Without ``threads`` the same files are written in the calling thread.
    Returns the file names. A failed write (a full disk) removes the temporary files and
    raises :class:`OutputError` naming the file."""
    if metadata:
        schema = schema.with_metadata({**(schema.metadata or {}), **metadata})
    writers: list[tuple[Path, Path, pq.ParquetWriter]] = []
    pending: list[Future | None] = [None] * max_files
    done = False
    try:
        with thread_pool(threads, max_files) as pool:
            for i, table in enumerate(tables):
                k = i % max_files
                if k == len(writers):
                    final = folder / f"{stem}-{k}.parquet"
                    tmp = temporary_name(final)
                    writers.append(
                        (tmp, final, pq.ParquetWriter(tmp, schema, **parquet_options(schema)))
                    )
                if pending[k] is not None:
                    pending[k].result()  # keep each file's row groups in order
                pending[k] = pool.submit(_build_and_write, writers[k][2], table, schema)
            for future in pending:
                if future is not None:
                    future.result()
        for _, _, writer in writers:
            writer.close()
        for tmp, final, _ in writers:
            os.replace(tmp, final)
        done = True
    except OSError as err:  # pyarrow's IO errors are OSErrors too
        failed = writers[-1][1] if writers else folder / f"{stem}-0.parquet"
        raise OutputError(failed, describe_os_error(err)) from None
    finally:
        if not done:
            for tmp, _, writer in writers:
                with contextlib.suppress(Exception):
                    writer.close()
                with contextlib.suppress(OSError):
                    tmp.unlink()
    return [final.name for _, final, _ in writers]


def _build_and_write(
    writer: pq.ParquetWriter, table: pa.Table | Callable[[], pa.Table], schema: pa.Schema
) -> None:
    writer.write_table((table() if callable(table) else table).cast(schema))


FRAMES_DATASET = "frames.parquet"  # a folder of part files: read it as one table


FAILED_REPORT = "ingest_report.failed.json"  # a nothing-usable run's report
# the names a generation publishes (OUT/<name> -> current/<name>)
PUBLISHED_NAMES = (
    "interactions.parquet",
    FRAMES_DATASET,
    "reference_paths.parquet",
    "route_hypotheses.parquet",
    "ingest_report.json",
)


def owned(name: str) -> bool:
    """Whether an entry of a published ingest set is the ingest's own (see
    :func:`~bayesbrt_cli.formats.files.publish_generation`): a table, or a frames part file."""
    return name in PUBLISHED_NAMES or (name.startswith("part-") and name.endswith(".parquet"))


def _link_frames(folder: Path, reports: list[dict], part_dirs: list[Path], cfg: Config) -> None:
    """The generation's frames dataset: a hard link to every part's frame files (no copy),
    or one empty part where no file had frames."""
    folder.mkdir(parents=True, exist_ok=True)
    names = 0
    for report, part_dir in zip(reports, part_dirs, strict=True):
        for name in report.get("_frames_files", []):
            link_or_copy(part_dir / name, folder / name)
            names += 1
    if not names:
        write_table(
            FRAMES_SCHEMA.empty_table(),
            folder / "part-empty.parquet",
            table_metadata(cfg, "frames"),
        )


def write_tables(reports: list[dict], part_dirs: list[Path], out: Path, cfg: Config) -> pa.Table:
    """Write the set's tables into the folder ``out`` (a staged generation): the parts'
    small tables concatenated (``reports``: each part's, as :func:`save_part` wrote it,
    beside its folder in ``part_dirs``) and their frames linked. Returns the
    interactions table."""
    small = {}
    for name, schema in (
        ("interactions", INTERACTIONS_SCHEMA),
        ("paths", PATHS_SCHEMA),
        ("routes", ROUTES_SCHEMA),
    ):
        parts = [
            read_arrow(d / f"{name}.arrow")
            for r, d in zip(reports, part_dirs, strict=True)
            if name in r.get("_tables", [])
        ]
        small[name] = (
            pa.concat_tables([p.cast(schema) for p in parts]) if parts else schema.empty_table()
        )
    write_table(
        small["interactions"], out / "interactions.parquet", table_metadata(cfg, "interactions")
    )
    write_table(
        small["paths"], out / "reference_paths.parquet", table_metadata(cfg, "reference_paths")
    )
    write_table(
        small["routes"], out / "route_hypotheses.parquet", table_metadata(cfg, "route_hypotheses")
    )
    _link_frames(out / FRAMES_DATASET, reports, part_dirs, cfg)
    return small["interactions"]


# ---------------------------------------------------------------------------------------
# the reader
# ---------------------------------------------------------------------------------------

# the frame columns a replay reads
FRAME_COLUMNS = [
    "interaction_id",
    "frame_id",
    "time_s",
    *(
        f"{car}_{q}"
        for car in ("robot", "human")
        for q in ("x_m", "y_m", "psi_rad", "speed_mps", "accel_mps2", "yaw_rate_radps")
    ),
    "human_accel_causal_mps2",
    "human_yaw_rate_causal_radps",
    "human_lanelet_id",
    "robot_steer_rad",
    "px_m",
    "py_m",
    "psi_rel_rad",
    "v_r_mps",
    "v_h_mps",
]


@dataclass(frozen=True)
class InteractionData:
    """What one interaction's replay needs: its frames (columns of FRAME_COLUMNS as
    arrays, sorted by frame) and both cars' reference paths ((M, 2) m)."""

    interaction_id: str
    scenario: str
    frames: dict[str, np.ndarray]
    robot_path_xy_m: np.ndarray
    human_path_xy_m: np.ndarray
    robot_size_m: tuple[float, float]  # length, width
    human_size_m: tuple[float, float]
    # lanelet id -> the map's route hypotheses from it ((M, 2) m each, in order); empty
    # without a map
    human_routes: dict[int, list[np.ndarray]] = dataclasses.field(default_factory=dict)


def pair_trajectory(data: InteractionData, frame_period_s: float):
    """The interaction as the monitors read it (:class:`~bayesbrt_cli.human.monitors.PairTrajectory`)."""
    from bayesbrt_cli.human.monitors import PairTrajectory

    # the trajectory's per-frame fields are named as the frames' columns
    per_frame = {
        f.name: data.frames[f.name]
        for f in dataclasses.fields(PairTrajectory)
        if f.name in data.frames
    }
    return PairTrajectory(
        frame_period_s=frame_period_s,
        **per_frame,
        robot_path_xy_m=data.robot_path_xy_m,
        human_path_xy_m=data.human_path_xy_m,
        robot_length_m=data.robot_size_m[0],
        robot_width_m=data.robot_size_m[1],
        human_length_m=data.human_size_m[0],
        human_width_m=data.human_size_m[1],
    )


def _table_config(path: Path, table: pa.Table) -> tuple[str | None, dict]:
    meta = table.schema.metadata or {}
    config_hash = meta.get(b"config_hash", b"").decode() or None
    try:
        stored = json.loads(meta.get(b"config", b"{}"))
    except ValueError:
        stored = {}
    return config_hash, stored


def ingest_generation(folder: str | Path) -> Path:
    """The folder to read an ingest output from: its current generation, resolved once so
    that every table comes from the same complete set even while another ingest publishes
    a new one (see :mod:`bayesbrt_cli.formats.files`); the folder itself in the older layout."""
    return current_generation(Path(folder)) or Path(folder)


def load_interactions(folder: Path, cfg: Config) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The ingest outputs' interactions and reference paths; refuse another ingest config."""
    path = folder / "interactions.parquet"
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise UsageError(
            f"{folder}: no interactions.parquet here; pass the output folder of `bayesbrt ingest`"
        ) from None
    except (OSError, pa.ArrowException) as err:
        raise InputError(path, "file", f"unreadable Parquet ({err})") from None
    config_hash, stored = _table_config(path, table)
    version = (table.schema.metadata or {}).get(b"schema_version", b"?").decode()
    if version != VERSION:
        raise ReplayError(
            f"{path}: written by an ingest of schema {version}, this replay reads schema "
            f"{VERSION} (causal control estimates); rerun `bayesbrt ingest`"
        )
    if config_hash != ingest_config_hash(cfg):
        here = {"vehicle": cfg.to_dict()["vehicle"], "ingest": cfg.to_dict()["ingest"]}
        raise OtherConfigError(
            path,
            "made",
            config_differences(stored, here) or ["(no config stored)"],
            "rerun ingest with this config or replay with the config it was made with",
        )
    try:
        paths = pq.read_table(folder / "reference_paths.parquet").to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise InputError(
            folder / "reference_paths.parquet", "file", f"unreadable ({err})"
        ) from None
    return table.to_pandas(), paths


def read_interaction_data(
    folder: Path, rows: pd.DataFrame, paths: pd.DataFrame
) -> list[InteractionData]:
    """Each interaction of ``rows`` (from :func:`load_interactions`) with its frames and
    both cars' reference paths, read from the ingest folder, in the order of ``rows``."""
    frames = _read_frames(folder, rows["interaction_id"].tolist())
    return _interaction_data(rows, frames, _path_lookup(paths), _route_lookup(folder, rows))


def _route_lookup(folder: Path, rows: pd.DataFrame) -> dict[tuple, dict[int, list[np.ndarray]]]:
    """(scenario, source_file) -> lanelet id -> its route hypotheses' polylines, in order."""
    path = folder / "route_hypotheses.parquet"
    if not path.exists():
        return {}
    try:
        table = pq.read_table(path).to_pandas()
    except (OSError, pa.ArrowException) as err:
        raise InputError(path, "file", f"unreadable ({err})") from None
    wanted = set(zip(rows["scenario"], rows["source_file"], strict=True))
    out: dict[tuple, dict[int, list[np.ndarray]]] = {}
    table = table.sort_values(["scenario", "source_file", "lanelet_id", "hypothesis"])
    for r in table.itertuples(index=False):
        key = (r.scenario, r.source_file)
        if key in wanted:
            line = np.column_stack([np.asarray(r.x_m), np.asarray(r.y_m)])
            out.setdefault(key, {}).setdefault(int(r.lanelet_id), []).append(line)
    return out


def _read_frames(folder: Path, ids: list[str]) -> pd.DataFrame:
    path = folder / "frames.parquet"
    try:
        dataset = pads.dataset(path, format="parquet")
        table = dataset.to_table(
            columns=FRAME_COLUMNS, filter=pads.field("interaction_id").isin(ids)
        )
    except (OSError, pa.ArrowException) as err:
        raise InputError(path, "dataset", f"unreadable frames ({err})") from None
    return table.to_pandas().sort_values(["interaction_id", "frame_id"], kind="stable")


def _path_lookup(paths: pd.DataFrame) -> dict[tuple, np.ndarray]:
    out = {}
    for row in paths.itertuples(index=False):
        key = (row.scenario, row.source_file, int(row.case_id), int(row.track_id))
        out[key] = np.column_stack([np.asarray(row.x_m), np.asarray(row.y_m)])
    return out


def _reference_path(paths: dict, row, track: int, arrays: dict, car: str) -> np.ndarray:
    """The track's reference path from ingest, or its recorded positions if none."""
    found = paths.get((row.scenario, row.source_file, int(row.case_id), int(track)))
    if found is not None and len(found) >= 2:
        return found
    return np.column_stack([arrays[f"{car}_x_m"], arrays[f"{car}_y_m"]])


def _interaction_data(
    rows: pd.DataFrame, frames: pd.DataFrame, paths: dict[tuple, np.ndarray], routes: dict
) -> list[InteractionData]:
    groups = {k: g for k, g in frames.groupby("interaction_id", sort=False)}
    out = []
    for r in rows.itertuples(index=False):
        g = groups.get(r.interaction_id)
        arrays = (
            {c: g[c].to_numpy() for c in FRAME_COLUMNS[1:]}
            if g is not None
            else {c: np.empty(0) for c in FRAME_COLUMNS[1:]}
        )

        out.append(
            InteractionData(
                interaction_id=r.interaction_id,
                scenario=r.scenario,
                frames=arrays,
                robot_path_xy_m=_reference_path(paths, r, r.robot_track_id, arrays, "robot"),
                human_path_xy_m=_reference_path(paths, r, r.human_track_id, arrays, "human"),
                robot_size_m=(float(r.robot_length_m), float(r.robot_width_m)),
                human_size_m=(float(r.human_length_m), float(r.human_width_m)),
                human_routes=routes.get((r.scenario, r.source_file), {}),
            )
        )
    return out


def map_files(folder: Path) -> dict[str, Path]:
    """scenario -> the lanelet map (``.osm``) the ingest in ``folder`` read for it, from its
    ``ingest_report.json``, where that file is still there; empty without maps (or without
    the report)."""
    try:
        report = json.loads((Path(folder) / "ingest_report.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return {}
    found: dict[str, Path] = {}
    for rep in report.get("files", []) if isinstance(report, dict) else []:
        fit = rep.get("map") if isinstance(rep, dict) else None
        if isinstance(fit, dict) and "error" not in fit and isinstance(fit.get("path"), str):
            path = Path(fit["path"])
            if path.is_file():
                found.setdefault(str(rep.get("scenario") or path.stem), path)
    return found
