"""Per-car kinematics from recorded tracks: pure numpy, vectorised over many tracks at once.

Tracks are stored back to back in one set of (N,) arrays, sorted by track and frame, and
described by ``starts`` and ``lengths`` (both (K,) int64, one entry per track). Time step
``dt_s`` is the frame period (0.1 s in INTERACTION).

* Smoothing and differentiation: a Savitzky-Golay filter (least-squares polynomial of order
  ``polyorder`` over an odd window of ``window`` frames, about 1 s), with the polynomial
  fitted to the first/last window evaluated off-centre near the ends of each track (the
  "interp" edge mode), so a track's ends never borrow samples from a neighbouring track.
* Heading: ``psi_rad`` unwrapped per track, never derived from the velocity (at a stop
  vx = vy = 0 and psi holds its value). Annotation flips (psi opposite to the velocity
  while moving) are detected and corrected, or the track is rejected.
* Steering: the kinematic bicycle model inverted, psi' = v / lr * sin(beta),
  beta = atan(lr / (lr + lf) * tan(delta_f)) (Rajamani; the paper's robot model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from bayesbrt_cli.interaction.geometry import concat_ranges, wrap_angle  # re-exported

__all__ = [
    "FlipResult",
    "bicycle_steering_from_yaw_rate",
    "causal_savgol_per_track",
    "concat_ranges",
    "contiguous_segments",
    "correct_heading_flips",
    "forward_fill_per_track",
    "savgol_per_track",
    "savgol_weights",
    "slip_angle_from_steering",
    "unwrap_per_track",
    "wrap_angle",
]


def contiguous_segments(
    group_keys: tuple[np.ndarray, ...], frame_id: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Split sorted rows into runs of consecutive frames of the same group.

    Args:
      group_keys: arrays (N,) that together identify a track (e.g. case id, track id).
      frame_id: (N,) int frame numbers, sorted within each group.
    Returns:
      ``starts``, ``lengths`` (S,) of every contiguous segment in row order. A track with a
      frame gap yields more than one segment.
    """
    n = frame_id.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    new = np.ones(n, dtype=bool)
    same = np.ones(n - 1, dtype=bool)
    for key in group_keys:
        same &= key[1:] == key[:-1]
    new[1:] = ~same | (np.diff(frame_id) != 1)
    starts = np.flatnonzero(new).astype(np.int64)
    lengths = np.diff(np.append(starts, n)).astype(np.int64)
    return starts, lengths


@lru_cache(maxsize=64)
def savgol_weights(window: int, polyorder: int, deriv: int) -> np.ndarray:
    """Savitzky-Golay weights for every evaluation position in the window.

    Returns (window, window) array ``W``: the filtered value (or ``deriv``-th derivative per
    frame, not per second) at window position ``k`` is ``W[k] @ samples``. Row ``window // 2``
    is the classic centred filter.
    """
    half = window // 2
    t = np.arange(window, dtype=np.float64) - half
    vander = t[:, None] ** np.arange(polyorder + 1)[None, :]  # (window, p+1)
    pinv = np.linalg.pinv(vander)  # (p+1, window): samples -> polynomial coefficients
    q = np.arange(polyorder + 1)
    factor = np.array(
        [math.factorial(k) / math.factorial(k - deriv) if k >= deriv else 0.0 for k in q]
    )
    power = np.clip(q - deriv, 0, None)
    evaluate = factor[None, :] * t[:, None] ** power[None, :]  # (window, p+1)
    weights = evaluate @ pinv
    weights.setflags(write=False)
    return weights


def savgol_per_track(
    values: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    window: int,
    polyorder: int,
    deriv: int = 0,
    dt_s: float = 1.0,
) -> np.ndarray:
    """Savitzky-Golay smoothing (``deriv=0``) or derivative per second of each track.

    Args:
      values: (N,) samples of all tracks back to back.
      starts, lengths: (K,) track extents in ``values``; every row must belong to a track.
      window: odd number of frames; tracks shorter than it use the longest odd window that
        fits and a polynomial order below it.
    Returns:
      (N,) filtered values, in units of ``values`` per second**deriv.
    """
    values = np.asarray(values, dtype=np.float64)
    out = np.empty_like(values)
    scale = 1.0 / dt_s**deriv
    long = lengths >= window
    if long.any() and values.size >= window:
        w = savgol_weights(window, polyorder, deriv)
        half = window // 2
        centre = np.correlate(values, w[half], mode="valid")  # centre[i] for row i + half
        s, n = starts[long], lengths[long]
        # interior rows of long tracks: every window lies inside its own track
        interior = concat_ranges(s + half, n - 2 * half)
        out[interior] = centre[interior - half]
        offsets = np.arange(window)
        head = values[s[:, None] + offsets[None, :]]  # (K', window)
        out[s[:, None] + np.arange(half)[None, :]] = head @ w[:half].T
        tail = values[(s + n - window)[:, None] + offsets[None, :]]
        out[(s + n - half)[:, None] + np.arange(half)[None, :]] = tail @ w[half + 1 :].T
    for start, length in zip(starts[~long], lengths[~long], strict=True):
        out[start : start + length] = _savgol_short(
            values[start : start + length], polyorder, deriv
        )
    return out * scale


def causal_savgol_per_track(
    values: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    window: int,
    polyorder: int,
    deriv: int = 0,
    dt_s: float = 1.0,
) -> np.ndarray:
    """The one-sided (causal) Savitzky-Golay value or derivative per second of each track:
    at every row, the polynomial fitted to that row and the ``window - 1`` before it (fewer
    at a track's start, with the order cut to fit), evaluated at the row itself. A row's
    value depends on no later row, so a monitor can compute it online.

    Args:
      values: (N,) samples of all tracks back to back.
      starts, lengths: (K,) track extents in ``values``; every row must belong to a track.
      window: frames in a full window (any size >= 1).
    Returns:
      (N,) filtered values, in units of ``values`` per second**deriv.
    """
    values = np.asarray(values, dtype=np.float64)
    out = np.empty_like(values)
    if values.size == 0:
        return out
    scale = 1.0 / dt_s**deriv
    long = lengths >= window
    if long.any():
        end = savgol_weights(window, min(polyorder, window - 1), deriv)[window - 1]
        ends = np.correlate(values, end, mode="valid")  # ends[i]: the window [i, i + window)
        rows = concat_ranges(starts[long] + window - 1, lengths[long] - window + 1)
        out[rows] = ends[rows - window + 1]
    for k in range(min(window - 1, int(lengths.max()))):  # row k of a track: k + 1 samples
        has = lengths > k
        n = k + 1
        w = savgol_weights(n, min(polyorder, n - 1), deriv)[n - 1]
        s = starts[has]
        out[s + k] = values[s[:, None] + np.arange(n)[None, :]] @ w
    return out * scale


def _savgol_short(segment: np.ndarray, polyorder: int, deriv: int) -> np.ndarray:
    n = segment.shape[0]
    if n == 1:
        return segment.copy() if deriv == 0 else np.zeros(1)
    window = n if n % 2 == 1 else n - 1
    order = min(polyorder, window - 1)
    if n == 2:  # a line through two points
        return (
            segment.copy()
            if deriv == 0
            else np.full(2, segment[1] - segment[0])
            if deriv == 1
            else np.zeros(2)
        )
    w = savgol_weights(window, order, deriv)
    half = window // 2
    out = np.empty(n)
    out[:half] = w[:half] @ segment[:window]
    centre = np.correlate(segment, w[half], mode="valid")
    out[half : n - half] = centre
    out[n - half :] = w[half + 1 :] @ segment[n - window :]
    return out


def unwrap_per_track(angle_rad: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Unwrap angles within each track (jumps > pi removed), never across tracks."""
    angle_rad = np.asarray(angle_rad, dtype=np.float64)
    n = angle_rad.shape[0]
    if n == 0:
        return angle_rad.copy()
    step = np.zeros(n)
    step[1:] = wrap_angle(np.diff(angle_rad))
    step[starts] = 0.0
    cum = np.cumsum(step)
    base = np.repeat(angle_rad[starts] - cum[starts], lengths)
    return base + cum


def forward_fill_per_track(
    values: np.ndarray, valid: np.ndarray, starts: np.ndarray, lengths: np.ndarray, fill: float
) -> np.ndarray:
    """Replace invalid entries by the last valid one of the same track; before any valid
    entry, by the first valid one after it; ``fill`` for a track with none."""
    n = values.shape[0]
    idx_type = np.int32 if n < 2**31 - 1 else np.int64  # halves the temporaries
    row = np.arange(n, dtype=idx_type)
    last = np.maximum.accumulate(np.where(valid, row, -1))
    has_last = last >= np.repeat(starts.astype(idx_type), lengths)
    following = np.minimum.accumulate(np.where(valid, row, n)[::-1])[::-1]
    del row
    has_next = following < np.repeat((starts + lengths).astype(idx_type), lengths)
    out = np.full(n, float(fill))
    out[has_next] = values[following[has_next]]
    out[has_last] = values[last[has_last]]
    return out


@dataclass(frozen=True)
class FlipResult:
    """Outcome of heading-flip checking for all tracks.

    ``psi_rad`` (N,) corrected headings; ``status`` (K,) per track: "ok",
    "corrected_full_flip", "corrected_partial_flip" or "rejected_heading_opposite_velocity".
    """

    psi_rad: np.ndarray
    status: np.ndarray


def correct_heading_flips(
    psi_rad: np.ndarray,
    vx_mps: np.ndarray,
    vy_mps: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    min_speed_mps: float = 2.0,
    track_fraction: float = 0.9,
    jump_rad: float = 2.5,
) -> FlipResult:
    """Detect psi opposite to the velocity while moving and correct it by pi.

    A frame is *flipped* when the car moves faster than ``min_speed_mps`` and its psi is
    more than 120 degrees from the velocity direction. A track flipped on at least
    ``track_fraction`` of its moving frames is an annotation flip of the whole track (psi
    + pi everywhere). Otherwise the track is cut at psi jumps larger than ``jump_rad`` (an
    annotation flip appears as such a jump); each piece flipped on most of its moving frames
    is turned by pi. If flipped moving frames remain (a car reversing, or a flip without a
    jump), the track is rejected: the models here drive forward only.
    """
    psi = np.asarray(psi_rad, dtype=np.float64).copy()
    speed = np.hypot(vx_mps, vy_mps)
    moving = speed > min_speed_mps
    cos_gap = np.cos(psi - np.arctan2(vy_mps, vx_mps))
    flipped = moving & (cos_gap < -0.5)
    status = np.full(starts.shape[0], "ok", dtype=object)
    if not flipped.any():
        return FlipResult(psi, status)
    track_of_row = np.repeat(np.arange(starts.shape[0]), lengths)
    n_flipped = np.bincount(track_of_row, weights=flipped, minlength=starts.shape[0])
    n_moving = np.bincount(track_of_row, weights=moving, minlength=starts.shape[0])
    for k in np.flatnonzero(n_flipped > 0):
        sl = slice(starts[k], starts[k] + lengths[k])
        if n_flipped[k] >= track_fraction * n_moving[k]:
            psi[sl] = psi[sl] + np.pi
            status[k] = "corrected_full_flip"
            continue
        seg_psi = psi[sl]
        jumps = np.flatnonzero(np.abs(wrap_angle(np.diff(seg_psi))) > jump_rad) + 1
        bounds = np.concatenate([[0], jumps, [seg_psi.shape[0]]])
        f, m = flipped[sl], moving[sl]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if m[a:b].any() and f[a:b].sum() > 0.5 * m[a:b].sum():
                seg_psi[a:b] += np.pi
        still = m & (np.cos(seg_psi - np.arctan2(vy_mps[sl], vx_mps[sl])) < -0.5)
        if still.any():
            status[k] = "rejected_heading_opposite_velocity"
        else:
            psi[sl] = seg_psi
            status[k] = "corrected_partial_flip"
    return FlipResult(wrap_angle(psi), status)


def slip_angle_from_steering(steer_rad: np.ndarray, lr_m: float, lf_m: float) -> np.ndarray:
    """beta_r = atan(lr / (lr + lf) * tan(delta_f)) (the paper, Sec. V)."""
    return np.arctan(lr_m / (lr_m + lf_m) * np.tan(steer_rad))


def bicycle_steering_from_yaw_rate(
    speed_mps: np.ndarray,
    yaw_rate_radps: np.ndarray,
    lr_m: float,
    lf_m: float,
    max_steer_rad: float,
    min_speed_mps: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Invert the kinematic bicycle model: the steering angle that yields the yaw rate.

    psi' = v / lr * sin(beta)  =>  beta = asin(psi' lr / v), delta_f = atan((lr + lf) / lr
    tan(beta)), clipped to |delta_f| <= ``max_steer_rad``. Below ``min_speed_mps`` the
    steering is unobservable; those entries are returned with ``valid = False`` (the caller
    holds the last valid value).

    Returns:
      ``steer_rad`` (N,), ``valid`` (N,) bool.
    """
    speed = np.asarray(speed_mps, dtype=np.float64)
    valid = speed >= min_speed_mps
    max_beta = float(slip_angle_from_steering(np.asarray(max_steer_rad), lr_m, lf_m))
    with np.errstate(divide="ignore", invalid="ignore"):
        sin_beta = np.where(valid, yaw_rate_radps * lr_m / np.where(valid, speed, 1.0), 0.0)
    beta = np.arcsin(np.clip(sin_beta, -math.sin(max_beta), math.sin(max_beta)))
    steer = np.arctan((lr_m + lf_m) / lr_m * np.tan(beta))
    return steer, valid
