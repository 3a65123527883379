"""The ``report`` stage: a replay folder in, the evaluation table and figures out.

Reads (bayesbrt_cli/formats/replay.py)::

    REPLAY_DIR/manifest.json, results.parquet, skipped.parquet, steps/NNNNN.parquet

Writes (each file atomically)::

    OUT/summary.parquet   SUMMARY_SCHEMA: scenario x monitor (and "all"), metrics with
                          bootstrap intervals; config hash, level, bootstrap settings in
                          the metadata
    OUT/summary.md        the same table in Markdown, skipped interactions by reason
    OUT/figures/          evaluation.{png,pdf}, slices_<id>.{png,pdf}, belief_<id>.{png,pdf}
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli.config import Config, config_differences, config_from_dict
from bayesbrt_cli.datasets.interaction.lanelet_map import load_lanelet_map
from bayesbrt_cli.errors import (
    BankError,
    BayesbrtError,
    InputError,
    OtherConfigError,
)
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.files import (
    folder_lock,
    link_or_copy,
    publish_generation,
    refuse_foreign_output,
    remove_leftovers,
    save_figure,
    stage_generation,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.formats.ingest import (
    ingest_generation,
    load_interactions,
    map_files,
    read_interaction_data,
)
from bayesbrt_cli.formats.keys import report_config_hash
from bayesbrt_cli.formats.replay import (
    STEPS_SCHEMA,
    read_replay,
    read_table,
)
from bayesbrt_cli.formats.report import SUMMARY_SCHEMA
from bayesbrt_cli.report import html as html_report
from bayesbrt_cli.report.aggregate import (
    ALL_SCENARIOS,
    findings_markdown,
    monitor_order,
    override_shares,
    paper_findings,
    summarize,
)
from bayesbrt_cli.report.html import HTML_FOLDER
from bayesbrt_cli.report.html import owns as html_owns
from bayesbrt_cli.report.html_data import (
    HTML_STEP_COLUMNS,
    interaction_payload,
    interaction_rows,
    lanelet_outlines,
)
from bayesbrt_cli.stats import format_interval, format_number
from bayesbrt_cli.vocab import ORACLE_MONITOR, REFERENCE_MONITOR, ROLES

__all__ = [
    "belief_axes",
    "choose_interactions",
    "report",
    "write_html",
]

DEFAULT_ROLES = ROLES
DEFAULT_BETAS = (0.1, 1.0, 20.0)
SLICE_MONITORS = (REFERENCE_MONITOR, "bayes", ORACLE_MONITOR)
_OVERRIDE_COLUMNS = ["interaction_id", "scenario", "monitor", "value", "level_m", "entry"]


def _level_text(manifest: dict) -> str:
    return manifest.get("level_description") or f"{float(manifest['level']):.4g} m"


def _replayed_level(bank, manifest: dict):
    """The :class:`~bayesbrt_cli.reach.levels.Level` the replay used, for the slice figures:
    its constant, or the bank's field when it is still the one replayed (BankError if not)."""
    from bayesbrt_cli.reach.levels import Level

    if manifest.get("level_kind", "constant") != "field":
        return Level.constant(float(manifest["level"]))
    level = bank.level
    if level.key != manifest.get("level_key"):
        raise BankError(
            f"{bank.folder}: its level field is not the one replayed (recalibrated since?)"
        )
    return level


def _check_config(cfg: Config, manifest: dict, path: Path) -> None:
    """A given config must equal the replay's outside the report section."""
    given = {k: v for k, v in json.loads(json.dumps(cfg.to_dict())).items() if k != "report"}
    stored = {k: v for k, v in manifest["config"].items() if k != "report"}
    diffs = config_differences(stored, given)
    if diffs:
        raise OtherConfigError(path, "replayed", diffs, "omit --config to use the replay's own")


def belief_axes(
    labels: bytes | None, n: int, betas: tuple[float, ...] = DEFAULT_BETAS
) -> tuple[list[str], list[float]]:
    """Roles and betas of a flattened role-major belief from the shard's ``belief_labels``
    metadata (a JSON list like ["leader/0.1", ...] or {"roles": [...], "betas": [...]});
    else the design's roles (leader first) x ``betas`` (the config's ``human.betas``)."""
    try:
        data = json.loads(labels) if labels else None
    except ValueError:
        data = None
    if isinstance(data, dict) and "bayes" in data:  # the replay's {monitor: labels}
        data = data["bayes"]
    if isinstance(data, dict) and "roles" in data and "betas" in data:
        roles, betas = [str(r) for r in data["roles"]], [float(b) for b in data["betas"]]
        if len(roles) * len(betas) == n:
            return roles, betas
    if isinstance(data, list) and len(data) == n and all(isinstance(x, str) for x in data):
        pairs = []
        for label in data:
            numbers = re.findall(r"[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?", label)
            words = re.findall(r"[A-Za-z_]+", label.replace("beta", " "))
            if numbers and words:
                pairs.append((words[0], float(numbers[-1])))
        roles = list(dict.fromkeys(r for r, _ in pairs))
        betas = list(dict.fromkeys(b for _, b in pairs))
        if len(pairs) == n and len(roles) * len(betas) == n:
            return roles, betas
    if n == len(DEFAULT_ROLES) * len(betas):
        return list(DEFAULT_ROLES), [float(b) for b in betas]
    return ["all roles"], [float(i) for i in range(n)]


def choose_interactions(results: pd.DataFrame, k: int) -> list[tuple[str, str]]:
    """(scenario, interaction_id) of the interactions drawn in the slice and belief
    figures, deterministically: the ``k`` with the largest mean-area difference between
    full and bayes (ties by id), plus the first interaction bayes violated (by scenario
    and id) when none of those is violated by it. Without both monitors: the first ``k``
    interactions by scenario and id."""
    frame = results.astype({"scenario": str, "interaction_id": str})
    keys = ["scenario", "interaction_id"]
    areas = frame.pivot_table(index=keys, columns="monitor", values="mean_area_m2", aggfunc="first")
    if REFERENCE_MONITOR in areas and "bayes" in areas:
        diff = (areas[REFERENCE_MONITOR] - areas["bayes"]).fillna(-np.inf).rename("diff")
        order = diff.reset_index().sort_values(["diff", *keys], ascending=[False, True, True])
        chosen = list(order[keys].itertuples(index=False, name=None))[:k]
        violated = frame[(frame["monitor"] == "bayes") & frame["violated"]].sort_values(keys)
        picks = list(violated[keys].itertuples(index=False, name=None))
        if picks and not set(picks) & set(chosen):
            chosen.append(picks[0])
        return chosen
    return sorted(set(frame[keys].itertuples(index=False, name=None)))[:k]


def _slice_steps(steps: pd.DataFrame, n: int) -> list[int]:
    """``n`` steps spread evenly over those where any drawn monitor has a row; bayes's
    breach step is always among them."""
    drawn = steps[steps["monitor"].isin(SLICE_MONITORS)]
    pool = np.unique((drawn if len(drawn) else steps)["step"].to_numpy())
    picks = sorted(set(pool[np.linspace(0, len(pool) - 1, min(n, len(pool))).round().astype(int)]))
    breach = steps[(steps["monitor"] == "bayes") & steps["inside"]]["step"]
    if len(breach) and int(breach.iloc[0]) not in picks:
        b = int(breach.iloc[0])
        picks[int(np.argmin([abs(p - b) for p in picks]))] = b
        picks = sorted(set(picks))
    return [int(p) for p in picks]


def _safe_name(interaction: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", interaction).strip("_") or "interaction"


def _save(fig, base: Path, formats: tuple[str, ...] = ("png",)) -> list[Path]:
    """The report's figures at 150 dpi. The summary figures also go to PDF; the
    per-interaction ones are PNG only (their PDFs took as long again to write, for
    figures nobody prints)."""
    return save_figure(fig, base, formats, dpi=150)


def _ci(row, name: str) -> str:
    return format_interval(row[name], row[f"{name}_ci_lo"], row[f"{name}_ci_hi"])


def summary_markdown(
    summary: pd.DataFrame, skipped: pd.DataFrame, manifest: dict, cfg: Config, band: float
) -> str:
    """The Markdown report: the table, skipped interactions by reason, the definitions."""
    conf = f"{cfg.report.confidence:.0%}"
    lines = [
        "# bayesbrt report",
        "",
        f"Replay config hash `{manifest['config_hash']}`, BRT level {_level_text(manifest)}, "
        f"{cfg.report.bootstrap_samples} bootstrap resamples of interactions "
        f"(seed {cfg.report.bootstrap_seed}); brackets: {conf} percentile intervals.",
        "",
        "| scenario | monitor | interactions | violated | violation % | over-conservatism % "
        "| vs full (pp) | paired vs full (pp) | headroom recovered % | box miss % "
        "| box miss, requested % | time-varying oracle % | unscored | steps "
        "| steps A_lc = 0 (excluded) | override % |",
        "| --- | --- | ---: | ---: | --- | --- | --- | --- | --- | --- | --- | --- "
        "| ---: | ---: | ---: | ---: |",
    ]
    for _, row in summary.iterrows():
        lines.append(
            f"| {row['scenario']} | {row['monitor']} | {row['n_interactions']} "
            f"| {row['n_interactions_violated']} | {_ci(row, 'violation_pct')} "
            f"| {_ci(row, 'mean_overconservatism_pct')} | {_ci(row, 'overconservatism_vs_full_pct')} "
            f"| {_ci(row, 'paired_overconservatism_vs_full_pct')} "
            f"| {_ci(row, 'headroom_recovered_pct')} | {_ci(row, 'box_miss_pct')} "
            f"| {_ci(row, 'box_miss_requested_pct')} "
            f"| {_ci(row, 'tv_oracle_overconservatism_pct')} "
            f"| {row['n_interactions_unscored']} | {row['n_steps']} | {row['n_steps_lc_zero']} "
            f"| {format_number(row['override_pct'])} |"
        )
    lines += _below_oracle_lines(summary)
    lines += _sub_horizon_lines(summary)
    if (summary["monitor"] == "bayes").any() and (summary["monitor"] == "full").any():
        lines += ["", "## The paper's four findings for the bayes monitor", ""]
        lines += findings_markdown(paper_findings(summary))
    lines += ["", "## Skipped interactions", ""]
    if skipped.empty:
        lines.append("None.")
    else:
        lines += ["| scenario | reason | interactions |", "| --- | --- | ---: |"]
        counts = skipped.groupby(["scenario", "reason"]).size().reset_index(name="n")
        for _, row in counts.sort_values(["scenario", "reason"]).iterrows():
            lines.append(f"| {row['scenario']} | {row['reason']} | {row['n']} |")
        lines.append(f"| {ALL_SCENARIOS} | (every reason) | {len(skipped)} |")
    lines += [
        "",
        "## Definitions",
        "",
        "- over-conservatism %: per interaction, the mean over the steps before the monitor's "
        "breach of (A_m - A_lc) / A_lc x 100 (A: the BRT's area in the (px, py) slice, lc: the "
        "least-conservative oracle); steps with A_lc = 0 are counted and excluded; then the mean "
        "over interactions (unscored: interactions with no such step, excluded). Negative "
        "values are kept.",
        "- vs full: the paired mean over interactions of (over-conservatism of the monitor - that "
        "of full), in percentage points.",
        "- paired vs full: the same difference over only the steps both monitors replayed "
        "(before either one's breach), so a monitor that breaches later is not scored on more "
        "steps; per interaction, then the mean over interactions.",
        "- box miss %: replayed steps at which the monitor's bank entry did not contain the "
        "box of the controls the human applied over the next T (the oracle's box) / replayed "
        "steps, pooled; the cost of pruning. The full box never misses. With sub-horizons a "
        "step misses when the entry's box on any sub-horizon does not contain the driver's "
        "controls inside that sub-horizon.",
        "- box miss, requested %: the same for the box the monitor asked for, before it was "
        "rounded out to the bank's lattice (the rounding hides some of its misses).",
        "- headroom recovered %: -(paired vs full) / (over-conservatism of full - that of "
        "the oracle) x 100, each a mean over interactions: the share of the full BRT's "
        "excess over the oracle the monitor removes (100 % for the oracle, 0 for full).",
        "- time-varying oracle %: the over-conservatism (against the one-box oracle, %) of "
        "the oracle whose box changes per sub-horizon (the driver's controls inside each), "
        "over the same steps as the monitor's; 0 with one sub-horizon. Over-conservatism "
        "stays measured against the one-box oracle and is not clipped: a sub-horizon "
        "monitor may fall below it.",
        "- violation %: interactions whose state entered the monitor's BRT (V <= level) / "
        "interactions.",
        f"- override %: mean over interactions of the share of replayed steps with "
        f"V <= level + {band:.3g} m (the BRT and a boundary layer one grid cell wide).",
        "- intervals: percentile bootstrap over interactions, the same resamples for every "
        "monitor of a scenario.",
        "",
    ]
    return "\n".join(lines)


def _below_oracle_lines(summary: pd.DataFrame) -> list[str]:
    """A note for every row whose mean over-conservatism lies below the oracle's 0."""
    below = summary[
        (summary["monitor"] != ORACLE_MONITOR) & (summary["mean_overconservatism_pct"] < 0)
    ]
    if below.empty:
        return []
    lines = [
        "",
        "Below the oracle (mean over-conservatism < 0, kept as it is): the monitor's BRT is "
        "smaller than the one-box oracle's, its boxes per sub-horizon being tighter than "
        "the driver's box over T:",
        "",
    ]
    for _, row in below.iterrows():
        lines.append(
            f"- {row['scenario']} / {row['monitor']}: {_ci(row, 'mean_overconservatism_pct')} "
            f"% (time-varying oracle: {format_number(row['tv_oracle_overconservatism_pct'])} %)"
        )
    return lines


def _sub_horizon_lines(summary: pd.DataFrame) -> list[str]:
    """The box-miss rates per sub-horizon where there is more than one sub-horizon."""
    per = summary["box_miss_by_sub_horizon_pct"]
    n_sub = max((len(v) for v in per if v is not None and len(v)), default=0)
    if n_sub < 2:
        return []

    def cells(values) -> str:
        if values is None or len(values) != n_sub:
            return " | ".join(["n/a"] * n_sub)
        return " | ".join(format_number(v) for v in values)

    head = " | ".join(f"k = {k}" for k in range(n_sub))
    lines = [
        "",
        "## Box miss per sub-horizon (k = 0 the nearest)",
        "",
        "Percent of replayed steps whose box on sub-horizon k (the rounded entry's, then the "
        "requested one's) did not contain the driver's controls inside it.",
        "",
        f"| scenario | monitor | entry: {head} | requested: {head} |",
        "| --- | --- |" + " ---: |" * (2 * n_sub),
    ]
    for _, row in summary.iterrows():
        lines.append(
            f"| {row['scenario']} | {row['monitor']} | {cells(row['box_miss_by_sub_horizon_pct'])} "
            f"| {cells(row['box_miss_requested_by_sub_horizon_pct'])} |"
        )
    return lines


def report(
    replay_dir: Path,
    out: Path,
    cfg: Config | None = None,
    progress: bool = True,
    html: bool = False,
) -> dict:
    """Aggregate a replay folder into ``summary.parquet``, ``summary.md`` and figures.

    Args:
        replay_dir: the ``--out`` folder of ``bayesbrt replay``.
        out: the report folder (created; files in it are replaced atomically).
        cfg: the config; ``None`` uses the one stored in the replay manifest. A given
            config must match the replay's outside its ``report`` section.
        progress: tqdm progress bars.
        html: also write the browsable report ``OUT/html/`` (:func:`write_html`).

    Returns:
        dict with ``summary_parquet``, ``summary_md``, ``figures`` (paths), ``interactions``
        (those drawn), ``headline`` ({monitor: {violation_pct, mean_overconservatism_pct}}
        over all scenarios), ``n_results_rows``, ``n_skipped``, ``notes``; with ``html``
        also ``html`` (the path of ``OUT/html/index.html``).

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
            written = _write_report(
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
                written["html"] = write_html(
                    staged,
                    manifest=manifest,
                    results=results,
                    summary=summary,
                    shards=shards,
                    cfg=cfg,
                    labels=labels,
                    figures=written["figures"],
                    notes=notes,
                    progress=progress,
                )
            names = PUBLISHED_NAMES + ((HTML_FOLDER,) if html else ())
            publish_generation(out, staged, names, _owned)
        if not html and (out / HTML_FOLDER).is_symlink() and not (out / HTML_FOLDER).exists():
            (out / HTML_FOLDER).unlink()  # an earlier --html report's, gone with its generation
    if html:
        written["html"] = out / HTML_FOLDER / "index.html"
    # the paths as published: OUT/<name> (links into the new generation)
    written["summary_parquet"] = out / "summary.parquet"
    written["summary_md"] = out / "summary.md"
    written["figures"] = [out / p.relative_to(staged) for p in written["figures"]]
    return written


# the published set (a generation of OUT: see bayesbrt_cli.formats.files)
PUBLISHED_NAMES = ("summary.parquet", "summary.md", "figures")


def _owned(name: str) -> bool:
    """Whether an entry of a published report is the stage's own: a table or a figure."""
    return (
        name in PUBLISHED_NAMES
        or (
            name.endswith((".png", ".pdf"))
            and name.startswith(("evaluation", "slices_", "belief_"))
        )
        or html_owns(name)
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
) -> dict:
    """Write the summary tables and the figures into ``out`` (a staged generation); returns
    :func:`report`'s dict with the staged paths."""
    from tqdm.auto import tqdm

    from bayesbrt_cli.report import figures

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    metadata = {
        b"config_hash": config_hash.encode(),
        b"report_config_hash": report_config_hash(cfg).encode(),
        b"level": repr(level).encode(),
        b"level_kind": str(manifest.get("level_kind", "constant")).encode(),
        b"override_band_m": repr(band).encode(),
        b"bootstrap": json.dumps(
            {
                "samples": cfg.report.bootstrap_samples,
                "seed": cfg.report.bootstrap_seed,
                "confidence": cfg.report.confidence,
                "resampling": "interactions, paired across monitors within a scenario",
            }
        ).encode(),
        b"units": b"*_pct: percent (0-100); *_vs_full_pct: percentage points; *_m2: m^2",
    }
    table = pa.Table.from_pandas(summary, schema=SUMMARY_SCHEMA, preserve_index=False)
    summary_parquet = out / "summary.parquet"
    write_parquet(summary_parquet, table, metadata)
    summary_md = out / "summary.md"
    text = summary_markdown(summary, skipped, manifest, cfg, band)
    write_atomic(summary_md, lambda p: p.write_text(text, encoding="utf-8"))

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
            slice_level = _replayed_level(bank, manifest)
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
        name = _safe_name(
            interaction
            if len(set(i for _, i in chosen)) == len(chosen)
            else f"{scenario}_{interaction}"
        )
        if bank is not None:
            fig = figures.slice_figure(
                bank,
                rows,
                _slice_steps(rows, cfg.report.slice_times),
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

    headline = {
        row["monitor"]: {
            "violation_pct": float(row["violation_pct"]),
            "mean_overconservatism_pct": float(row["mean_overconservatism_pct"]),
            "headroom_recovered_pct": float(row["headroom_recovered_pct"]),
            "box_miss_pct": float(row["box_miss_pct"]),
            "box_miss_requested_pct": float(row["box_miss_requested_pct"]),
            "n_interactions": int(row["n_interactions"]),
        }
        for _, row in summary[summary["scenario"] == ALL_SCENARIOS].iterrows()
    }
    return {
        "summary_parquet": summary_parquet,
        "summary_md": summary_md,
        "figures": paths,
        "interactions": [f"{s}/{i}" for s, i in chosen],
        "headline": headline,
        "n_results_rows": len(results),
        "n_skipped": len(skipped),
        "notes": notes,
    }


def write_html(
    staged: Path,
    *,
    manifest: dict,
    results: pd.DataFrame,
    summary: pd.DataFrame,
    shards: list[Path],
    cfg: Config,
    labels: bytes | None,
    figures: list[Path],
    notes: list[str],
    progress: bool,
) -> Path:
    """The browsable report ``staged/html/`` (:mod:`bayesbrt_cli.report.html`): the
    replay's tables, its bank (the BRT slices) and its ingest folder (tracks, reference
    paths, maps), each read once; a page per replayed interaction, built shard by shard.
    Without the bank or the ingest folder the pages leave the slices or the tracks out
    (a note says so). Returns the path of ``index.html``."""
    config_hash = str(manifest["config_hash"])
    html_notes: list[str] = []
    bank = level = None
    try:
        bank = load_bank(manifest.get("bank", ""))
        level = _replayed_level(bank, manifest)
    except BankError as err:
        bank = None
        html_notes.append(f"BRT slices left out: {err}")
    keys = set(
        zip(results["scenario"].astype(str), results["interaction_id"].astype(str), strict=True)
    )
    data, durations, maps = {}, {}, {}
    ingest_dir = manifest.get("interactions")
    try:
        if not ingest_dir:
            raise InputError("manifest.json", "interactions", "names no ingest folder")
        folder = ingest_generation(ingest_dir)
        rows, paths = load_interactions(folder, cfg)
        ids = list(zip(rows["scenario"], rows["interaction_id"], strict=True))
        rows = rows[[k in keys for k in ids]]
        ids = list(zip(rows["scenario"], rows["interaction_id"], strict=True))
        durations = dict(zip(ids, rows["duration_s"], strict=True))
        for item in read_interaction_data(folder, rows, paths):
            data[(item.scenario, item.interaction_id)] = item
        scenarios = {s for s, _ in keys}
        for scenario, osm in map_files(folder).items():
            if scenario in scenarios:
                try:
                    maps[scenario] = lanelet_outlines(load_lanelet_map(osm).lanelets)
                except BayesbrtError as err:
                    html_notes.append(f"map of {scenario} left out: {err}")
    except BayesbrtError as err:
        html_notes.append(f"tracks and maps left out (the replay's ingest folder): {err}")
    betas = tuple(getattr(getattr(cfg, "human", None), "betas", DEFAULT_BETAS))
    pages = {k: html_report.page_name(*k) for k in sorted(keys)}

    def each_page():
        axes = None
        for shard in shards:
            table = read_table(shard, STEPS_SCHEMA, config_hash, columns=HTML_STEP_COLUMNS)
            frame = table.to_pandas()
            by_monitor = results.groupby(["scenario", "interaction_id"], sort=False)
            for (scenario, interaction), rows in frame.groupby(
                ["scenario", "interaction_id"], sort=True
            ):
                key = (str(scenario), str(interaction))
                if key not in pages:
                    continue
                if axes is None:
                    beliefs = rows["belief"].dropna()
                    n = len(beliefs.iloc[0]) if len(beliefs) else 6
                    axes = belief_axes(labels, n, betas)
                item = data.get(key)
                payload = interaction_payload(
                    key[0],
                    key[1],
                    rows,
                    by_monitor.get_group(key),
                    item.frames if item is not None else None,
                    {"robot": item.robot_path_xy_m, "human": item.human_path_xy_m}
                    if item is not None
                    else {},
                    {"robot": item.robot_size_m, "human": item.human_size_m}
                    if item is not None
                    else {
                        "robot": (cfg.vehicle.length_m, cfg.vehicle.width_m),
                        "human": (cfg.vehicle.length_m, cfg.vehicle.width_m),
                    },
                    axes[0],
                    axes[1],
                    bank=bank,
                    level=level,
                    duration_s=durations.get(key),
                )
                yield html_report.InteractionPage(
                    name=pages[key],
                    title=html_report.interaction_title(*key),
                    payload=payload,
                    map_scenario=key[0] if key[0] in maps else None,
                )

    conf = f"{cfg.report.confidence:.0%}"
    head = ("scenario", "monitor", "interactions", "violated", "violation %")
    head += ("over-conservatism %", "paired vs full (pp)", "headroom recovered %")
    head += ("box miss %", "override %")
    summary_rows = tuple(
        (
            str(r["scenario"]),
            html_report.monitor_legend([r["monitor"]])[0]["label"],
            str(r["n_interactions"]),
            str(r["n_interactions_violated"]),
            _ci(r, "violation_pct"),
            _ci(r, "mean_overconservatism_pct"),
            _ci(r, "paired_overconservatism_vs_full_pct"),
            _ci(r, "headroom_recovered_pct"),
            _ci(r, "box_miss_pct"),
            format_number(r["override_pct"]),
        )
        for _, r in summary.iterrows()
    )
    findings, findings_note = None, ""
    if {"bayes", REFERENCE_MONITOR} <= set(summary["monitor"]):
        table = paper_findings(summary)
        names = list(dict.fromkeys(table["finding"]))
        cells = []
        for scenario, group in table.groupby("scenario", sort=False):
            got = {r.finding: f"{r.verdict}: {r.evidence}" for r in group.itertuples(index=False)}
            cells.append((str(scenario), *(got.get(n, "-") for n in names)))
        numbered = [f"({i}) {n}" for i, n in zip("i ii iii iv".split(), names, strict=False)]
        findings = (("scenario", *numbered), tuple(cells))
        findings_note = findings_markdown(table)[-1]
    overview = html_report.ReportOverview(
        title="bayesbrt report",
        lines=(
            f"Replay config hash {config_hash}, BRT level {_level_text(manifest)}; "
            f"brackets: {conf} bootstrap intervals over interactions "
            f"({cfg.report.bootstrap_samples} resamples).",
            f"{len(pages)} interactions replayed, monitors: "
            + ", ".join(m["label"] for m in html_report.monitor_legend(_monitors(results))),
        ),
        summary=(head, summary_rows),
        findings=findings,
        findings_note=findings_note,
        monitors=tuple(_monitors(results)),
        interactions=tuple(interaction_rows(results, durations, pages)),
        figures=tuple(p for p in figures if p.suffix == ".png"),
        notes=tuple(notes + html_notes),
    )
    info = html_report.write_html_report(
        staged / HTML_FOLDER,
        overview,
        each_page(),
        maps,
        link_or_copy,
        n_pages=len(pages),
        progress=progress,
    )
    return info["index"]


def _monitors(results: pd.DataFrame) -> list[str]:
    return monitor_order(results["monitor"].unique())
