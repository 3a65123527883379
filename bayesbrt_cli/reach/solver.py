"""Time-dependent Hamilton-Jacobi(-Isaacs) solver for backward reachable tubes. Pure JAX.

Solves, in backward time s = -tau >= 0 (Tian et al. 2022, eq. 1):

    dV/ds = H(x, grad V),   V(x, 0) = l(x),   tube mode: V <- min(V, l) after every stage,

so that {V(., T) <= 0} is the BRT over the horizon T. Space: upwind one-sided derivatives
(:mod:`.schemes`) and the local Lax-Friedrichs numerical Hamiltonian

    H_num = H(x, (p+ + p-) / 2) + sum_i alpha_i(x) (p+_i - p-_i) / 2

(the sign of the dissipation is + because the equation is written dV/ds = H: for H = c p
with c > 0 it reduces to the upwind c p+),

with alpha_i >= max |dH/dp_i| given by the caller (independent of V here, so the time
step is computed once). Time: forward Euler, TVD-RK2 (Heun) or TVD-RK3 (Shu-Osher), with
dt = cfl / max_x sum_i alpha_i / dx_i, shortened so that an integer number of steps ends
exactly at T. One compiled program per (grid, scheme, integrator, Hamiltonian): the
problem parameters (e.g. a batch of human control boxes), the time step and the step
count are traced values.

Piecewise-constant parameters in s (a human box per sub-horizon of the look-ahead):
:func:`continue_tube` takes the values at s0 and returns them at s1, one interval with
one parameter set, and :func:`solve_tube_segments` chains intervals. Each interval has
its own dt, the same CFL limit shortened so that a whole number of steps ends exactly at
the interval's end; the tube's min with the target goes on across the boundaries (it
holds after every stage). Every interval runs the same compiled program. A single
interval [0, T] is :func:`solve_tube`, bit for bit.

With ``between_chunks``, the steps run as a sequence of calls of about ``chunk_s`` seconds
each (whole steps, so the result is the same program's, bit for bit), and the callback
runs between them: a long solve then never holds the calling thread for more than a
chunk (the bank build checks for Ctrl-C there), and an interrupted process has no
computation left in flight that its exit would wait for.

Arrays may carry leading batch axes before the grid axes (a batch of bank members);
``params`` broadcast against them. Inside the compiled program everything is held in the
stored layout of :func:`.schemes.storage_groups` (small trailing grid axes merged into one
array axis, a reshape), which lets XLA:CPU vectorise the stage's single loop; results come
back in the grid's shape. The Hamiltonian must therefore be pointwise in x (it is, for
any HJ Hamiltonian H(x, p)): it sees coordinates, parameters and gradients in that layout.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.schemes import (
    flat_pad_width,
    storage_groups,
    storage_shape,
    upwind_derivatives,
)
from bayesbrt_cli.vocab import INTEGRATORS, SCHEMES, Integrator, Scheme

__all__ = [
    "INTEGRATORS",
    "SolverSettings",
    "TraceCounter",
    "continue_tube",
    "euler_stage",
    "solve_tube",
    "solve_tube_segments",
    "time_step",
    "time_steps",
]


@dataclass(frozen=True)
class SolverSettings:
    """Static choices of the numerical method."""

    scheme: Scheme = Scheme.ENO2
    integrator: Integrator = Integrator.RK2
    cfl: float = 0.75
    tube: bool = True

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        object.__setattr__(self, "scheme", Scheme(self.scheme))
        object.__setattr__(self, "integrator", Integrator(self.integrator))
        if not 0 < self.cfl <= 1:
            raise ValueError(f"cfl must be in (0, 1], got {self.cfl!r}")


class TraceCounter:
    """Counts how often the solver is traced (compiled); a test checks a bank compiles once."""

    count = 0


def _cfl_limit(alphas, grid: Grid, cfl: float) -> float:
    """The largest stable dt (s): cfl / max_x sum_i alpha_i(x) / dx_i."""
    rate = sum(
        np.asarray(a, dtype=np.float64) / h for a, h in zip(alphas, grid.spacing, strict=True)
    )
    return cfl / max(float(np.max(rate)), 1e-12)


def _steps_over(duration_s: float, limit: float) -> tuple[float, int]:
    n_steps = max(1, math.ceil(duration_s / limit - 1e-9))
    return duration_s / n_steps, n_steps


def time_step(alphas, grid: Grid, horizon_s: float, cfl: float) -> tuple[float, int]:
    """(dt, n_steps) with n_steps * dt == horizon_s and dt <= the CFL limit."""
    return _steps_over(horizon_s, _cfl_limit(alphas, grid, cfl))


def time_steps(alphas, grid: Grid, intervals_s, cfl: float) -> list[tuple[float, int]]:
    """(dt, n_steps) of each backward-time interval (s0, s1) (s): the one CFL limit of
    :func:`time_step`, shortened per interval so that n_steps * dt == s1 - s0 (a whole
    number of steps ends exactly at every boundary)."""
    limit = _cfl_limit(alphas, grid, cfl)
    return [_steps_over(_duration(s0, s1), limit) for s0, s1 in intervals_s]


def _duration(s0: float, s1: float) -> float:
    if not (math.isfinite(s0) and math.isfinite(s1) and s1 > s0 >= 0):
        raise ValueError(f"a backward-time interval needs 0 <= s0 < s1, got ({s0!r}, {s1!r})")
    return s1 - s0


def _to_storage(x, grid: Grid, groups, n_lead: int):
    """An array broadcastable to (*lead, *grid.shape) in the stored layout: leading axes
    kept, each group of grid axes one axis (broadcast to full size first where the group
    has more than one axis and the array varies along any of them)."""
    x = jnp.asarray(x)
    x = x.reshape((1,) * (n_lead + grid.ndim - x.ndim) + x.shape)
    full = list(x.shape)
    for group in groups:
        if len(group) > 1 and any(x.shape[n_lead + k] != 1 for k in group):
            for k in group:
                full[n_lead + k] = grid.shape[k]
    x = jnp.broadcast_to(x, tuple(full))
    merged = tuple(math.prod(full[n_lead + k] for k in group) for group in groups)
    return x.reshape(tuple(full[:n_lead]) + merged)


def _numerical_hamiltonian(
    values, hamiltonian, coords, params, alphas, grid, scheme, groups, padded=None
):
    derivs = upwind_derivatives(values, grid, scheme, groups, padded)
    mid = tuple(0.5 * (left + right) for left, right in derivs)
    h = hamiltonian(coords, mid, params)
    for (left, right), alpha in zip(derivs, alphas, strict=True):
        h = h + alpha * 0.5 * (right - left)  # + : dV/ds = H (not V_t + H = 0)
    return h


def _stored_problem(values, target, coords, params, alphas, hamiltonian, grid, settings):
    """The problem in the stored layout (schemes.storage_groups): values, the right-hand
    side H_num(V) and the tube's obstacle step. The Hamiltonian is pointwise in x, so it
    sees coordinates, parameters and gradients in that layout too."""
    groups = storage_groups(grid)
    lead = values.shape[: values.ndim - grid.ndim]
    store = partial(_to_storage, grid=grid, groups=groups, n_lead=len(lead))
    values = values.reshape(lead + storage_shape(grid, groups))
    target, coords, alphas = store(target), tuple(map(store, coords)), tuple(map(store, alphas))
    rhs = partial(
        _numerical_hamiltonian,
        hamiltonian=hamiltonian,
        coords=coords,
        params=jax.tree_util.tree_map(store, params),
        alphas=alphas,
        grid=grid,
        scheme=settings.scheme,
        groups=groups,
    )
    post = (lambda v: jnp.minimum(v, target)) if settings.tube else (lambda v: v)
    return values, rhs, post


@partial(jax.jit, static_argnames=("hamiltonian", "grid", "settings"))
def euler_stage(values, target, coords, params, alphas, dt, *, hamiltonian, grid, settings):
    """One forward-Euler stage ``post(V + dt H_num(V))`` on its own, the work of one loop
    iteration of :func:`solve_tube` (an RK stage adds one blend with the step start):
    for cost analysis and timing (benchmarks/bench_reach.py --roofline). Same arguments
    as the solver; returns (*lead, *grid.shape)."""
    v, rhs, post = _stored_problem(
        values, target, coords, params, alphas, hamiltonian, grid, settings
    )
    return post(v + dt * rhs(v)).reshape(values.shape)


@partial(jax.jit, static_argnames=("hamiltonian", "grid", "settings"))
def _solve(values, target, coords, params, alphas, dt, n_steps, *, hamiltonian, grid, settings):
    TraceCounter.count += 1  # runs only while tracing
    shape = values.shape
    values, rhs, post = _stored_problem(
        values, target, coords, params, alphas, hamiltonian, grid, settings
    )
    a, b = _STAGES[settings.integrator]
    n_stages = len(a)
    if n_stages == 1:  # forward Euler: one buffer, padded afresh by every stage
        out = jax.lax.fori_loop(0, n_steps, lambda i, v: post(v + dt * rhs(v)), values)
    elif settings.scheme in _CARRIED_PADDING:
        out = _runge_kutta_carrying_padding(
            values, rhs, post, dt, n_steps, a, b, grid, settings.scheme
        )
    else:
        out = _runge_kutta(values, rhs, post, dt, n_steps, a, b)
    return out.reshape(shape)


def _runge_kutta(values, rhs, post, dt, n_steps, a, b):
    """TVD Runge-Kutta in Shu-Osher form, one stage per loop iteration: stage k computes
    a_k V_start + b_k (v + dt H(v)), V_start selected at each step's first stage. One
    stage per iteration, so XLA fuses one right-hand side per iteration (two stages in one
    plain body made XLA recompute the first one per neighbour: FACTS.md)."""
    n_stages = len(a)
    a = jnp.asarray(a, values.dtype)
    b = jnp.asarray(b, values.dtype)

    def stage(i, carry):
        start, v = carry
        k = i % n_stages
        start = jnp.where(k == 0, v, start)
        v = post(a[k] * start + b[k] * (v + dt * rhs(v)))
        return start, v

    return jax.lax.fori_loop(0, n_steps * n_stages, stage, (values, values))[1]


# Schemes whose Runge-Kutta loop carries the padded buffers (ENO2: 1.2-1.3x faster per
# stage on the paper grid, the same bits). With WENO5 and first order the same loop was
# 1.5-1.6x slower: XLA moved the flat view's reshape into the stage's kernel, where every
# neighbour's address became a division (benchmarks/RESULTS.md).
_CARRIED_PADDING = frozenset({Scheme.ENO2})


def _runge_kutta_carrying_padding(values, rhs, post, dt, n_steps, a, b, grid, scheme):
    """:func:`_runge_kutta`'s result, bit for bit, without a padding copy or a select per
    stage.

    The loop carries one zero-padded buffer per stage: the values with whole zero rows of
    grid axis 0 on both sides (the flat buffer the stencil reads, reshaped:
    schemes.flat_pad_width). Each stage writes its result into the next buffer's
    interior, so no stage pads a copy or selects the step start, and since a stage's
    result is written out, the next one does not recompute it per neighbour. Stage k reads
    buffer k's neighbours and writes buffer k + 1; the last reads buffer 0 (the step
    start) only at the node it writes, and writes buffer 0. The buffers keep the stored
    layout's axes: carried flat, every node's grid indices became a division (2x slower).
    """
    n_stages = len(a)
    n_lead = values.ndim - len(storage_groups(grid))
    lead = values.shape[:n_lead]
    # the zero rows of grid axis 0 as elements of the first stored axis (which holds
    # grid axis 0 and, if merged with it, the axes after it)
    n_first = values.shape[n_lead]
    rows = flat_pad_width(grid, scheme) // math.prod(grid.shape[1:]) * (n_first // grid.shape[0])

    def interior(buf):
        return lax.slice_in_dim(buf, rows, rows + n_first, axis=n_lead)

    def step(_, bufs):
        bufs = list(bufs)
        start = interior(bufs[0])
        for k in range(n_stages):
            v = interior(bufs[k])
            new = v + dt * rhs(v, padded=bufs[k].reshape(lead + (-1,)))
            if k:
                new = a[k] * start + b[k] * new
            out = (k + 1) % n_stages
            bufs[out] = lax.dynamic_update_slice_in_dim(bufs[out], post(new), rows, axis=n_lead)
        return tuple(bufs)

    config = [(0, 0, 0)] * values.ndim
    config[n_lead] = (rows, rows, 0)
    first = lax.pad(values, jnp.zeros((), values.dtype), config)
    return interior(jax.lax.fori_loop(0, n_steps, step, (first,) * n_stages)[0])


_STAGES = {
    Integrator.EULER: ((0.0,), (1.0,)),
    Integrator.RK2: ((0.0, 0.5), (1.0, 0.5)),
    Integrator.RK3: ((0.0, 0.75, 1.0 / 3.0), (1.0, 0.25, 2.0 / 3.0)),
}


def solve_tube(
    hamiltonian: Callable,
    target: jnp.ndarray,
    grid: Grid,
    coords: tuple,
    params,
    alphas: tuple,
    horizon_s: float,
    settings: SolverSettings = SolverSettings(),
    batch_shape: tuple[int, ...] = (),
    between_chunks: Callable[[], None] | None = None,
    chunk_s: float = 1.0,
) -> tuple[jnp.ndarray, dict]:
    """Solve the tube for one or a batch of parameter sets.

    Args:
      hamiltonian: ``f(coords, grads, params) -> H`` (a module-level function: it is a
        static argument of the compiled program).
      target: (*grid.shape) l(x); the initial value and, in tube mode, the obstacle.
      coords: the grid's node coordinates, each broadcastable to the grid.
      params: a pytree of arrays broadcastable to ``batch_shape + grid.shape``.
      alphas: dissipation coefficients per axis, broadcastable to the grid (shared).
      batch_shape: leading batch axes of the result.
      between_chunks: called after every chunk of whole steps (about ``chunk_s`` s of
        work each; the first is one step); ``None``: all steps in one call.
    Returns:
      (values (*batch_shape, *grid.shape) at s = horizon_s, info with dt and n_steps).
    """
    return continue_tube(
        hamiltonian,
        jnp.broadcast_to(target, (*batch_shape, *grid.shape)),
        target,
        grid,
        coords,
        params,
        alphas,
        (0.0, horizon_s),
        settings,
        batch_shape,
        between_chunks,
        chunk_s,
    )


def continue_tube(
    hamiltonian: Callable,
    values: jnp.ndarray,
    target: jnp.ndarray,
    grid: Grid,
    coords: tuple,
    params,
    alphas: tuple,
    interval_s: tuple[float, float],
    settings: SolverSettings = SolverSettings(),
    batch_shape: tuple[int, ...] = (),
    between_chunks: Callable[[], None] | None = None,
    chunk_s: float = 1.0,
    step: tuple[float, int] | None = None,
) -> tuple[jnp.ndarray, dict]:
    """Continue a solve over the backward-time interval [s0, s1] with one parameter set.

    Args:
      values: V at s = s0, broadcastable to (*batch_shape, *grid.shape) (one set of
        values continued for every member of the batch, e.g. a shared far solve); cast
        to the target's dtype.
      interval_s: (s0, s1) in s, 0 <= s0 < s1. The Hamiltonian does not depend on s
        itself, so only s1 - s0 enters: n_steps * dt == s1 - s0 with dt at most the
        CFL limit (:func:`time_steps`).
      step: (dt, n_steps) when the caller has them (:func:`time_steps`), else computed.
      The rest as in :func:`solve_tube` (the same compiled program).
    Returns:
      (values (*batch_shape, *grid.shape) at s = s1, info with dt_s and n_steps).
    """
    s0, s1 = interval_s
    dt, n_steps = step or time_steps(alphas, grid, [(s0, s1)], settings.cfl)[0]
    values = jnp.broadcast_to(jnp.asarray(values, target.dtype), (*batch_shape, *grid.shape))
    run = partial(
        _solve,
        target=target,
        coords=coords,
        params=params,
        alphas=alphas,
        dt=jnp.asarray(dt, target.dtype),
        hamiltonian=hamiltonian,
        grid=grid,
        settings=settings,
    )
    if between_chunks is None:
        return run(values, n_steps=n_steps), {"dt_s": dt, "n_steps": n_steps}
    done, chunk = 0, 1  # the first chunk (which compiles) is one step: it times a step
    while done < n_steps:
        chunk = min(chunk, n_steps - done)
        t0 = time.perf_counter()
        values = run(values, n_steps=chunk)
        values.block_until_ready()
        seconds = time.perf_counter() - t0
        done += chunk
        between_chunks()
        # grow at most 4x a chunk: a first step that included compilation or a busy
        # machine must not make one chunk long
        chunk = max(1, min(4 * chunk, int(chunk * chunk_s / max(seconds, 1e-6))))
    return values, {"dt_s": dt, "n_steps": n_steps}


def solve_tube_segments(
    hamiltonian: Callable,
    target: jnp.ndarray,
    grid: Grid,
    coords: tuple,
    segment_params: Sequence,
    alphas: tuple,
    intervals_s: Sequence[tuple[float, float]],
    settings: SolverSettings = SolverSettings(),
    batch_shape: tuple[int, ...] = (),
    values: jnp.ndarray | None = None,
    between_chunks: Callable[[], None] | None = None,
    chunk_s: float = 1.0,
) -> tuple[jnp.ndarray, dict]:
    """A tube with piecewise-constant parameters in s: :func:`continue_tube` over each
    interval in turn.

    Args:
      segment_params: one parameter pytree per interval (each as ``params`` of
        :func:`solve_tube`, all of one structure and shape: one compiled program).
      intervals_s: consecutive (s0, s1) intervals in solve order (increasing s, each
        starting where the previous ended).
      values: V at the first interval's s0, broadcastable to the batch; ``None``: the
        target (then the first interval must start at s = 0).
      The rest as in :func:`solve_tube`.
    Returns:
      (values at the last interval's s1, info: dt_s and n_steps per interval, as tuples).
    """
    intervals_s = [(float(a), float(b)) for a, b in intervals_s]
    if len(segment_params) != len(intervals_s) or not intervals_s:
        raise ValueError(f"{len(segment_params)} parameter sets for {len(intervals_s)} intervals")
    for (_, end), (start, _) in zip(intervals_s, intervals_s[1:], strict=False):
        if start != end:
            raise ValueError(f"intervals must be consecutive, got {intervals_s!r}")
    if values is None:
        if intervals_s[0][0] != 0.0:
            raise ValueError("a solve from the target starts at s = 0")
        values = target
    steps = time_steps(alphas, grid, intervals_s, settings.cfl)
    for params, interval, step in zip(segment_params, intervals_s, steps, strict=True):
        values, _ = continue_tube(
            hamiltonian, values, target, grid, coords, params, alphas, interval, settings,
            batch_shape, between_chunks, chunk_s, step,
        )  # fmt: skip
    return values, {"dt_s": tuple(d for d, _ in steps), "n_steps": tuple(n for _, n in steps)}
