"""The ``ingest`` stage: recordings (of the dataset layout ``[ingest] layout`` names:
:mod:`bayesbrt_cli.datasets`) -> pairwise interactions (Parquet).

Per file, :func:`~bayesbrt_cli.interaction.transform.process_file` reads, cleans, pairs
and tabulates (files in a process pool, or one file on threads). Every file's results are cached under
``OUT/_parts/`` keyed by the file's content, the map and the config hash, so an interrupted
or repeated ingest redoes only what changed. The tables are published as one generation
(:mod:`bayesbrt_cli.formats.files`): a reader of ``OUT`` sees the previous complete set or the new
complete set, never a mix, and a run that fails or finds nothing usable leaves the previous
set as it was.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__, datasets
from bayesbrt_cli.config import Config
from bayesbrt_cli.datasets import DatasetLayout
from bayesbrt_cli.errors import NothingUsableError, OutputError, UsageError
from bayesbrt_cli.formats.files import (
    current_generation,
    describe_os_error,
    folder_lock,
    link_or_copy,
    printable,
    publish_generation,
    remove_leftovers,
    sha256_file,
    stage_generation,
    temporary_name,
    utf8_problem,
    write_json,
)
from bayesbrt_cli.formats.ingest import (
    FRAMES_SCHEMA,
    INTERACTIONS_SCHEMA,
    PARTS_FOLDER,
    PATHS_SCHEMA,
    ROUTES_SCHEMA,
    load_part,
    parquet_options,
    part_key,
    read_arrow,
    save_part,
    table_metadata,
    write_table,
)
from bayesbrt_cli.formats.keys import ingest_config_hash
from bayesbrt_cli.interaction.transform import FileOutcome, process_file, thread_pool
from bayesbrt_cli.processes import cap_workers, exit_with_owner, owned_workers

__all__ = [
    "IngestSummary",
    "discover_inputs",
    "ingest",
    "run_one_file",
    "worker_count",
    "worker_pool",
]


@dataclass
class IngestSummary:
    """What :func:`ingest` did; ``report`` is what ``ingest_report.json`` holds."""

    out_dir: Path
    report: dict
    messages: list[str] = field(default_factory=list)

    @property
    def n_interactions(self) -> int:
        return int(self.report["totals"]["interactions"])


# ---------------------------------------------------------------------------------------
# discovery
# ---------------------------------------------------------------------------------------


def discover_inputs(
    paths: list[str | Path], warnings: list[str] | None = None, layout: DatasetLayout | None = None
) -> list[Path]:
    """The recording files of ``layout`` (the INTERACTION layout's CSVs by default) named
    or under ``paths`` (:meth:`~bayesbrt_cli.datasets.DatasetLayout.discover`), sorted,
    duplicates (the same file by another path) removed.

    What a folder holds but cannot be used is skipped with one warning each, appended to
    ``warnings`` (a folder that cannot be read, a broken link, not a regular file), and so
    is a file whose name is not UTF-8."""
    warnings = [] if warnings is None else warnings
    layout = layout or datasets.layout("interaction")
    found = layout.discover(paths, warnings)
    unique = sorted({q.resolve(): q for q in found}.values(), key=lambda q: str(q))
    for q in [q for q in unique if utf8_problem(q)]:  # pyarrow and Parquet take UTF-8 names
        warnings.append(f"{printable(q)}: {utf8_problem(q)}; skipped")
        unique.remove(q)
    if not unique:
        why = f" ({'; '.join(warnings[:3])})" if warnings else ""
        raise UsageError(
            f"no {layout.recording_suffix} files found in {', '.join(map(printable, paths))}{why}"
        )
    return unique


def recording_names(
    files: list[Path], scenario: Callable[[Path], str]
) -> tuple[list[str], dict[int, str]]:
    """Each file's recording name, unique over ``files``, and the copies left out.

    A recording is ``<scenario>/<file stem>`` (``SAMPLE_Merge/vehicle_tracks_000``): its
    interactions' ids start with it. Files that would share one are told apart by content:
    a byte-for-byte copy of an earlier file is left out (returned: index -> message naming
    both; its interactions would count twice), and different recordings get the name
    ``<scenario>/<path from the folder their paths share, without .csv>``
    (``SAMPLE_Merge/a/SAMPLE_Merge/vehicle_tracks_000``); ``scenario``: the layout's."""
    names = [f"{scenario(f)}/{f.stem}" for f in files]
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        groups.setdefault(name, []).append(i)
    copies: dict[int, str] = {}
    for name, members in groups.items():
        if len(members) < 2:
            continue
        first_of: dict[str, int] = {}
        distinct = []
        for i in members:
            try:
                digest = sha256_file(files[i])
            except OSError:  # unreadable: rejected when read, never a copy
                digest = f"unreadable {i}"
            if digest in first_of:
                copies[i] = (
                    f"{files[i]}: file: the same content as {files[first_of[digest]]}, "
                    "which is ingested; this copy is left out (its interactions would "
                    "count twice)"
                )
            else:
                first_of[digest] = i
                distinct.append(i)
        if len(distinct) < 2:
            continue
        root = Path(os.path.commonpath([files[i].absolute().parent for i in distinct]))
        for i in distinct:
            relative = files[i].absolute().relative_to(root).with_suffix("")
            names[i] = f"{name.split('/', 1)[0]}/{relative.as_posix()}"
    return names, copies


# ---------------------------------------------------------------------------------------
# per file
# ---------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------
# the stage
# ---------------------------------------------------------------------------------------


def _part_key(path: Path, map_path: Path | None, config_hash: str, recording: str = "") -> str:
    """The cache key of one file's part (:func:`~bayesbrt_cli.formats.ingest.part_key`),
    its map hashed once per process."""
    map_digest = None if map_path is None else _file_digest(map_path, map_path.stat().st_mtime_ns)
    return part_key(path, map_digest, config_hash, recording)


def _part_keys(
    files: list[Path], map_paths: list[Path | None], config_hash: str, recordings: list[str]
) -> list[str]:
    """:func:`_part_key` of every file, each map hashed once (before the threads), the files
    hashed by two threads (hashlib releases the GIL on large blocks: the hashing is ahead
    of all work)."""
    for m in set(map_paths) - {None}:
        _file_digest(m, m.stat().st_mtime_ns)
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(
            pool.map(lambda f, m, r: _part_key(f, m, config_hash, r), files, map_paths, recordings)
        )


def _save_part(part_dir: Path, outcome: FileOutcome, cfg: Config, threads: bool = True) -> dict:
    """Write one file's tables into its part folder, then its report last: the report marks
    the part finished. Its frames are streamed by row group into Parquet files that are
    never rewritten (each generation's ``frames.parquet/`` holds hard links to them);
    interactions and paths are small, cached as Arrow IPC and combined into Parquet at the
    end."""
    part_dir.mkdir(parents=True, exist_ok=True)
    frames_files = []
    if outcome.frames is not None:
        frames_files = write_parquet_parts(
            outcome.frames,
            FRAMES_SCHEMA,
            part_dir,
            f"part-{part_dir.name}",
            table_metadata(cfg, "frames"),
            threads=threads,
        )
    if isinstance(outcome.interactions, Future):  # computed in a thread meanwhile
        outcome.interactions = outcome.interactions.result()
    tables = {name: getattr(outcome, name) for name in ("interactions", "paths", "routes")}
    return save_part(part_dir, outcome.report, tables, frames_files)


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


def run_one_file(
    path: Path,
    cfg: Config,
    map_path: Path | None,
    out: Path,
    part_dir: Path | None = None,
    threads: bool = True,
    recording: str | None = None,
) -> tuple[Path, dict]:
    """Process and save one file into the output folder ``out``; returns its part folder
    and report. Without ``part_dir`` (nothing to reuse: see :func:`ingest`) the part's key
    is computed here, with ``threads`` in a thread while the file is processed (hashing a
    5 M-row file takes ~0.4 s). ``recording`` names the interactions (see
    :func:`recording_names`; ``<scenario>/<file stem>`` when ``None``)."""
    recording = recording or f"{datasets.layout(cfg.ingest.layout).scenario(path)}/{path.stem}"
    key = None
    if part_dir is None:
        pool = thread_pool(threads, 1)
        key = pool.submit(_part_key, path, map_path, ingest_config_hash(cfg), recording)
        pool.shutdown(wait=False)
    outcome = process_file(path, cfg, map_path, threads, recording=recording)
    if key is not None:
        part_dir = out / PARTS_FOLDER / key.result()
    return part_dir, _save_part(part_dir, outcome, cfg, threads)


@lru_cache(maxsize=16)
def _file_digest(path: Path, mtime_ns: int) -> str:
    """A map's SHA-256, once per run and process (a worker keys many recordings of a
    scenario; :func:`ingest` empties the cache at its start)."""
    del mtime_ns  # part of the cache key only
    return sha256_file(path)


def ingest(
    paths: list[str | Path],
    out_dir: str | Path,
    cfg: Config,
    maps_dir: str | Path | None = None,
    n_jobs: int = 1,
    progress: bool = True,
) -> IngestSummary:
    """Run the ingest stage; returns the summary (also written as ``ingest_report.json``).

    Files run in parallel in ``n_jobs`` worker processes, each without threads of its own;
    a single process (``n_jobs=1`` or one file) uses threads within a file instead. Each
    file's results are kept under ``OUT/_parts/`` so that a rerun only processes what is
    new or changed. The tables are published as one new generation of ``OUT`` when the
    whole set is written (see :mod:`bayesbrt_cli.formats.files`).
    Raises :class:`NothingUsableError` when no file had a usable row: the previous output
    is then left as it was, and this run's report is ``OUT/ingest_report.failed.json``.
    """
    t0 = time.perf_counter()
    worker_count(n_jobs, 1, say=False)  # a bad --workers is refused before any work
    warnings: list[str] = []
    layout = datasets.layout(cfg.ingest.layout)
    files = discover_inputs(paths, warnings, layout)
    maps = Path(maps_dir) if maps_dir is not None else None
    if maps is not None and not maps.is_dir():
        raise UsageError(f"{maps}: --maps must be a folder of <scenario>{layout.map_suffix} files")
    out = Path(out_dir)
    with folder_lock(out, "ingest"):
        remove_leftovers(out, (PARTS_FOLDER,))
        return _ingest_locked(files, out, cfg, maps, n_jobs, progress, t0, warnings)


def _ingest_locked(
    files: list[Path],
    out: Path,
    cfg: Config,
    maps: Path | None,
    n_jobs: int,
    progress: bool,
    t0: float,
    warnings: list[str] | None = None,
) -> IngestSummary:
    """:func:`ingest` while it holds the output folder's lock; ``warnings``: the stage's
    own so far (inputs skipped while searching), reported and printed."""
    from tqdm.auto import tqdm

    warnings = [] if warnings is None else warnings
    _file_digest.cache_clear()  # maps are hashed once per run, not trusted from a run before
    layout = datasets.layout(cfg.ingest.layout)
    config_hash = ingest_config_hash(cfg)
    part_dirs: list[Path | None] = [None] * len(files)
    reports: dict[int, dict] = {}
    jobs = []
    recordings, copies = recording_names(files, layout.scenario)
    for i, message in copies.items():
        reports[i] = _copy_report(files[i], message, layout.scenario(files[i]))
    map_paths = [layout.map_for(layout.scenario(f), maps) for f in files]
    warnings.extend(_missing_maps(files, map_paths, maps, copies, layout))
    todo = [i for i in range(len(files)) if i not in copies]
    parts = out / PARTS_FOLDER
    # an output folder without parts has nothing to reuse: each job keys its own file then
    # (its hashing overlaps the work instead of delaying all of it)
    if not parts.is_dir() or next(parts.iterdir(), None) is None:
        jobs = [(i, files[i], map_paths[i], None) for i in todo]
    else:
        keys = _part_keys(
            [files[i] for i in todo],
            [map_paths[i] for i in todo],
            config_hash,
            [recordings[i] for i in todo],
        )
        for i, key in zip(todo, keys, strict=True):
            f, map_path = files[i], map_paths[i]
            part_dirs[i] = parts / key
            cached = load_part(parts / key)
            if cached is not None:
                reports[i] = cached
            else:
                jobs.append((i, f, map_path, parts / key))
    n_reused = len(reports) - len(copies)
    workers = worker_count(n_jobs, len(jobs))
    pool = None
    if workers == 1:
        results: Iterator[tuple[int, tuple[Path, dict]]] = (
            (i, run_one_file(f, cfg, m, out, d, recording=recordings[i])) for i, f, m, d in jobs
        )
    else:  # the workers start here, before the progress bar's thread (see worker_pool)
        with owned_workers():  # forked at the submits: they exit if this process dies
            pool = worker_pool(workers)
            futures = [
                pool.submit(_indexed, i, f, cfg, m, out, d, False, recordings[i])
                for i, f, m, d in jobs
            ]
        results = (future.result() for future in as_completed(futures))
    try:
        with tqdm(
            total=len(files), initial=n_reused, desc="ingest", unit="file", disable=not progress
        ) as bar:
            for i, (part_dir, report) in results:
                part_dirs[i], reports[i] = part_dir, report
                bar.update(1)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    ordered = [reports[i] for i in range(len(files))]
    usable = any(r.get("rows_kept", 0) for r in ordered)
    had_output = current_generation(out) is not None or (out / "interactions.parquet").exists()
    with stage_generation(out) as staged:
        report, messages = _combine(
            ordered, part_dirs, staged, cfg, time.perf_counter() - t0, n_reused, warnings
        )
        summary = IngestSummary(out, report, messages)
        failed_report = out / FAILED_REPORT
        if usable or not had_output:
            publish_generation(out, staged, PUBLISHED_NAMES, _owned)
            with contextlib.suppress(FileNotFoundError):
                failed_report.unlink()  # a failed run's report from before: superseded
        else:  # the previous output stays as it was; this run's report beside it
            os.replace(staged / "ingest_report.json", failed_report)
    if not usable:
        where = out / ("ingest_report.json" if not had_output else FAILED_REPORT)
        kept = "" if not had_output else "; the previous output is kept"
        raise NothingUsableError(
            f"nothing usable in {len(files)} file(s){kept}; see {where}"
            + "".join(f"\n  {m}" for m in summary.messages[:10])
        )
    return summary


def _indexed(i: int, *args) -> tuple[int, tuple[Path, dict]]:
    return i, run_one_file(*args)


def _copy_report(path: Path, message: str, scenario: str) -> dict:
    """The report of a file left out as a copy of another (:func:`recording_names`)."""
    return {
        "path": str(path),
        "layout": "unknown",
        "scenario": scenario,
        "status": "rejected",
        "rows_read": 0,
        "rows_kept": 0,
        "rows_rejected": {},
        "interactions": 0,
        "rejections": [{"place": "file", "reason": "copy of another input", "message": message}],
        "error": message,
    }


def _missing_maps(
    files: list[Path],
    map_paths: list[Path | None],
    maps: Path | None,
    copies: dict[int, str],
    layout: DatasetLayout,
) -> list[str]:
    """One warning per scenario that ``--maps`` has no map for (its cars keep their
    recorded paths): a folder of the wrong maps must not pass unnoticed."""
    if maps is None:
        return []
    missing = Counter(
        layout.scenario(f)
        for i, (f, m) in enumerate(zip(files, map_paths, strict=True))
        if m is None and i not in copies
    )
    return [
        f"{maps}: no map {scenario}{layout.map_suffix} for scenario {scenario} ({n} file(s)): its cars "
        "keep their recorded paths"
        for scenario, n in sorted(missing.items())
    ]


def worker_count(n_jobs: int, n_tasks: int, say: bool = True) -> int:
    """Worker processes for ``n_tasks`` files: ``n_jobs``, or as joblib counts a negative
    one (-1: every core); never more than the files or the cores (with ``say``, one line
    on stderr where an explicit count is lowered: :func:`~bayesbrt_cli.processes.cap_workers`);
    1: none (this process)."""
    cores = os.cpu_count() or 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int):
        raise UsageError(f"--workers must be a whole number, got {n_jobs!r}")
    if n_jobs == 0 or (n_jobs < 0 and cores + 1 + n_jobs < 1):
        raise UsageError(
            f"--workers {n_jobs} leaves no worker on this machine's {cores} core(s) "
            f"(1: no worker processes; -1: one per core; -k: all but k - 1; "
            f"at least -{cores} here)"
        )
    quiet = None if say and n_jobs > 0 else (lambda line: None)
    if n_jobs < 0:
        n_jobs = cores + 1 + n_jobs
    return cap_workers(n_jobs, n_tasks, "--workers", ("file", "files"), cores, say=quiet)


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """Processes for a parallel ingest. On Linux they are forked, so they start with the
    stage's modules already imported: a spawned worker (joblib's loky) took 0.5-1 s to
    start and import numpy, pyarrow and the stage before its first file. They fork at the
    first submit, while this process has no other thread (the progress bar starts one);
    elsewhere they are spawned (fork is unsafe on macOS and missing on Windows)."""
    # not after JAX is loaded (a test run, a caller that solved something): its threads
    # make a fork unsafe, so such a process spawns its workers
    method = "fork" if sys.platform.startswith("linux") and "jax" not in sys.modules else "spawn"
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context(method),
        initializer=exit_with_owner,  # no worker outlives a killed ingest
    )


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


def _owned(name: str) -> bool:
    """Whether an entry of a published ingest set is the stage's own (see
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


def _combine(
    reports: list[dict],
    part_dirs: list[Path],
    out: Path,
    cfg: Config,
    seconds: float,
    n_reused: int,
    warnings: list[str] | None = None,
) -> tuple[dict, list[str]]:
    """Write the final tables (the parts' small tables concatenated, their frames linked)
    and the report into the folder ``out`` (a staged generation); ``warnings``: the
    stage's own (inputs skipped, maps missing), first among the messages."""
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
    totals: Counter = Counter()
    rows_rejected: Counter = Counter()
    tracks_rejected: Counter = Counter()
    tracks_corrected: Counter = Counter()
    tracks_flagged: Counter = Counter()
    warnings = list(warnings or [])
    messages = [f"warning: {w}" for w in warnings]
    clean_reports = [{k: v for k, v in rep.items() if not k.startswith("_")} for rep in reports]
    for rep in clean_reports:
        totals["files"] += 1
        totals[f"files_{rep['status']}"] += 1
        for k in (
            "rows_read",
            "rows_kept",
            "tracks_read",
            "tracks_kept",
            "pedestrian_tracks",
            "interactions",
        ):
            totals[k] += int(rep.get(k, 0))
        rows_rejected.update(rep.get("rows_rejected", {}))
        tracks_rejected.update(rep.get("tracks_rejected", {}))
        tracks_corrected.update(rep.get("tracks_corrected", {}))
        tracks_flagged.update(rep.get("tracks_flagged", {}))
        totals["rows_flagged"] += sum(rep.get("rows_flagged", {}).values())
        fit = rep.get("map") or {}
        if "rows_tested" in fit:
            totals["files_with_map"] += 1
            totals["map_rows_tested"] += int(fit["rows_tested"])
            totals["map_rows_on_lanelet"] += int(fit["rows_on_lanelet"])
        totals["warnings"] += len(rep.get("warnings", []))
        messages.extend(_messages_for(rep))
    totals["rows_rejected"] = sum(rows_rejected.values())
    totals["warnings"] += len(warnings)
    classes = Counter(small["interactions"].column("path_class").to_pylist())
    report = {
        "bayesbrt_version": __version__,
        "config_hash": ingest_config_hash(cfg),
        "seconds": round(seconds, 3),
        "files_reused_from_cache": n_reused,
        "totals": dict(totals),
        "rows_rejected_by_reason": dict(rows_rejected),
        "tracks_rejected_by_reason": dict(tracks_rejected),
        "tracks_corrected_by_reason": dict(tracks_corrected),
        "tracks_flagged_by_reason": dict(tracks_flagged),
        "warnings": warnings,
        "path_classes": dict(classes),
        "files": clean_reports,
    }
    write_json(out / "ingest_report.json", report, indent=2, allow_nan=False)
    return report, messages


def _messages_for(rep: dict) -> list[str]:
    """One message per file problem: file, place, what is wrong (and how many more)."""
    path = rep["path"]
    if rep["status"] == "rejected":
        if "error" in rep:
            return [rep["error"]]
    msgs = []
    rejections = rep.get("rejections", [])
    counts = rep.get("rows_rejected", {})
    by_reason: dict[str, dict] = {}
    for r in rejections:
        by_reason.setdefault(r["reason"], r)
    for reason, count in counts.items():
        first = by_reason.get(reason)
        place = f"{first['place']}: {first['message']}" if first else reason
        more = f" ({count} rows with this problem)" if count > 1 else ""
        msgs.append(f"{path}: {place}{more}")
    for reason, count in rep.get("tracks_corrected", {}).items():
        what = "heading of " if reason.endswith("flip") else ""
        msgs.append(f"{path}: corrected {what}{count} track(s) ({reason})")
    for warning in rep.get("warnings", []):
        msgs.append(f"{path}: warning: {warning}")
    for note in rep.get("notes", []):
        msgs.append(f"{path}: note: {note}")
    if rep.get("map") and rep["map"].get("warnings"):
        for w in rep["map"]["warnings"][:5]:
            msgs.append(f"map warning: {w}")
    return msgs
