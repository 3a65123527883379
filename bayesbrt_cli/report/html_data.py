"""What the HTML report shows (:mod:`bayesbrt_cli.report.html`), gathered from the
tables the report stage has read: the index's row per interaction and each interaction's
page data. The only numerics are the BRT slices' planes (:func:`reach.query.slice_planes`
at a few steps) and rounding: every number is cut to the digits a screen shows, so that
1,400 pages stay small."""

from __future__ import annotations

import base64

import numpy as np
import pandas as pd

from bayesbrt_cli.report.aggregate import monitor_order
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR

__all__ = [
    "HTML_STEP_COLUMNS",
    "SLICE_MONITORS",
    "interaction_payload",
    "interaction_rows",
    "lanelet_outlines",
    "page_slice_steps",
]

# the step columns a page reads (formats.replay.STEPS_SCHEMA)
HTML_STEP_COLUMNS = [
    "interaction_id",
    "scenario",
    "step",
    "frame_id",
    "time_s",
    "monitor",
    "px_m",
    "py_m",
    "psi_rel_rad",
    "v_r_mps",
    "v_h_mps",
    "a_lo_mps2",
    "a_hi_mps2",
    "w_lo_radps",
    "w_hi_radps",
    "entry",
    "entry_a_lo_mps2",
    "entry_a_hi_mps2",
    "entry_w_lo_radps",
    "entry_w_hi_radps",
    "area_m2",
    "inside",
    "box_miss",
    "belief",
]
SLICE_MONITORS = (REFERENCE_MONITOR, PROPOSED_MONITOR, ORACLE_MONITOR)
# int8 codes of V - level: this many grid spacings either side of the boundary keep their
# value (the contour interpolates between nodes there); farther ones are clipped
_CODE_SPAN_CELLS = 3.0


def _round(values, digits: int) -> list:
    """A list of ``values`` rounded to ``digits``; non-finite ones as None (JSON null)."""
    arr = np.round(np.asarray(values, dtype=np.float64), digits)
    finite = np.isfinite(arr)
    out = arr.astype(np.int64).tolist() if digits == 0 and finite.all() else arr.tolist()
    if not finite.all():
        out = [v if ok else None for v, ok in zip(out, finite.tolist(), strict=True)]
    return out


def _runs(values: list) -> list:
    """``values`` run-length coded as a flat [value, count, value, count, ...] (boxes hold
    their value for many steps)."""
    out: list = []
    for v in values:
        if out and out[-2] == v:
            out[-1] += 1
        else:
            out += [v, 1]
    return out


def _finite(value) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def interaction_rows(
    results: pd.DataFrame, durations_s: dict[tuple[str, str], float], pages: dict
) -> list[dict]:
    """One row of the index's interaction table per replayed interaction (by scenario and
    id): ``page`` (the file stem from ``pages``, keyed like ``durations_s`` by (scenario,
    id)), ``scenario``, ``interaction_id``, ``duration_s`` (None where unknown),
    ``violated`` (by any monitor) and per monitor ``area/<m>`` (mean BRT slice area,
    m^2), ``oc/<m>`` (mean over-conservatism, %), ``breach/<m>`` (breach step or None),
    ``miss/<m>`` (box-miss steps, % of the replayed)."""
    rows: dict[tuple[str, str], dict] = {}
    frame = results.sort_values(["scenario", "interaction_id", "monitor"])
    for r in frame.itertuples(index=False):
        key = (str(r.scenario), str(r.interaction_id))
        row = rows.setdefault(
            key,
            {
                "page": pages.get(key),
                "scenario": key[0],
                "interaction_id": key[1],
                "duration_s": _finite(durations_s.get(key)),
                "violated": False,
            },
        )
        m = str(r.monitor)
        row[f"area/{m}"] = _round([r.mean_area_m2], 2)[0]
        row[f"oc/{m}"] = _round([r.mean_overconservatism_pct], 1)[0]
        row[f"breach/{m}"] = int(r.breach_step) if bool(r.violated) else None
        row[f"miss/{m}"] = _round([100.0 * r.n_steps_box_miss / max(int(r.n_steps), 1)], 1)[0]
        row["violated"] = row["violated"] or bool(r.violated)
    return list(rows.values())


def page_slice_steps(steps: np.ndarray, breaches: list[int], n: int) -> list[int]:
    """``n`` of the interaction's ``steps`` spread evenly over them, plus every monitor's
    breach step (sorted, distinct)."""
    pool = np.unique(np.asarray(steps, dtype=np.int64))
    if not len(pool):
        return []
    picks = set(pool[np.linspace(0, len(pool) - 1, min(n, len(pool))).round().astype(int)])
    picks |= {int(b) for b in breaches if b in set(pool.tolist())}
    return sorted(int(p) for p in picks)


def _slice_planes(bank, level, cols: dict, first: dict, chosen: list[int], monitors) -> dict:
    """{monitor: [base64 int8 codes of V - level on the (px, py) nodes, px-major, or None
    where the monitor has no row at the step]} at the ``chosen`` steps, and the code's unit.
    ``cols``: the interaction's step columns as arrays; ``first``: the same at each step's
    first row (the recorded state, shared by the monitors)."""
    from bayesbrt_cli.reach.query import slice_planes

    g = bank.grid
    unit_m = _CODE_SPAN_CELLS * float(max(g.spacing[0], g.spacing[1])) / 127.0
    at = np.searchsorted(first["step"], chosen)
    levels = level.planes(g, first["v_r_mps"][at], first["v_h_mps"][at])  # (nx, ny, N) or a number
    slot = {s: k for k, s in enumerate(chosen)}
    out: dict[str, list] = {}
    for monitor in monitors:
        mine = np.flatnonzero(
            (cols["monitor"] == monitor) & np.isin(cols["step"], np.asarray(chosen))
        )
        codes: list = [None] * len(chosen)
        source = bank.paper_oracle if monitor == ORACLE_MONITOR else bank
        for entry in np.unique(cols["entry"][mine]):
            rows = mine[cols["entry"][mine] == entry]
            where = [slot[int(s)] for s in cols["step"][rows]]
            states = np.column_stack(
                [cols["psi_rel_rad"][rows], cols["v_r_mps"][rows], cols["v_h_mps"][rows]]
            )
            planes = slice_planes(source.values(int(entry)), g, states)
            margin = planes - (levels[:, :, where] if np.ndim(levels) else levels)
            code = np.clip(np.round(margin / unit_m), -127, 127).astype(np.int8)
            for k, w in enumerate(where):
                codes[w] = base64.b64encode(np.ascontiguousarray(code[:, :, k]).tobytes()).decode()
        if any(c is not None for c in codes):
            out[monitor] = codes
    return {
        "steps": chosen,
        "unit_m": unit_m,
        "px": [float(g.lo[0]), float(g.spacing[0]), int(g.shape[0])],
        "py": [float(g.lo[1]), float(g.spacing[1]), int(g.shape[1])],
        "planes": out,
    }


def _thin(xy: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` of a polyline's (M, 2) points, evenly by index, ends kept."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) <= n:
        return xy
    return xy[np.unique(np.linspace(0, len(xy) - 1, n).round().astype(int))]


def interaction_payload(
    scenario: str,
    interaction_id: str,
    rows: pd.DataFrame,
    results: pd.DataFrame,
    frames: dict[str, np.ndarray] | None,
    paths_xy_m: dict[str, np.ndarray],
    sizes_m: dict[str, tuple[float, float]],
    roles: list[str],
    betas: list[float],
    bank=None,
    level=None,
    n_slices: int = 8,
    duration_s: float | None = None,
) -> dict:
    """The JSON-ready data of one interaction's page.

    Args:
        rows: its STEPS_SCHEMA rows (columns :data:`HTML_STEP_COLUMNS`).
        results: its RESULTS_SCHEMA rows (one per monitor).
        frames: its ingest frames (``formats.ingest.FRAME_COLUMNS`` as arrays, by frame),
            None where the ingest is not at hand (the page then draws the relative state).
        paths_xy_m: "robot" / "human" -> (M, 2) reference path, m.
        sizes_m: "robot" / "human" -> (length, width), m.
        roles, betas: the axes of the flattened role-major belief.
        bank, level: the bank and its replayed Level, for the BRT slices (None: none).
        n_slices: slices at this many steps spread over the interaction, plus the breaches.

    Returns:
        dict: ``steps``, ``t`` (s), ``rel`` (px, py, psi per step), ``monitors`` (name ->
        start index into steps, boxes asked for and the entries' (lo, hi), run-length coded
        by :func:`_runs`, box-miss and breach step indices, belief), ``frames`` (both cars' x, y, psi and the driver's accel and yaw
        rate, and each step's frame index), ``paths``, ``sizes``, ``slices``, ``facts``.
    """
    rows = rows.sort_values(["step", "monitor"], kind="stable")
    cols = {c: rows[c].to_numpy() for c in HTML_STEP_COLUMNS if c in rows.columns}
    steps, first_rows = np.unique(cols["step"], return_index=True)
    first = {c: v[first_rows] for c, v in cols.items() if c != "belief"}
    steps = steps.astype(np.int64)
    index_of = {int(s): i for i, s in enumerate(steps)}
    res = {str(r.monitor): r for r in results.itertuples(index=False)}
    monitors = {}
    for m in monitor_order(np.unique(cols["monitor"])):
        mine = np.flatnonzero(cols["monitor"] == m)

        def col(name, digits, mine=mine):
            return _runs(_round(cols[name][mine], digits))

        entry = {
            "start": index_of[int(cols["step"][mine[0]])],
            "a": [col("a_lo_mps2", 2), col("a_hi_mps2", 2)],
            "w": [col("w_lo_radps", 3), col("w_hi_radps", 3)],
            "entry_a": [col("entry_a_lo_mps2", 2), col("entry_a_hi_mps2", 2)],
            "entry_w": [col("entry_w_lo_radps", 3), col("entry_w_hi_radps", 3)],
            "miss": [index_of[int(s)] for s in cols["step"][mine][cols["box_miss"][mine]]],
            "breach": None,
            "belief": None,
        }
        if m in res and bool(res[m].violated):
            entry["breach"] = index_of.get(int(res[m].breach_step))
        beliefs = cols["belief"][mine]
        if len(beliefs) and all(b is not None for b in beliefs):
            stacked = np.stack([np.asarray(b, dtype=np.float64) for b in beliefs])
            if stacked.shape[1] == len(roles) * len(betas):
                entry["belief"] = [_round(c, 3) for c in stacked.T]
        monitors[m] = entry
    payload: dict = {
        "scenario": scenario,
        "interaction_id": interaction_id,
        "steps": steps.tolist(),
        "t": _round(first["time_s"], 2),
        "rel": {
            "px": _round(first["px_m"], 2),
            "py": _round(first["py_m"], 2),
            "psi": _round(first["psi_rel_rad"], 3),
            "v_r": _round(first["v_r_mps"], 2),
            "v_h": _round(first["v_h_mps"], 2),
        },
        "monitors": monitors,
        "roles": list(roles),
        "betas": [float(b) for b in betas],
        "sizes": {k: [float(v[0]), float(v[1])] for k, v in sizes_m.items()},
        "paths": {
            k: [_round(p[:, 0], 1), _round(p[:, 1], 1)]
            for k, v in paths_xy_m.items()
            if len(p := _thin(v, 200))
        },
        "frames": None,
        "slices": None,
        "facts": {
            "duration_s": _finite(duration_s),
            "n_steps": len(steps),
            "breaches": {m: e["breach"] for m, e in monitors.items() if e["breach"] is not None},
        },
    }
    if frames is not None and len(frames.get("time_s", ())):
        frame_ids = np.asarray(frames["frame_id"])
        position = {int(f): i for i, f in enumerate(frame_ids)}
        payload["frames"] = {
            "t": _round(frames["time_s"], 2),
            **{
                f"{car}_{q}": _round(frames[f"{car}_{col}"], d)
                for car in ("robot", "human")
                for q, col, d in (("x", "x_m", 2), ("y", "y_m", 2), ("psi", "psi_rad", 3))
            },
            "accel": _round(frames["human_accel_mps2"], 2),
            "yaw_rate": _round(frames["human_yaw_rate_radps"], 3),
            "of_step": [position.get(int(f)) for f in first["frame_id"].tolist()],
        }
    if bank is not None and level is not None and len(steps):
        breaches = [steps[e["breach"]] for e in monitors.values() if e["breach"] is not None]
        chosen = page_slice_steps(steps, breaches, n_slices)
        drawn = [m for m in SLICE_MONITORS if m in monitors] or list(monitors)[:3]
        payload["slices"] = _slice_planes(bank, level, cols, first, chosen, drawn)
    return payload


def lanelet_outlines(lanelets, decimals: int = 1, max_points: int = 400) -> list[list[float]]:
    """Each lanelet's closed outline (``polygon_xy``, m) as a flat [x0, y0, x1, y1, ...]
    list rounded to ``decimals``, at most ``max_points`` points each."""
    out = []
    for lanelet in lanelets:
        xy = _thin(lanelet.polygon_xy, max_points)
        out.append(_round(xy.reshape(-1), decimals))
    return out
