"""Figures of the simulated study. Each function takes data and returns a matplotlib Figure
(Agg backend); the stage saves and closes them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from bayesbrt_cli.figure_style import (  # noqa: E402
    car_outline,
    drawing_order,
    legend_label,
    monitor_linestyle,
    monitor_style,
)
from bayesbrt_cli.reach.query import slice_plane
from bayesbrt_cli.report.figures import belief_panels
from bayesbrt_cli.vocab import PROPOSED_MONITOR

__all__ = ["belief_figure", "trajectory_figure"]


def trajectory_figure(steps, scene, bank, level, n_times: int, vehicle):
    """One interaction under every monitor in ``steps`` (STEPS_SCHEMA rows of one initial
    condition): the paths and both cars' trajectories (world frame), then ``n_times``
    panels at evenly spaced times with each monitor's BRT slice {V <= level} (``level`` a
    :class:`~bayesbrt_cli.reach.levels.Level`) in the (px, py)
    plane at that time's (psi_rel, vR, vH), drawn around its robot in the world frame, and
    both cars' footprints."""

    monitors = drawing_order(steps["monitor"])
    n_steps = int(steps["step"].max()) + 1
    times = np.linspace(0, n_steps - 1, n_times + 2)[1:-1].round().astype(int)
    fig, axes = plt.subplots(
        1, n_times + 1, figsize=(3.6 * (n_times + 1), 4.9), squeeze=False, constrained_layout=True
    )
    ax = axes[0, 0]
    ax.plot(scene.robot_path[:, 0], scene.robot_path[:, 1], color="0.8", lw=3, zorder=0)
    ax.plot(scene.human_path[:, 0], scene.human_path[:, 1], color="0.9", lw=3, zorder=0)
    for k, m in enumerate(monitors):
        s = steps[steps["monitor"] == m].sort_values("step")
        color, label = monitor_style(m)
        ax.plot(
            s["robot_x_m"],
            s["robot_y_m"],
            color=color,
            lw=max(2.4 - 0.6 * k, 1.0),  # wide lines first: equal paths stay visible
            ls=monitor_linestyle(m),
            label=f"robot ({label})",
        )
        ax.plot(
            s["human_x_m"], s["human_y_m"], color=color, lw=1.0, ls=":", label=f"human ({label})"
        )
    xy = np.concatenate(
        [steps[["robot_x_m", "robot_y_m"]].to_numpy(), steps[["human_x_m", "human_y_m"]].to_numpy()]
    )
    lo, hi = xy.min(0) - 8.0, xy.max(0) + 8.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(f"{scene.name}: trajectories", fontsize=9)
    ax.legend(fontsize=6, loc="best")
    g = bank.grid
    pxg, pyg = np.meshgrid(g.axis(0), g.axis(1), indexing="ij")
    for ax, t in zip(axes[0, 1:], times, strict=True):
        for m in monitors:
            row = steps[(steps["monitor"] == m) & (steps["step"] == t)]
            if row.empty:
                continue
            r = row.iloc[0]
            color, _ = monitor_style(m)
            plane = slice_plane(
                bank.values(int(r["entry"])), g, r["psi_rel_rad"], r["v_r_mps"], r["v_h_mps"]
            ) - level.plane(g, r["v_r_mps"], r["v_h_mps"])
            c, s_ = np.cos(r["robot_psi_rad"]), np.sin(r["robot_psi_rad"])
            xx = r["robot_x_m"] + c * pxg - s_ * pyg
            yy = r["robot_y_m"] + s_ * pxg + c * pyg
            if plane.min() <= 0.0 < plane.max():  # filled, translucent, as in the paper
                ax.contourf(
                    xx, yy, plane, levels=[float(plane.min()) - 1.0, 0.0], colors=[color],
                    alpha=0.18,
                )  # fmt: skip
                ax.contour(
                    xx, yy, plane, levels=[0.0], colors=[color], linewidths=1.4,
                    linestyles=monitor_linestyle(m),
                )  # fmt: skip
            for car, fill in (("robot", 0.5), ("human", 0.25)):
                o = car_outline(
                    r[f"{car}_x_m"],
                    r[f"{car}_y_m"],
                    r[f"{car}_psi_rad"],
                    vehicle.length_m,
                    vehicle.width_m,
                )
                ax.fill(o[:, 0], o[:, 1], color=color, alpha=fill)
            if r["override"]:
                ax.plot(r["robot_x_m"], r["robot_y_m"], marker="x", color=color, ms=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, world)")
        ax.set_title(
            f"t = {t * 0.1:.1f} s: each monitor's BRT slice {{V <= level}}\n"
            "at its own robot's (psi_rel, vR, vH), around its robot",
            fontsize=8,
        )
    axes[0, 0].set_xlabel("x (m, world)")
    axes[0, 0].set_ylabel("y (m, world)")
    handles = [
        Patch(
            facecolor=(*matplotlib.colors.to_rgb(monitor_style(m)[0]), 0.18),
            edgecolor=monitor_style(m)[0],
            linestyle=monitor_linestyle(m),
            label=legend_label(m),
        )
        for m in monitors
    ]
    handles += [
        Patch(color="0.5", alpha=0.5, label="robot (darker) and human car, per monitor"),
        Line2D([], [], marker="x", color="0.3", ls="none", ms=8, label="safety controller on"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=7)
    fig.suptitle(
        f"{scene.name}: one interaction under each monitor, level {level.describe()}", fontsize=10
    )
    return fig


def belief_figure(steps, betas: list[float]):
    """The Bayesian monitor's belief over one interaction: P(role) and P(beta) as stacked
    areas (``belief`` role-major over leader, follower x ``betas``), and the widths of its
    human box, a_hi - a_lo (m/s^2) and w_hi - w_lo (rad/s)."""
    s = steps.sort_values("step")
    roles = ["leader", "follower"]
    belief = np.stack([np.asarray(b, dtype=float) for b in s["belief"]]).reshape(
        len(s), len(roles), len(betas)
    )
    t = s["time_s"].to_numpy()
    fig, axes = plt.subplots(4, 1, figsize=(8.5, 8.5), sharex=True, constrained_layout=True)
    belief_panels(axes[0], axes[1], t, belief, roles, betas)
    color, name = monitor_style(PROPOSED_MONITOR)
    for ax, (lo, hi), unit in zip(
        axes[2:],
        (("a_lo_mps2", "a_hi_mps2"), ("w_lo_radps", "w_hi_radps")),
        ("a_hi - a_lo (m/s^2)", "w_hi - w_lo (rad/s)"),
        strict=True,
    ):
        ax.plot(t, s[hi] - s[lo], color=color, drawstyle="steps-post")
        ax.set_ylabel(unit)
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"the {name} monitor's belief over the human's role", fontsize=9)
    axes[1].set_title(f"the {name} monitor's belief over the human's model confidence", fontsize=9)
    axes[2].set_title(
        f"width of the human control box the {name} monitor guarded against", fontsize=9
    )
    axes[3].set_xlabel("time (s)")
    fig.suptitle(
        f"{s['scene'].iloc[0]} scene, {s['human'].iloc[0]} simulated human: "
        f"the {name} monitor's belief",
        fontsize=10,
    )
    return fig
