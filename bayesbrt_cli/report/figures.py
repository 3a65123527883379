"""Figures. Each function takes data and returns a matplotlib Figure (Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D

from bayesbrt_cli.figure_style import car_outline, monitor_style  # noqa: E402
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR

__all__ = [
    "bank_slice_figure",
    "belief_figure",
    "box_trace_figure",
    "entry_histogram_figure",
    "evaluation_figure",
    "slice_figure",
    "tradeoff_figure",
]


def bank_slice_figure(bank, entries: list[int], psi_rad: float, v_r: float, v_h: float):
    """The boundaries {V = level} of bank entries (at the bank's calibrated level) in the
    (px, py) plane at (psi, vR, vH), with the robot's footprint at the origin."""
    from bayesbrt_cli.reach.query import interpolate

    g = bank.grid
    px, py = g.axis(0), g.axis(1)
    xx, yy = np.meshgrid(px, py, indexing="ij")
    states = np.stack(
        [
            xx.ravel(),
            yy.ravel(),
            np.full(xx.size, psi_rad),
            np.full(xx.size, v_r),
            np.full(xx.size, v_h),
        ],
        1,
    )
    fig, ax = plt.subplots(figsize=(6, 6))
    colors = ["tab:red", "tab:blue", "tab:green", "tab:orange"]
    level = bank.level.plane(g, v_r, v_h)  # the calibrated level on these nodes
    for k, (entry, color) in enumerate(zip(entries, colors, strict=False)):
        margin = interpolate(bank.values(entry), g, states).reshape(xx.shape) - level
        box = bank.boxes[entry]
        ax.contour(xx, yy, margin, levels=[0.0], colors=[color])
        ax.plot(
            [],
            [],
            color=color,
            label=f"entry {entry}: a [{box[0]:g}, {box[1]:g}], w [{box[2]:g}, {box[3]:g}]"
            + (" (full)" if k == 0 and entry == 0 else ""),
        )
    feet = bank.manifest["footprints"]
    lr, wr = feet["length_r_m"] / 2, feet["width_r_m"] / 2
    ax.fill([-lr, lr, lr, -lr], [-wr, -wr, wr, wr], color="0.3", alpha=0.6, label="robot")
    ax.set_aspect("equal")
    ax.set_xlabel("px (m, robot frame)")
    ax.set_ylabel("py (m)")
    ax.set_title(f"BRT slice: psi_rel {psi_rad:.2f} rad, vR {v_r:g} m/s, vH {v_h:g} m/s")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def _bars(ax, summary, value: str, monitors: list[str], scenarios: list[str]) -> None:
    width = 0.8 / max(len(monitors), 1)
    x = np.arange(len(scenarios))
    for k, monitor in enumerate(monitors):
        rows = summary[summary["monitor"] == monitor].set_index("scenario").reindex(scenarios)
        mid = rows[value].to_numpy(dtype=float)
        lo = rows[f"{value}_ci_lo"].to_numpy(dtype=float)
        hi = rows[f"{value}_ci_hi"].to_numpy(dtype=float)
        err = np.stack([np.clip(mid - lo, 0, None), np.clip(hi - mid, 0, None)])
        color, label = monitor_style(monitor)
        ax.bar(
            x + (k - (len(monitors) - 1) / 2) * width,
            np.nan_to_num(mid),
            width,
            yerr=np.nan_to_num(err),
            capsize=3,
            color=color,
            label=label,
        )
    ax.set_xticks(x, scenarios, rotation=20, ha="right")
    ax.axhline(0.0, color="0.2", lw=0.8)


def evaluation_figure(summary, confidence: float = 0.95):
    """The paper's evaluation figure (Tian et al. 2022, Fig. 5): left, mean
    over-conservatism % per scenario for every monitor but the oracle; right, violation %
    per scenario for every monitor. Bars are point estimates, whiskers the bootstrap
    intervals. ``summary``: the table of :func:`bayesbrt_cli.report.aggregate.summarize`."""
    from bayesbrt_cli.report.aggregate import ALL_SCENARIOS, monitor_order

    names = list(dict.fromkeys(summary["scenario"]))
    scenarios = [s for s in names if s != ALL_SCENARIOS] + [s for s in names if s == ALL_SCENARIOS]
    monitors = monitor_order(summary["monitor"].unique())
    fig, (left, right) = plt.subplots(
        1, 2, figsize=(max(8.0, 2.2 * len(scenarios) + 4), 4.2), constrained_layout=True
    )
    _bars(
        left,
        summary,
        "mean_overconservatism_pct",
        [m for m in monitors if m != ORACLE_MONITOR],
        scenarios,
    )
    left.set_ylabel("mean over-conservatism (%)")
    left.set_title("over-conservatism vs the least-conservative BRT")
    _bars(right, summary, "violation_pct", monitors, scenarios)
    right.set_ylabel("violated interactions (%)")
    right.set_title("BRT violations")
    right.set_ylim(bottom=0.0)
    left.legend(fontsize=8)
    fig.suptitle(
        f"per scenario; whiskers: {confidence:.0%} bootstrap intervals over interactions",
        fontsize=9,
    )
    return fig


def slice_figure(
    bank,
    steps,
    step_ids: list[int],
    level,
    length_m: float = 4.6,
    width_m: float = 1.8,
    monitors: tuple[str, ...] = (REFERENCE_MONITOR, PROPOSED_MONITOR, ORACLE_MONITOR),
):
    """BRT slices of one interaction in the (px, py) plane, one panel per step in
    ``step_ids``: the contours {V <= level} (``level`` a
    :class:`~bayesbrt_cli.reach.levels.Level`) of each monitor's bank entry at the step's
    recorded (psi_rel, vR, vH), the robot at the origin heading +x and the human at
    (px, py) heading psi_rel, both ``length_m`` x ``width_m``.

    ``steps``: that interaction's STEPS_SCHEMA rows. A monitor past its breach has no row
    at a step and is not drawn there.
    """

    from bayesbrt_cli.reach.query import slice_plane

    g = bank.grid
    xx, yy = np.meshgrid(g.axis(0), g.axis(1), indexing="ij")
    fig, axes = plt.subplots(
        1, len(step_ids), figsize=(3.6 * len(step_ids), 3.6), squeeze=False, constrained_layout=True
    )
    drawn = []
    for ax, step in zip(axes[0], step_ids, strict=True):
        rows = steps[steps["step"] == step]
        first = rows.iloc[0]
        psi, v_r, v_h = (
            float(first["psi_rel_rad"]),
            float(first["v_r_mps"]),
            float(first["v_h_mps"]),
        )
        for monitor in monitors:
            row = rows[rows["monitor"] == monitor]
            if row.empty:
                continue
            # the oracle's entry is one of the one-box bank's (the bank itself for J = 1)
            source = bank.paper_oracle if monitor == ORACLE_MONITOR else bank
            plane = slice_plane(source.values(int(row["entry"].iloc[0])), g, psi, v_r, v_h)
            plane = plane - level.plane(g, v_r, v_h)
            color, _ = monitor_style(monitor)
            if plane.min() <= 0.0 < plane.max():
                ax.contour(xx, yy, plane, levels=[0.0], colors=[color], linewidths=1.6)
            if monitor not in drawn:
                drawn.append(monitor)
        for outline, color in (
            (car_outline(0.0, 0.0, 0.0, length_m, width_m), "0.3"),
            (
                car_outline(float(first["px_m"]), float(first["py_m"]), psi, length_m, width_m),
                "tab:brown",
            ),
        ):
            ax.fill(outline[:, 0], outline[:, 1], color=color, alpha=0.6)
        ax.set_aspect("equal")
        ax.set_xlim(g.lo[0], g.hi[0])
        ax.set_ylim(g.lo[1], g.hi[1])
        ax.set_xlabel("px (m, robot frame)")
        ax.set_title(f"t = {float(first['time_s']):.1f} s (step {step})", fontsize=9)
    axes[0, 0].set_ylabel("py (m)")
    handles = [Line2D([], [], color=monitor_style(m)[0], label=monitor_style(m)[1]) for m in drawn]
    handles += [
        Line2D([], [], color="0.3", lw=6, alpha=0.6, label="robot"),
        Line2D([], [], color="tab:brown", lw=6, alpha=0.6, label="human"),
    ]
    axes[0, -1].legend(handles=handles, fontsize=7, loc="upper right")
    fig.suptitle(
        f"{steps['interaction_id'].iloc[0]}: BRT slices {{V <= level}}, level {level.describe()}",
        fontsize=10,
    )
    return fig


def belief_figure(steps, roles: list[str], betas: list[float], monitor: str = PROPOSED_MONITOR):
    """The belief of ``monitor`` over time (role marginal and beta marginal) and the human
    box widths a_hi - a_lo (m/s^2) and w_hi - w_lo (rad/s) every monitor asked for; a cross
    marks a monitor's breach step.

    ``steps``: one interaction's STEPS_SCHEMA rows; ``belief`` is flattened role-major over
    ``roles`` x ``betas``.
    """
    from bayesbrt_cli.report.aggregate import monitor_order

    fig, axes = plt.subplots(4, 1, figsize=(7.5, 8.5), sharex=True, constrained_layout=True)
    own = steps[steps["monitor"] == monitor].sort_values("step")
    own = own[own["belief"].notna()]
    if len(own):
        belief = np.stack([np.asarray(b, dtype=float) for b in own["belief"]])
        belief = belief.reshape(len(own), len(roles), len(betas))
        t = own["time_s"].to_numpy()
        for i, role in enumerate(roles):
            axes[0].plot(t, belief[:, i, :].sum(1), label=role)
        for j, beta in enumerate(betas):
            axes[1].plot(t, belief[:, :, j].sum(1), label=f"beta = {beta:g}")
    else:
        for ax in axes[:2]:
            ax.text(
                0.5, 0.5, f"no belief recorded for {monitor}", ha="center", transform=ax.transAxes
            )
    axes[0].set_ylabel("P(role)")
    axes[1].set_ylabel("P(beta)")
    for ax in axes[:2]:
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8, loc="best")
    # wide lines first, so that monitors asking for the same widths stay visible
    for k, monitor_name in enumerate(monitor_order(steps["monitor"].unique())):
        rows = steps[steps["monitor"] == monitor_name].sort_values("step")
        color, label = monitor_style(monitor_name)
        t = rows["time_s"].to_numpy()
        for ax, (lo, hi) in zip(
            axes[2:], (("a_lo_mps2", "a_hi_mps2"), ("w_lo_radps", "w_hi_radps")), strict=True
        ):
            width = (rows[hi] - rows[lo]).to_numpy()
            ax.plot(
                t,
                width,
                color=color,
                label=label,
                drawstyle="steps-post",
                lw=max(3.5 - 0.6 * k, 1.0),
            )
            breach = rows["inside"].to_numpy()
            if breach.any():
                ax.plot(t[breach], width[breach], "x", color=color, ms=8)
    axes[2].set_ylabel("a_hi - a_lo (m/s^2)")
    axes[3].set_ylabel("w_hi - w_lo (rad/s)")
    axes[2].legend(fontsize=8, loc="best")
    axes[3].set_xlabel("time (s)")
    fig.suptitle(
        f"{steps['interaction_id'].iloc[0]}: belief of {monitor} and human control bounds",
        fontsize=10,
    )
    return fig


def tradeoff_figure(table, chosen: str | None, monitor: str = PROPOSED_MONITOR):
    """The sweep's trade-off: per variant, the paired over-conservatism reduction against
    full (points; up is less conservative) against the box-miss % (left panel) and the
    violation % (right), pooled (large markers, 95 % interval bars) and per scenario
    (small markers). ``table`` is :func:`~bayesbrt_cli.report.aggregate.sweep_table`'s."""
    rows = table[table["monitor"] == monitor]
    variants = list(dict.fromkeys(rows["variant"]))
    colors = plt.get_cmap("tab10")
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for k, name in enumerate(variants):
        mine = rows[rows["variant"] == name]
        pooled = mine[mine["scenario"] == "all"]
        per = mine[mine["scenario"] != "all"]
        y = -per["paired_overconservatism_vs_full_pct"].to_numpy(float)
        for ax, x in zip(axes, ("box_miss_pct", "violation_pct"), strict=True):
            ax.scatter(per[x], y, s=12, color=colors(k % 10), alpha=0.45)
            if pooled.empty:
                continue
            p = pooled.iloc[0]
            py = -p["paired_overconservatism_vs_full_pct"]
            ax.errorbar(
                p[x],
                py,
                xerr=[[p[x] - p[f"{x}_ci_lo"]], [p[f"{x}_ci_hi"] - p[x]]],
                yerr=[
                    [py + p["paired_overconservatism_vs_full_pct_ci_hi"]],
                    [-p["paired_overconservatism_vs_full_pct_ci_lo"] - py],
                ],
                fmt="*" if name == chosen else "o",
                markersize=14 if name == chosen else 8,
                color=colors(k % 10),
                capsize=3,
                label=name + (" (chosen)" if name == chosen else ""),
            )
    axes[0].set_xlabel("box miss (% of steps)")
    axes[1].set_xlabel("violated interactions (%)")
    axes[0].set_ylabel("over-conservatism reduction vs full, paired (points)")
    for ax in axes:
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(
        f"{monitor} monitor per variant: pooled (large, 95 % intervals) and per scenario (small)"
    )
    fig.tight_layout()
    return fig


def box_trace_figure(steps, monitor: str = PROPOSED_MONITOR, oracle: str = ORACLE_MONITOR):
    """The box ``monitor`` guarded against over time (its bank entry, shaded; the box it
    asked for, lines) beside the oracle's box (the controls the human then applied),
    for acceleration and yaw rate; red marks a box-miss step. ``steps``: one
    interaction's STEPS_SCHEMA rows."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True, constrained_layout=True)
    own = steps[steps["monitor"] == monitor].sort_values("step")
    lc = steps[steps["monitor"] == oracle].sort_values("step")
    for ax, axis, unit in zip(axes, ("a", "w"), ("m/s^2", "rad/s"), strict=True):
        lo, hi = ("a_lo_mps2", "a_hi_mps2") if axis == "a" else ("w_lo_radps", "w_hi_radps")
        if len(own):
            t = own["time_s"].to_numpy()
            ax.fill_between(
                t,
                own[f"entry_{lo}"],
                own[f"entry_{hi}"],
                step="post",
                color="tab:blue",
                alpha=0.25,
                label=f"{monitor}: bank entry",
            )
            ax.plot(t, own[lo], color="tab:blue", drawstyle="steps-post", lw=1, label="asked for")
            ax.plot(t, own[hi], color="tab:blue", drawstyle="steps-post", lw=1)
            if "box_miss" in own and own["box_miss"].any():
                miss = own["box_miss"].to_numpy(bool)
                ax.plot(t[miss], np.zeros(miss.sum()), "|", color="red", ms=12, label="box miss")
        if len(lc):
            t = lc["time_s"].to_numpy()
            ax.plot(t, lc[lo], color="black", drawstyle="steps-post", lw=1.5, label="oracle")
            ax.plot(t, lc[hi], color="black", drawstyle="steps-post", lw=1.5)
        ax.set_ylabel(f"{axis} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[1].set_xlabel("time (s)")
    name = steps["interaction_id"].iloc[0] if len(steps) else "?"
    fig.suptitle(f"{name}: the box {monitor} guarded against and the oracle's", fontsize=10)
    return fig


def entry_histogram_figure(counts, boxes, top: int = 12, title_note: str = ""):
    """Which bank entry each monitor used: the share of its steps per entry, for the
    ``top`` entries used most overall. ``counts``: DataFrame (monitor, entry, n_steps);
    ``boxes``: (E, 4) the bank's boxes (labels)."""
    total = counts.groupby("entry")["n_steps"].sum().sort_values(ascending=False)
    entries = total.index[:top].tolist()
    from bayesbrt_cli.report.aggregate import monitor_order

    monitors = monitor_order(counts["monitor"].unique())
    fig, ax = plt.subplots(figsize=(max(7.0, 0.7 * len(entries) + 3), 4.5))
    width = 0.8 / max(len(monitors), 1)
    for k, m in enumerate(monitors):
        mine = counts[counts["monitor"] == m].set_index("entry")["n_steps"]
        share = mine.reindex(entries).fillna(0).to_numpy() / max(mine.sum(), 1) * 100
        color, label = monitor_style(m)
        ax.bar(np.arange(len(entries)) + k * width, share, width, color=color, label=label)
    labels = []
    for e in entries:
        b = boxes[int(e)] if boxes is not None and int(e) < len(boxes) else None
        labels.append(
            f"{e}\na [{b[0]:g}, {b[1]:g}]\nw [{b[2]:g}, {b[3]:g}]" if b is not None else str(e)
        )
    ax.set_xticks(np.arange(len(entries)) + 0.4 - width / 2, labels, fontsize=7)
    ax.set_ylabel("share of the monitor's steps (%)")
    ax.set_title("bank entries looked up, per monitor" + title_note)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
