"""The ``report`` stage: a replay folder in, the evaluation table and figures out.

Reads (bayesbrt_cli/formats/replay.py)::

    REPLAY_DIR/manifest.json, results.parquet, skipped.parquet, steps/NNNNN.parquet

Writes (each file atomically; bayesbrt_cli/formats/report.py)::

    OUT/summary.parquet, summary.md, figures/

The stage reads, calls :mod:`bayesbrt_cli.report` (the aggregation, the Markdown, the
figures and which interactions they draw) and writes; it returns a :class:`ReportSummary`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli.config import Config, config_differences, config_from_dict
from bayesbrt_cli.errors import (
    BankError,
    BayesbrtError,
    InputError,
    OtherConfigError,
)
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.files import (
    folder_lock,
    publish_generation,
    refuse_foreign_output,
    remove_leftovers,
    save_figure,
    stage_generation,
)
from bayesbrt_cli.formats.replay import (
    STEPS_SCHEMA,
    read_replay,
    read_table,
)
from bayesbrt_cli.formats.report import (
    PUBLISHED_NAMES,
    owned,
    summary_metadata,
    write_summary,
)
from bayesbrt_cli.report.aggregate import headline, override_shares, summarize
from bayesbrt_cli.report.html import HTML_FOLDER
from bayesbrt_cli.report.html import owns as html_owns
from bayesbrt_cli.report.html_pages import write_html
from bayesbrt_cli.report.markdown import summary_markdown
from bayesbrt_cli.report.selection import (
    DEFAULT_BETAS,
    belief_axes,
    choose_interactions,
    replayed_level,
    safe_name,
    slice_steps,
)
from bayesbrt_cli.vocab import ORACLE_MONITOR

__all__ = ["ReportSummary", "report"]

_OVERRIDE_COLUMNS = ["interaction_id", "scenario", "monitor", "value", "level_m", "entry"]


def _owned(name: str) -> bool:
    """Whether an entry of a published report is the stage's own: a table, a figure or
    the HTML report."""
    return owned(name) or html_owns(name)


def _check_config(cfg: Config, manifest: dict, path: Path) -> None:
    """A given config must equal the replay's outside the report section."""
    given = {k: v for k, v in json.loads(json.dumps(cfg.to_dict())).items() if k != "report"}
    stored = {k: v for k, v in manifest["config"].items() if k != "report"}
    diffs = config_differences(stored, given)
    if diffs:
        raise OtherConfigError(path, "replayed", diffs, "omit --config to use the replay's own")


def _save(fig, base: Path, formats: tuple[str, ...] = ("png",)) -> list[Path]:
    """The report's figures at 150 dpi. The summary figures also go to PDF; the
    per-interaction ones are PNG only (their PDFs took as long again to write, for
    figures nobody prints)."""
    return save_figure(fig, base, formats, dpi=150)


@dataclass(frozen=True)
class ReportSummary:
    """What a report wrote and its headline.

    Attributes:
        summary_parquet, summary_md: the tables as published (``OUT/<name>``).
        figures: every figure file written, as published.
        interactions: ``scenario/interaction_id`` of the interactions drawn.
        headline: {monitor: {column: value}} over every scenario pooled
            (:func:`bayesbrt_cli.report.aggregate.headline`).
        n_results_rows: rows of the replay's results.
        n_skipped: interactions the replay skipped.
        notes: what was left out, and why.
        html: ``OUT/html/index.html`` when the HTML report was asked for, else None.
    """

    summary_parquet: Path
    summary_md: Path
    figures: tuple[Path, ...]
    interactions: tuple[str, ...]
    headline: dict
    n_results_rows: int
    n_skipped: int
    notes: tuple[str, ...]
    html: Path | None = None


def report(
    replay_dir: Path,
    out: Path,
    cfg: Config | None = None,
    progress: bool = True,
    html: bool = False,
) -> ReportSummary:
    """Aggregate a replay folder into ``summary.parquet``, ``summary.md`` and figures.

    Args:
        replay_dir: the ``--out`` folder of ``bayesbrt replay``.
        out: the report folder (created; files in it are replaced atomically).
        cfg: the config; ``None`` uses the one stored in the replay manifest. A given
            config must match the replay's outside its ``report`` section.
        progress: tqdm progress bars.
        html: also write the browsable report ``OUT/html/``
            (:func:`bayesbrt_cli.report.html_pages.write_html`).

    Returns:
        a :class:`ReportSummary` (the paths as published).

    Raises:
        InputError: a missing or corrupted manifest, results, skipped file or step shard,
            files of another config hash, or files not published together (one copied
            over the folder's from another replay: its checksum, or the manifest's
            counts, differ).
        NothingUsableError: no replayed interaction.
        UsageError: ``cfg`` differs from the replay's config; ``out`` is another stage's
            output folder or inside one.
    """
    from tqdm.auto import tqdm

    replay_dir, out = Path(replay_dir), Path(out)
    refuse_foreign_output(out, "report")  # before any work; checked again under the lock
    manifest, results, skipped, shards = read_replay(replay_dir, verify_steps=True)
    if cfg is None:
        try:
            cfg = config_from_dict(manifest["config"], source=str(replay_dir / "manifest.json"))
        except BayesbrtError as err:
            raise InputError(str(replay_dir / "manifest.json"), "config", str(err)) from None
    else:
        _check_config(cfg, manifest, replay_dir)
    config_hash, level = str(manifest["config_hash"]), float(manifest["level"])
    band = float(max(cfg.reach.spacing_m))
    notes: list[str] = []

    # pass 1: the value column of every shard (override shares) and where each interaction is
    parts, where, labels = [], {}, None
    for shard in tqdm(shards, desc="report: steps", unit="shard", disable=not progress):
        table = read_table(shard, STEPS_SCHEMA, config_hash, columns=_OVERRIDE_COLUMNS)
        labels = labels or (table.schema.metadata or {}).get(b"belief_labels")
        frame = table.to_pandas()
        parts.append(frame)
        for key in (
            frame[["scenario", "interaction_id"]]
            .drop_duplicates()
            .itertuples(index=False, name=None)
        ):
            where.setdefault(key, shard)
    if not shards:
        notes.append("no step shards: override % and the slice and belief figures are left out")
    steps_values = pd.concat(parts, ignore_index=True) if parts else None
    overrides = override_shares(steps_values, band) if steps_values is not None else None
    entry_counts = (
        steps_values.groupby(["monitor", "entry"], observed=True)
        .size()
        .rename("n_steps")
        .reset_index()
        if steps_values is not None
        else None
    )

    summary = summarize(
        results,
        samples=cfg.report.bootstrap_samples,
        seed=cfg.report.bootstrap_seed,
        confidence=cfg.report.confidence,
        overrides=overrides,
    )
    with folder_lock(out, "report"):
        remove_leftovers(out)
        with stage_generation(out) as staged:
            figures, chosen = _write_report(
                staged,
                summary=summary,
                results=results,
                skipped=skipped,
                manifest=manifest,
                cfg=cfg,
                band=band,
                level=level,
                labels=labels,
                where=where,
                entry_counts=entry_counts,
                notes=notes,
                config_hash=config_hash,
                progress=progress,
            )
            if html:
                write_html(
                    staged,
                    manifest=manifest,
                    results=results,
                    summary=summary,
                    shards=shards,
                    cfg=cfg,
                    labels=labels,
                    figures=figures,
                    notes=notes,
                    progress=progress,
                )
            names = PUBLISHED_NAMES + ((HTML_FOLDER,) if html else ())
            publish_generation(out, staged, names, _owned)
        if not html and (out / HTML_FOLDER).is_symlink() and not (out / HTML_FOLDER).exists():
            (out / HTML_FOLDER).unlink()  # an earlier --html report's, gone with its generation
    # the paths as published: OUT/<name> (links into the new generation)
    return ReportSummary(
        summary_parquet=out / "summary.parquet",
        summary_md=out / "summary.md",
        figures=tuple(out / p.relative_to(staged) for p in figures),
        interactions=tuple(f"{s}/{i}" for s, i in chosen),
        headline=headline(summary),
        n_results_rows=len(results),
        n_skipped=len(skipped),
        notes=tuple(notes),
        html=out / HTML_FOLDER / "index.html" if html else None,
    )


def _write_report(
    out: Path,
    *,
    summary: pd.DataFrame,
    results: pd.DataFrame,
    skipped: pd.DataFrame,
    manifest: dict,
    cfg: Config,
    band: float,
    level: float,
    labels: bytes | None,
    where: dict,
    entry_counts: pd.DataFrame | None,
    notes: list[str],
    config_hash: str,
    progress: bool,
) -> tuple[list[Path], list[tuple[str, str]]]:
    """Write the summary tables and the figures into ``out`` (a staged generation); returns
    the figures' staged paths and the (scenario, interaction_id) drawn."""
    from tqdm.auto import tqdm

    from bayesbrt_cli.report import figures

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    metadata = summary_metadata(
        config_hash=config_hash,
        report_config_hash=cfg.section_hash("report"),
        level=level,
        level_kind=str(manifest.get("level_kind", "constant")),
        override_band_m=band,
        bootstrap_samples=cfg.report.bootstrap_samples,
        bootstrap_seed=cfg.report.bootstrap_seed,
        confidence=cfg.report.confidence,
    )
    text = summary_markdown(
        summary,
        skipped,
        manifest,
        cfg.report.bootstrap_samples,
        cfg.report.bootstrap_seed,
        cfg.report.confidence,
        band,
    )
    write_summary(out, summary, text, metadata)

    paths = _save(
        figures.evaluation_figure(summary, cfg.report.confidence),
        fig_dir / "evaluation",
        ("png", "pdf"),
    )
    chosen = [k for k in choose_interactions(results, cfg.report.slice_interactions) if k in where]
    bank = None
    if chosen:
        try:
            bank = load_bank(manifest.get("bank", ""))
            slice_level = replayed_level(bank, manifest)
        except BankError as err:
            bank = None
            notes.append(f"slice figures left out: {err}")
    roles = betas = None
    for scenario, interaction in tqdm(chosen, desc="report: figures", disable=not progress):
        shard = where[(scenario, interaction)]
        try:
            rows = pq.read_table(
                shard,
                filters=[("interaction_id", "=", interaction), ("scenario", "=", scenario)],
            ).to_pandas()
        except (OSError, pa.ArrowException) as err:
            raise InputError(str(shard), "", f"not a readable Parquet file ({err})") from None
        name = safe_name(
            interaction
            if len(set(i for _, i in chosen)) == len(chosen)
            else f"{scenario}_{interaction}"
        )
        if bank is not None:
            fig = figures.slice_figure(
                bank,
                rows,
                slice_steps(rows, cfg.report.slice_times),
                slice_level,
                cfg.vehicle.length_m,
                cfg.vehicle.width_m,
            )
            paths += _save(fig, fig_dir / f"slices_{name}")
        if roles is None:
            beliefs = rows["belief"].dropna()
            n = len(beliefs.iloc[0]) if len(beliefs) else 6
            human = getattr(cfg, "human", None)
            roles, betas = belief_axes(labels, n, tuple(getattr(human, "betas", DEFAULT_BETAS)))
        paths += _save(figures.belief_figure(rows, roles, betas), fig_dir / f"belief_{name}")
        paths += _save(figures.box_trace_figure(rows), fig_dir / f"boxes_{name}")
    if entry_counts is not None and not entry_counts.empty:
        boxes, note = (bank.boxes if bank is not None else None), ""
        if bank is not None and len(bank.sub_horizons_s) > 2:
            # a schedule's hull is the full box where the far lattice holds only it: label
            # by the nearest sub-horizon's box; the oracle's entries are the one-box bank's
            boxes, note = bank.schedules[:, 0], " (boxes: the nearest sub-horizon's)"
            entry_counts = entry_counts[entry_counts["monitor"] != ORACLE_MONITOR]
        fig = figures.entry_histogram_figure(entry_counts, boxes, title_note=note)
        paths += _save(fig, fig_dir / "entries", ("png", "pdf"))

    return paths, chosen
