"""One interaction's monitors evaluated against a bank: what ``replay`` computes per
interaction, pure given its arrays and the bank.

:func:`replay_interaction` takes the monitors' human boxes from
:func:`bayesbrt_cli.human.monitors.monitor_trace` (:func:`interaction_trace`), rounds each
box outward to a bank entry, and reads V and the (px, py) slice area at the recorded
relative state. A monitor whose BRT contains the state (V <= level, the level being the
bank's calibrated field at the state, or a given constant) is breached at that step and
its records stop there; the others go on. The boxes do not depend on the BRT, so the
trace is computed once for all steps and cut per monitor. Its outputs are the replay
format's step records (STEPS_SCHEMA) and one result row per monitor holding every
registered metric's columns (:func:`bayesbrt_cli.metrics.result_columns`).

This module sits beside ``adapters.py``: it reads the config through the adapters and
imports no stage.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import pyarrow as pa

from bayesbrt_cli.config import Config
from bayesbrt_cli.formats.bank import Bank, check_sub_horizons
from bayesbrt_cli.formats.ingest import InteractionData, pair_trajectory
from bayesbrt_cli.formats.replay import BOX_COLUMNS, STATE_COLUMNS, STEPS_SCHEMA, results_schema
from bayesbrt_cli.metrics import (
    MonitorSteps,
    overconservatism_pct,
    result_columns,
    sub_box_misses,
)
from bayesbrt_cli.vocab import ORACLE_MONITOR, REFERENCE_MONITOR, RouteSource

if TYPE_CHECKING:  # the Level module imports JAX; it is loaded only when a replay runs
    from bayesbrt_cli.reach.levels import Level


def _skip_reason(data: InteractionData, horizon_steps: int) -> str | None:
    frame_ids = data.frames["frame_id"]
    if frame_ids.size == 0:
        return "no frames"
    if np.any(np.diff(frame_ids) != 1):
        return "frames are not consecutive"
    if frame_ids.size < 2 * horizon_steps + 1:
        return (
            f"too short: {frame_ids.size} frames, {2 * horizon_steps + 1} needed for "
            f"T of history and T of future"
        )
    for name, values in data.frames.items():
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            return f"non-finite {name}"
    return None


def interaction_trace(
    data: InteractionData, cfg: Config, monitors: tuple[str, ...], period_s: float
):
    """The monitors' trace; with ``human.route_source = "map"`` the model monitors keep
    one belief per route hypothesis slot and guard against the union of their boxes (the
    worst case over the routes the map allows); beliefs and kept counts are those of slot
    0. The slots share one game per frame: only the human's own rewards depend on the
    route (:func:`bayesbrt_cli.human.game.game`)."""
    from bayesbrt_cli.adapters import (
        cached_human_model,
        monitor_settings,
        needs_oracle_controls,
        oracle_controls,
        route_paths,
    )
    from bayesbrt_cli.human.monitors import monitor_trace

    traj = pair_trajectory(data, period_s)
    model, settings = cached_human_model(cfg, period_s), monitor_settings(cfg)
    oracle = oracle_controls(traj, cfg) if needs_oracle_controls(monitors) else None
    if cfg.human.route_source != RouteSource.MAP:  # the recorded route: an upper bound
        return monitor_trace(traj, model, settings, monitors, oracle)
    # without a map (no hypotheses) every frame takes route_hypothesis_paths' heading line
    slots = route_paths(data, cfg)
    # 1, 2 or 4 slots (the last one repeated: the union is the same): few shapes compile
    slots += slots[-1:] * ((len(slots) if len(slots) <= 2 else 4) - len(slots))
    paths = slots[0] if len(slots) == 1 else np.stack(slots)
    return monitor_trace(
        dataclasses.replace(traj, human_local_paths=paths), model, settings, monitors, oracle
    )


def bank_schedules(bank: Bank) -> np.ndarray:
    """(E, J, 4) each entry's box per sub-horizon (a bank of one sub-horizon: its boxes)."""
    schedules = getattr(bank, "schedules", None)
    return np.asarray(bank.boxes)[:, None, :] if schedules is None else np.asarray(schedules)


def _steps_table(parts: list[dict]) -> pa.Table:
    """The step records (STEPS_SCHEMA) of one interaction from each monitor's columns:
    numpy arrays (``belief`` (n, C)), or the row count n for a column the monitor does
    not have (``belief`` and ``n_candidates_kept`` of full and least_conservative: null
    rows). Built in Arrow directly: a pandas frame per monitor, and its list column of
    per-step arrays, cost more than the rest of the interaction's records."""

    def column(values, type_) -> pa.Array:
        if isinstance(values, int):
            return pa.nulls(values, type_)
        if pa.types.is_list(type_):  # (n, C) rows: one list of C per step
            values = np.asarray(values, dtype=np.float64)
            offsets = np.arange(values.shape[0] + 1, dtype=np.int32) * values.shape[1]
            return pa.ListArray.from_arrays(offsets, values.ravel(), type=type_)
        return pa.array(values, type_)

    columns = {
        f.name: pa.chunked_array([column(part[f.name], f.type) for part in parts], f.type)
        for f in STEPS_SCHEMA
    }
    return pa.Table.from_pydict(columns, schema=STEPS_SCHEMA)


def replay_interaction(
    data: InteractionData, bank: Bank, cfg: Config, monitors: tuple[str, ...], level: Level
) -> tuple[pa.Table | None, pd.DataFrame | None, str | None]:
    """Replay one interaction at ``level`` (the bank's calibrated one, or a constant).
    Returns (step records (an Arrow table of STEPS_SCHEMA), result rows, None), or (None,
    None, reason) when it cannot be replayed. A monitor's result row holds every
    registered per-interaction quantity of its :class:`~bayesbrt_cli.metrics.MonitorSteps`
    (:func:`~bayesbrt_cli.metrics.result_columns`)."""

    from bayesbrt_cli.adapters import horizon_steps as steps_of_horizon

    period_s = cfg.ingest.frame_period_s
    horizon_steps = steps_of_horizon(cfg, period_s)  # the monitors' H, one rule
    reason = _skip_reason(data, horizon_steps)
    if reason is not None:
        return None, None, reason
    # the oracle scores the others; full is the paired reference
    wanted = tuple(dict.fromkeys((*monitors, ORACLE_MONITOR, REFERENCE_MONITOR)))
    trace = interaction_trace(data, cfg, wanted, period_s)
    frames = trace.frames
    n_steps = int(frames.size)
    if n_steps == 0:
        return None, None, "too short for T of history and T of future"
    f = data.frames
    states = np.stack([f[c][frames] for c in STATE_COLUMNS], axis=1)  # (S, 5)
    level_at_states = level.at(bank.grid, states)  # (S,) m

    n_sub = check_sub_horizons(bank, trace.boundaries_s)

    def lookup(m: str) -> np.ndarray:
        """The entry of monitor m's boxes: one per sub-horizon on a sub-horizon bank."""
        return bank.lookup_many(trace.sub_boxes[m] if n_sub > 1 else trace.boxes[m])

    entries = {m: lookup(m) for m in wanted}
    # the paper's oracle: its one box over T, read from the bank's one-box bank (this
    # bank for J = 1); the time-varying oracle, its box per sub-horizon, is a second
    # reference (the same entry for J = 1)
    paper = bank.paper_oracle
    entries[ORACLE_MONITOR] = paper.lookup_many(trace.boxes[ORACLE_MONITOR])
    tv_entries = lookup(ORACLE_MONITOR)
    # every (entry, step) slice any monitor needs, its area computed once; the level's
    # planes once per step for all monitors (the oracle's own, from its bank, apart)
    level_planes = level.planes(bank.grid, states[:, 3], states[:, 4])
    pairs = np.unique(
        np.concatenate(
            [
                e.astype(np.int64) * n_steps + np.arange(n_steps)
                for m, e in (*entries.items(), ("tv", tv_entries))
                if paper is bank or m != ORACLE_MONITOR
            ]
        )
    )
    pair_area = np.empty(pairs.shape[0])
    for e in np.unique(pairs // n_steps):
        at = np.flatnonzero(pairs // n_steps == e)
        steps = pairs[at] % n_steps
        planes = level_planes if np.ndim(level_planes) == 0 else level_planes[:, :, steps]
        pair_area[at] = bank.areas(int(e), states[steps, 2:], planes)

    def areas_of(e_m: np.ndarray) -> np.ndarray:
        return pair_area[
            np.searchsorted(pairs, e_m.astype(np.int64) * n_steps + np.arange(n_steps))
        ]

    def oracle_areas(e_m: np.ndarray) -> np.ndarray:
        out = np.empty(n_steps)
        for e in np.unique(e_m):
            rows = np.flatnonzero(e_m == e)
            planes = level_planes if np.ndim(level_planes) == 0 else level_planes[:, :, rows]
            out[rows] = paper.areas(int(e), states[rows, 2:], planes)
        return out

    def evaluate(m: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e_m, source = entries[m], paper if m == ORACLE_MONITOR else bank
        values = np.empty(n_steps)
        for e in np.unique(e_m):
            rows = np.flatnonzero(e_m == e)
            values[rows] = source.value_at(int(e), states[rows])
        apart = source is not bank
        return e_m, values, oracle_areas(e_m) if apart else areas_of(e_m)

    evaluated = {m: evaluate(m) for m in wanted}
    lc_areas = evaluated[ORACLE_MONITOR][2]
    tv_areas = areas_of(tv_entries)
    # the time-varying oracle against the paper's: <= 0 where the bank is monotone
    tv_over = overconservatism_pct(tv_areas, lc_areas)
    # what the driver did, per sub-horizon: what each sub-horizon's box must contain
    oracle_sub = trace.sub_boxes[ORACLE_MONITOR]

    full_inside = evaluated[REFERENCE_MONITOR][1] <= level_at_states
    full_breach = int(np.argmax(full_inside)) if full_inside.any() else None
    full_over = overconservatism_pct(evaluated[REFERENCE_MONITOR][2], lc_areas)
    time_s = f["time_s"][frames]
    columns = result_columns()
    step_parts, result_rows = [], []
    for m in monitors:
        entries, values, areas = evaluated[m]
        # the entry's box on each sub-horizon, and the box the monitor asked for before
        # rounding to the lattice, against the oracle's box on the same sub-horizon
        source = paper if m == ORACLE_MONITOR else bank
        # the one-box oracle's entries hold their box on every sub-horizon
        entry_sub = np.broadcast_to(bank_schedules(source)[entries], (n_steps, n_sub, 4))
        steps = MonitorSteps(
            monitor=m,
            time_s=time_s,
            states=states,
            boxes=trace.boxes[m],
            inside=values <= level_at_states,
            area_m2=areas,
            overconservatism_pct=overconservatism_pct(areas, lc_areas),
            reference_overconservatism_pct=full_over,
            reference_breach_step=full_breach,
            tv_oracle_area_m2=tv_areas,
            tv_oracle_overconservatism_pct=tv_over,
            box_miss_by_sub_horizon=sub_box_misses(entry_sub, oracle_sub),  # (S, J)
            box_miss_requested_by_sub_horizon=sub_box_misses(trace.sub_boxes[m], oracle_sub),
        )
        n_kept_steps, sl = steps.n_steps, steps.replayed
        belief = trace.beliefs.get(m)
        kept = trace.n_kept.get(m)
        boxes_m, entry_boxes = trace.boxes[m][sl], source.boxes[entries[sl]]
        step_parts.append(
            {
                "interaction_id": np.full(n_kept_steps, data.interaction_id, dtype=object),
                "scenario": np.full(n_kept_steps, data.scenario, dtype=object),
                "step": np.arange(n_kept_steps, dtype=np.int32),
                "frame_id": f["frame_id"][frames][sl],
                "time_s": time_s[sl],
                "monitor": np.full(n_kept_steps, m, dtype=object),
                **{c: states[sl, j] for j, c in enumerate(STATE_COLUMNS)},
                **{c: boxes_m[:, j] for j, c in enumerate(BOX_COLUMNS)},
                "entry": entries[sl],
                **{f"entry_{c}": entry_boxes[:, j] for j, c in enumerate(BOX_COLUMNS)},
                "value": values[sl],
                "level_m": level_at_states[sl],
                "area_m2": areas[sl],
                "inside": steps.inside[sl],
                "box_miss": steps.box_miss[sl],
                "box_miss_requested": steps.box_miss_requested[sl],
                "tv_oracle_area_m2": tv_areas[sl],
                "belief": belief[sl] if belief is not None else n_kept_steps,
                "n_candidates_kept": kept[sl] if kept is not None else n_kept_steps,
            }
        )
        # one row per monitor: every registered per-interaction quantity of its steps
        result_rows.append(
            {"interaction_id": data.interaction_id, "scenario": data.scenario, "monitor": m}
            | {c.name: c.value(steps) for c in columns}
        )
    return (
        _steps_table(step_parts),
        pd.DataFrame(result_rows, columns=results_schema().names),
        None,
    )
