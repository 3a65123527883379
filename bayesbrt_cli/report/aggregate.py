"""Aggregation of replay results into the report's table (DESIGN.md section 6). Pandas and
numpy only: no plotting, no I/O.

Definitions (one row of ``results.parquet`` is one interaction and monitor):

* over-conservatism of monitor m: the mean over interactions of each interaction's
  ``mean_overconservatism_pct`` (itself the mean of (A_m - A_lc) / A_lc x 100 over the
  steps before m's breach with A_lc > 0). Negative values are kept, not clipped;
  interactions with a null mean (no scorable step) are excluded and counted.
* violation %: violated interactions / interactions x 100.
* difference against ``full``: the mean over interactions scored by both of
  (over-conservatism of m) - (over-conservatism of full): paired, so a monitor equal to
  full has exactly zero.
* violation vs full: the paired mean over interactions of (violated by the monitor -
  violated by full) x 100, percentage points.
* paired vs full: the mean over interactions of each interaction's
  ``paired_overconservatism_vs_full_pct``: the difference of the two monitors'
  over-conservatism over the steps both replayed (before either breach), so a monitor
  that breaches later is not scored on more steps than full.
* box miss %: the steps at which the monitor's BRT entry did not contain the box of the
  controls the human applied over the next T, over all the monitor's replayed steps
  (pooled: missed steps / steps); its interval resamples interactions. With
  sub-horizons a step misses when the entry's box on any sub-horizon does not contain the
  driver's controls inside that sub-horizon (per sub-horizon: ``box_miss_by_sub_horizon_pct``,
  pooled, a step counted in each sub-horizon it misses). ``box_miss_requested_pct``: the
  same for the box the monitor asked for, before rounding out to the bank's lattice (the
  rounding hides some of its misses).
* headroom recovered %: the share of the full BRT's excess over the oracle that the
  monitor removes, -(paired vs full) / (over-conservatism of full - that of the oracle)
  x 100, each a mean over interactions (the oracle's is 0 by definition where its row is
  absent); its interval recomputes the ratio on every resample. 100 % for the oracle
  itself, 0 for full; NaN where full is not above the oracle.
* time-varying oracle %: the over-conservatism, against the paper's one-box oracle, of
  the oracle whose box changes per sub-horizon (mean over interactions, over the same
  steps as the monitor's own): a second reference, 0 with one sub-horizon. A monitor's
  over-conservatism may fall below 0 (below the paper's oracle) when its sub-horizon
  boxes are tighter than the oracle's one box over T; it is not clipped.
* override %: the mean over interactions of the share of a monitor's replayed steps at
  which its safety controller would take over, V(x) <= level(x) + band (the BRT and its
  boundary layer, ``band`` metres of value wide). Needs the step records.

Intervals are percentile bootstrap intervals that resample interactions with replacement.
Within a scenario every monitor uses the same resampled interactions (paired), drawn from
a generator seeded by the report seed and the scenario's name, so a row does not depend on
which other rows are computed.
"""

from __future__ import annotations

import zlib

import numpy as np
import pandas as pd

from bayesbrt_cli.formats.report import LIST_COLUMNS, SUMMARY_COLUMNS
from bayesbrt_cli.stats import bootstrap_means, bootstrap_ratios, percentile_interval
from bayesbrt_cli.vocab import ORACLE_MONITOR, REFERENCE_MONITOR, monitor_names

__all__ = [
    "ALL_SCENARIOS",
    "choose_default",
    "findings_markdown",
    "headroom_share",
    "monitor_order",
    "override_shares",
    "paper_findings",
    "summarize",
    "sweep_table",
]

ALL_SCENARIOS = "all"


def _seed_for(seed: int, scenario: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(scenario.encode())])


def override_shares(steps: pd.DataFrame, band: float) -> pd.DataFrame:
    """Per (scenario, interaction_id, monitor): ``override_share`` = share of the
    monitor's step rows with ``value <= level_m + band``.

    ``steps`` needs the columns scenario, interaction_id, monitor, value, level_m
    (STEPS_SCHEMA).
    """
    flagged = steps["value"].to_numpy(dtype=np.float64) <= (
        steps["level_m"].to_numpy(dtype=np.float64) + band
    )
    frame = steps[["scenario", "interaction_id", "monitor"]].assign(override=flagged)
    return (
        frame.groupby(["scenario", "interaction_id", "monitor"], sort=True, observed=True)[
            "override"
        ]
        .mean()
        .rename("override_share")
        .reset_index()
    )


def monitor_order(names) -> list[str]:
    """``names`` in the registry's order (``vocab.monitor_names``), any others after them,
    sorted (tables, figures)."""
    known = [m for m in monitor_names() if m in set(names)]
    return known + sorted(set(names) - set(known))


def _group_rows(
    frame: pd.DataFrame,
    scenario: str,
    monitors: list[str],
    samples: int,
    seed: int,
    confidence: float,
) -> list[dict]:
    """Summary rows of one scenario (or of all pooled): ``frame`` holds its results rows."""
    keys = (
        frame[["scenario", "interaction_id"]]
        .drop_duplicates()
        .sort_values(["scenario", "interaction_id"])
    )
    key_index = pd.MultiIndex.from_frame(keys)
    n = len(key_index)
    rng = _seed_for(seed, scenario)
    indices = rng.integers(0, n, size=(samples, n)) if n else np.zeros((samples, 0), int)

    def aligned(monitor: str, column: str) -> np.ndarray:
        if column not in frame.columns:  # an older results table: no such quantity
            return np.full(n, np.nan)
        rows = frame[frame["monitor"] == monitor].set_index(["scenario", "interaction_id"])
        return rows[column].astype("float64").reindex(key_index).to_numpy()

    has_reference = (frame["monitor"] == REFERENCE_MONITOR).any()
    reference = aligned(REFERENCE_MONITOR, "mean_overconservatism_pct") if has_reference else None
    reference_violated = aligned(REFERENCE_MONITOR, "violated") * 100.0 if has_reference else None
    # the oracle's over-conservatism is 0 by definition; its row, where present, says so
    oracle = (
        aligned(ORACLE_MONITOR, "mean_overconservatism_pct")
        if (frame["monitor"] == ORACLE_MONITOR).any()
        else np.zeros(n)
    )
    out = []
    for monitor in monitors:
        rows = frame[frame["monitor"] == monitor]
        if rows.empty:
            continue
        violated = aligned(monitor, "violated") * 100.0
        over = aligned(monitor, "mean_overconservatism_pct")
        present = ~np.isnan(violated)
        scored = int((~np.isnan(over)).sum())
        v_lo, v_hi = percentile_interval(bootstrap_means(violated, indices), confidence)
        o_lo, o_hi = percentile_interval(bootstrap_means(over, indices), confidence)
        if reference is not None:
            diff = over - reference  # NaN where either is unscored
            d_mean = float(np.nanmean(diff)) if (~np.isnan(diff)).any() else float("nan")
            d_lo, d_hi = percentile_interval(bootstrap_means(diff, indices), confidence)
            v_diff = violated - reference_violated
            vd_mean = float(np.nanmean(v_diff)) if (~np.isnan(v_diff)).any() else float("nan")
            vd_lo, vd_hi = percentile_interval(bootstrap_means(v_diff, indices), confidence)
        else:
            d_mean = d_lo = d_hi = float("nan")
            vd_mean = vd_lo = vd_hi = float("nan")
        paired = aligned(monitor, "paired_overconservatism_vs_full_pct")
        p_lo, p_hi = percentile_interval(bootstrap_means(paired, indices), confidence)
        missed, stepped = aligned(monitor, "n_steps_box_miss"), aligned(monitor, "n_steps")
        m_lo, m_hi = percentile_interval(
            bootstrap_ratios(missed * 100.0, stepped, indices), confidence
        )
        n_stepped = float(np.nansum(stepped))
        missed_req = aligned(monitor, "n_steps_box_miss_requested")
        r_lo, r_hi = percentile_interval(
            bootstrap_ratios(missed_req * 100.0, stepped, indices), confidence
        )
        has_req = (
            "n_steps_box_miss_requested" in rows
            and rows["n_steps_box_miss_requested"].notna().any()
        )
        tv = aligned(monitor, "tv_oracle_overconservatism_pct")
        t_lo, t_hi = percentile_interval(bootstrap_means(tv, indices), confidence)
        if reference is not None:
            headroom, headroom_boot = headroom_share(paired, reference, oracle, indices)
            s_lo, s_hi = percentile_interval(headroom_boot, confidence)
        else:
            headroom = s_lo = s_hi = float("nan")
        share = aligned(monitor, "override_share") if "override_share" in frame.columns else None
        out.append(
            {
                "scenario": scenario,
                "monitor": monitor,
                "n_interactions": int(present.sum()),
                "n_interactions_violated": int(rows["violated"].sum()),
                "violation_pct": float(np.nanmean(violated)),
                "violation_pct_ci_lo": v_lo,
                "violation_pct_ci_hi": v_hi,
                "n_interactions_scored": scored,
                "n_interactions_unscored": int(present.sum()) - scored,
                "mean_overconservatism_pct": float(np.nanmean(over)) if scored else float("nan"),
                "mean_overconservatism_pct_ci_lo": o_lo,
                "mean_overconservatism_pct_ci_hi": o_hi,
                "overconservatism_vs_full_pct": d_mean,
                "overconservatism_vs_full_pct_ci_lo": d_lo,
                "overconservatism_vs_full_pct_ci_hi": d_hi,
                "violation_vs_full_pct": vd_mean,
                "violation_vs_full_pct_ci_lo": vd_lo,
                "violation_vs_full_pct_ci_hi": vd_hi,
                "paired_overconservatism_vs_full_pct": (
                    float(np.nanmean(paired)) if (~np.isnan(paired)).any() else float("nan")
                ),
                "paired_overconservatism_vs_full_pct_ci_lo": p_lo,
                "paired_overconservatism_vs_full_pct_ci_hi": p_hi,
                "n_steps_paired": int(rows["n_steps_paired"].sum()),
                "box_miss_pct": (
                    float(np.nansum(missed) / n_stepped * 100.0) if n_stepped else float("nan")
                ),
                "box_miss_pct_ci_lo": m_lo,
                "box_miss_pct_ci_hi": m_hi,
                "n_steps_box_miss": int(rows["n_steps_box_miss"].sum()),
                "box_miss_requested_pct": (
                    float(np.nansum(missed_req) / n_stepped * 100.0)
                    if n_stepped and has_req
                    else float("nan")
                ),
                "box_miss_requested_pct_ci_lo": r_lo,
                "box_miss_requested_pct_ci_hi": r_hi,
                "n_steps_box_miss_requested": int(np.nansum(missed_req)),
                "box_miss_by_sub_horizon_pct": _per_sub_horizon_pct(
                    rows, "n_steps_box_miss_by_sub_horizon"
                ),
                "box_miss_requested_by_sub_horizon_pct": _per_sub_horizon_pct(
                    rows, "n_steps_box_miss_requested_by_sub_horizon"
                ),
                "headroom_recovered_pct": headroom,
                "headroom_recovered_pct_ci_lo": s_lo,
                "headroom_recovered_pct_ci_hi": s_hi,
                "tv_oracle_overconservatism_pct": (
                    float(np.nanmean(tv)) if (~np.isnan(tv)).any() else float("nan")
                ),
                "tv_oracle_overconservatism_pct_ci_lo": t_lo,
                "tv_oracle_overconservatism_pct_ci_hi": t_hi,
                "n_steps": int(rows["n_steps"].sum()),
                "n_steps_scored": int(rows["n_steps_scored"].sum()),
                "n_steps_lc_zero": int(rows["n_steps_lc_zero"].sum()),
                "mean_area_m2": float(rows["mean_area_m2"].mean()),
                "override_pct": (
                    float(np.nanmean(share) * 100.0)
                    if share is not None and (~np.isnan(share)).any()
                    else float("nan")
                ),
            }
        )
    return out


def headroom_share(
    paired: np.ndarray, full: np.ndarray, oracle: np.ndarray, indices: np.ndarray
) -> tuple[float, np.ndarray]:
    """The share of the headroom recovered, percent: -mean(paired) / (mean(full) -
    mean(oracle)) x 100, each a mean over interactions (NaN entries left out), and its
    bootstrap replicates over the resamples ``indices`` (B, n). NaN where the headroom is
    not positive (full not above the oracle) or a mean has no data.

    Args:
      paired: (n,) each interaction's paired over-conservatism vs full, points.
      full: (n,) full's over-conservatism, percent.
      oracle: (n,) the oracle's over-conservatism, percent (0 by definition).
    """

    def ratio(p, f, o):
        p, f, o = (np.asarray(x, dtype=np.float64) for x in (p, f, o))
        room = f - o
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(room > 0, -p / np.where(room > 0, room, 1.0) * 100.0, np.nan)

    def mean(x):
        x = np.asarray(x, dtype=np.float64)
        return float(np.nanmean(x)) if (~np.isnan(x)).any() else float("nan")

    point = float(ratio(mean(paired), mean(full), mean(oracle)))
    boot = ratio(
        bootstrap_means(paired, indices),
        bootstrap_means(full, indices),
        bootstrap_means(oracle, indices),
    )
    return point, boot


def _per_sub_horizon_pct(rows: pd.DataFrame, column: str) -> list[float]:
    """Pooled percent of steps per sub-horizon from the rows' per-sub-horizon counts
    (lists) and their ``n_steps``; [] when the column is absent or the rows' sub-horizon
    counts differ (results of different splits)."""
    if column not in rows:
        return []
    lists = [np.asarray(v, dtype=np.float64) for v in rows[column] if v is not None]
    lists = [v for v in lists if v.ndim == 1]
    steps = rows.loc[[v is not None for v in rows[column]], "n_steps"].to_numpy(np.float64)
    if not lists or len({v.size for v in lists}) != 1 or len(steps) != len(lists):
        return []
    total = float(steps.sum())
    if total <= 0:
        return []
    return [float(x) for x in np.sum(lists, axis=0) / total * 100.0]


def summarize(
    results: pd.DataFrame,
    samples: int,
    seed: int,
    confidence: float = 0.95,
    overrides: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The report's table: one row per scenario x monitor, then the scenario ``"all"``
    (every interaction pooled) per monitor; columns :data:`SUMMARY_COLUMNS`.

    Args:
        results: rows of RESULTS_SCHEMA (one per interaction and monitor).
        samples: bootstrap resamples of interactions (B).
        seed: the bootstrap seed (``report.bootstrap_seed``).
        confidence: the intervals' coverage (0.95: the 2.5 and 97.5 percentiles).
        overrides: optional :func:`override_shares` output; without it ``override_pct``
            is NaN.

    Percentages are in percent (0-100). NaN marks a statistic with no data (a monitor
    with no scored interaction; the difference against full when full was not replayed).
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples!r}")
    frame = results.copy()
    frame["scenario"] = frame["scenario"].astype(str)
    frame["interaction_id"] = frame["interaction_id"].astype(str)
    if overrides is not None and not overrides.empty:
        frame = frame.merge(
            overrides.astype({"scenario": str, "interaction_id": str}),
            on=["scenario", "interaction_id", "monitor"],
            how="left",
        )
    monitors = monitor_order(frame["monitor"].unique())
    rows: list[dict] = []
    for scenario in sorted(frame["scenario"].unique()):
        rows += _group_rows(
            frame[frame["scenario"] == scenario], scenario, monitors, samples, seed, confidence
        )
    if not frame.empty:
        rows += _group_rows(frame, ALL_SCENARIOS, monitors, samples, seed, confidence)
    table = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    return table.astype(
        {c: "int64" for c in SUMMARY_COLUMNS if c.startswith("n_")}
        | {
            c: "float64"
            for c in SUMMARY_COLUMNS
            if c.endswith(("_pct", "_lo", "_hi", "_m2")) and c not in LIST_COLUMNS
        }
    )


# ------------------------------------------------------------------------------- the sweep

SWEEP_MONITOR = "bayes"  # the monitor a variant is judged by


def sweep_table(
    results_by_variant: dict[str, pd.DataFrame], samples: int, seed: int, confidence: float = 0.95
) -> pd.DataFrame:
    """One :func:`summarize` table per variant, stacked, with a ``variant`` column first.
    Every variant is resampled with the same seed, so two variants that replayed the same
    interactions are compared on the same resamples."""
    parts = []
    for name, results in results_by_variant.items():
        table = summarize(results, samples=samples, seed=seed, confidence=confidence)
        parts.append(table.assign(variant=name))
    columns = ["variant", *SUMMARY_COLUMNS]
    if not parts:
        return pd.DataFrame(columns=columns)
    return pd.concat(parts, ignore_index=True)[columns]


def choose_default(
    table: pd.DataFrame,
    eligible: dict[str, bool],
    max_box_miss_pct: float,
    monitor: str = SWEEP_MONITOR,
) -> tuple[str | None, str]:
    """The rule stated before the run (issue 15): among the ``eligible`` variants (causal
    inputs, the map's route hypotheses, no in-sample weights), the one with the largest pooled paired over-conservatism
    reduction against full whose pooled box-miss rate is at most ``max_box_miss_pct``.
    Returns (variant or None, the reason in one sentence)."""
    pooled = table[(table["scenario"] == ALL_SCENARIOS) & (table["monitor"] == monitor)]
    candidates = []
    for row in pooled.itertuples(index=False):
        if not eligible.get(row.variant, False):
            continue
        reduction = -float(row.paired_overconservatism_vs_full_pct)
        if np.isnan(reduction) or np.isnan(row.box_miss_pct):
            continue
        if row.box_miss_pct <= max_box_miss_pct:
            candidates.append((reduction, row.variant, float(row.box_miss_pct)))
    if not candidates:
        return None, (
            f"no eligible variant kept its pooled box-miss rate at or below {max_box_miss_pct:g} %"
        )
    reduction, name, miss = max(candidates)
    return name, (
        f"{name}: the largest pooled paired reduction ({reduction:.1f} points) among the "
        f"eligible variants with box miss <= {max_box_miss_pct:g} % ({miss:.1f} %)"
    )


FINDINGS = (
    ("less over-conservative than full", "paired_overconservatism_vs_full_pct", "below"),
    ("violated less often than full", "violation_vs_full_pct", "below"),
    ("more conservative than the oracle", "mean_overconservatism_pct", "above"),
)


def paper_findings(table: pd.DataFrame, monitor: str = SWEEP_MONITOR) -> pd.DataFrame:
    """The paper's four real-data findings for ``monitor``, per scenario of a
    :func:`summarize` table: (i) less over-conservative than full (paired), (ii) violated
    less often than full (paired), (iii) still more conservative than the oracle, (iv) real
    drivers still violate it. A finding ``holds`` when its whole interval lies on the
    paper's side of 0, is ``reversed`` when it lies on the other, and is ``not shown``
    when the interval contains 0; (iv) holds when at least one interaction violated.
    Columns: scenario, finding, verdict, evidence."""
    rows = []
    mine = table[table["monitor"] == monitor]
    for _, row in mine.iterrows():
        for text, column, side in FINDINGS:
            value, lo, hi = row[column], row[f"{column}_ci_lo"], row[f"{column}_ci_hi"]
            if np.isnan(value):
                verdict = "no data"
            elif (hi < 0) if side == "below" else (lo > 0):
                verdict = "holds"
            elif (lo > 0) if side == "below" else (hi < 0):
                verdict = "reversed"
            else:
                verdict = "not shown"
            rows.append(
                {
                    "scenario": row["scenario"],
                    "finding": text,
                    "verdict": verdict,
                    "evidence": f"{value:.1f} [{lo:.1f}, {hi:.1f}]",
                }
            )
        n_violated, n = int(row["n_interactions_violated"]), int(row["n_interactions"])
        rows.append(
            {
                "scenario": row["scenario"],
                "finding": "real drivers still violate it",
                "verdict": "holds" if n_violated > 0 else "not shown",
                "evidence": (
                    f"{n_violated} of {n} interactions ({row['violation_pct']:.1f} "
                    f"[{row['violation_pct_ci_lo']:.1f}, {row['violation_pct_ci_hi']:.1f}] %)"
                ),
            }
        )
    return pd.DataFrame(rows, columns=["scenario", "finding", "verdict", "evidence"])


def findings_markdown(findings) -> list[str]:
    """Markdown lines: one row per scenario, one column per finding, each cell the verdict
    (holds / not shown / reversed) and its evidence (estimate [95 % interval])."""
    names = list(dict.fromkeys(findings["finding"]))
    lines = [
        "| scenario | "
        + " | ".join(f"({i}) {n}" for i, n in zip("i ii iii iv".split(), names, strict=False))
        + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for scenario, rows in findings.groupby("scenario", sort=False):
        cells = {r.finding: f"{r.verdict}: {r.evidence}" for r in rows.itertuples(index=False)}
        lines.append(f"| {scenario} | " + " | ".join(cells.get(n, "-") for n in names) + " |")
    lines += [
        "",
        "holds: the 95 % interval lies on the paper's side of 0 (for (iv): at least one "
        "violated interaction); not shown: the interval contains 0; reversed: it lies on the "
        "other side. (i) paired over-conservatism difference (points), (ii) paired violation "
        "difference (points), (iii) over-conservatism against the oracle (%).",
    ]
    return lines
