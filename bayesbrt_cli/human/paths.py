"""Reference paths per frame: the stretch of a car's path around it, resampled to a fixed
number of points (fixed shapes for the compiled model), or, where no path is known, the
straight line along the car's heading. Pure numpy."""

from __future__ import annotations

import numpy as np

__all__ = ["clean_polyline", "heading_paths", "local_paths", "route_hypothesis_paths"]


def clean_polyline(path: np.ndarray) -> np.ndarray:
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    path = path[np.all(np.isfinite(path), axis=1)]
    if len(path) == 0:
        return path
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6])
    return path[keep]


def heading_paths(
    xy: np.ndarray, psi: np.ndarray, n_points: int, back: float, ahead: float
) -> np.ndarray:
    """(F, P, 2) m: for each frame the straight line through the car (``xy`` (F, 2) m)
    along its heading (``psi`` (F,) rad), from ``back`` m behind it to ``ahead`` m in
    front, at ``n_points`` evenly spaced points: the path of a car that keeps its heading,
    known from the frame alone."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    psi = np.asarray(psi, dtype=np.float64)
    offsets = np.linspace(-back, ahead, n_points)
    d = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    return xy[:, None, :] + offsets[None, :, None] * d[:, None, :]


def local_paths(
    path: np.ndarray, xy: np.ndarray, psi: np.ndarray, n_points: int, back: float, ahead: float
) -> np.ndarray:
    """(F, P, 2): for each frame the reference path from ``back`` m behind the car's
    projection to ``ahead`` m in front, resampled to ``n_points`` points (straight
    extensions beyond the path's ends; :func:`heading_paths` where the path has fewer
    than two distinct points)."""
    path = clean_polyline(path)
    if len(path) < 2:
        return heading_paths(xy, psi, n_points, back, ahead)
    offsets = np.linspace(-back, ahead, n_points)
    seg = np.diff(path, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    # projection of every car position on every segment
    rel = xy[:, None, :] - path[None, :-1, :]
    t = np.clip(np.einsum("fsk,sk->fs", rel, seg) / (seg_len**2)[None], 0.0, 1.0)
    closest = path[None, :-1, :] + t[..., None] * seg[None]
    dist2 = np.sum((xy[:, None, :] - closest) ** 2, axis=-1)
    i = np.argmin(dist2, axis=1)
    s0 = arc[i] + t[np.arange(len(i)), i] * seg_len[i]
    s = s0[:, None] + offsets[None, :]  # (F, P)
    d_first, d_last = seg[0] / seg_len[0], seg[-1] / seg_len[-1]
    out = np.empty(s.shape + (2,))
    for k in range(2):
        out[..., k] = np.interp(s, arc, path[:, k])
    before, after = s < 0, s > arc[-1]
    out[before] = path[0] + s[before][:, None] * d_first
    out[after] = path[-1] + (s[after] - arc[-1])[:, None] * d_last
    return out


def route_hypothesis_paths(
    lanelet_ids: np.ndarray,
    xy: np.ndarray,
    psi: np.ndarray,
    routes: dict[int, list[np.ndarray]],
    n_points: int,
    back: float,
    ahead: float,
) -> list[np.ndarray]:
    """The car's local reference path at every frame under each route hypothesis slot:
    K arrays of (F, P, 2) m, K the most hypotheses any frame has. Slot k at frame f is the
    k-th successor chain (``routes[lanelet]``, polylines in m) from the car's lanelet at f
    (``lanelet_ids`` (F,); its last one where it has fewer). A frame whose lanelet has no
    hypotheses holds the last lanelet earlier in the interaction that has; before any (the
    car not yet on a lanelet, or no map), every slot is the straight line through the car
    (``xy`` (F, 2) m) along its heading (``psi`` (F,) rad) at f (:func:`heading_paths`).
    Nothing after frame f is used: a route map-matched over the whole track is never read."""
    lanelets = np.asarray(lanelet_ids, dtype=np.int64)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    psi = np.asarray(psi, dtype=np.float64)
    known = {int(i): routes[int(i)] for i in np.unique(lanelets) if int(i) in routes}
    n_slots = max((len(v) for v in known.values()), default=1)
    slots = np.empty((n_slots, len(lanelets), n_points, 2))
    # the last frame up to each one whose lanelet has hypotheses (frames in frame order)
    has = np.isin(lanelets, np.fromiter(known, np.int64, len(known)))
    last = np.maximum.accumulate(np.where(has, np.arange(len(lanelets)), -1))
    held = np.where(last >= 0, lanelets[np.maximum(last, 0)], -1)

    # each row's path is computed on its own: only the rows and lines that are used
    before = last < 0
    if before.any():
        slots[:, before] = heading_paths(xy[before], psi[before], n_points, back, ahead)
    for lanelet_id, lines in known.items():
        rows = held == lanelet_id
        for k, line in enumerate(lines[:n_slots]):
            slots[k, rows] = local_paths(line, xy[rows], psi[rows], n_points, back, ahead)
        slots[len(lines) :, rows] = slots[len(lines) - 1, rows]  # fewer: the last repeated
    return list(slots)
