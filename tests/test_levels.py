"""The calibrated level field (reach/levels.py): coverage by construction, tighter than a
scalar where the errors are regional, and read like V (multilinear, psi-free)."""

from __future__ import annotations

import numpy as np
import pytest

from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.levels import Level, fit_level_field, reference_grid, ring_speed_bins

GRID = Grid((-10.0, -10.0, -np.pi, 0.0, 0.0), (10.0, 10.0, np.pi, 8.0, 8.0), (11, 11, 6, 3, 3),
            (False, False, True, False, False))  # fmt: skip
REF = Grid(GRID.lo, GRID.hi, (11, 11, 12, 3, 3), GRID.periodic)


def _nodes(grid: Grid) -> np.ndarray:
    axes = np.meshgrid(*[grid.axis(i) for i in range(5)], indexing="ij")
    return np.stack([a.ravel() for a in axes], 1)


def _samples(seed: int, n: int = 3):
    """Reference BRTs (a disk growing with vH) and coarse values that miss them by an
    error that grows with the distance from the robot: small near, large far."""
    rng = np.random.default_rng(seed)
    x = _nodes(REF)
    r = np.hypot(x[:, 0], x[:, 1])
    coarse, inside = [], []
    for k in range(n):
        radius = 3.0 + 0.5 * x[:, 4] + k
        ref = r - radius
        err = (0.05 + 0.2 * r) * rng.uniform(0.0, 1.0, r.size)
        coarse.append((ref + err).astype(np.float32))
        inside.append(ref <= 0)
    return coarse, inside


def _broadcast(field: np.ndarray) -> np.ndarray:
    return np.broadcast_to(field[:, :, None], REF.shape).ravel()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("coverage", [0.9, 0.995])
def test_every_sample_reaches_its_coverage_at_the_fitted_field(seed: int, coverage: float) -> None:
    coarse, inside = _samples(seed)
    field, report = fit_level_field(coarse, inside, REF, GRID, 2.5, coverage)
    level = _broadcast(field)
    for c, i, rep in zip(coarse, inside, report, strict=True):
        got = float((c[i] <= level[i]).mean())
        assert got >= coverage and got == pytest.approx(rep["coverage"])
        assert rep["over_approximation"] == pytest.approx((c <= level).sum() / i.sum() - 1)
    assert (field >= 0).all() and np.allclose(field * 16, np.round(field * 16))


def test_the_field_is_tighter_than_one_scalar_when_the_errors_grow_with_distance() -> None:
    coarse, inside = _samples(0)
    field, report = fit_level_field(coarse, inside, REF, GRID, 2.5, 0.995)
    scalar = max(
        float(np.quantile(c[i], 0.995, method="higher"))
        for c, i in zip(coarse, inside, strict=True)
    )
    for c, i, rep in zip(coarse, inside, report, strict=True):
        assert rep["over_approximation"] < (c <= scalar).sum() / i.sum() - 1
    bins, _ = ring_speed_bins(GRID, 2.5)
    near = field[bins // 9 == 0]  # the innermost ring
    assert near.max() < field.max()  # the near field gets a smaller level than the far


def test_the_fit_refuses_a_reference_it_cannot_read() -> None:
    coarse, inside = _samples(0, 1)
    for shape in ((21, 11, 12, 3, 3), (16, 16, 12, 3, 3), (11, 11, 12, 5, 3)):
        with pytest.raises(ValueError, match="does not refine"):
            fit_level_field(coarse, inside, Grid(GRID.lo, GRID.hi, shape, GRID.periodic),
                            GRID, 2.5, 0.995)  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1])
def test_a_reference_refined_in_px_py_is_covered_where_the_field_is_read(seed: int) -> None:
    """Reference nodes between the bank's (px, py) nodes read the field bilinearly from
    up to four bins: the reported coverage and over-approximation are those of the field
    as read there, and the coverage is met."""
    finer = reference_grid(GRID, 2, 2)
    assert finer.shape == (21, 21, 12, 3, 3)
    rng = np.random.default_rng(seed)
    x = _nodes(finer)
    r = np.hypot(x[:, 0], x[:, 1])
    coarse, inside = [], []
    for k in range(2):
        ref = r - (3.0 + 0.5 * x[:, 4] + k)
        coarse.append((ref + (0.05 + 0.2 * r) * rng.uniform(0, 1, r.size)).astype(np.float32))
        inside.append(ref <= 0)
    field, report = fit_level_field(coarse, inside, finer, GRID, 2.5, 0.995)
    level = Level(nodes_m=field).at(GRID, x)
    for c, i, rep in zip(coarse, inside, report, strict=True):
        got = float((c[i] <= level[i] + 1e-6).mean())
        assert got == pytest.approx(rep["coverage"]) and got >= 0.995
        assert rep["over_approximation"] == pytest.approx((c <= level + 1e-6).sum() / i.sum() - 1)
    psi_only = reference_grid(GRID, 2)  # every bank node stays a reference node
    assert psi_only.shape == REF.shape and psi_only.lo == GRID.lo and psi_only.hi == GRID.hi
    assert np.allclose(finer.axis(0)[::2], GRID.axis(0))


def test_a_level_field_is_read_like_v_and_a_constant_is_constant() -> None:
    rng = np.random.default_rng(3)
    field = rng.uniform(0.0, 2.0, (11, 11, 3, 3)).astype(np.float32)
    level = Level(nodes_m=field)
    x = _nodes(GRID)
    at = level.at(GRID, x).reshape(GRID.shape)
    assert np.allclose(at, field[:, :, None])  # at the nodes, for every psi
    mid = np.array([[1.0, 1.0, 0.3, 2.0, 6.0]])  # halfway between px, py and vR nodes
    i, j = 5, 5  # px = py = 0 is node 5; 1 m is half of the 2 m spacing
    want = field[i : i + 2, j : j + 2, 0:2, 1:3].mean()  # the 16 corners, equal weights
    assert level.at(GRID, mid)[0] == pytest.approx(want, rel=1e-6)
    assert level.at(GRID, [[30.0, 0.0, 0.0, 1.0, 1.0]])[0] == 0.0  # beyond the extent
    plane = level.plane(GRID, 4.0, 8.0)
    assert np.allclose(plane, field[:, :, 1, 2])
    const = Level.constant(1.25)
    assert (const.at(GRID, x[:7]) == 1.25).all() and const.plane(GRID, 1.0, 1.0) == 1.25
    assert const.key == repr(1.25) and level.key.startswith("field:")
    assert Level(nodes_m=field.copy()).key == level.key != Level(nodes_m=field + 0.0625).key
    with pytest.raises(ValueError, match="level field of shape"):
        Level(nodes_m=field[:, :, :2]).at(GRID, x[:1])


def test_a_target_floor_puts_every_target_point_inside_for_every_entry() -> None:
    from bayesbrt_cli.reach.levels import target_floor
    from bayesbrt_cli.reach.target import box_signed_distance, target_boundary_points

    coarse, inside = _samples(0)
    rng = np.random.default_rng(4)
    x = _nodes(GRID)
    # two entries whose V near the robot sits above the target (interpolation's lift)
    values = [
        (np.hypot(x[:, 0], x[:, 1]) - 3.0 + lift).reshape(GRID.shape).astype(np.float32)
        for lift in (0.4, 0.7)
    ]
    sizes = (4.6, 1.8, 4.6, 1.8)
    planar = target_boundary_points(4.8, 3.4, REF.axis(2), sizes, 0.5, spacing_m=0.2)
    d = np.asarray(box_signed_distance(planar[:, 0], planar[:, 1], planar[:, 2], *sizes))
    assert planar.size and (d <= 0).all() and (d > -0.5).all()
    speeds = rng.uniform(0.0, 8.0, (planar.shape[0], 2))
    points = np.concatenate([planar, speeds], 1)
    floor = target_floor(np.maximum(*values), GRID, points, 2.5)
    field, _ = fit_level_field(coarse, inside, REF, GRID, 2.5, 0.995, floor_m=floor)
    level = Level(nodes_m=field).at(GRID, points)
    from bayesbrt_cli.reach.query import interpolate

    for v in values:  # every point of the target's boundary layer is inside every entry
        assert (interpolate(v, GRID, points) <= level + 1e-6).all()
    without, _ = fit_level_field(coarse, inside, REF, GRID, 2.5, 0.995)
    assert (field >= without).all() and (field > without).any()  # only ever raised
    assert (interpolate(values[1], GRID, points) > Level(nodes_m=without).at(GRID, points)).any()
