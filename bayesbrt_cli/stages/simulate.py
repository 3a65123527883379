"""The ``simulate`` stage: rows of closed-loop interactions (scene x human x monitor), the
paper's Tables I-III side by side with ours, figures. Reads a bank, writes files.

Layout of an output folder::

    rows/<scene>__<human>__<monitor>.parquet   one row per interaction (RESULTS_SCHEMA)
    steps/<scene>__<human>__<monitor>.parquet  one row per step (STEPS_SCHEMA)
    summary.parquet, summary.md                 every (scene, human, monitor) run here
    table1_roundabout.*, table2_highway.*, table3_ablations.*  (when their rows exist)
    figures/<scene>__<human>_trajectories.{png,pdf}, ..._belief.{png,pdf}

The folder is the study's own: its ``.lock`` names ``simulate``, and another stage's
output folder (or one inside it) is refused before anything is written
(:func:`bayesbrt_cli.formats.files.folder_lock`); the default bank ``OUT/bank`` is the one
other stage's folder it holds. A row's two files are written atomically and carry a run key (the config hash, the number
of interactions, the bank's config hash and entry checksums, the level): a rerun skips
every row whose files are current (resumable per row), and recomputes rows made with
another bank.

The rows run through :mod:`bayesbrt_cli.simulate.study`, the metrics and the tables are
:mod:`bayesbrt_cli.simulate.tables`, the recipe and the files' schemas
:mod:`bayesbrt_cli.formats.study`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli.config import Config, SimulationConfig, bounds_of
from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.formats.bank import CALIBRATION_REVISION, SOLVER_REVISION, load_bank, revisions
from bayesbrt_cli.formats.files import (
    folder_lock,
    remove_leftovers,
    save_figure,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.formats.keys import config_hash, simulate_run_key
from bayesbrt_cli.formats.study import (
    RESULTS_SCHEMA,
    STEPS_SCHEMA,
    check_row_names,
    load_recipe,
    recipe_config,
)
from bayesbrt_cli.processes import cap_workers, check_workers, run_in_workers
from bayesbrt_cli.simulate.scenes import make_scene
from bayesbrt_cli.simulate.study import run_interactions, study_level
from bayesbrt_cli.simulate.tables import (
    summarize,
    summary_markdown,
    table_i_ii,
    table_i_ii_markdown,
    table_iii,
    table_iii_markdown,
)
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.vocab import PROPOSED_MONITOR

__all__ = [
    "SimulateSummary",
    "StudySummary",
    "open_study_bank",
    "refuse_unconfigured_build",
    "run_study",
    "simulate",
]


# ----------------------------------------------------------------------------- summaries


@dataclass(frozen=True)
class SimulateSummary:
    """What :func:`simulate` wrote and its rows.

    Attributes:
        rows: one read-only mapping per (scene, human, monitor) run, in the order asked
            for: the columns of ``summary.parquet``
            (:func:`~bayesbrt_cli.simulate.tables.summarize`): ``scene``, ``human``,
            ``monitor``, ``interactions`` and ``collisions`` (counts); ``cr_pct`` with
            ``cr_lo_pct``/``cr_hi_pct`` (collision rate, %, 95 % Wilson interval);
            ``sor_pct`` with ``sor_lo_pct``/``sor_hi_pct`` (share of steps overridden,
            %, 95 % bootstrap interval); ``overridden_interactions`` (count);
            ``reward_mean`` (dimensionless); ``rip_pairs`` (count of paired initial
            conditions, 0 for bayes or without a bayes row) with ``rip_mean_pct``,
            ``rip_std_pct``, ``rip_lo_pct``, ``rip_hi_pct`` (% , NaN without pairs).
        summary_parquet, summary_md: ``OUT/summary.parquet`` and ``OUT/summary.md``.
        figures: every figure file written (``OUT/figures/...``, PNG and PDF).
    """

    rows: tuple[Mapping[str, object], ...]
    summary_parquet: Path
    summary_md: Path
    figures: tuple[Path, ...]


@dataclass(frozen=True)
class StudySummary:
    """What :func:`run_study` wrote: the summary rows and Tables I-III.

    Attributes:
        rows: every (scene, human, monitor) row of the recipe, as
            :attr:`SimulateSummary.rows` (the columns of ``summary.parquet``).
        tables_markdown: the Markdown of each of Tables I-III that has rows, in that
            order (what ``tables.md`` holds after its header).
        written: the Parquet and Markdown files of the summary and of those tables
            (``OUT/summary.*``, ``OUT/table1_roundabout.*``, ...), in that order.
        tables_md: ``OUT/tables.md``: the study's header and the tables.
    """

    rows: tuple[Mapping[str, object], ...]
    tables_markdown: tuple[str, ...]
    written: tuple[Path, ...]
    tables_md: Path


def _frozen_rows(rows: list[dict]) -> tuple[Mapping[str, object], ...]:
    return tuple(MappingProxyType(dict(r)) for r in rows)


# ----------------------------------------------------------------------------- one row


def _row_name(scene: str, human: str, monitor: str) -> str:
    return f"{scene}__{human}__{monitor}"


def _run_key(cfg: Config, bank, n: int) -> str:
    """What a row's files depend on: the config, the number of interactions, and the bank
    itself (its config hash, every entry's checksum, the level used), so that a bank
    rebuilt or replaced under the same config is never read through stale rows."""
    level_key = study_level(bank, cfg).key
    return simulate_run_key(cfg, n, bank.manifest.get("config_hash"), bank.sha256, level_key)


def _current(path: Path, run_key: str) -> bool:
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return False
    return meta.get(b"run_key") == run_key.encode()


def run_row(
    scene, human, monitor, bank, cfg: Config, out: Path, n: int, progress: bool, workers: int = 1
):
    """Simulate ``n`` interactions of one (scene, human, monitor) row and write its two
    files; reuse them when current. With ``workers`` > 1 the initial conditions are split
    over that many processes (each opens the bank once and compiles once); the tables are
    the same as with one. Returns the row's results table."""
    from tqdm import tqdm

    name = _row_name(scene, human, monitor)
    res_path, steps_path = out / "rows" / f"{name}.parquet", out / "steps" / f"{name}.parquet"
    run_key = _run_key(cfg, bank, n)
    if _current(res_path, run_key) and _current(steps_path, run_key):
        return pq.read_table(res_path)
    results: dict[str, list] = {f.name: [] for f in RESULTS_SCHEMA}
    steps: dict[str, list] = {f.name: [] for f in STEPS_SCHEMA}
    bar = tqdm(total=n, desc=name, unit="interaction", disable=not progress, leave=False)
    if workers <= 1 or n == 1:
        done = []
        for k in range(n):
            done += run_interactions(scene, human, monitor, bank, cfg, [k])
            bar.update()
    else:
        chunks = [list(range(n))[i::workers] for i in range(workers)]
        calls = [
            (run_interactions, (scene, human, monitor, bank.folder, cfg, ks)) for ks in chunks if ks
        ]
        done = []
        for part in run_in_workers(calls, len(calls)):
            done += part
            bar.update(len(part))
        done.sort(key=lambda rs: rs[0]["interaction"])
    bar.close()
    for row, cols in done:
        for key, value in row.items():
            results[key].append(value)
        for key, value in cols.items():
            steps[key].extend(value)
    meta = {
        b"config_hash": config_hash(cfg).encode(),
        b"interactions": str(n).encode(),
        b"bank": str(bank.folder).encode(),
        b"run_key": run_key.encode(),
        b"units": b"m, rad, m/s, m/s^2, rad/s; override_rate a share; reward dimensionless",
    }
    table = pa.Table.from_pydict(results, schema=RESULTS_SCHEMA)
    step_table = pa.Table.from_pydict(steps, schema=STEPS_SCHEMA)
    for path, t in ((steps_path, step_table), (res_path, table)):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet(path, t, meta)
    return table.replace_schema_metadata(meta)


# ----------------------------------------------------------------------------- tables


def _write_table(rows: list[dict], base: Path, markdown: str, cfg: Config) -> list[Path]:
    parquet, md = base.with_suffix(".parquet"), base.with_suffix(".md")
    # snappy, pyarrow's default: these small tables were always written so
    write_parquet(
        parquet,
        pa.Table.from_pylist(rows),
        {"config_hash": config_hash(cfg), "units": "percent"},
        compression="snappy",
    )
    write_atomic(md, lambda p: p.write_text(markdown))
    return [parquet, md]


# ----------------------------------------------------------------------------- figures


def _save(fig, base: Path) -> list[Path]:
    """The study's figures: PNG and PDF at 130 dpi."""
    return save_figure(fig, base, ("png", "pdf"), dpi=130)


def _figures(out: Path, scene: str, human: str, monitors, bank, cfg: Config) -> list[Path]:
    import pandas as pd

    from bayesbrt_cli.simulate import figures

    frames = []
    for m in monitors:
        path = out / "steps" / f"{_row_name(scene, human, m)}.parquet"
        if path.exists():
            frames.append(pq.read_table(path).to_pandas())
    if not frames:
        return []
    steps = pd.concat(frames, ignore_index=True)
    written = []
    for k in range(cfg.simulation.figure_interactions):
        one = steps[steps["interaction"] == k]
        if one.empty:
            continue
        sc = make_scene(scene, cfg.simulation, k)
        level = study_level(bank, cfg)
        fig = figures.trajectory_figure(
            one, sc, bank, level, cfg.simulation.slice_times, cfg.vehicle
        )
        written += _save(fig, out / "figures" / f"{scene}__{human}__{k:02d}_trajectories")
        bay = one[one["monitor"] == PROPOSED_MONITOR]
        if len(bay):
            fig = figures.belief_figure(bay, list(cfg.human.betas))
            written += _save(fig, out / "figures" / f"{scene}__{human}__{k:02d}_belief")
    return written


# ----------------------------------------------------------------------------- entries


def refuse_unconfigured_build(folder: Path, ask: str) -> None:
    """Refuse (UsageError, before anything is written) to build or re-solve the bank at
    ``folder`` under a config nobody named: the built-in defaults are the paper's grid,
    a long build. ``ask``: the option or recipe key that names a config."""
    found = revisions(folder)
    if found == (SOLVER_REVISION, CALIBRATION_REVISION):
        return
    what = "holds no bank" if found is None else "holds a bank of an older solver revision"
    r = Config().reach
    raise UsageError(
        f"{folder} {what}; simulate builds one only under a config it is given ({ask}): "
        f"the built-in defaults are the paper's {r.n_px}x{r.n_py}x{r.n_psi}x{r.n_v}x{r.n_v} "
        "grid, a long build. Name the config to build it under, e.g. configs/simulation.toml "
        "(the study's)"
    )


def open_study_bank(bank_dir: Path | None, out: Path, cfg: Config, progress: bool):
    """The bank at ``bank_dir`` (default ``out/bank``), built there first if absent,
    solved by an older solver revision (``build_bank`` then re-solves its entries) or
    calibrated by an older calibration revision (then only recalibrated)."""

    folder = Path(bank_dir) if bank_dir is not None else out / "bank"
    # absent or unreadable: build (a foreign folder is refused there)
    if revisions(folder) != (SOLVER_REVISION, CALIBRATION_REVISION):
        build_bank(cfg, folder, progress=progress)
    return load_bank(folder, cfg)


def simulate(
    scene: str,
    human: str,
    monitors,
    out: str | Path,
    cfg: Config,
    bank_dir: str | Path | None = None,
    n: int | None = None,
    progress: bool = True,
    workers: int = 1,
    config_given: bool = True,
) -> SimulateSummary:
    """``bayesbrt simulate``: one scene and human type through every monitor asked for
    (default full and bayes); writes the rows, ``summary.parquet``/``.md`` and figures.
    Returns a :class:`SimulateSummary` (its rows:
    :func:`~bayesbrt_cli.simulate.tables.summarize`'s). Without ``config_given`` (no
    ``--config``: ``cfg`` is the built-in defaults) a bank that would have to be built is
    refused (:func:`refuse_unconfigured_build`)."""
    monitors = check_row_names(scene, human, monitors)
    check_workers(workers)
    n = cfg.simulation.interactions if n is None else n
    # the bounds simulation.interactions declares: --n 10**20 would never finish
    problem = bounds_of(SimulationConfig, "interactions").problem("--n", n)
    if problem:
        raise UsageError(problem)
    workers = cap_workers(workers, n, "--workers", ("interaction", "interactions"))
    out = Path(out)
    if not config_given:
        refuse_unconfigured_build(Path(bank_dir) if bank_dir else out / "bank", "--config")
    with folder_lock(out, "simulate"):  # another stage's folder is refused, nothing written
        remove_leftovers(out, ("rows", "steps", "figures"))
        return _simulate(scene, human, monitors, out, cfg, bank_dir, n, progress, workers)


def _simulate(
    scene, human, monitors, out: Path, cfg: Config, bank_dir, n, progress, workers
) -> SimulateSummary:
    """:func:`simulate` while it holds the output folder's lock."""
    bank = open_study_bank(Path(bank_dir) if bank_dir else None, out, cfg, progress)
    tables = [run_row(scene, human, m, bank, cfg, out, n, progress, workers) for m in monitors]
    summary = summarize(pa.concat_tables(tables))
    parquet, md = _write_table(summary, out / "summary", summary_markdown(summary), cfg)
    figures = _figures(out, scene, human, monitors, bank, cfg)
    return SimulateSummary(_frozen_rows(summary), parquet, md, tuple(figures))


def run_study(
    recipe_path: str | Path,
    out: str | Path | None = None,
    progress: bool = True,
    workers: int = 1,
) -> StudySummary:
    """Every row of a recipe, then Tables I-III (Parquet and Markdown) and the figures.
    Returns a :class:`StudySummary`."""
    check_workers(workers)
    recipe = load_recipe(recipe_path)
    cfg = recipe_config(recipe, recipe_path)
    out = Path(out) if out is not None else recipe["out"]
    if recipe["config"] is None:
        bank = Path(recipe["bank"]) if recipe["bank"] else out / "bank"
        refuse_unconfigured_build(bank, f"config in {recipe_path} [simulation]")
    with folder_lock(out, "simulate"):  # another stage's folder is refused, nothing written
        remove_leftovers(out, ("rows", "steps", "figures"))
        return _study(recipe, cfg, out, progress, workers)


def _study(recipe: dict, cfg: Config, out: Path, progress: bool, workers: int) -> StudySummary:
    """:func:`run_study` while it holds the output folder's lock."""
    n = recipe["interactions"] or cfg.simulation.interactions
    workers = cap_workers(workers, n, "--workers", ("interaction", "interactions"))
    bank = open_study_bank(Path(recipe["bank"]) if recipe["bank"] else None, out, cfg, progress)
    tables = []
    for row in recipe["rows"]:
        monitors = check_row_names(row["scene"], row["human"], row.get("monitors"))
        tables += [
            run_row(row["scene"], row["human"], m, bank, cfg, out, n, progress, workers)
            for m in monitors
        ]
        _figures(out, row["scene"], row["human"], monitors, bank, cfg)
    summary = summarize(pa.concat_tables(tables))
    written = _write_table(summary, out / "summary", summary_markdown(summary), cfg)
    texts = []
    for scene, name, title in (
        ("roundabout", "table1_roundabout", "Table I: roundabout merge"),
        ("highway", "table2_highway", "Table II: highway lane change"),
    ):
        rows = table_i_ii(summary, scene)
        if rows:
            texts.append(table_i_ii_markdown(rows, title))
            written += _write_table(rows, out / name, texts[-1], cfg)
    rows = table_iii(summary)
    if rows:
        texts.append(table_iii_markdown(rows))
        written += _write_table(rows, out / "table3_ablations", texts[-1], cfg)
    header = (
        f"# Simulated study\n\nconfig {recipe['config']}"
        + "".join(f" + {p}" for p in recipe["presets"])
        + f" (hash {cfg.hash}), bank {bank.folder}, "
        f"{n} interactions per row, BRT level {study_level(bank, cfg).describe()} + band "
        f"{cfg.simulation.safety_band_m:g}.\n\n"
    )
    write_atomic(out / "tables.md", lambda p: p.write_text(header + "\n".join(texts)))
    return StudySummary(_frozen_rows(summary), tuple(texts), tuple(written), out / "tables.md")
