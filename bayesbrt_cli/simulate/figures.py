"""Figures of the simulated study. Each function takes data and returns a matplotlib Figure
(Agg backend); the stage saves and closes them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D

from bayesbrt_cli.figure_style import car_outline, drawing_order, monitor_style  # noqa: E402
from bayesbrt_cli.reach.query import slice_plane
from bayesbrt_cli.vocab import ROLES  # noqa: E402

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
        1, n_times + 1, figsize=(4.0 * (n_times + 1), 4.0), squeeze=False, constrained_layout=True
    )
    ax = axes[0, 0]
    ax.plot(scene.robot_path[:, 0], scene.robot_path[:, 1], color="0.8", lw=3, zorder=0)
    ax.plot(scene.human_path[:, 0], scene.human_path[:, 1], color="0.9", lw=3, zorder=0)
    for m in monitors:
        s = steps[steps["monitor"] == m].sort_values("step")
        color, label = monitor_style(m)
        ax.plot(s["robot_x_m"], s["robot_y_m"], color=color, lw=1.5, label=f"robot ({label})")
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
            if plane.min() <= 0.0 < plane.max():
                ax.contour(xx, yy, plane, levels=[0.0], colors=[color], linewidths=1.4)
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
        ax.set_title(f"t = {t * 0.1:.1f} s: BRT slices (x: safety controller on)", fontsize=8)
    handles = [
        Line2D([], [], color=monitor_style(m)[0], label=monitor_style(m)[1]) for m in monitors
    ]
    axes[0, -1].legend(handles=handles, fontsize=7, loc="upper right")
    return fig


def belief_figure(steps, betas: list[float]):
    """The Bayesian monitor's belief over one interaction: P(role) and P(beta) (``belief``
    role-major over leader, follower x ``betas``), and its human box widths."""
    s = steps.sort_values("step")
    belief = np.stack([np.asarray(b, dtype=float) for b in s["belief"]]).reshape(
        len(s), 2, len(betas)
    )
    t = s["time_s"].to_numpy()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True, constrained_layout=True)
    for i, role in enumerate(ROLES):
        axes[0].plot(t, belief[:, i, :].sum(1), label=role)
    for j, beta in enumerate(betas):
        axes[1].plot(t, belief[:, :, j].sum(1), label=f"beta = {beta:g}")
    axes[2].plot(t, s["a_hi_mps2"] - s["a_lo_mps2"], label="a_hi - a_lo (m/s^2)")
    axes[2].plot(t, s["w_hi_radps"] - s["w_lo_radps"], label="w_hi - w_lo (rad/s)")
    for ax, label in zip(axes, ("P(role)", "P(beta)", "box width"), strict=True):
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    axes[2].set_xlabel("time (s)")
    fig.suptitle(f"{s['scene'].iloc[0]}, {s['human'].iloc[0]} human: Bayesian belief", fontsize=10)
    return fig
