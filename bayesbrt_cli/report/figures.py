"""Figures. Each function takes data and returns a matplotlib Figure (Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["bank_slice_figure"]


def bank_slice_figure(bank, entries: list[int], psi_rad: float, v_r: float, v_h: float):
    """Zero level sets of bank entries in the (px, py) plane at (psi, vR, vH), with the
    robot's footprint at the origin."""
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
    for k, (entry, color) in enumerate(zip(entries, colors, strict=False)):
        v = interpolate(bank.values(entry), g, states).reshape(xx.shape)
        box = bank.boxes[entry]
        ax.contour(xx, yy, v, levels=[bank.level], colors=[color])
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
