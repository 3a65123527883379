"""The replay stage's output formats, shared by ``replay`` (writer) and ``report`` (reader).

A replay folder holds::

    manifest.json       config hash, bank folder and its hash, level (the constant, or the
                        calibrated field's maximum with level_kind "field"), monitors, counts
    steps/NNNNN.parquet one shard per chunk of interactions: STEPS_SCHEMA
    results.parquet     one row per interaction and monitor: RESULTS_SCHEMA
    skipped.parquet     interactions not replayed and why: SKIPPED_SCHEMA
    shards/             the resumable working files: per shard NNNNN.{steps,results,skipped}
                        .parquet, then NNNNN.json (its run key and their SHA-256), written last

Step rows are long: one row per (interaction, step, monitor). A monitor's rows stop at
its first breach (that step included); the others go on. ``belief`` holds the monitor's
posterior after the step's update, flattened role-major over ``roles x betas`` (labels in
the schema metadata, ``belief_labels``); monitors without a belief store null.

A published replay generation is sealed with the checksum of every one of these files
(:func:`bayesbrt_cli.formats.files.verify_generation`): :func:`read_replay` refuses a
file copied over it from another replay, or edited since (InputError, exit 1); a folder
without the seal (an older layout, a copy) is checked by the manifest's counts instead.
"""

from __future__ import annotations

import json
import os
import platform
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli import __version__
from bayesbrt_cli.errors import InputError, NothingUsableError
from bayesbrt_cli.formats.files import (
    current_generation,
    sha256_file,
    verify_generation,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.metrics import SHIPPED_RESULT_COLUMNS, result_columns, result_fields

# 2: the level_m column (a level field); 3: box misses, the paired difference against full;
# 4: sub-horizon boxes, the requested box's misses, the time-varying oracle, the oracle's
# window cut at T; 5: on a sub-horizon bank the paper's oracle read from its one-box bank
VERSION = "bayesbrt-replay-5"
STATE_COLUMNS = ["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"]
BOX_COLUMNS = ("a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps")
UNITS = {
    "px_m, py_m": "m, human centre in the robot's frame",
    "psi_rel_rad": "rad, human heading minus robot heading",
    "a_*_mps2, w_*_radps": "human control box: m/s^2, rad/s",
    "value": "V of the looked-up entry at the state (m, signed-distance units); inf outside px/py",
    "level_m": "m, the BRT's level at the state: {V <= level_m} is inside",
    "area_m2": "m^2 of {V <= level} in the (px, py) slice at (psi_rel, vR, vH)",
    "belief": "posterior over belief_labels (role-major)",
    "mean_overconservatism_pct": "percent, (A - A_lc) / A_lc x 100",
    "tv_oracle_area_m2": "m^2, the slice area of the time-varying oracle's entry",
    "tv_oracle_overconservatism_pct": "percent, (A_tv - A_lc) / A_lc x 100",
    "n_steps_box_miss*_by_sub_horizon": "steps, one count per sub-horizon (nearest first)",
}

STEPS_SCHEMA = pa.schema(
    [
        pa.field("interaction_id", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),  # 0 = first step with T of history
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("time_s", pa.float64(), nullable=False),
        pa.field("monitor", pa.string(), nullable=False),
        # the recorded relative state at the step
        pa.field("px_m", pa.float64(), nullable=False),
        pa.field("py_m", pa.float64(), nullable=False),
        pa.field("psi_rel_rad", pa.float64(), nullable=False),
        pa.field("v_r_mps", pa.float64(), nullable=False),
        pa.field("v_h_mps", pa.float64(), nullable=False),
        # the human box the monitor asked for, and the bank entry it got (outward)
        pa.field("a_lo_mps2", pa.float64(), nullable=False),
        pa.field("a_hi_mps2", pa.float64(), nullable=False),
        pa.field("w_lo_radps", pa.float64(), nullable=False),
        pa.field("w_hi_radps", pa.float64(), nullable=False),
        pa.field("entry", pa.int32(), nullable=False),
        pa.field("entry_a_lo_mps2", pa.float64(), nullable=False),
        pa.field("entry_a_hi_mps2", pa.float64(), nullable=False),
        pa.field("entry_w_lo_radps", pa.float64(), nullable=False),
        pa.field("entry_w_hi_radps", pa.float64(), nullable=False),
        # V at the state (inf outside the grid's px/py extent), the level there (the
        # calibrated field's or the constant) and the (px, py) slice area of {V <= level}
        pa.field("value", pa.float64(), nullable=False),
        pa.field("level_m", pa.float64(), nullable=False),
        pa.field("area_m2", pa.float64(), nullable=False),
        pa.field("inside", pa.bool_(), nullable=False),  # value <= level_m: a breach
        # the bank entry's box does not contain the box of the controls the human applied
        # over the next T (the oracle's box): the BRT did not cover what the human did; with
        # sub-horizons, on some sub-horizon the entry's box does not contain the oracle's
        # box of that sub-horizon (the driver's controls inside it)
        pa.field("box_miss", pa.bool_(), nullable=False),
        # the same for the box the monitor asked for, before rounding out to the lattice
        pa.field("box_miss_requested", pa.bool_(), nullable=True),
        # m^2, the slice area of the time-varying oracle's entry (its box per sub-horizon;
        # one sub-horizon: the oracle's own area)
        pa.field("tv_oracle_area_m2", pa.float64(), nullable=True),
        pa.field("belief", pa.list_(pa.float64()), nullable=True),
        pa.field("n_candidates_kept", pa.int32(), nullable=True),
    ]
)

RESULT_KEYS = (
    pa.field("interaction_id", pa.string(), nullable=False),
    pa.field("scenario", pa.string(), nullable=False),
    pa.field("monitor", pa.string(), nullable=False),
)


def results_schema() -> pa.Schema:
    """``results.parquet``: the keys, then one column per registered per-interaction
    quantity (:func:`bayesbrt_cli.metrics.result_columns`, where each column's
    definition lives), read at call time so that a metric registered later is written."""
    return pa.schema([*RESULT_KEYS, *result_fields()])


# the format's own columns: n_steps_available, n_steps (replayed, up to and incl. the
# breach), violated, breach_step, breach_time_s; over-conservatism against
# least_conservative (mean over the steps before the breach whose least-conservative area
# is > 0, null when there is none), n_steps_scored, n_steps_lc_zero (excluded, not divided
# by); mean_area_m2; box misses of the n_steps replayed (the entry's box, the box asked for
# before rounding to the lattice, and both per sub-horizon, nearest first: a step missing on
# several counts in each and in n_steps_box_miss once); the time-varying oracle against the
# paper's one-box oracle over the same steps as mean_overconservatism_pct (0 with one
# sub-horizon) and its mean area; paired against full (mean over the steps before either
# one's breach, A_lc > 0, of the monitor's over-conservatism minus full's, points) and
# n_steps_paired
RESULTS_SCHEMA = results_schema()

SKIPPED_SCHEMA = pa.schema(
    [
        pa.field("interaction_id", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("reason", pa.string(), nullable=False),
    ]
)


def read_manifest(replay_dir: Path) -> dict:
    path = replay_dir / "manifest.json"
    if not replay_dir.is_dir():
        raise InputError(
            str(replay_dir), "", "not a folder; give the --out folder of bayesbrt replay"
        )
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(
            str(path), "", "missing: not a replay folder (or the replay did not finish)"
        ) from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise InputError(str(path), "", f"not readable JSON ({err})") from None
    if not isinstance(manifest, dict):
        raise InputError(str(path), "", "not a JSON object")
    for key in ("config_hash", "config", "level"):
        if key not in manifest:
            raise InputError(str(path), key, "missing key")
    if not isinstance(manifest["level"], int | float) or not np.isfinite(manifest["level"]):
        raise InputError(str(path), "level", f"must be a finite number, got {manifest['level']!r}")
    return manifest


def read_table(path: Path, schema: pa.Schema, config_hash: str, columns=None) -> pa.Table:
    """A replay Parquet file, refused when unreadable, missing columns, or made under
    another config hash."""
    wanted = columns if columns is not None else schema.names
    try:
        present = pq.read_schema(path).names  # before reading: a missing column names itself
        missing = [c for c in wanted if c not in present]
        table = None if missing else pq.read_table(path, columns=columns)
    except FileNotFoundError:
        raise InputError(str(path), "", "missing; rerun bayesbrt replay") from None
    except (OSError, pa.ArrowException) as err:
        raise InputError(
            str(path), "", f"not a readable Parquet file ({err}); rerun bayesbrt replay"
        ) from None
    if missing:
        raise InputError(
            str(path),
            "columns",
            f"missing {', '.join(missing)}; rerun bayesbrt replay (an older format?)",
        )
    meta = table.schema.metadata or {}
    found = meta.get(b"config_hash", b"").decode()
    if found != config_hash:
        raise InputError(
            str(path),
            "metadata config_hash",
            f"{found or 'none'!r} differs from the replay manifest's {config_hash!r}; "
            "the folder mixes outputs of different runs: rerun bayesbrt replay",
        )
    return table


_STEPS_FILE = re.compile(r"^\d{5}\.parquet$")  # steps/NNNNN.parquet: replay's own


def step_shards(replay_dir: Path, manifest: dict) -> list[Path]:
    """The step files of a replay generation: ``steps/NNNNN.parquet`` for each of the
    manifest's ``n_shards`` that exists (every such name where the manifest does not say),
    so that files put into ``steps/`` by anyone else are never read as steps."""
    folder = Path(replay_dir) / "steps"
    n = manifest.get("n_shards")
    if isinstance(n, int) and not isinstance(n, bool) and n >= 0:
        return [p for p in (folder / f"{k:05d}.parquet" for k in range(n)) if p.is_file()]
    return sorted(p for p in folder.glob("*.parquet") if _STEPS_FILE.match(p.name))


def _check_counts(manifest: dict, results: pd.DataFrame, skipped: pd.DataFrame, path: Path):
    """Where a replay folder has no seal: its manifest's counts must be those of its
    tables (InputError otherwise): results from another replay copied over this one's
    are refused rather than reported under this one's manifest."""
    found = {
        "n_replayed": int(results["interaction_id"].nunique()),
        "n_skipped": len(skipped),
    }
    differ = [
        f"{key} {manifest[key]} in manifest.json, {value} in the tables"
        for key, value in found.items()
        if isinstance(manifest.get(key), int) and manifest[key] != value
    ]
    violations = manifest.get("violations")
    if isinstance(violations, dict):
        for monitor, count in violations.items():
            value = int(results.loc[results["monitor"] == monitor, "violated"].sum())
            if isinstance(count, int) and count != value:
                differ.append(f"violated {monitor} {count} in manifest.json, {value} in results")
    if differ:
        raise InputError(
            str(path),
            "",
            f"does not match the folder's manifest ({'; '.join(differ[:4])}): the folder "
            "mixes files of different replays; rerun bayesbrt replay into it",
        )


def read_replay(
    replay_dir: Path, verify_steps: bool = False
) -> tuple[dict, pd.DataFrame, pd.DataFrame, list[Path]]:
    """(manifest, results, skipped, step shard paths) of a replay folder, validated.

    Raises InputError for a missing or corrupted manifest, results or skipped file, for
    files that were not published together (checked against the generation's seal:
    the manifest, results and skipped, and the step files with ``verify_steps``; by the
    manifest's counts where there is no seal), and NothingUsableError when results has
    no row. A replay folder's current generation is resolved once, so that every file
    comes from the same complete set."""
    given = replay_dir = Path(replay_dir)
    if replay_dir.is_dir() and not (replay_dir / "manifest.json").exists():
        read_manifest(replay_dir)  # its message names the folder given, not a generation
    replay_dir = current_generation(replay_dir) or replay_dir
    checked = ("manifest.json", "results.parquet", "skipped.parquet")
    sealed = verify_generation(replay_dir, checked + (("steps",) if verify_steps else ()), given)
    manifest = read_manifest(replay_dir)
    config_hash = str(manifest["config_hash"])
    results = read_table(replay_dir / "results.parquet", RESULTS_SCHEMA, config_hash)
    skipped_path = replay_dir / "skipped.parquet"
    skipped = (
        read_table(skipped_path, SKIPPED_SCHEMA, config_hash).to_pandas()
        if skipped_path.exists()
        else pd.DataFrame({n: pd.Series(dtype=str) for n in SKIPPED_SCHEMA.names})
    )
    if results.num_rows == 0:
        reasons = skipped["reason"].value_counts().to_dict()
        detail = ", ".join(f"{n} {r}" for r, n in reasons.items()) or "none skipped either"
        raise NothingUsableError(
            f"{replay_dir / 'results.parquet'}: no interaction was replayed ({detail})"
        )
    results = results.to_pandas()
    if not sealed:
        _check_counts(manifest, results, skipped, given / "results.parquet")
    return manifest, results, skipped, step_shards(replay_dir, manifest)


# ---------------------------------------------------------------------------- the writer

# the published set (a generation of OUT: see bayesbrt_cli.formats.files); steps/ holds a
# hard link to every shard's steps file
PUBLISHED_NAMES = ("manifest.json", "results.parquet", "skipped.parquet", "steps")


def owned(name: str) -> bool:
    """Whether an entry of a published replay set is the replay's own."""
    return name in PUBLISHED_NAMES or bool(_STEPS_FILE.match(name))


def added_result_columns() -> tuple[str, ...]:
    """The results columns of metrics registered beyond the format's own (none normally)."""
    return tuple(c.name for c in result_columns() if c.name not in SHIPPED_RESULT_COLUMNS)


def units() -> dict[str, str]:
    """The ``units`` metadata: :data:`UNITS`, and those of the added results columns."""
    added = set(added_result_columns())
    return UNITS | {c.name: c.unit for c in result_columns() if c.name in added and c.unit}


def table_metadata(
    run_key: str, config_hash: str, bank_config_hash: str, belief_labels
) -> dict[bytes, bytes]:
    """The schema metadata of every replay table: what it was made from and its units;
    ``belief_labels`` {monitor: labels} of the beliefs in the step records."""
    meta = {
        "bayesbrt_version": __version__,
        "config_hash": config_hash,
        "bank_config_hash": bank_config_hash,
        "run_key": run_key,
        "belief_labels": json.dumps(belief_labels),
        "units": json.dumps(units()),
    }
    return {k.encode(): v.encode() for k, v in meta.items()}


def write_table(path: Path, frame: pd.DataFrame, schema: pa.Schema, meta: dict) -> None:
    """One replay table from its rows (a pandas frame in ``schema``'s columns), atomically."""
    write_parquet(path, pa.Table.from_pandas(frame, schema=schema, preserve_index=False), meta)


def replay_manifest(
    *,
    config_hash: str,
    config: dict,
    interactions: Path,
    bank_folder: Path,
    bank_config_hash: str,
    level,
    monitors: tuple[str, ...],
    oracle_monitor: str,
    n_interactions: int,
    results: pd.DataFrame,
    skipped: pd.DataFrame,
    n_shards: int,
    n_shards_reused: int,
    n_shards_recomputed_damaged: int,
    messages: list[str],
    violations: dict[str, int],
    n_jobs: int,
    backend: str,
    seconds: float,
) -> dict:
    """``manifest.json`` of a replay: its inputs (resolved paths), the ``level`` (a
    :class:`~bayesbrt_cli.reach.levels.Level`), the counts of its tables, the shards and
    how they ran, the machine."""
    return {
        "format": VERSION,
        "bayesbrt_version": __version__,
        "config_hash": config_hash,
        "config": config,
        "interactions": str(Path(interactions).resolve()),
        "bank": str(Path(bank_folder).resolve()),
        "bank_config_hash": bank_config_hash,
        "level": level.max_m,
        "level_kind": "field" if level.is_field else "constant",
        "level_description": level.describe(),
        "level_key": level.key,
        "monitors": list(monitors),
        "oracle_monitor": oracle_monitor,
        "n_interactions": n_interactions,
        "n_replayed": int(results["interaction_id"].nunique()),
        "n_skipped": len(skipped),
        "skipped_reasons": skipped["reason"].value_counts().to_dict(),
        "n_shards": n_shards,
        "n_shards_reused": n_shards_reused,
        "n_shards_recomputed_damaged": n_shards_recomputed_damaged,
        "messages": messages,
        "violations": violations,
        "n_jobs": n_jobs,
        "backend": backend,
        "seconds": round(seconds, 2),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
    }


def write_manifest(path: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=2) + "\n"
    write_atomic(path, lambda p: p.write_text(text))


# ---------------------------------------------------------------------------------------
# the shards: replay's resumable working files under OUT/shards/
# ---------------------------------------------------------------------------------------

SHARD_FILE = re.compile(r"^\d{5}\.((steps|results|skipped)\.parquet|json)$")  # under shards/


def shard_paths(out: Path, k: int) -> dict[str, Path]:
    """Shard ``k``'s three files under ``OUT/shards/``: steps, results and skipped."""
    return {
        "steps": out / "shards" / f"{k:05d}.steps.parquet",
        "results": out / "shards" / f"{k:05d}.results.parquet",
        "skipped": out / "shards" / f"{k:05d}.skipped.parquet",
    }


def shard_checksum_path(out: Path, k: int) -> Path:
    """A shard's checksums (``shards/NNNNN.json``): its run key and the SHA-256 of each of
    its three files, written after them."""
    return out / "shards" / f"{k:05d}.json"


def shard_done(out: Path, k: int, run_key: str) -> bool | None:
    """True: finished with this key and its files verify; False: absent, unfinished (no
    checksums yet) or of another key; None: unreadable, or a file whose checksum differs
    from the one written with it (edited since: recomputed, never trusted)."""
    paths = shard_paths(out, k)
    if not all(p.exists() for p in paths.values()):
        return False
    try:
        keys = {pq.read_schema(p).metadata.get(b"run_key", b"").decode() for p in paths.values()}
        for p in paths.values():
            pq.ParquetFile(p).metadata  # noqa: B018  (footer readable)
    except (OSError, pa.ArrowException, AttributeError):
        return None
    if keys != {run_key}:
        return False
    try:
        sums = json.loads(shard_checksum_path(out, k).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False  # killed before its checksums were written
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(sums, dict) or sums.get("run_key") != run_key:
        return None
    try:
        verified = all(
            sums.get("sha256", {}).get(name) == sha256_file(p) for name, p in paths.items()
        )
    except (OSError, AttributeError):
        return None
    return True if verified else None


def write_shard(
    out: Path,
    k: int,
    steps: list[pa.Table],
    results: list[pd.DataFrame],
    skipped: list[dict],
    meta: dict[bytes, bytes],
    run_key: str,
) -> None:
    """Shard ``k``'s files, each atomically: the interactions' step tables (STEPS_SCHEMA)
    concatenated, the skipped records ({interaction_id, scenario, reason}), the result
    rows (results last), then the checksums that mark the shard finished."""
    paths = shard_paths(out, k)
    steps_table = pa.concat_tables(steps).combine_chunks() if steps else STEPS_SCHEMA.empty_table()
    write_parquet(paths["steps"], steps_table, meta)
    write_table(
        paths["skipped"], pd.DataFrame(skipped, columns=SKIPPED_SCHEMA.names), SKIPPED_SCHEMA, meta
    )
    schema = results_schema()
    write_table(
        paths["results"],
        pd.concat(results, ignore_index=True) if results else schema.empty_table().to_pandas(),
        schema,
        meta,
    )
    sums = {"run_key": run_key, "sha256": {n: sha256_file(p) for n, p in paths.items()}}
    text = json.dumps(sums, indent=1) + "\n"
    write_atomic(shard_checksum_path(out, k), lambda p: p.write_text(text, encoding="utf-8"))


def shard_steps_checksum(out: Path, k: int) -> str:
    """The SHA-256 of shard ``k``'s steps file, as its checksums record it (hashed again
    where they cannot be read)."""
    try:
        return str(
            json.loads(shard_checksum_path(out, k).read_text(encoding="utf-8"))["sha256"]["steps"]
        )
    except (OSError, ValueError, KeyError, TypeError):
        return sha256_file(shard_paths(out, k)["steps"])


def remove_other_shards(out: Path, n_shards: int) -> None:
    """Delete the shard files of an earlier, larger selection: those of ``OUT/shards/``
    named as replay names them (SHARD_FILE) beyond the first ``n_shards``; nothing else."""
    wanted = {
        p.name
        for k in range(n_shards)
        for p in (*shard_paths(out, k).values(), shard_checksum_path(out, k))
    }
    for f in (out / "shards").iterdir():
        if SHARD_FILE.match(f.name) and f.name not in wanted:
            f.unlink()
