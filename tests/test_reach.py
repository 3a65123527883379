"""The HJ reachability core against analytic solutions, brute force and invariants."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from bayesbrt_cli.reach.brt import Footprints, relative_target, solve_relative_brts
from bayesbrt_cli.reach.dynamics import (
    HumanBox,
    RelativeDynamics,
    hamiltonian,
    optimal_robot_control,
)
from bayesbrt_cli.reach.grid import Grid, relative_grid
from bayesbrt_cli.reach.schemes import storage_groups, storage_shape, upwind_derivatives
from bayesbrt_cli.reach.solver import SolverSettings, TraceCounter, solve_tube
from bayesbrt_cli.reach.target import box_signed_distance
from bayesbrt_cli.vocab import SCHEMES

# --------------------------------------------------------------------------- analytic


def _disk_translation(n: int, scheme: str, integrator: str):
    """x' = d, |d| <= D (the human's disturbance): the BRT of the disk |x| <= r grows at
    speed D, V(x, s) = |x| - r - D s exactly."""
    # float32, the production precision
    g = Grid((-4.0, -4.0), (4.0, 4.0), (n, n), (False, False))
    x, y = g.axes_broadcast(np.float32)
    target = jnp.broadcast_to(jnp.sqrt(x**2 + y**2) - 1.0, g.shape)
    alphas = (jnp.ones((1, 1)), jnp.ones((1, 1)))
    values, _ = solve_tube(
        _disk_hamiltonian, target, g, (x, y), jnp.asarray(1.0), alphas, 1.0,
        SolverSettings(scheme=scheme, integrator=integrator),
    )  # fmt: skip
    r = np.broadcast_to(np.sqrt(x**2 + y**2), g.shape)
    band = (r > 1.5) & (r < 2.5)  # around the zero level r = 2
    return float(np.abs(np.asarray(values) - (r - 2.0))[band].max())


def _disk_hamiltonian(coords, grads, speed):
    p1, p2 = grads
    return -speed * jnp.sqrt(p1 * p1 + p2 * p2)


@pytest.mark.parametrize(
    ("scheme", "integrator", "min_order"),
    [("first_order", "euler", 0.9), ("eno2", "rk2", 1.6), ("weno5", "rk3", 3.0)],
)
def test_a_disk_target_grows_at_the_disturbance_speed_with_the_expected_order(
    scheme: str, integrator: str, min_order: float
) -> None:
    errors = [_disk_translation(n, scheme, integrator) for n in (41, 81, 161)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert (orders > min_order).all(), (errors, orders)
    assert errors[-1] < {"first_order": 0.03, "eno2": 0.002, "weno5": 1e-4}[scheme]


def _interval_game(coords, grads, params):
    (p,) = grads
    control, disturbance = params
    return control * jnp.abs(p) - disturbance * jnp.abs(p)  # max_u min_d p (u + d)


@pytest.mark.parametrize(("control", "disturbance"), [(0.5, 1.5), (1.5, 0.5)])
def test_a_one_dimensional_pursuit_grows_only_when_the_human_is_faster(
    control: float, disturbance: float
) -> None:
    """x' = u + d, |u| <= U (robot, maximises), |d| <= D (human): the BRT of |x| <= 1 is
    |x| <= 1 + max(D - U, 0) s."""
    g = Grid((-5.0,), (5.0,), (201,), (False,))
    (x,) = g.axes_broadcast(np.float32)
    target = jnp.abs(jnp.asarray(x)) - 1.0
    alphas = (jnp.full((1,), control + disturbance),)
    params = (jnp.asarray(control), jnp.asarray(disturbance))
    values, _ = solve_tube(_interval_game, target, g, (x,), params, alphas, 1.5, SolverSettings())
    growth = max(disturbance - control, 0.0) * 1.5
    inside = np.abs(x) <= 1.0 + growth - 0.1
    outside = np.abs(x) >= 1.0 + growth + 0.1
    assert (np.asarray(values)[inside] <= 0).all() and (np.asarray(values)[outside] > 0).all()


def test_eno2_is_exact_for_a_quadratic_away_from_the_ends() -> None:
    g = Grid((-1.0,), (1.0,), (21,), (False,))
    x = g.axis(0)
    ((left, right),) = upwind_derivatives(jnp.asarray(3 * x**2 - x), g, "eno2")
    np.testing.assert_allclose(np.asarray(left)[2:-2], 6 * x[2:-2] - 1, atol=1e-5)
    np.testing.assert_allclose(np.asarray(right)[2:-2], 6 * x[2:-2] - 1, atol=1e-5)


def test_periodic_derivatives_wrap_around() -> None:
    g = Grid((-math.pi,), (math.pi,), (64,), (True,))
    x = g.axis(0)
    ((left, right),) = upwind_derivatives(jnp.asarray(np.sin(x)), g, "eno2")
    np.testing.assert_allclose(np.asarray(left), np.cos(x), atol=5e-3)
    np.testing.assert_allclose(np.asarray(right), np.cos(x), atol=5e-3)


def _reference_derivatives(values: np.ndarray, grid: Grid, scheme: str) -> list:
    """The schemes written the plain way, in float64: every axis extended by three ghost
    nodes (wrapped if periodic, else linearly extrapolated, V_{-j} = V_0 + j (V_0 - V_1)),
    then the textbook formulas on the extended array."""
    lead = values.ndim - grid.ndim
    out = []
    for k in range(grid.ndim):
        v = np.moveaxis(np.asarray(values, np.float64), lead + k, -1)
        n, h, g = grid.shape[k], grid.spacing[k], 3
        if grid.periodic[k]:
            ext = np.concatenate([v[..., n - g :], v, v[..., :g]], axis=-1)
        else:
            j = np.arange(1, g + 1)
            lo = v[..., :1] + j[::-1] * (v[..., :1] - v[..., 1:2])
            hi = v[..., -1:] + j * (v[..., -1:] - v[..., -2:-1])
            ext = np.concatenate([lo, v, hi], axis=-1)
        d = np.diff(ext, axis=-1) / h  # d[..., e]: between extended nodes e and e + 1

        def at(o, arr=d, g=g, n=n):  # arr at node i + o, every node i (extended i + g)
            return arr[..., g + o : g + o + n]

        if scheme == "first_order":
            left, right = at(-1), at(0)
        elif scheme == "eno2":
            dd = np.zeros_like(ext)
            dd[..., 1:-1] = (ext[..., 2:] - 2 * ext[..., 1:-1] + ext[..., :-2]) / h**2

            def smaller(a, b):
                return np.where(np.abs(a) <= np.abs(b), a, b)

            left = at(-1) + 0.5 * h * smaller(at(-1, dd), at(0, dd))
            right = at(0) - 0.5 * h * smaller(at(0, dd), at(1, dd))
        else:  # weno5: five backward differences d[i + m - 1], m = -2..2 (mirrored right)
            from bayesbrt_cli.reach.schemes import weno5_reconstruction

            b = {m: at(m - 1) for m in range(-2, 4)}
            left = np.asarray(weno5_reconstruction(b[-2], b[-1], b[0], b[1], b[2]))
            right = np.asarray(weno5_reconstruction(b[3], b[2], b[1], b[0], b[-1]))
        out.append((np.moveaxis(left, -1, lead + k), np.moveaxis(right, -1, lead + k)))
    return out


@pytest.mark.parametrize("scheme", SCHEMES)
def test_upwind_derivatives_equal_a_plain_numpy_reference(
    scheme: str, rng: np.random.Generator
) -> None:
    """Smooth-plus-rough values on a grid with a periodic axis, a batch axis and an
    innermost axis that the solver merges with its neighbour (the stored layout)."""
    grid = Grid((-2.0, -1.0, -math.pi, 0.0, 0.0), (2.0, 1.0, math.pi, 3.0, 5.0), (7, 6, 8, 4, 5),
                (False, False, True, False, False))  # fmt: skip
    x = np.meshgrid(*(grid.axis(k) for k in range(grid.ndim)), indexing="ij")
    smooth = np.sin(x[0]) * np.cos(x[2]) + x[1] ** 2 * x[3] - 0.3 * x[4] * x[0]
    values = (smooth + 0.2 * rng.normal(size=(2, *grid.shape))).astype(np.float32)
    want = _reference_derivatives(values, grid, scheme)
    scale = max(np.abs(w).max() for pair in want for w in pair)
    got = upwind_derivatives(jnp.asarray(values), grid, scheme)
    groups = storage_groups(grid)
    assert len(groups) < grid.ndim  # the merged layout is exercised
    stored = jnp.asarray(values).reshape((2, *storage_shape(grid, groups)))
    got_stored = upwind_derivatives(stored, grid, scheme, groups)
    for k in range(grid.ndim):
        for side in (0, 1):
            np.testing.assert_allclose(np.asarray(got[k][side]), want[k][side], rtol=0,
                                       atol=2e-6 * scale, err_msg=f"axis {k} side {side}")  # fmt: skip
            np.testing.assert_array_equal(
                np.asarray(got_stored[k][side]).reshape(values.shape), np.asarray(got[k][side])
            )


# --------------------------------------------------------------------------- target


def test_footprint_distance_of_cars_side_by_side_and_in_line() -> None:
    # side by side at 2.1 m between centres (the closest real pass): 0.3 m apart, not a hit
    assert float(box_signed_distance(0.0, 2.1, 0.0, 4.6, 1.8, 4.6, 1.8)) == pytest.approx(
        0.3, abs=1e-6
    )
    assert float(box_signed_distance(6.0, 0.0, 0.0, 4.6, 1.8, 4.6, 1.8)) == pytest.approx(
        1.4, abs=1e-6
    )
    # overlapping by 0.5 m lengthwise: penetration depth 0.5
    assert float(box_signed_distance(4.1, 0.0, 0.0, 4.6, 1.8, 4.6, 1.8)) == pytest.approx(
        -0.5, abs=1e-6
    )
    # crossing at right angles, corner to corner along the diagonal
    d = float(
        box_signed_distance(2.3 + 0.9 + 3.0, 0.9 + 2.3 + 4.0, math.pi / 2, 4.6, 1.8, 4.6, 1.8)
    )
    assert d == pytest.approx(5.0, abs=1e-6)


def test_footprint_distance_matches_brute_force_on_random_poses(rng: np.random.Generator) -> None:
    def outline(cx, cy, psi, length, width, n=200):
        t = np.linspace(-0.5, 0.5, n)
        pts = np.concatenate(
            [
                np.stack([t * length, np.full(n, width / 2)], 1),
                np.stack([t * length, np.full(n, -width / 2)], 1),
                np.stack([np.full(n, length / 2), t * width], 1),
                np.stack([np.full(n, -length / 2), t * width], 1),
            ]
        )
        c, s = math.cos(psi), math.sin(psi)
        return pts @ np.array([[c, s], [-s, c]]) + [cx, cy]

    for _ in range(60):
        px, py, psi = rng.uniform(-8, 8), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)
        got = float(box_signed_distance(px, py, psi, 4.6, 1.8, 4.4, 1.7))
        a, b = outline(0, 0, 0, 4.6, 1.8), outline(px, py, psi, 4.4, 1.7)
        brute = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min()
        if got > 0:
            assert got == pytest.approx(brute, abs=0.03)
        else:
            # overlapping: some point of one outline lies inside the other box
            c, s = math.cos(psi), math.sin(psi)
            local = (a - [px, py]) @ np.array([[c, -s], [s, c]])
            inside = (np.abs(local[:, 0]) <= 2.2) & (np.abs(local[:, 1]) <= 0.85)
            inside_r = (np.abs(b[:, 0]) <= 2.3) & (np.abs(b[:, 1]) <= 0.9)
            assert inside.any() or inside_r.any()
            assert -got <= 2.3 + 0.9  # a penetration depth, bounded by the boxes


# --------------------------------------------------------------------------- Hamiltonian

DYN = RelativeDynamics(v_max_mps=14.0)
BOX = HumanBox(jnp.asarray(-3.0), jnp.asarray(1.5), jnp.asarray(-0.4), jnp.asarray(0.25))


def _brute_force_hamiltonian(x, p, box: HumanBox, dyn: RelativeDynamics) -> float:
    px, py, psi, vr, vh = x
    best = -np.inf

    def speed_rate(a: float, v: float) -> float:  # the speed saturates at the limits
        return min(a, 0.0) if v >= dyn.v_max_mps else max(a, 0.0) if v <= dyn.v_min_mps else a

    ar_lo, ar_hi = dyn.a_r_lo, dyn.a_r_hi
    ah_lo, ah_hi = float(box.a_lo), float(box.a_hi)
    for beta in np.linspace(-dyn.beta_max_rad, dyn.beta_max_rad, 4001):
        for ar in (ar_lo, ar_hi):
            worst = np.inf
            for ah in (ah_lo, ah_hi):
                for w in (float(box.w_lo), float(box.w_hi)):
                    f = (
                        vr / dyn.lr_m * math.sin(beta) * py
                        + vh * math.cos(psi)
                        - vr * math.cos(beta),
                        -vr / dyn.lr_m * math.sin(beta) * px
                        + vh * math.sin(psi)
                        - vr * math.sin(beta),
                        w - vr / dyn.lr_m * math.sin(beta),
                        speed_rate(ar, vr),
                        speed_rate(ah, vh),
                    )
                    worst = min(worst, float(np.dot(p, f)))
            best = max(best, worst)
    return best


def test_closed_form_hamiltonian_equals_brute_force_max_min(rng: np.random.Generator) -> None:
    for k in range(25):
        x = (
            rng.uniform(-20, 20),
            rng.uniform(-20, 20),
            rng.uniform(-math.pi, math.pi),
            rng.uniform(0, 14),
            rng.uniform(0, 14),
        )
        if k < 4:  # speeds at the limits: saturation
            x = (*x[:3], (0.0, 14.0)[k % 2], (14.0, 0.0)[k // 2 % 2])
        p = rng.normal(size=5)
        got = float(
            hamiltonian(
                tuple(jnp.asarray(v) for v in x), tuple(jnp.asarray(v) for v in p), BOX, DYN
            )
        )
        assert got == pytest.approx(
            _brute_force_hamiltonian(x, p, BOX, DYN), abs=2e-4 * (1 + abs(got))
        )


def test_saturated_speeds_with_a_box_that_excludes_zero_match_brute_force(
    rng: np.random.Generator,
) -> None:
    box = HumanBox(jnp.asarray(1.0), jnp.asarray(3.0), jnp.asarray(0.1), jnp.asarray(0.3))
    for vh in (0.0, 14.0):
        for _ in range(5):
            x = (
                rng.uniform(-20, 20),
                rng.uniform(-20, 20),
                rng.uniform(-3, 3),
                rng.uniform(0, 14),
                vh,
            )
            p = rng.normal(size=5)
            state = tuple(jnp.asarray(v) for v in x)
            got = float(hamiltonian(state, tuple(jnp.asarray(v) for v in p), box, DYN))
            want = _brute_force_hamiltonian(x, p, box, DYN)
            assert got == pytest.approx(want, abs=2e-4 * (1 + abs(got)))


def test_the_optimal_robot_control_attains_the_hamiltonian(rng: np.random.Generator) -> None:
    for _ in range(20):
        x = tuple(
            rng.uniform(lo, hi) for lo, hi in ((-20, 20), (-20, 20), (-3, 3), (0.5, 13), (0.5, 13))
        )
        p = rng.normal(size=5)
        accel, steer = optimal_robot_control(
            tuple(jnp.asarray(v) for v in x), tuple(jnp.asarray(v) for v in p), DYN
        )
        beta = math.atan(DYN.lr_m / (DYN.lr_m + DYN.lf_m) * math.tan(float(steer)))
        px, py, psi, vr, vh = x
        robot = (
            p[0] * (vr / DYN.lr_m * math.sin(beta) * py - vr * math.cos(beta))
            + p[1] * (-vr / DYN.lr_m * math.sin(beta) * px - vr * math.sin(beta))
            - p[2] * vr / DYN.lr_m * math.sin(beta)
            + p[3] * float(accel)
        )
        human = (
            min(p[4] * -3.0, p[4] * 1.5)
            + min(p[2] * -0.4, p[2] * 0.25)
            + vh * (p[0] * math.cos(psi) + p[1] * math.sin(psi))
        )
        h = float(
            hamiltonian(
                tuple(jnp.asarray(v) for v in x), tuple(jnp.asarray(v) for v in p), BOX, DYN
            )
        )
        assert robot + human == pytest.approx(h, abs=1e-4 * (1 + abs(h)))


# --------------------------------------------------------------------------- 5-D invariants

TINY = relative_grid(12.0, 8.0, 10.0, (17, 17, 12, 5, 5))
TINY_DYN = RelativeDynamics(v_max_mps=10.0)
FULL = (-4.0, 2.0, -0.6, 0.6)
FAST = SolverSettings(scheme="first_order", integrator="euler")


@pytest.fixture(scope="module")
def tiny_bank() -> dict:
    boxes = np.array(
        [
            FULL,
            (-2.0, 1.0, -0.6, 0.6),
            (-2.0, 1.0, -0.2, 0.3),
            (-2.0, 1.0, -0.3, 0.2),
            (-1.0, 0.5, -0.1, 0.1),
        ]
    )
    values, info = solve_relative_brts(TINY, TINY_DYN, boxes, FULL, 1.0, settings=FAST)
    return {
        "boxes": boxes,
        "values": np.asarray(values),
        "info": info,
        "target": np.asarray(relative_target(TINY, Footprints())),
    }


def test_the_brt_contains_the_target(tiny_bank: dict) -> None:
    assert (tiny_bank["values"] <= tiny_bank["target"][None] + 1e-6).all()
    assert np.isfinite(tiny_bank["values"]).all()


def test_a_wider_human_box_never_gives_a_smaller_brt(tiny_bank: dict) -> None:
    v = tiny_bank["values"]
    # box 0 contains 1 contains 2 and 3, which contain 4
    for wide, narrow in ((0, 1), (1, 2), (1, 3), (2, 4), (3, 4), (0, 4)):
        assert not ((v[narrow] <= 0) & (v[wide] > 0)).any(), (wide, narrow)
        assert (v[wide] <= v[narrow] + 0.05).all()  # values with a small tolerance (FACTS.md)
    assert (v[0] <= 0).sum() > (v[4] <= 0).sum()  # and the difference is real


def test_the_brt_grows_with_the_horizon() -> None:
    short, _ = solve_relative_brts(TINY, TINY_DYN, np.array([FULL]), FULL, 0.5, settings=FAST)
    long, _ = solve_relative_brts(TINY, TINY_DYN, np.array([FULL]), FULL, 1.0, settings=FAST)
    short, long = np.asarray(short), np.asarray(long)
    assert not ((short <= 0) & (long > 0)).any()
    assert (long <= 0).sum() > (short <= 0).sum()


def test_mirror_symmetry_py_and_psi_with_the_yaw_rate_box_mirrored(tiny_bank: dict) -> None:
    v = tiny_bank["values"]
    # box 2 (w in [-0.2, 0.3]) and box 3 (w in [-0.3, 0.2]) are mirror images
    n_psi = TINY.shape[2]
    mirror_psi = (-np.arange(n_psi)) % n_psi  # -(-pi + k d) = -pi + (n - k) d
    mirrored = v[3][:, ::-1][:, :, mirror_psi]
    np.testing.assert_allclose(v[2], mirrored, atol=1e-4)


def test_the_solution_does_not_depend_on_where_the_periodic_axis_starts() -> None:
    d = 2 * math.pi / TINY.shape[2]
    shifted = Grid(
        TINY.lo[:2] + (-math.pi + 3 * d,) + TINY.lo[3:],
        TINY.hi[:2] + (math.pi + 3 * d,) + TINY.hi[3:],
        TINY.shape,
        TINY.periodic,
    )
    a, _ = solve_relative_brts(TINY, TINY_DYN, np.array([FULL]), FULL, 1.0, settings=FAST)
    b, _ = solve_relative_brts(shifted, TINY_DYN, np.array([FULL]), FULL, 1.0, settings=FAST)
    np.testing.assert_allclose(np.roll(np.asarray(a), -3, axis=3), np.asarray(b), atol=1e-4)


def test_a_bank_of_boxes_compiles_once() -> None:
    boxes = np.array([FULL, (-1.0, 1.0, -0.2, 0.2)])
    solve_relative_brts(TINY, TINY_DYN, boxes, FULL, 1.0, settings=FAST)
    before = TraceCounter.count
    for shift in (0.1, 0.2, 0.3):
        solve_relative_brts(TINY, TINY_DYN, boxes - [shift, 0, 0, 0], FULL, 1.0, settings=FAST)
    assert TraceCounter.count == before


def test_the_dissipation_bounds_every_control_and_is_reached_by_one() -> None:
    """alpha_i(x) >= |f_i(x, u, d)| for every control (LLF needs it), and tight: the worst
    sampled control comes within 1 % of alpha for px and py (a loose bound shortens the
    time step and adds dissipation)."""
    from bayesbrt_cli.reach.dynamics import (
        HumanBox,
        RelativeDynamics,
        dissipation_coefficients,
        state_derivative,
    )

    dyn = RelativeDynamics()
    rng = np.random.default_rng(5)
    n = 400
    state = (
        rng.uniform(-20, 20, n),
        rng.uniform(-20, 20, n),
        rng.uniform(-math.pi, math.pi, n),
        rng.uniform(0, 14, n),
        rng.uniform(0, 14, n),
    )
    full = HumanBox(-4.0, 3.0, -0.6, 0.6)
    alphas = [np.asarray(a) for a in dissipation_coefficients(state, full, dyn)]
    worst = np.zeros((5, n))
    for beta in np.linspace(-dyn.beta_max_rad, dyn.beta_max_rad, 401):
        for a_r in (dyn.a_r_lo, dyn.a_r_hi):
            for a_h in (full.a_lo, full.a_hi):
                for w_h in (full.w_lo, full.w_hi):
                    f = np.abs(np.asarray(state_derivative(state, a_r, beta, a_h, w_h, dyn)))
                    worst = np.maximum(worst, f)
    for i in range(5):
        assert (worst[i] <= alphas[i] * (1 + 1e-5) + 1e-5).all(), i
    # tight: with the human standing still only the robot's term is left, and the
    # sampled slip angles reach its bound in px and py
    still = (*state[:4], np.zeros(n))
    alphas = [np.asarray(a) for a in dissipation_coefficients(still, full, dyn)]
    reached = np.zeros((2, n))
    for beta in np.linspace(-dyn.beta_max_rad, dyn.beta_max_rad, 401):
        f = np.abs(np.asarray(state_derivative(still, 0.0, beta, 0.0, 0.0, dyn)))
        reached = np.maximum(reached, f[:2])
    np.testing.assert_allclose(reached, np.stack(alphas[:2]), rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize(("scheme", "integrator"), [("eno2", "rk2"), ("weno5", "rk3")])
def test_a_cfl_of_one_agrees_with_smaller_time_steps(scheme: str, integrator: str) -> None:
    """The paper preset solves at CFL 1, the Lax-Friedrichs limit: there the tube must
    stay stable (finite, under the target, no lower than with a quarter of the step) and
    agree with the same solve at CFL 0.375 far below the scheme's spatial error (metres
    at the zero level on this grid), the time error shrinking with the step. On this
    coarse grid ENO2's largest difference at CFL 1 is 0.07 m, at a few nodes."""
    target = np.asarray(relative_target(TINY, Footprints()))
    values = {}
    for cfl in (1.0, 0.75, 0.375):
        settings = SolverSettings(scheme=scheme, integrator=integrator, cfl=cfl)
        v, _ = solve_relative_brts(TINY, TINY_DYN, np.array([FULL]), FULL, 1.0, settings=settings)
        values[cfl] = np.asarray(v)[0]
        assert np.isfinite(values[cfl]).all()
        assert (values[cfl] <= target + 1e-5).all()
    fine = values[0.375]
    assert values[1.0].min() >= fine.min() - 1e-3
    err = {cfl: np.abs(values[cfl] - fine) for cfl in (1.0, 0.75)}
    assert err[1.0].max() < 0.1 and np.quantile(err[1.0], 0.999) < 0.02
    assert err[0.75].max() <= err[1.0].max()
    assert ((values[1.0] <= 0) == (fine <= 0)).mean() > 0.999


def _advection_hamiltonian(coords, grads, speed):
    """A spatially varying advection plus a disturbance term: H = c(x) . p - s |p|."""
    x, y, z = coords
    p1, p2, p3 = grads
    return (1.0 + 0.3 * jnp.sin(z)) * p1 - 0.5 * y * p3 - speed * jnp.sqrt(p1 * p1 + p2 * p2)


_SHU_OSHER = {"rk2": ((0.0, 0.5), (1.0, 0.5)), "rk3": ((0.0, 0.75, 1 / 3), (1.0, 0.25, 2 / 3))}
_COMPOSED_GRIDS = {
    # trailing axes stored merged (9 x 16), the last periodic
    "3d": Grid((-3.0, -2.0, 0.0), (3.0, 2.0, 2 * math.pi), (13, 9, 16), (False, False, True)),
    # every axis in one stored axis
    "2d": Grid((-3.0, -2.0), (3.0, 2.0), (15, 11), (False, False)),
}


@pytest.mark.parametrize("integrator", ["rk2", "rk3"])
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("tube", [True, False])
@pytest.mark.parametrize("grid_name", sorted(_COMPOSED_GRIDS))
def test_a_runge_kutta_solve_is_its_euler_stages_composed(
    grid_name: str, scheme: str, integrator: str, tube: bool
) -> None:
    """The solver's Runge-Kutta loops (one carries padded buffers, one pads every stage:
    solver._CARRIED_PADDING) against the Shu-Osher stages composed by hand from single
    forward-Euler stages, V_1 = post(V + dt H(V)), V_{k+1} = post(a_k V + b_k (V_k + dt
    H(V_k))), for a batch of two parameters."""
    from bayesbrt_cli.reach.solver import euler_stage

    grid = _COMPOSED_GRIDS[grid_name]
    coords = grid.axes_broadcast(np.float32)
    ham = _advection_hamiltonian if grid.ndim == 3 else _disk_hamiltonian
    r = np.sqrt(np.asarray(coords[0], np.float64) ** 2 + np.asarray(coords[1], np.float64) ** 2)
    target = jnp.asarray(np.broadcast_to(r - 1.0, grid.shape), jnp.float32)
    speed = jnp.asarray([0.2, 0.7], jnp.float32).reshape((2,) + (1,) * grid.ndim)
    alphas = tuple(jnp.full((1,) * grid.ndim, 2.0, jnp.float32) for _ in range(grid.ndim))
    settings = SolverSettings(scheme=scheme, integrator=integrator, tube=tube)
    got, info = solve_tube(ham, target, grid, coords, speed, alphas, 0.3, settings, (2,))
    assert info["n_steps"] >= 3

    free = SolverSettings(scheme=scheme, integrator="euler", tube=False)
    dt = jnp.asarray(info["dt_s"], jnp.float32)
    post = (lambda v: jnp.minimum(v, target)) if tube else (lambda v: v)
    want = jnp.broadcast_to(target, (2, *grid.shape))
    a, b = _SHU_OSHER[integrator]
    for _ in range(info["n_steps"]):
        start = want
        for k in range(len(a)):
            euler = euler_stage(
                want, target, coords, speed, alphas, dt, hamiltonian=ham, grid=grid, settings=free
            )
            want = post(euler if k == 0 else a[k] * start + b[k] * euler)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-6)


def test_values_at_reference_nodes_equal_the_multilinear_interpolation(
    rng: np.random.Generator,
) -> None:
    """The calibration's axis-by-axis interpolation onto the reference's nodes against
    query.interpolate (a gather of 2^5 corners per node) at the same nodes: psi refined
    and its nodes shifted (periodic wrap), px and py refined and reaching beyond the
    bank's extent (+inf there), speeds beyond the grid's (clamped)."""
    from bayesbrt_cli.reach.calibrate import values_at_reference_nodes
    from bayesbrt_cli.reach.query import interpolate

    grid = relative_grid(6.0, 4.0, 10.0, (7, 5, 8, 4, 3))
    values = rng.normal(size=grid.shape).astype(np.float32)
    reference = Grid(
        (-7.0, -4.0, 0.1, 0.0, -1.0),
        (7.0, 5.0, 0.1 + 2 * np.pi, 10.0, 11.0),
        (15, 10, 16, 7, 5),
        (False, False, True, False, False),
    )
    got = values_at_reference_nodes(values, grid, reference)
    axes = np.meshgrid(*[reference.axis(i) for i in range(5)], indexing="ij")
    want = interpolate(values, grid, np.stack([a.ravel() for a in axes], 1))
    assert got.shape == want.shape == (reference.size,)
    assert np.isinf(want).any() and np.isfinite(want).any()
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    finite = np.isfinite(want)
    np.testing.assert_allclose(got[finite], want[finite], rtol=1e-12, atol=1e-12)
