"""The collision target: signed distance between the two cars' footprints. Pure JAX.

The robot's footprint is a box centred at the origin along x; the human's is a box
centred at (px, py) turned by psi. For separated boxes the value is their Euclidean
distance (the smallest corner-to-edge distance either way); for overlapping ones it is
minus the penetration depth (the smallest overlap over the four separating axes of the
two boxes, exact for convex polygons). Collision is exactly ``l <= 0``; a disk would call
ordinary side-by-side passes (2.1 m between centres in the real data) collisions.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["box_signed_distance", "target_boundary_points"]


def _corners(cx, cy, c, s, half_l, half_w):
    """(4,) lists of corner x, y of a box (centre, heading cos/sin, half extents)."""
    xs, ys = [], []
    for sl, sw in ((1, 1), (-1, 1), (-1, -1), (1, -1)):  # counter-clockwise
        xs.append(cx + sl * half_l * c - sw * half_w * s)
        ys.append(cy + sl * half_l * s + sw * half_w * c)
    return xs, ys


def _point_segment_distance(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    t = jnp.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    return jnp.hypot(px - ax - t * dx, py - ay - t * dy)


def box_signed_distance(px, py, psi, length_r, width_r, length_h, width_h):
    """Signed distance (m) between the robot's and the human's footprints.

    Args:
      px, py, psi: the human's centre and heading in the robot's frame (broadcastable).
      length_r, width_r, length_h, width_h: footprint sizes in m.
    """
    c, s = jnp.cos(psi), jnp.sin(psi)
    zero = jnp.zeros_like(px + py + psi)
    hr, wr, hh, wh = length_r / 2, width_r / 2, length_h / 2, width_h / 2
    rx, ry = _corners(zero, zero, 1.0 + zero, zero, hr, wr)
    hx, hy = _corners(px + zero, py + zero, c, s, hh, wh)
    dist = None
    for xs, ys, qx, qy in ((rx, ry, hx, hy), (hx, hy, rx, ry)):
        for k in range(4):  # corners of one box against edges of the other
            for e in range(4):
                d = _point_segment_distance(
                    xs[k], ys[k], qx[e], qy[e], qx[(e + 1) % 4], qy[(e + 1) % 4]
                )
                dist = d if dist is None else jnp.minimum(dist, d)
    # separating-axis gaps: robot x, robot y, human heading, human normal
    gaps = []
    for nx, ny in ((1.0 + zero, zero), (zero, 1.0 + zero), (c, s), (-s, c)):
        centre = jnp.abs(px * nx + py * ny)
        radius_r = hr * jnp.abs(nx) + wr * jnp.abs(ny)
        radius_h = hh * jnp.abs(c * nx + s * ny) + wh * jnp.abs(-s * nx + c * ny)
        gaps.append(centre - radius_r - radius_h)
    gap = jnp.max(jnp.stack(gaps), axis=0)
    return jnp.where(gap > 0, dist, gap)


def target_boundary_points(
    px_max_m: float,
    py_max_m: float,
    psi_rad: np.ndarray,
    sizes_m: tuple[float, float, float, float],
    depth_m: float,
    spacing_m: float = 0.1,
) -> np.ndarray:
    """(M, 3) float64 px, py, psi of the target's boundary layer: every point of a
    ``spacing_m`` lattice in |px| <= px_max_m, |py| <= py_max_m at each of ``psi_rad`` whose
    footprints' signed distance is in (-depth_m, 0] (the cars touch or overlap by less
    than ``depth_m``). ``sizes_m``: length_r, width_r, length_h, width_h."""
    px = np.arange(-px_max_m, px_max_m + 1e-9, spacing_m)
    py = np.arange(-py_max_m, py_max_m + 1e-9, spacing_m)
    gx, gy = np.meshgrid(px, py, indexing="ij")
    out = []
    for psi in np.asarray(psi_rad, dtype=np.float64):
        d = np.asarray(box_signed_distance(gx, gy, psi + 0.0 * gx, *sizes_m))
        keep = (d <= 0.0) & (d > -depth_m)
        out.append(np.stack([gx[keep], gy[keep], np.full(keep.sum(), psi)], 1))
    return np.concatenate(out) if out else np.zeros((0, 3))
