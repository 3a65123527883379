"""The two simulated scenes: reference paths (polylines), speed limits and seeded, randomised
initial conditions. Pure numpy.

World frame in metres, headings in radians counter-clockwise from +x, speeds in m/s.
A car's state is (x, y, psi, v); the robot's is about its centre of mass (the reach
dynamics' bicycle), the human's about its centre (the unicycle).

- ``roundabout``: a ring of radius R around the origin driven counter-clockwise; the merge
  point is (R, 0). The robot comes in on an entry lane that runs straight, then spirals in
  from 5 m outside the ring over the last 1 rad of the ring's angle, and continues on the
  ring; it starts 18-24 m before the merge point, slower than the human, and wants to enter
  in front. The human drives on the ring and would reach the merge point U(-0.5, 0.5) s
  after the robot at both cars' start speeds: a conflict by construction, which one car
  must resolve by yielding.
- ``highway``: two lanes along +x, the robot's on y = 0, the human's on y = lane width
  (the left lane). The robot starts 3-9 m ahead of the human and changes lane in front of
  it along a half-cosine over 25 m that starts 10-16 m ahead of it; the human is faster,
  so the robot cuts in unless the human makes room.

Both scenes leave about 2 s before the cars meet: the monitors' belief needs one
observed window (T = 2 s) before its first update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.vocab import SCENES, SceneKind

__all__ = ["SCENES", "Scene", "arc_lengths", "local_path", "make_scene", "point_at"]

SPACING_M = 1.0  # polyline vertex spacing


@dataclass(frozen=True, eq=False)
class Scene:
    """One interaction's scene and initial condition."""

    name: str
    robot_path: np.ndarray  # (M, 2) the robot's reference polyline, m
    human_path: np.ndarray  # (M', 2) the human's
    speed_limit_mps: float
    robot_start: np.ndarray  # (4,) x, y, psi, v
    human_start: np.ndarray  # (4,)
    human_path_yaw_rate_radps: float  # the yaw rate that keeps the human on its path at its speed


def arc_lengths(path: np.ndarray) -> np.ndarray:
    """(M,) arc length (m) of each vertex from the first."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def point_at(path: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """Position (2,) and tangent heading (rad) at arc length ``s`` along ``path``."""
    arc = arc_lengths(path)
    s = float(np.clip(s, 0.0, arc[-1]))
    xy = np.array([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])])
    i = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(path) - 2))
    d = path[i + 1] - path[i]
    return xy, float(np.arctan2(d[1], d[0]))


def local_path(path: np.ndarray, xy, n_points: int, back_m: float, ahead_m: float) -> np.ndarray:
    """(n_points, 2) the stretch of ``path`` from ``back_m`` behind the projection of ``xy``
    to ``ahead_m`` in front, resampled evenly (straight extensions beyond the ends): the
    fixed-size local reference path the human model's rewards use."""
    arc = arc_lengths(path)
    seg = np.diff(path, axis=0)
    length2 = np.maximum(np.sum(seg * seg, axis=1), 1e-12)
    rel = np.asarray(xy, dtype=np.float64)[None, :] - path[:-1]
    t = np.clip(np.sum(rel * seg, axis=1) / length2, 0.0, 1.0)
    dist2 = np.sum((rel - t[:, None] * seg) ** 2, axis=1)
    i = int(np.argmin(dist2))
    s0 = arc[i] + t[i] * np.sqrt(length2[i])
    s = s0 + np.linspace(-back_m, ahead_m, n_points)
    out = np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=1)
    first, last = seg[0] / np.sqrt(length2[0]), seg[-1] / np.sqrt(length2[-1])
    before, after = s < 0, s > arc[-1]
    out[before] = path[0] + s[before, None] * first
    out[after] = path[-1] + (s[after] - arc[-1])[:, None] * last
    return out


def _resample(points: np.ndarray) -> np.ndarray:
    arc = arc_lengths(points)
    s = np.linspace(0.0, arc[-1], max(2, int(np.ceil(arc[-1] / SPACING_M)) + 1))
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], axis=1)


def _roundabout_paths(radius: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Robot path, human path, and the arc lengths of the merge point along each."""
    offset, spiral = 5.0, 1.0  # the entry lane starts 5 m outside, 1 rad before the merge
    theta = np.linspace(-spiral, 0.0, 200)
    r = radius + offset * (1.0 - np.cos(np.pi * theta / -spiral)) / 2.0
    entry = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
    d = entry[1] - entry[0]
    d /= np.linalg.norm(d)
    approach = entry[0] - np.linspace(40.0, 0.0, 41)[:-1, None] * d  # straight, tangent
    # the ring parts run on for 5.2 rad (about 100 m at R = 20 m): the local reference
    # path reaches 40 m ahead of a car at the end of an 8 s interaction
    ring_after = np.linspace(0.0, 5.2, 500)[1:]
    ring = np.stack([radius * np.cos(ring_after), radius * np.sin(ring_after)], axis=1)
    robot = _resample(np.concatenate([approach, entry, ring]))
    robot_merge = float(arc_lengths(np.concatenate([approach, entry]))[-1])
    human_theta = np.linspace(-1.6, 4.6, 600)
    human = _resample(np.stack([radius * np.cos(human_theta), radius * np.sin(human_theta)], 1))
    return robot, human, robot_merge, 1.6 * radius


def _highway_paths(lane: float, change_at: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-60.0, 160.0 + 1e-9, SPACING_M)
    u = np.clip((x - change_at) / 25.0, 0.0, 1.0)
    robot = np.stack([x, lane * (1.0 - np.cos(np.pi * u)) / 2.0], axis=1)
    human = np.stack([x, np.full_like(x, lane)], axis=1)
    return robot, human


def make_scene(name: str, sim, index: int) -> Scene:
    """The scene ``name`` with the initial condition of interaction ``index``: seeded by
    (``sim.seed``, scene, index) only, so every human type and every monitor of a row starts
    from the same states (RIP pairs runs over the same initial conditions).

    Args:
      name: one of :data:`SCENES`.
      sim: the :class:`~bayesbrt_cli.config.SimulationConfig`.
      index: the interaction's number (>= 0).
    """
    if name not in SCENES:
        raise UsageError(f"unknown scene {name!r} (known: {', '.join(SCENES)})")
    rng = np.random.default_rng([sim.seed, SCENES.index(name), index])
    if name == SceneKind.ROUNDABOUT:
        radius = sim.roundabout_radius_m
        robot_path, human_path, robot_merge, human_merge = _roundabout_paths(radius)
        limit = sim.roundabout_speed_limit_mps
        robot_gap = rng.uniform(18.0, 24.0)
        robot_xy, robot_psi = point_at(robot_path, robot_merge - robot_gap)
        v_r = limit * rng.uniform(0.7, 0.85)
        v_h = limit * rng.uniform(0.85, 1.0)
        lead = rng.uniform(-0.5, 0.5)  # the human's arrival after the robot's, s
        human_gap = v_h * (robot_gap / v_r + lead)
        human_xy, human_psi = point_at(human_path, human_merge - human_gap)
        path_yaw_rate = v_h / radius
    else:
        limit = sim.highway_speed_limit_mps
        robot_x = 0.0
        robot_path, human_path = _highway_paths(
            sim.highway_lane_width_m, robot_x + rng.uniform(10.0, 16.0)
        )
        robot_xy, robot_psi = np.array([robot_x, 0.0]), 0.0
        human_xy = np.array([robot_x - rng.uniform(3.0, 9.0), sim.highway_lane_width_m])
        human_psi = 0.0
        v_r = limit * rng.uniform(0.8, 0.9)
        v_h = limit * rng.uniform(0.9, 1.0)
        path_yaw_rate = 0.0
    return Scene(
        name=name,
        robot_path=robot_path,
        human_path=human_path,
        speed_limit_mps=float(limit),
        robot_start=np.array([robot_xy[0], robot_xy[1], robot_psi, v_r]),
        human_start=np.array([human_xy[0], human_xy[1], human_psi, v_h]),
        human_path_yaw_rate_radps=float(path_yaw_rate),
    )
