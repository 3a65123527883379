"""Relative robot/human dynamics of the paper and their closed-form Hamiltonian. Pure JAX.

State ``[px, py, psi, vR, vH]`` (``grid.STATE_AXES``): the human's centre in the robot's
frame, relative heading, speeds. Robot: kinematic bicycle, controls ``aR`` and the front
steering ``delta_f`` entering through the slip angle
``beta = atan(lr / (lr + lf) * tan(delta_f))``. Human: extended unicycle, ``aH``, ``wH``.
(Tian et al. 2022, Sec. V; Leung et al. 2020.)

    px'  = vR / lr sin(beta) py + vH cos(psi) - vR cos(beta)
    py'  = -vR / lr sin(beta) px + vH sin(psi) - vR sin(beta)
    psi' = wH - vR / lr sin(beta)
    vR'  = aR,   vH' = aH

Zero-sum game for the backward reachable tube: the robot maximises, the human minimises,
H(x, p) = max_u min_d p . f(x, u, d). Both optimisations are closed form: the human's
terms are linear in (aH, wH), so each is at a corner of its box; the robot's
acceleration is bang-bang on sign(p4); its steering terms are A sin(beta) + B cos(beta)
= R cos(beta - phi), maximised on [-beta_max, beta_max] at beta = phi when |phi| <=
beta_max, else at the endpoint sign(A) * beta_max. Speeds saturate at the grid's limits:
at the top node no acceleration pushes further up, at the bottom none further down.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "HumanBox",
    "RelativeDynamics",
    "RelativeHamiltonian",
    "dissipation_coefficients",
    "hamiltonian",
    "optimal_robot_control",
    "state_derivative",
]


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class HumanBox:
    """Bounds of the human's controls; each field a scalar or a (B, 1, ..., 1) array for a
    batch of boxes (traced values: a bank compiles once)."""

    a_lo: jnp.ndarray  # m/s^2
    a_hi: jnp.ndarray
    w_lo: jnp.ndarray  # rad/s
    w_hi: jnp.ndarray

    def tree_flatten(self):
        return (self.a_lo, self.a_hi, self.w_lo, self.w_hi), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        del aux
        return cls(*children)


@dataclass(frozen=True)
class RelativeDynamics:
    """Fixed parameters of the relative dynamics (static: part of the compiled program).

    Defaults from Li et al. 2020 (same dynamics, FACTS.md): lr = 1.738 m, lf = 1.058 m,
    |beta| <= 0.325 rad, robot acceleration in [-5, 3] m/s^2.
    """

    lr_m: float = 1.738
    lf_m: float = 1.058
    beta_max_rad: float = 0.325
    a_r_lo: float = -5.0
    a_r_hi: float = 3.0
    v_min_mps: float = 0.0  # speed limits: the grid's vR and vH range
    v_max_mps: float = 14.0

    def steering_from_slip(self, beta_rad):
        """delta_f = atan((lr + lf) / lr * tan(beta))."""
        return jnp.arctan((self.lr_m + self.lf_m) / self.lr_m * jnp.tan(beta_rad))

    def slip_from_steering(self, delta_rad):
        """beta = atan(lr / (lr + lf) * tan(delta_f)), its inverse (numpy: host-side
        loops such as the filter checks, not traced)."""
        return np.arctan(self.lr_m / (self.lr_m + self.lf_m) * np.tan(delta_rad))


def _saturated(lo, hi, speed, dyn: RelativeDynamics):
    """Bounds of the speed's rate of change: at the top speed v' = min(a, 0), at the bottom
    v' = max(a, 0), so the set {a in [lo, hi]} maps to [min(lo, 0), min(hi, 0)] and
    [max(lo, 0), max(hi, 0)]; both stay monotone in the box (a wider box, a wider set)."""
    at_top = speed >= dyn.v_max_mps - 1e-6
    at_bottom = speed <= dyn.v_min_mps + 1e-6
    lo = jnp.where(at_top, jnp.minimum(lo, 0.0), jnp.where(at_bottom, jnp.maximum(lo, 0.0), lo))
    hi = jnp.where(at_top, jnp.minimum(hi, 0.0), jnp.where(at_bottom, jnp.maximum(hi, 0.0), hi))
    return lo, hi


def state_derivative(state, a_r, beta, a_h, w_h, dyn: RelativeDynamics):
    """f(x, u, d): the relative dynamics (module docstring), speeds saturating at the limits.

    Args:
      state: (px, py, psi, vR, vH) in m, m, rad, m/s, m/s (arrays or scalars).
      a_r, beta: the robot's acceleration (m/s^2) and slip angle (rad).
      a_h, w_h: the human's acceleration (m/s^2) and yaw rate (rad/s).
    Returns:
      The five time derivatives, stacked on a leading axis.
    """
    px, py, psi, vr, vh = state
    turn = vr / dyn.lr_m * jnp.sin(beta)

    def rate(a, v):
        return jnp.where(
            v >= dyn.v_max_mps,
            jnp.minimum(a, 0.0),
            jnp.where(v <= dyn.v_min_mps, jnp.maximum(a, 0.0), a),
        )

    return jnp.stack(
        [
            turn * py + vh * jnp.cos(psi) - vr * jnp.cos(beta),
            -turn * px + vh * jnp.sin(psi) - vr * jnp.sin(beta),
            w_h - turn + 0.0 * px,
            rate(a_r, vr),
            rate(a_h, vh),
        ]
    )


def _steering_terms(px, py, vr, p1, p2, p3, dyn: RelativeDynamics):
    """A, B of the robot's steering terms A sin(beta) + B cos(beta)."""
    a = vr / dyn.lr_m * (p1 * py - p2 * px - p3) - vr * p2
    b = -vr * p1
    return a, b


def hamiltonian(coords, grads, box: HumanBox, dyn: RelativeDynamics):
    """H(x, p) = max over robot controls, min over the human box, of p . f (closed form).

    Args:
      coords: (px, py, psi, vR, vH), each broadcastable to the grid (m, m, rad, m/s, m/s).
      grads: (p1, ..., p5), each of the grid's (or batch x grid) shape.
      box: the human's control bounds (scalars or batch-shaped).
    """
    px, py, psi, vr, vh = coords
    p1, p2, p3, p4, p5 = grads
    a, b = _steering_terms(px, py, vr, p1, p2, p3, dyn)
    bm = dyn.beta_max_rad
    # |atan2(a, b)| <= beta_max  <=>  b > 0 and |a| <= b tan(beta_max)  (no atan2 needed)
    inside = (b > 0) & (jnp.abs(a) <= b * np.tan(bm))
    steer = jnp.where(inside, jnp.sqrt(a * a + b * b), b * np.cos(bm) + jnp.abs(a) * np.sin(bm))
    ar_lo, ar_hi = _saturated(dyn.a_r_lo, dyn.a_r_hi, vr, dyn)
    robot_accel = jnp.maximum(p4 * ar_lo, p4 * ar_hi)
    ah_lo, ah_hi = _saturated(box.a_lo, box.a_hi, vh, dyn)
    human = jnp.minimum(p5 * ah_lo, p5 * ah_hi) + jnp.minimum(p3 * box.w_lo, p3 * box.w_hi)
    drift = vh * (p1 * jnp.cos(psi) + p2 * jnp.sin(psi))
    return steer + robot_accel + human + drift


def dissipation_coefficients(coords, full_box: HumanBox, dyn: RelativeDynamics):
    """alpha_i(x) >= max over all controls of |f_i(x, u, d)| (local Lax-Friedrichs).

    Computed for the *full* human box and shared by every bank member, so that all members
    take the same time steps and their tubes stay nested (FACTS.md).
    """
    px, py, psi, vr, vh = coords
    sb = np.sin(dyn.beta_max_rad)
    w_max = jnp.maximum(jnp.abs(full_box.w_lo), jnp.abs(full_box.w_hi))
    a_max = jnp.maximum(jnp.abs(full_box.a_lo), jnp.abs(full_box.a_hi))
    # f_px = vR (c sin(beta) - cos(beta)) + vH cos(psi), c = py / lr: over |beta| <= beta_max
    # |c sin - cos| peaks at sqrt(1 + c^2) only if its stationary point tan(beta) = -c is
    # inside the interval; else at an end, cos(beta_max) + |c| sin(beta_max). (The bound
    # sqrt(1 + c^2) everywhere was up to 2.5x loose at the domain's edge, which set the time
    # step and added dissipation.)
    c = jnp.abs(py) / dyn.lr_m
    turn_px = jnp.where(
        c <= np.tan(dyn.beta_max_rad), jnp.sqrt(1.0 + c * c), np.cos(dyn.beta_max_rad) + c * sb
    )
    return (
        vr * turn_px + vh * jnp.abs(jnp.cos(psi)),
        vr * sb * jnp.abs(px / dyn.lr_m + 1.0) + vh * jnp.abs(jnp.sin(psi)),
        w_max + vr / dyn.lr_m * sb + 0.0 * px,
        max(abs(dyn.a_r_lo), abs(dyn.a_r_hi)) + 0.0 * vr,
        a_max + 0.0 * vh,
    )


@dataclass(frozen=True)
class RelativeHamiltonian:
    """:func:`hamiltonian` bound to fixed dynamics; hashable, so it can be the solver's
    static argument while the human boxes stay traced."""

    dyn: RelativeDynamics

    def __call__(self, coords, grads, box: HumanBox):
        return hamiltonian(coords, grads, box, self.dyn)


def optimal_robot_control(coords, grads, dyn: RelativeDynamics):
    """The robot's maximising controls (aR m/s^2, delta_f rad) at states with gradients."""
    px, py, psi, vr, vh = coords
    p1, p2, p3, p4, _ = grads
    a, b = _steering_terms(px, py, vr, p1, p2, p3, dyn)
    phi = jnp.arctan2(a, b)
    bm = dyn.beta_max_rad
    beta = jnp.where(jnp.abs(phi) <= bm, phi, jnp.sign(a) * bm)
    ar_lo, ar_hi = _saturated(dyn.a_r_lo, dyn.a_r_hi, vr, dyn)
    accel = jnp.where(p4 >= 0, ar_hi, ar_lo)
    return accel, dyn.steering_from_slip(beta)
