"""The reported quantities, one :class:`Metric` each: what replay computes per interaction
and monitor, how the report aggregates it over interactions, its unit and its definition.

Every table derives from the registry: ``results.parquet``'s columns
(:func:`result_fields`, one :class:`ResultColumn` each, computed by replay from a
monitor's :class:`MonitorSteps`), ``summary.parquet``'s columns (:func:`summary_fields`,
filled by each metric's ``aggregate`` from a :class:`MonitorGroup`), and ``summary.md``'s
table cells and definitions. Adding a metric is :func:`register_metric` (here, for one the
package ships); its columns go after the others'. The written formats keep their column
order: the metrics shipped here are placed by :data:`RESULTS_LAYOUT`,
:data:`TABLE_LAYOUT` and :data:`DEFINITIONS_LAYOUT`; a metric not named there follows in
the order it was registered.

A metric registered at run time (not on this module's import) is seen by what runs in the
registering process: replay with one job (its shards run in-process) and report.

Pure numpy (pyarrow for the column types): the report's pandas frames are read through
:class:`MonitorGroup`'s accessors only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import pyarrow as pa

from bayesbrt_cli.stats import (
    bootstrap_means,
    bootstrap_ratios,
    format_interval,
    format_number,
    percentile_interval,
)
from bayesbrt_cli.vocab import ORACLE_MONITOR, REFERENCE_MONITOR

__all__ = [
    "DEFINITIONS_LAYOUT",
    "RESULTS_LAYOUT",
    "TABLE_LAYOUT",
    "Metric",
    "MonitorGroup",
    "MonitorSteps",
    "ResultColumn",
    "TableCell",
    "box_misses",
    "count_cell",
    "headroom_share",
    "interval_cell",
    "mean_and_interval",
    "metrics",
    "overconservatism_pct",
    "per_sub_horizon_pct",
    "register_metric",
    "result_columns",
    "result_fields",
    "sub_box_misses",
    "summary_fields",
    "unregister_metric",
]


# ------------------------------------------------------------------------- step quantities


def overconservatism_pct(area_m2: np.ndarray, lc_area_m2: np.ndarray) -> np.ndarray:
    """(A - A_lc) / A_lc x 100 per step; NaN where A_lc == 0 (excluded, not divided by)."""
    area_m2 = np.asarray(area_m2, dtype=np.float64)
    lc = np.asarray(lc_area_m2, dtype=np.float64)
    out = np.full(area_m2.shape, np.nan)
    ok = lc > 0
    out[ok] = (area_m2[ok] - lc[ok]) / lc[ok] * 100.0
    return out


def box_misses(guarded: np.ndarray, applied: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(S,) True where the guarded box (S, 4) [a_lo, a_hi, w_lo, w_hi] does not contain the
    box of the controls the human applied over the next T (the oracle's box, (S, 4)): the
    steps at which the monitor's BRT did not cover what the human went on to do."""
    guarded, applied = np.asarray(guarded, np.float64), np.asarray(applied, np.float64)
    return (
        (guarded[:, 0] > applied[:, 0] + tol)
        | (guarded[:, 1] < applied[:, 1] - tol)
        | (guarded[:, 2] > applied[:, 2] + tol)
        | (guarded[:, 3] < applied[:, 3] - tol)
    )


def sub_box_misses(guarded: np.ndarray, applied: np.ndarray) -> np.ndarray:
    """(S, J) :func:`box_misses` per sub-horizon: the guarded boxes (S, J, 4) against the
    boxes of the controls the human applied inside each sub-horizon (S, J, 4)."""
    guarded, applied = np.asarray(guarded, np.float64), np.asarray(applied, np.float64)
    if guarded.shape != applied.shape:
        raise ValueError(f"boxes {guarded.shape} and applied boxes {applied.shape} differ")
    n, j = guarded.shape[:2]
    return box_misses(guarded.reshape(-1, 4), applied.reshape(-1, 4)).reshape(n, j)


@dataclass(frozen=True)
class MonitorSteps:
    """One monitor's replay of one interaction, every available step (S of them, the
    monitor's own stopping at ``breach_step``): what its result columns are computed from.

    Attributes:
        monitor: the monitor's name.
        time_s: (S,) s, each step's recorded time.
        states: (S, 5) the recorded relative state: px_m, py_m, psi_rel_rad, v_r_mps, v_h_mps.
        boxes: (S, 4) the human box the monitor asked for over T: a_lo, a_hi (m/s^2),
            w_lo, w_hi (rad/s).
        inside: (S,) bool, V <= level at the state: a breach.
        area_m2: (S,) m^2, the (px, py) slice area of the monitor's BRT.
        overconservatism_pct: (S,) percent against the oracle, NaN where A_lc = 0.
        reference_overconservatism_pct: (S,) the same for ``full``, the paired reference.
        reference_breach_step: ``full``'s first breach, or None.
        tv_oracle_area_m2: (S,) m^2, the time-varying oracle's slice area.
        tv_oracle_overconservatism_pct: (S,) percent, the time-varying oracle against the
            paper's one-box oracle.
        box_miss_by_sub_horizon: (S, J) bool, the entry's box on sub-horizon j misses the
            driver's controls inside it.
        box_miss_requested_by_sub_horizon: (S, J) bool, the same for the requested box.
    """

    monitor: str
    time_s: np.ndarray
    states: np.ndarray
    boxes: np.ndarray
    inside: np.ndarray
    area_m2: np.ndarray
    overconservatism_pct: np.ndarray
    reference_overconservatism_pct: np.ndarray
    reference_breach_step: int | None
    tv_oracle_area_m2: np.ndarray
    tv_oracle_overconservatism_pct: np.ndarray
    box_miss_by_sub_horizon: np.ndarray
    box_miss_requested_by_sub_horizon: np.ndarray

    @property
    def n_steps_available(self) -> int:
        return int(self.time_s.shape[0])

    @cached_property
    def breach_step(self) -> int | None:
        return int(np.argmax(self.inside)) if self.inside.any() else None

    @property
    def n_steps(self) -> int:
        """Steps replayed: up to and including the breach."""
        b = self.breach_step
        return self.n_steps_available if b is None else b + 1

    @property
    def replayed(self) -> slice:
        return slice(0, self.n_steps)

    @cached_property
    def box_miss(self) -> np.ndarray:
        """(S,) the entry's box misses on some sub-horizon."""
        return self.box_miss_by_sub_horizon.any(axis=1)

    @cached_property
    def box_miss_requested(self) -> np.ndarray:
        return self.box_miss_requested_by_sub_horizon.any(axis=1)

    @cached_property
    def scored(self) -> np.ndarray:
        """Over-conservatism of the steps before the breach (NaN where A_lc = 0)."""
        b = self.breach_step
        return self.overconservatism_pct[: self.n_steps_available if b is None else b]

    @cached_property
    def paired_vs_reference(self) -> np.ndarray:
        """Over-conservatism minus the reference's over the steps before either one's
        breach, the steps with A_lc > 0 only."""
        n = self.n_steps_available
        common = min(n if b is None else b for b in (self.breach_step, self.reference_breach_step))
        paired = (self.overconservatism_pct - self.reference_overconservatism_pct)[:common]
        return paired[np.isfinite(paired)]


@dataclass(frozen=True)
class ResultColumn:
    """One column of ``results.parquet``: ``value(steps)`` of a monitor's
    :class:`MonitorSteps` (a Python scalar, list or None)."""

    name: str
    type: pa.DataType
    nullable: bool
    value: Callable[[MonitorSteps], Any]
    unit: str = ""

    @property
    def field(self) -> pa.Field:
        return pa.field(self.name, self.type, nullable=self.nullable)


# ------------------------------------------------------------------------ the aggregation


@dataclass(frozen=True)
class MonitorGroup:
    """One monitor's results rows in one scenario (or every scenario pooled), n
    interactions, and what its summary needs.

    Attributes:
        monitor: the monitor's name.
        rows: the monitor's rows of the results (a pandas DataFrame, one per interaction).
        aligned: (monitor, column) -> (n,) float64 per interaction of the group (NaN where
            the monitor has no row, or the results have no such column).
        columns: the columns of the group's results.
        has_reference: whether ``full`` was replayed in the group.
        has_oracle: whether the oracle was replayed in the group.
        indices: (B, n) the bootstrap resamples of interactions, shared by every monitor.
        confidence: the intervals' coverage.
    """

    monitor: str
    rows: Any
    aligned: Callable[[str, str], np.ndarray]
    columns: frozenset[str]
    has_reference: bool
    has_oracle: bool
    indices: np.ndarray
    confidence: float

    def column(self, name: str) -> np.ndarray:
        """(n,) this monitor's ``name`` per interaction."""
        return self.aligned(self.monitor, name)

    def interval(self, values: np.ndarray) -> tuple[float, float]:
        """The bootstrap percentile interval of the mean of ``values`` (n,)."""
        return percentile_interval(bootstrap_means(values, self.indices), self.confidence)

    def ratio_interval(self, numerator: np.ndarray, denominator: np.ndarray) -> tuple[float, float]:
        """The bootstrap percentile interval of sum(numerator) / sum(denominator)."""
        boot = bootstrap_ratios(numerator, denominator, self.indices)
        return percentile_interval(boot, self.confidence)


@dataclass(frozen=True)
class TableCell:
    """One column of ``summary.md``'s table: its header, its alignment row (``---`` or
    ``---:``) and the cell of a summary row."""

    header: str
    align: str
    cell: Callable[[Any], str]


def interval_cell(header: str, name: str) -> TableCell:
    """``value [lo, hi]`` of the summary columns ``name``, ``name_ci_lo``, ``name_ci_hi``."""
    return TableCell(
        header,
        "---",
        lambda row: format_interval(row[name], row[f"{name}_ci_lo"], row[f"{name}_ci_hi"]),
    )


def count_cell(header: str, name: str) -> TableCell:
    return TableCell(header, "---:", lambda row: f"{row[name]}")


@dataclass(frozen=True)
class Metric:
    """One reported quantity.

    Attributes:
        name: its key in the registry (and in the layouts).
        summary: the summary columns it fills, in order (``pa.Field``).
        aggregate: a :class:`MonitorGroup` -> {summary column: value}.
        per_interaction: the results columns replay computes for it (none where it reads
            other metrics' columns).
        unit: the unit of its summary columns.
        definition: its line in ``summary.md``'s definitions (without "- "), or a function
            of the override band (m) giving it; "" for none.
        table: its cells in ``summary.md``'s table.
    """

    name: str
    summary: tuple[pa.Field, ...]
    aggregate: Callable[[MonitorGroup], dict[str, Any]]
    per_interaction: tuple[ResultColumn, ...] = ()
    unit: str = ""
    definition: str | Callable[[float], str] = ""
    table: tuple[TableCell, ...] = ()

    def definition_text(self, band_m: float) -> str:
        return self.definition(band_m) if callable(self.definition) else self.definition


_METRICS: dict[str, Metric] = {}


def register_metric(metric: Metric) -> Metric:
    """Add ``metric`` to the registry (after the others); a name or column taken is refused."""
    if metric.name in _METRICS:
        raise ValueError(f"metric {metric.name!r} is registered already")
    taken_results = {c.name for c in result_columns()}
    taken_summary = {f.name for f in summary_fields()} | {"scenario", "monitor"}
    clash = [c.name for c in metric.per_interaction if c.name in taken_results]
    clash += [f.name for f in metric.summary if f.name in taken_summary]
    if clash:
        raise ValueError(f"metric {metric.name!r}: column(s) {clash} exist already")
    _METRICS[metric.name] = metric
    return metric


def unregister_metric(name: str) -> None:
    """Remove a metric registered at run time (KeyError if none is so named)."""
    del _METRICS[name]


def metrics() -> tuple[Metric, ...]:
    """The registered metrics, in the summary's column order."""
    return tuple(_METRICS.values())


def _laid_out(items: Iterable, layout: tuple[str, ...], key) -> list:
    """``items`` named in ``layout`` in its order, then the others in their own order."""
    items = list(items)
    named = {key(i): i for i in items}
    placed = [named[n] for n in layout if n in named]
    return placed + [i for i in items if key(i) not in layout]


def result_columns() -> list[ResultColumn]:
    """``results.parquet``'s columns after the keys, in order."""
    columns = [c for m in _METRICS.values() for c in m.per_interaction]
    return _laid_out(columns, RESULTS_LAYOUT, lambda c: c.name)


def result_fields() -> list[pa.Field]:
    return [c.field for c in result_columns()]


def summary_fields() -> list[pa.Field]:
    """``summary.parquet``'s columns after scenario and monitor, in order."""
    return [f for m in _METRICS.values() for f in m.summary]


def table_cells() -> list[TableCell]:
    """``summary.md``'s table columns after scenario and monitor."""
    laid = _laid_out(_METRICS.values(), TABLE_LAYOUT, lambda m: m.name)
    return [c for m in laid for c in m.table]


def definitions(band_m: float) -> list[str]:
    """``summary.md``'s definition lines of the metrics (each without "- ")."""
    laid = _laid_out(_METRICS.values(), DEFINITIONS_LAYOUT, lambda m: m.name)
    return [t for t in (m.definition_text(band_m) for m in laid) if t]


# ----------------------------------------------------------------- helpers of the metrics


def _pct_fields(name: str) -> tuple[pa.Field, ...]:
    """A percentage and its interval: float64, null where there is no data."""
    return tuple(pa.field(n, pa.float64()) for n in (name, f"{name}_ci_lo", f"{name}_ci_hi"))


def _count_field(name: str) -> pa.Field:
    return pa.field(name, pa.int64(), nullable=False)


def _nanmean(values: np.ndarray) -> float:
    return float(np.nanmean(values)) if (~np.isnan(values)).any() else float("nan")


def mean_and_interval(group: MonitorGroup, name: str, values: np.ndarray) -> dict[str, float]:
    """{name: the mean over interactions (NaN entries left out), name_ci_lo, name_ci_hi}."""
    lo, hi = group.interval(values)
    return {name: _nanmean(values), f"{name}_ci_lo": lo, f"{name}_ci_hi": hi}


def _nan_interval(name: str) -> dict[str, float]:
    return dict.fromkeys((name, f"{name}_ci_lo", f"{name}_ci_hi"), float("nan"))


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


def per_sub_horizon_pct(rows, column: str) -> list[float]:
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


_REFERENCE, _ORACLE = REFERENCE_MONITOR, ORACLE_MONITOR  # the paired reference, the oracle


def _violated_pct(g: MonitorGroup, monitor: str | None = None) -> np.ndarray:
    return g.aligned(monitor or g.monitor, "violated") * 100.0


def _reference_over(g: MonitorGroup) -> np.ndarray:
    return g.aligned(_REFERENCE, "mean_overconservatism_pct")


def _n_scored(g: MonitorGroup) -> int:
    return int((~np.isnan(g.column("mean_overconservatism_pct"))).sum())


def _n_present(g: MonitorGroup) -> int:
    return int((~np.isnan(_violated_pct(g))).sum())


def _step_share_pct(g: MonitorGroup, count: str, name: str, has: bool = True) -> dict:
    """A pooled share of steps, percent: sum(count) / sum(n_steps) x 100, its interval
    resampling interactions."""
    missed, stepped = g.column(count), g.column("n_steps")
    lo, hi = g.ratio_interval(missed * 100.0, stepped)
    n_stepped = float(np.nansum(stepped))
    pct = float(np.nansum(missed) / n_stepped * 100.0) if n_stepped and has else float("nan")
    return {name: pct, f"{name}_ci_lo": lo, f"{name}_ci_hi": hi}


def _sum(g: MonitorGroup, name: str) -> int:
    return int(g.rows[name].sum())


def _paired(g: MonitorGroup) -> np.ndarray:
    return g.column("paired_overconservatism_vs_full_pct")


def _over_vs_full(g: MonitorGroup) -> dict:
    if not g.has_reference:
        return _nan_interval("overconservatism_vs_full_pct")
    diff = g.column("mean_overconservatism_pct") - _reference_over(g)  # NaN where unscored
    return mean_and_interval(g, "overconservatism_vs_full_pct", diff)


def _violation_vs_full(g: MonitorGroup) -> dict:
    if not g.has_reference:
        return _nan_interval("violation_vs_full_pct")
    diff = _violated_pct(g) - _violated_pct(g, _REFERENCE)
    return mean_and_interval(g, "violation_vs_full_pct", diff)


def _headroom(g: MonitorGroup) -> dict:
    if not g.has_reference:
        return _nan_interval("headroom_recovered_pct")
    # the oracle's over-conservatism is 0 by definition; its row, where present, says so
    n = g.indices.shape[1]
    oracle = g.aligned(_ORACLE, "mean_overconservatism_pct") if g.has_oracle else np.zeros(n)
    point, boot = headroom_share(_paired(g), _reference_over(g), oracle, g.indices)
    lo, hi = percentile_interval(boot, g.confidence)
    return {
        "headroom_recovered_pct": point,
        "headroom_recovered_pct_ci_lo": lo,
        "headroom_recovered_pct_ci_hi": hi,
    }


def _box_miss_requested(g: MonitorGroup) -> dict:
    has = (
        "n_steps_box_miss_requested" in g.rows
        and g.rows["n_steps_box_miss_requested"].notna().any()
    )
    missed = g.column("n_steps_box_miss_requested")
    return _step_share_pct(g, "n_steps_box_miss_requested", "box_miss_requested_pct", has) | {
        "n_steps_box_miss_requested": int(np.nansum(missed))
    }


def _override(g: MonitorGroup) -> dict:
    share = g.column("override_share") if "override_share" in g.columns else None
    pct = (
        float(np.nanmean(share) * 100.0)
        if share is not None and (~np.isnan(share)).any()
        else float("nan")
    )
    return {"override_pct": pct}


def _mean_or_none(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def _scored_finite(s: MonitorSteps) -> np.ndarray:
    return s.scored[np.isfinite(s.scored)]


def _col(name: str, type_: pa.DataType, nullable: bool, value, unit: str = "") -> ResultColumn:
    return ResultColumn(name, type_, nullable, value, unit)


_I32, _F64, _BOOL = pa.int32(), pa.float64(), pa.bool_()

# ---------------------------------------------------------------------- the metrics shipped

# results.parquet's columns as the replay format has them (formats.replay.RESULTS_SCHEMA)
RESULTS_LAYOUT = (
    "n_steps_available",
    "n_steps",
    "violated",
    "breach_step",
    "breach_time_s",
    "mean_overconservatism_pct",
    "n_steps_scored",
    "n_steps_lc_zero",
    "mean_area_m2",
    "n_steps_box_miss",
    "n_steps_box_miss_requested",
    "n_steps_box_miss_by_sub_horizon",
    "n_steps_box_miss_requested_by_sub_horizon",
    "tv_oracle_overconservatism_pct",
    "mean_tv_oracle_area_m2",
    "paired_overconservatism_vs_full_pct",
    "n_steps_paired",
)
# summary.md's table, left to right, and its definitions, top to bottom (metric names)
TABLE_LAYOUT = (
    "interactions",
    "violation",
    "overconservatism",
    "overconservatism_vs_full",
    "paired_vs_full",
    "headroom_recovered",
    "box_miss",
    "box_miss_requested",
    "tv_oracle",
    "scored_interactions",
    "steps",
    "scored_steps",
    "override",
)
DEFINITIONS_LAYOUT = (
    "overconservatism",
    "overconservatism_vs_full",
    "paired_vs_full",
    "box_miss",
    "box_miss_requested",
    "headroom_recovered",
    "tv_oracle",
    "violation",
    "override",
)

for _metric in (
    Metric(
        "interactions",
        (_count_field("n_interactions"),),
        lambda g: {"n_interactions": _n_present(g)},
        per_interaction=(_col("n_steps_available", _I32, False, lambda s: s.n_steps_available),),
        unit="interactions",
        table=(count_cell("interactions", "n_interactions"),),
    ),
    Metric(
        "violation",
        (_count_field("n_interactions_violated"), *_pct_fields("violation_pct")),
        lambda g: (
            {"n_interactions_violated": _sum(g, "violated")}
            | mean_and_interval(g, "violation_pct", _violated_pct(g))
        ),
        per_interaction=(
            _col("violated", _BOOL, False, lambda s: s.breach_step is not None),
            _col("breach_step", _I32, True, lambda s: s.breach_step),
            _col(
                "breach_time_s",
                _F64,
                True,
                lambda s: float(s.time_s[s.breach_step]) if s.breach_step is not None else None,
            ),
        ),
        unit="percent of interactions",
        definition="violation %: interactions whose state entered the monitor's BRT "
        "(V <= level) / interactions.",
        table=(
            count_cell("violated", "n_interactions_violated"),
            interval_cell("violation %", "violation_pct"),
        ),
    ),
    Metric(
        "scored_interactions",
        (_count_field("n_interactions_scored"), _count_field("n_interactions_unscored")),
        lambda g: {
            "n_interactions_scored": _n_scored(g),
            "n_interactions_unscored": _n_present(g) - _n_scored(g),
        },
        unit="interactions",
        table=(count_cell("unscored", "n_interactions_unscored"),),
    ),
    Metric(
        "overconservatism",
        _pct_fields("mean_overconservatism_pct"),
        lambda g: mean_and_interval(
            g, "mean_overconservatism_pct", g.column("mean_overconservatism_pct")
        ),
        per_interaction=(
            _col(
                "mean_overconservatism_pct",
                _F64,
                True,
                lambda s: _mean_or_none(_scored_finite(s)),
                "percent, (A - A_lc) / A_lc x 100",
            ),
            _col("n_steps_scored", _I32, False, lambda s: int(_scored_finite(s).size)),
            _col(
                "n_steps_lc_zero",
                _I32,
                False,
                lambda s: int(s.scored.size - _scored_finite(s).size),
            ),
        ),
        unit="percent",
        definition="over-conservatism %: per interaction, the mean over the steps before the "
        "monitor's breach of (A_m - A_lc) / A_lc x 100 (A: the BRT's area in the (px, py) "
        "slice, lc: the least-conservative oracle); steps with A_lc = 0 are counted and "
        "excluded; then the mean over interactions (unscored: interactions with no such "
        "step, excluded). Negative values are kept.",
        table=(interval_cell("over-conservatism %", "mean_overconservatism_pct"),),
    ),
    Metric(
        "overconservatism_vs_full",
        _pct_fields("overconservatism_vs_full_pct"),
        _over_vs_full,
        unit="percentage points",
        definition="vs full: the paired mean over interactions of (over-conservatism of the "
        "monitor - that of full), in percentage points.",
        table=(interval_cell("vs full (pp)", "overconservatism_vs_full_pct"),),
    ),
    Metric(
        "violation_vs_full",
        _pct_fields("violation_vs_full_pct"),
        _violation_vs_full,
        unit="percentage points",
    ),
    Metric(
        "paired_vs_full",
        (*_pct_fields("paired_overconservatism_vs_full_pct"), _count_field("n_steps_paired")),
        lambda g: (
            mean_and_interval(g, "paired_overconservatism_vs_full_pct", _paired(g))
            | {"n_steps_paired": _sum(g, "n_steps_paired")}
        ),
        per_interaction=(
            _col(
                "paired_overconservatism_vs_full_pct",
                _F64,
                True,
                lambda s: _mean_or_none(s.paired_vs_reference),
            ),
            _col("n_steps_paired", _I32, False, lambda s: int(s.paired_vs_reference.size)),
        ),
        unit="percentage points",
        definition="paired vs full: the same difference over only the steps both monitors "
        "replayed (before either one's breach), so a monitor that breaches later is not "
        "scored on more steps; per interaction, then the mean over interactions.",
        table=(interval_cell("paired vs full (pp)", "paired_overconservatism_vs_full_pct"),),
    ),
    Metric(
        "box_miss",
        (*_pct_fields("box_miss_pct"), _count_field("n_steps_box_miss")),
        lambda g: (
            _step_share_pct(g, "n_steps_box_miss", "box_miss_pct")
            | {"n_steps_box_miss": _sum(g, "n_steps_box_miss")}
        ),
        per_interaction=(
            _col("n_steps_box_miss", _I32, False, lambda s: int(s.box_miss[s.replayed].sum())),
        ),
        unit="percent of steps",
        definition="box miss %: replayed steps at which the monitor's bank entry did not "
        "contain the box of the controls the human applied over the next T (the oracle's "
        "box) / replayed steps, pooled; the cost of pruning. The full box never misses. With "
        "sub-horizons a step misses when the entry's box on any sub-horizon does not contain "
        "the driver's controls inside that sub-horizon.",
        table=(interval_cell("box miss %", "box_miss_pct"),),
    ),
    Metric(
        "box_miss_requested",
        (*_pct_fields("box_miss_requested_pct"), _count_field("n_steps_box_miss_requested")),
        _box_miss_requested,
        per_interaction=(
            _col(
                "n_steps_box_miss_requested",
                _I32,
                True,
                lambda s: int(s.box_miss_requested[s.replayed].sum()),
            ),
        ),
        unit="percent of steps",
        definition="box miss, requested %: the same for the box the monitor asked for, "
        "before it was rounded out to the bank's lattice (the rounding hides some of its "
        "misses).",
        table=(interval_cell("box miss, requested %", "box_miss_requested_pct"),),
    ),
    Metric(
        "box_miss_by_sub_horizon",
        (
            pa.field("box_miss_by_sub_horizon_pct", pa.list_(pa.float64())),
            pa.field("box_miss_requested_by_sub_horizon_pct", pa.list_(pa.float64())),
        ),
        lambda g: {
            "box_miss_by_sub_horizon_pct": per_sub_horizon_pct(
                g.rows, "n_steps_box_miss_by_sub_horizon"
            ),
            "box_miss_requested_by_sub_horizon_pct": per_sub_horizon_pct(
                g.rows, "n_steps_box_miss_requested_by_sub_horizon"
            ),
        },
        per_interaction=(
            _col(
                "n_steps_box_miss_by_sub_horizon",
                pa.list_(pa.int32()),
                True,
                lambda s: s.box_miss_by_sub_horizon[s.replayed].sum(axis=0).tolist(),
                "steps, one count per sub-horizon (nearest first)",
            ),
            _col(
                "n_steps_box_miss_requested_by_sub_horizon",
                pa.list_(pa.int32()),
                True,
                lambda s: s.box_miss_requested_by_sub_horizon[s.replayed].sum(axis=0).tolist(),
                "steps, one count per sub-horizon (nearest first)",
            ),
        ),
        unit="percent of steps, per sub-horizon (nearest first)",
    ),
    Metric(
        "headroom_recovered",
        _pct_fields("headroom_recovered_pct"),
        _headroom,
        unit="percent",
        definition="headroom recovered %: -(paired vs full) / (over-conservatism of full - "
        "that of the oracle) x 100, each a mean over interactions: the share of the full "
        "BRT's excess over the oracle the monitor removes (100 % for the oracle, 0 for full).",
        table=(interval_cell("headroom recovered %", "headroom_recovered_pct"),),
    ),
    Metric(
        "tv_oracle",
        _pct_fields("tv_oracle_overconservatism_pct"),
        lambda g: mean_and_interval(
            g, "tv_oracle_overconservatism_pct", g.column("tv_oracle_overconservatism_pct")
        ),
        per_interaction=(
            _col(
                "tv_oracle_overconservatism_pct",
                _F64,
                True,
                lambda s: _mean_or_none(
                    s.tv_oracle_overconservatism_pct[: s.scored.size][np.isfinite(s.scored)]
                ),
                "percent, (A_tv - A_lc) / A_lc x 100",
            ),
            _col(
                "mean_tv_oracle_area_m2",
                _F64,
                True,
                lambda s: float(s.tv_oracle_area_m2[s.replayed].mean()),
            ),
        ),
        unit="percent",
        definition="time-varying oracle %: the over-conservatism (against the one-box "
        "oracle, %) of the oracle whose box changes per sub-horizon (the driver's controls "
        "inside each), over the same steps as the monitor's; 0 with one sub-horizon. "
        "Over-conservatism stays measured against the one-box oracle and is not clipped: a "
        "sub-horizon monitor may fall below it.",
        table=(interval_cell("time-varying oracle %", "tv_oracle_overconservatism_pct"),),
    ),
    Metric(
        "steps",
        (_count_field("n_steps"),),
        lambda g: {"n_steps": _sum(g, "n_steps")},
        per_interaction=(_col("n_steps", _I32, False, lambda s: s.n_steps),),
        unit="steps",
        table=(count_cell("steps", "n_steps"),),
    ),
    Metric(
        "scored_steps",
        (_count_field("n_steps_scored"), _count_field("n_steps_lc_zero")),
        lambda g: {
            "n_steps_scored": _sum(g, "n_steps_scored"),
            "n_steps_lc_zero": _sum(g, "n_steps_lc_zero"),
        },
        unit="steps",
        table=(count_cell("steps A_lc = 0 (excluded)", "n_steps_lc_zero"),),
    ),
    Metric(
        "area",
        (pa.field("mean_area_m2", pa.float64()),),
        lambda g: {"mean_area_m2": float(g.rows["mean_area_m2"].mean())},
        per_interaction=(
            _col("mean_area_m2", _F64, False, lambda s: float(s.area_m2[s.replayed].mean())),
        ),
        unit="m^2",
    ),
    Metric(
        "override",
        (pa.field("override_pct", pa.float64()),),
        _override,
        unit="percent of steps",
        definition=lambda band_m: (
            "override %: mean over interactions of the share of replayed "
            f"steps with V <= level + {band_m:.3g} m (the BRT and a boundary layer one grid cell "
            "wide)."
        ),
        table=(TableCell("override %", "---:", lambda row: format_number(row["override_pct"])),),
    ),
):
    register_metric(_metric)

# the columns of the format's own metrics (a metric registered later adds to them)
SHIPPED_RESULT_COLUMNS = tuple(c.name for c in result_columns())
SHIPPED_SUMMARY_COLUMNS = tuple(f.name for f in summary_fields())
