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
  while moving) are detected and corrected at each frame from the frames up to it, or
  the track is rejected.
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
    "fold_half_turns",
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
    """Detect psi opposite to the velocity while moving and correct it by pi, at every
    frame from that frame and the ones before it only (as a monitor online could).

    A frame is *flipped* when the car moves faster than ``min_speed_mps`` and its psi is
    more than 120 degrees from the velocity direction. Frame f's psi is turned by pi when
    its track up to f is flipped on at least ``track_fraction`` of its moving frames (an
    annotation flip of the whole track), or else when its *piece* up to f is flipped on
    more than half of its moving frames; pieces are the runs between psi jumps larger than
    ``jump_rad`` (an annotation flip appears as such a jump). A frame before the first
    moving frame of its piece and track has no evidence and keeps its psi: a car that
    stands, then moves off with a flipped heading, is turned from the frame it first moves
    on (its psi jumps by pi there; :func:`fold_half_turns` keeps that out of yaw rates).
    A perturbation of a track after frame K changes no psi at or before K.

    ``status`` is decided on the whole track, as the pairing is: it selects the data, not
    what a frame shows. The same two rules over all of a track's frames give
    "corrected_full_flip" or "corrected_partial_flip"; where flipped moving frames remain
    after them (a car reversing, or a flip without a jump) the track is
    "rejected_heading_opposite_velocity": the models here drive forward only.
    """
    psi = np.asarray(psi_rad, dtype=np.float64).copy()
    speed = np.hypot(vx_mps, vy_mps)
    moving = speed > min_speed_mps
    cos_gap = np.cos(psi - np.arctan2(vy_mps, vx_mps))
    flipped = moving & (cos_gap < -0.5)
    if not flipped.any():
        return FlipResult(psi, np.full(starts.shape[0], "ok", dtype=object))
    n = psi.shape[0]
    new_piece = np.zeros(n, dtype=bool)
    new_piece[1:] = np.abs(wrap_angle(np.diff(psi))) > jump_rad
    new_piece[starts] = True
    piece_starts = np.flatnonzero(new_piece)
    piece_lengths = np.diff(np.append(piece_starts, n))
    track_flipped = _count_so_far(flipped, starts, lengths)
    track_moving = _count_so_far(moving, starts, lengths)
    piece_flipped = _count_so_far(flipped, piece_starts, piece_lengths)
    piece_moving = _count_so_far(moving, piece_starts, piece_lengths)
    whole = (track_flipped > 0) & (track_flipped >= track_fraction * track_moving)
    turn = whole | ((piece_moving > 0) & (piece_flipped > 0.5 * piece_moving))
    status = _flip_status(
        psi, vx_mps, vy_mps, flipped, moving, starts, lengths, track_fraction, jump_rad
    )
    # only the turned rows are rewrapped: a row's bits never depend on another's flip
    psi[turn] = wrap_angle(psi[turn] + np.pi)
    return FlipResult(psi, status)


def _count_so_far(values: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(N,) int: how many of ``values`` (N,) bool are set in each row's run (``starts``,
    ``lengths`` (R,), covering every row) from its first row up to and with the row."""
    total = np.cumsum(values, dtype=np.int64)
    return total - np.repeat(total[starts] - values[starts], lengths)


def _flip_status(
    psi: np.ndarray,
    vx_mps: np.ndarray,
    vy_mps: np.ndarray,
    flipped: np.ndarray,
    moving: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    track_fraction: float,
    jump_rad: float,
) -> np.ndarray:
    """(K,) each track's status under the rules of :func:`correct_heading_flips` applied
    to all its frames at once (a loop over the few tracks with flipped frames)."""
    status = np.full(starts.shape[0], "ok", dtype=object)
    track_of_row = np.repeat(np.arange(starts.shape[0]), lengths)
    n_flipped = np.bincount(track_of_row, weights=flipped, minlength=starts.shape[0])
    n_moving = np.bincount(track_of_row, weights=moving, minlength=starts.shape[0])
    for k in np.flatnonzero(n_flipped > 0):
        if n_flipped[k] >= track_fraction * n_moving[k]:
            status[k] = "corrected_full_flip"
            continue
        sl = slice(starts[k], starts[k] + lengths[k])
        seg_psi = psi[sl].copy()
        jumps = np.flatnonzero(np.abs(wrap_angle(np.diff(seg_psi))) > jump_rad) + 1
        bounds = np.concatenate([[0], jumps, [seg_psi.shape[0]]])
        f, m = flipped[sl], moving[sl]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if m[a:b].any() and f[a:b].sum() > 0.5 * m[a:b].sum():
                seg_psi[a:b] += np.pi
        still = m & (np.cos(seg_psi - np.arctan2(vy_mps[sl], vx_mps[sl])) < -0.5)
        status[k] = (
            "rejected_heading_opposite_velocity" if still.any() else "corrected_partial_flip"
        )
    return status


def fold_half_turns(psi_rad: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(N,) headings (rad, unwrapped per track) with every step of more than a quarter
    turn between two frames of a track folded by pi. No car turns 90 degrees in a frame
    (0.1 s): such a step is a heading flip (an annotation's, or the flip correction of
    :func:`correct_heading_flips` switching on), not a turn, so yaw rates are estimated
    from this. The input itself (the same bits) where there is no such step."""
    psi_rad = np.asarray(psi_rad, dtype=np.float64)
    step = np.zeros(psi_rad.shape[0])
    step[1:] = np.diff(psi_rad)
    step[starts] = 0.0
    half = np.abs(step) > math.pi / 2
    if not half.any():
        return psi_rad
    total = np.cumsum(np.where(half, np.round(step / math.pi) * math.pi, 0.0))
    return psi_rad - (total - np.repeat(total[starts], lengths))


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


def horizon_controls(
    speed_mps, psi_rad, frames, n_steps: int, dt_s: float, window: int, polyorder: int
) -> tuple[np.ndarray, np.ndarray]:
    """The least-conservative oracle's view of the driver: the acceleration (m/s^2) and yaw rate (rad/s) at frames i, ..., i + H of
    every step i of ``frames``, each (S, H + 1), estimated from the recorded speeds (m/s)
    and headings (rad) of frames max(0, i - window // 2), ..., i + H only: the ingest's
    Savitzky-Golay derivative (``window`` frames, order ``polyorder``) applied to that
    run of frames as to a track of its own, so that near i + H the polynomial fitted to
    the run's last ``window`` frames is evaluated off-centre. Frames inside the window
    by more than window // 2 get the centred estimate, as the ingest's; nothing after
    i + H is read (the centred estimates there would read window // 2 frames past it).
    The headings are unwrapped within each run."""
    frames = np.asarray(frames, dtype=np.int64)
    if frames.size == 0:
        return np.zeros((0, n_steps + 1)), np.zeros((0, n_steps + 1))
    first = np.maximum(frames - window // 2, 0)
    lengths = frames + n_steps + 1 - first
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    rows = concat_ranges(first, lengths)
    speed = np.asarray(speed_mps, dtype=np.float64)[rows]
    psi = unwrap_per_track(np.asarray(psi_rad, dtype=np.float64)[rows], starts, lengths)
    # each run's last H + 1 rows: frames i .. i + H
    tail = (starts + lengths - n_steps - 1)[:, None] + np.arange(n_steps + 1)[None, :]
    out = []
    for values in (speed, psi):
        d = savgol_per_track(values, starts, lengths, window, polyorder, deriv=1, dt_s=dt_s)
        out.append(d[tail])
    return out[0], out[1]
