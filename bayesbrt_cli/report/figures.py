"""Figures. Each function takes data and returns a matplotlib Figure (Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from bayesbrt_cli.figure_style import (  # noqa: E402
    beta_colors,
    car_outline,
    interaction_title,
    legend_label,
    monitor_linestyle,
    monitor_style,
    role_color,
)
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR

__all__ = [
    "BREACH_LABEL",
    "EVALUATION_MAX_WIDTH_IN",
    "EVALUATION_SIDE_BY_SIDE_MAX",
    "ORACLE_BOX_LABEL",
    "bank_slice_figure",
    "belief_figure",
    "belief_panels",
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
    """Grouped bars of ``value`` per scenario, one bar per monitor, whiskers the intervals;
    the oracle's bar hatched and outlined (it is a bound, not a monitor)."""
    from bayesbrt_cli.report.aggregate import ALL_SCENARIOS

    width = 0.8 / max(len(monitors), 1)
    x = np.arange(len(scenarios))
    for k, monitor in enumerate(monitors):
        rows = summary[summary["monitor"] == monitor].set_index("scenario").reindex(scenarios)
        mid = rows[value].to_numpy(dtype=float)
        lo = rows[f"{value}_ci_lo"].to_numpy(dtype=float)
        hi = rows[f"{value}_ci_hi"].to_numpy(dtype=float)
        err = np.stack([np.clip(mid - lo, 0, None), np.clip(hi - mid, 0, None)])
        color, _ = monitor_style(monitor)
        oracle = monitor == ORACLE_MONITOR
        ax.bar(
            x + (k - (len(monitors) - 1) / 2) * width,
            np.nan_to_num(mid),
            width,
            yerr=np.nan_to_num(err),
            capsize=2,
            error_kw={"lw": 0.9, "ecolor": "0.25"},
            color="white" if oracle else color,
            edgecolor=color,
            hatch="///" if oracle else None,
            lw=1.2 if oracle else 0.0,
            label=legend_label(monitor),
        )
    names = ["all scenarios" if s == ALL_SCENARIOS else s for s in scenarios]
    ax.set_xticks(x, names, rotation=20, ha="right")
    if scenarios and scenarios[-1] == ALL_SCENARIOS and len(scenarios) > 1:
        ax.axvline(len(scenarios) - 1.5, color="0.6", ls=":", lw=1.0)  # pooled, set apart
    ax.set_xlim(-0.5, len(scenarios) - 0.5)
    ax.axhline(0.0, color="0.2", lw=0.8)
    ax.grid(axis="y", alpha=0.3)


# the evaluation figure's panels sit side by side up to this many bar groups, stacked beyond
EVALUATION_SIDE_BY_SIDE_MAX = 3
EVALUATION_MAX_WIDTH_IN = 13.0  # 1950 px at the report's 150 dpi


def evaluation_figure(summary, confidence: float = 0.95):
    """The paper's evaluation figure (Tian et al. 2022, Fig. 5): mean over-conservatism %
    per scenario for every monitor but the oracle (0 by definition), and violation % per
    scenario for every monitor, the oracle hatched. Bars are point estimates, whiskers the
    bootstrap intervals; one legend for both panels. Up to
    :data:`EVALUATION_SIDE_BY_SIDE_MAX` bar groups (scenarios and the pooled "all") the
    panels sit side by side, beyond that one above the other, at most
    :data:`EVALUATION_MAX_WIDTH_IN` inches wide. ``summary``: the table of
    :func:`bayesbrt_cli.report.aggregate.summarize`."""
    from bayesbrt_cli.report.aggregate import ALL_SCENARIOS, monitor_order

    names = list(dict.fromkeys(summary["scenario"]))
    scenarios = [s for s in names if s != ALL_SCENARIOS] + [s for s in names if s == ALL_SCENARIOS]
    monitors = monitor_order(summary["monitor"].unique())
    n = len(scenarios)
    if n <= EVALUATION_SIDE_BY_SIDE_MAX:
        fig, (left, right) = plt.subplots(
            1, 2, figsize=(max(8.0, 2.2 * n + 4), 4.6), constrained_layout=True
        )
    else:
        fig, (left, right) = plt.subplots(
            2,
            1,
            figsize=(min(EVALUATION_MAX_WIDTH_IN, 1.2 * n + 2.5), 7.8),
            sharex=True,
            constrained_layout=True,
        )
    _bars(
        left,
        summary,
        "mean_overconservatism_pct",
        [m for m in monitors if m != ORACLE_MONITOR],
        scenarios,
    )
    left.set_ylabel("mean over-conservatism (%)")
    left.set_title("over-conservatism vs the oracle (the oracle: 0 by definition)", fontsize=10)
    left.set_ylim(bottom=0.0)
    _bars(right, summary, "violation_pct", monitors, scenarios)
    right.set_ylabel("violated interactions (%)")
    right.set_title("BRT violations: interactions whose human entered the set", fontsize=10)
    right.set_ylim(bottom=0.0)
    handles, labels = right.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize=8)
    fig.suptitle(
        f"per scenario; whiskers: {confidence:.0%} bootstrap intervals over interactions",
        fontsize=9,
    )
    return fig


def _grid_shape(n: int) -> tuple[int, int]:
    """(rows, columns) of ``n`` panels: one row up to three, then rows of two or three."""
    columns = n if n <= 3 else (2 if n == 4 else 3)
    return -(-n // max(columns, 1)), max(columns, 1)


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
    ``step_ids``, in the paper's style (Figs. 4, 5): each monitor's set {V <= level}
    (``level`` a :class:`~bayesbrt_cli.reach.levels.Level`) of its bank entry at the
    step's recorded (psi_rel, vR, vH), filled and translucent, the oracle's as an outline;
    the robot at the origin heading +x and the human at (px, py) heading psi_rel, both
    ``length_m`` x ``width_m``. Each panel's title gives its time, step and (psi_rel, vR,
    vH); its notes say which monitors' sets coincide there, which are empty or fill the
    slice, and which breached (a monitor past its breach has no row and is not drawn).

    ``steps``: that interaction's STEPS_SCHEMA rows.
    """

    from bayesbrt_cli.reach.query import slice_plane

    g = bank.grid
    xx, yy = np.meshgrid(g.axis(0), g.axis(1), indexing="ij")
    n_rows, n_cols = _grid_shape(len(step_ids))
    fig, axes = plt.subplots(
        n_rows,
        n_cols,
        figsize=(4.4 * n_cols, 4.4 * n_rows + 1.0),
        squeeze=False,
        constrained_layout=True,
    )
    breached = steps[steps["inside"]].sort_values("step").drop_duplicates("monitor")
    breach_of = {
        r.monitor: (int(r.step), float(r.time_s)) for r in breached.itertuples(index=False)
    }
    replayed = set(steps["monitor"])
    drawn = []
    for ax, step in zip(axes.flat, step_ids, strict=False):
        rows = steps[steps["step"] == step]
        first = rows.iloc[0]
        psi, v_r, v_h = (
            float(first["psi_rel_rad"]),
            float(first["v_r_mps"]),
            float(first["v_h_mps"]),
        )
        notes, planes = [], {}
        for k, monitor in enumerate(monitors):
            color, _ = monitor_style(monitor)
            name = monitor_style(monitor)[1]
            row = rows[rows["monitor"] == monitor]
            if row.empty:
                if monitor in breach_of and breach_of[monitor][0] < step:
                    b_step, b_time = breach_of[monitor]
                    notes.append(f"{name}: breached at step {b_step} ({b_time:.1f} s), not drawn")
                elif monitor in replayed:
                    notes.append(f"{name}: no row at this step")
                continue
            entry = int(row["entry"].iloc[0])
            # the oracle's entry is one of the one-box bank's (the bank itself for J = 1)
            source = bank.paper_oracle if monitor == ORACLE_MONITOR else bank
            plane = slice_plane(source.values(entry), g, psi, v_r, v_h)
            plane = plane - level.plane(g, v_r, v_h)
            same = [m for m, p in planes.items() if np.allclose(plane, p, rtol=0.0, atol=1e-9)]
            if same:
                notes.append(f"{name} = {monitor_style(same[0])[1]} here (the same set)")
            planes[monitor] = plane
            if plane.min() > 0.0:
                notes.append(f"{name}: empty in this slice")
            elif plane.max() <= 0.0:
                notes.append(f"{name}: fills the whole slice")
            elif monitor == ORACLE_MONITOR:
                ax.contour(xx, yy, plane, levels=[0.0], colors=[color], linewidths=2.2, zorder=5)
            else:
                ax.contourf(
                    xx,
                    yy,
                    plane,
                    levels=[float(plane.min()) - 1.0, 0.0],
                    colors=[color],
                    alpha=0.2,
                    zorder=1 + k,
                )
                ax.contour(
                    xx,
                    yy,
                    plane,
                    levels=[0.0],
                    colors=[color],
                    linewidths=1.5,
                    linestyles=monitor_linestyle(monitor),
                    zorder=3 + k,
                )
            if bool(row["inside"].iloc[0]):
                notes.append(f"{name}: breached here (the human inside its set)")
            if monitor not in drawn:
                drawn.append(monitor)
        for outline, color in (
            (car_outline(0.0, 0.0, 0.0, length_m, width_m), "0.3"),
            (
                car_outline(float(first["px_m"]), float(first["py_m"]), psi, length_m, width_m),
                "tab:brown",
            ),
        ):
            ax.fill(outline[:, 0], outline[:, 1], color=color, alpha=0.7, zorder=8)
        if notes:
            ax.text(
                0.02,
                0.02,
                "\n".join(notes),
                transform=ax.transAxes,
                fontsize=7,
                va="bottom",
                zorder=10,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7", "pad": 2},
            )
        ax.set_aspect("equal")
        ax.set_xlim(g.lo[0], g.hi[0])
        ax.set_ylim(g.lo[1], g.hi[1])
        ax.set_xlabel("px (m, robot frame)")
        ax.set_ylabel("py (m, robot frame)")
        ax.grid(alpha=0.2)
        ax.set_title(
            f"t = {float(first['time_s']):.1f} s (step {step})\n"
            f"psi_rel {psi:.2f} rad ({np.degrees(psi):.0f} deg), "
            f"vR {v_r:.1f} m/s, vH {v_h:.1f} m/s",
            fontsize=9,
        )
    for ax in list(axes.flat)[len(step_ids) :]:
        ax.set_visible(False)
    handles = []
    for m in drawn:
        color, _ = monitor_style(m)
        if m == ORACLE_MONITOR:
            handles.append(Line2D([], [], color=color, lw=2.2, label=legend_label(m)))
        else:
            handles.append(
                Patch(
                    facecolor=(*matplotlib.colors.to_rgb(color), 0.2),
                    edgecolor=color,
                    linestyle=monitor_linestyle(m),
                    lw=1.5,
                    label=legend_label(m),
                )
            )
    handles += [
        Patch(color="0.3", alpha=0.7, label="robot"),
        Patch(color="tab:brown", alpha=0.7, label="human"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    fig.suptitle(
        f"{_title_of(steps)}\nBRT slices {{V <= level}} (filled: monitors; outline: oracle), "
        f"level {level.describe()}",
        fontsize=10,
    )
    return fig


def _title_of(steps) -> str:
    """The reader's name of the interaction of ``steps`` (STEPS_SCHEMA rows)."""
    if not len(steps):
        return "?"
    scenario = steps["scenario"].iloc[0] if "scenario" in steps else None
    return interaction_title(steps["interaction_id"].iloc[0], scenario)


def belief_panels(ax_role, ax_beta, time_s, belief, roles: list[str], betas: list[float]):
    """Draw a belief over time as stacked areas: P(role) on ``ax_role``, P(beta) on
    ``ax_beta``, each hypothesis in its own colour (figure_style's :func:`role_color`,
    :func:`beta_colors`), legends outside on the right. ``time_s``: (T,) s; ``belief``:
    (T, len(roles), len(betas)) probabilities."""
    ax_role.stackplot(
        time_s,
        belief.sum(2).T,
        colors=[role_color(r, i) for i, r in enumerate(roles)],
        labels=[f"{r} (end: {p:.2f})" for r, p in zip(roles, belief[-1].sum(1), strict=True)],
        alpha=0.85,
    )
    ax_beta.stackplot(
        time_s,
        belief.sum(1).T,
        colors=beta_colors(len(betas)),
        labels=[
            f"beta = {b:g} (end: {p:.2f})" for b, p in zip(betas, belief[-1].sum(0), strict=True)
        ],
        alpha=0.9,
    )
    ax_role.set_ylabel("P(role), stacked")
    ax_beta.set_ylabel("P(beta), stacked")
    for ax in (ax_role, ax_beta):
        ax.set_ylim(0.0, 1.0)
        handles, labels = ax.get_legend_handles_labels()
        ax.legend(
            handles[::-1], labels[::-1], fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5)
        )


BREACH_LABEL = "breach: that monitor's replay stops"


def belief_figure(steps, roles: list[str], betas: list[float], monitor: str = PROPOSED_MONITOR):
    """The belief of ``monitor`` over time (role marginal and beta marginal, stacked
    areas) and the human box widths a_hi - a_lo (m/s^2) and w_hi - w_lo (rad/s) every
    monitor asked for (one colour and line style per monitor); a cross marks a monitor's
    breach step, after which its replay stops.

    ``steps``: one interaction's STEPS_SCHEMA rows; ``belief`` is flattened role-major over
    ``roles`` x ``betas``.
    """
    from bayesbrt_cli.report.aggregate import monitor_order

    fig, axes = plt.subplots(4, 1, figsize=(9.5, 9.0), sharex=True, constrained_layout=True)
    name = monitor_style(monitor)[1]
    own = steps[steps["monitor"] == monitor].sort_values("step")
    own = own[own["belief"].notna()]
    if len(own):
        belief = np.stack([np.asarray(b, dtype=float) for b in own["belief"]])
        belief = belief.reshape(len(own), len(roles), len(betas))
        belief_panels(axes[0], axes[1], own["time_s"].to_numpy(), belief, roles, betas)
        breach = own[own["inside"]]
        for ax in axes[:2] if len(breach) else ():
            ax.axvline(float(breach["time_s"].iloc[0]), color="0.1", ls=":", lw=1.2)
        if len(breach):
            axes[0].annotate(
                f"{name} breached at step {int(breach['step'].iloc[0])}",
                (float(breach["time_s"].iloc[0]), 0.97),
                xytext=(3, 0),
                textcoords="offset points",
                fontsize=7,
                va="top",
            )
    else:
        for ax in axes[:2]:
            ax.text(0.5, 0.5, f"no belief recorded for {name}", ha="center", transform=ax.transAxes)
        axes[0].set_ylabel("P(role)")
        axes[1].set_ylabel("P(beta)")
    axes[0].set_title(f"the {name} monitor's belief over the human's role", fontsize=9)
    axes[1].set_title(f"the {name} monitor's belief over the human's model confidence", fontsize=9)
    # wide lines first and one line style each, so that equal widths stay visible
    any_breach = False
    for k, monitor_name in enumerate(monitor_order(steps["monitor"].unique())):
        rows = steps[steps["monitor"] == monitor_name].sort_values("step")
        color, _ = monitor_style(monitor_name)
        t = rows["time_s"].to_numpy()
        for ax, (lo, hi) in zip(
            axes[2:], (("a_lo_mps2", "a_hi_mps2"), ("w_lo_radps", "w_hi_radps")), strict=True
        ):
            width = (rows[hi] - rows[lo]).to_numpy()
            ax.plot(
                t,
                width,
                color=color,
                ls=monitor_linestyle(monitor_name),
                label=legend_label(monitor_name),
                drawstyle="steps-post",
                lw=max(3.2 - 0.5 * k, 1.2),
            )
            breach = rows["inside"].to_numpy()
            if breach.any():
                any_breach = True
                ax.plot(t[breach], width[breach], "X", color=color, mec="black", ms=9, zorder=5)
    axes[2].set_title("width of the human control box each monitor guarded against", fontsize=9)
    axes[2].set_ylabel("a_hi - a_lo (m/s^2)")
    axes[3].set_ylabel("w_hi - w_lo (rad/s)")
    handles, labels = axes[2].get_legend_handles_labels()
    if any_breach:
        handles.append(Line2D([], [], marker="X", color="0.6", mec="black", ms=9, ls="none"))
        labels.append(BREACH_LABEL)
    axes[2].legend(handles, labels, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in axes[2:]:
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0.0)
    axes[3].set_xlabel("time (s)")
    fig.suptitle(_title_of(steps), fontsize=10)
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
    for acceleration and yaw rate; a red band marks a box-miss step, a dotted line the
    monitor's breach (its replay stops there). ``steps``: one interaction's STEPS_SCHEMA
    rows."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.8), sharex=True, constrained_layout=True)
    own = steps[steps["monitor"] == monitor].sort_values("step")
    lc = steps[steps["monitor"] == oracle].sort_values("step")
    color, name = monitor_style(monitor)
    breach = own[own["inside"]] if len(own) else own
    for ax, axis, unit in zip(
        axes, ("a: acceleration", "w: yaw rate"), ("m/s^2", "rad/s"), strict=True
    ):
        lo, hi = ("a_lo_mps2", "a_hi_mps2") if axis[0] == "a" else ("w_lo_radps", "w_hi_radps")
        if len(own):
            t = own["time_s"].to_numpy()
            ax.fill_between(
                t,
                own[f"entry_{lo}"],
                own[f"entry_{hi}"],
                step="post",
                color=color,
                alpha=0.25,
                label=f"{name}: its bank entry's box",
            )
            ax.plot(
                t, own[lo], color=color, drawstyle="steps-post", lw=1, label=f"{name}: asked for"
            )
            ax.plot(t, own[hi], color=color, drawstyle="steps-post", lw=1)
            if "box_miss" in own and own["box_miss"].any():
                dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
                for k, when in enumerate(t[own["box_miss"].to_numpy(bool)]):
                    ax.axvspan(
                        when, when + dt, color="red", alpha=0.25, lw=0,
                        label="box miss: the human outside the entry's box" if k == 0 else None,
                    )  # fmt: skip
            if len(breach):
                ax.axvline(
                    float(breach["time_s"].iloc[0]),
                    color="0.1",
                    ls=":",
                    lw=1.2,
                    label=f"{name} breached (step {int(breach['step'].iloc[0])}); replay stops",
                )
        if len(lc):
            t = lc["time_s"].to_numpy()
            ax.plot(
                t,
                lc[lo],
                color="black",
                drawstyle="steps-post",
                lw=1.5,
                label=ORACLE_BOX_LABEL,
            )
            ax.plot(t, lc[hi], color="black", drawstyle="steps-post", lw=1.5)
        ax.set_ylabel(f"{axis} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[1].set_xlabel("time (s)")
    fig.suptitle(
        f"{_title_of(steps)}\nthe human control box the {name} monitor guarded against, "
        "and the oracle's",
        fontsize=10,
    )
    return fig


ORACLE_BOX_LABEL = "oracle: the controls the human applied next"


def entry_histogram_figure(counts, boxes, top: int = 12, title_note: str = ""):
    """Which bank entry each monitor used: the share of its steps per entry, for the
    ``top`` entries used most overall; each tick names the entry's index and its human
    control box (acceleration a in m/s^2, yaw rate w in rad/s). ``counts``: DataFrame
    (monitor, entry, n_steps); ``boxes``: (E, 4) the bank's boxes (a_lo, a_hi, w_lo,
    w_hi), or None."""
    total = counts.groupby("entry")["n_steps"].sum().sort_values(ascending=False)
    entries = total.index[:top].tolist()
    from bayesbrt_cli.report.aggregate import monitor_order

    monitors = monitor_order(counts["monitor"].unique())
    fig, ax = plt.subplots(figsize=(max(7.0, 0.8 * len(entries) + 3), 4.8))
    width = 0.8 / max(len(monitors), 1)
    for k, m in enumerate(monitors):
        mine = counts[counts["monitor"] == m].set_index("entry")["n_steps"]
        share = mine.reindex(entries).fillna(0).to_numpy() / max(mine.sum(), 1) * 100
        color, _ = monitor_style(m)
        oracle = m == ORACLE_MONITOR
        ax.bar(
            np.arange(len(entries)) + k * width,
            share,
            width,
            color="white" if oracle else color,
            edgecolor=color,
            hatch="///" if oracle else None,
            lw=1.0 if oracle else 0.0,
            label=legend_label(m),
        )
    widest = None
    if boxes is not None and len(boxes):
        b = np.asarray(boxes, dtype=float)
        widest = (b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max())
    labels = []
    for e in entries:
        b = boxes[int(e)] if boxes is not None and int(e) < len(boxes) else None
        if b is None:
            labels.append(f"#{e}")
            continue
        full = widest is not None and np.allclose(np.asarray(b, dtype=float), widest)
        labels.append(
            f"#{e}{' (full)' if full else ''}\na [{b[0]:g}, {b[1]:g}]\nw [{b[2]:g}, {b[3]:g}]"
        )
    ax.set_xticks(np.arange(len(entries)) + 0.4 - width / 2, labels, fontsize=7)
    ax.set_xlabel(
        "bank entry: #index and its human control box, "
        "a [a_lo, a_hi] acceleration (m/s^2), w [w_lo, w_hi] yaw rate (rad/s)",
        fontsize=9,
    )
    ax.set_ylabel("share of the monitor's steps (%)")
    most = f", the {len(entries)} most used" if len(total) > len(entries) else ""
    ax.set_title(f"bank entries looked up, per monitor{most}" + title_note)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig
