"""How bank entries are stored: the value codecs and the mirror-image view. Pure numpy.

Two codecs:

* ``float16``: the sign of every value is kept exactly (the BRT {V <= 0} is that of the
  float32 solution); the rounding error is at most 2^-11 |V|, so it vanishes at the zero
  level (0.5 mm at 1 m from the boundary, 5 mm at 10 m).
* ``uint8``: V is rounded *down* to a multiple of 1/16 m on [-4, 11.9375] m, so the stored
  value never exceeds the solved one (the stored BRT, and every {V <= level} with a level
  in that range, only grows: the safe side) and is at most 1/16 m below it. Values above
  the range are stored as its top (also below the truth: far from every BRT the monitor
  only needs "far"); values below -4 m are stored as -4 m, still inside every BRT the
  queries use (levels >= 0). Half the size of float16: the ``paper`` bank fits in 2 GB.

The mirror image: the relative dynamics, the footprints and the robot's steering box are
symmetric under (py, psi) -> (-py, -psi) with the human's yaw-rate box mirrored, so the
entry of a box (a_lo, a_hi, w_lo, w_hi) is that of (a_lo, a_hi, -w_hi, -w_lo) read at
(px, -py, -psi, vR, vH). On the symmetric grid (py in [-P, P], psi nodes -pi + k d) this is
index n_py - 1 - j in py and (n_psi - k) mod n_psi in psi: :class:`EntryView` reads a
stored entry that way without copying it.
"""

from __future__ import annotations

import numpy as np

from bayesbrt_cli.vocab import Storage

__all__ = [
    "DISK_ORDER",
    "STORAGE_ERROR",
    "STORED_DTYPES",
    "UINT8_OFFSET_M",
    "UINT8_STEP_M",
    "EntryView",
    "decode",
    "encode",
    "mirror_psi_index",
    "stored_problem",
]

UINT8_OFFSET_M = -4.0  # code 0
UINT8_STEP_M = 1.0 / 16.0  # one code, m; exact in binary, so decoding is exact
UINT8_TOP_M = UINT8_OFFSET_M + 255 * UINT8_STEP_M  # 11.9375 m

STORAGE_ERROR = {
    Storage.FLOAT16: {
        "relative_error_bound": 2.0**-11,
        "note": "round to nearest; the sign of V is preserved exactly",
    },
    Storage.UINT8: {
        "offset_m": UINT8_OFFSET_M,
        "step_m": UINT8_STEP_M,
        "range_m": [UINT8_OFFSET_M, UINT8_TOP_M],
        "absolute_error_bound_m": UINT8_STEP_M,
        "note": (
            "rounded down: stored <= solved by at most step_m inside range_m; above it the "
            "top of the range is stored, below it the bottom (still inside every BRT)"
        ),
    },
}


# the dtype of a stored entry per codec: anything else on disk is not an entry of this bank
# entries are stored with the (px, py) plane innermost, so that a slice (the BRT's area at
# a (psi, vR, vH), read at every replay step) is 8 contiguous blocks instead of a stride
# through the whole file; a bank's reader returns the logical (px, py, psi, vR, vH) view
DISK_ORDER = (2, 3, 4, 0, 1)  # logical axes in the order they are stored
STORED_DTYPES = {Storage.FLOAT16: np.dtype(np.float16), Storage.UINT8: np.dtype(np.uint8)}


def stored_problem(stored: np.ndarray, shape: tuple[int, ...], storage: str) -> str | None:
    """What is wrong with a stored entry (a memory-mapped array as read), or ``None``.

    Checks the shape (the disk order's, e.g. (n_psi, n_vR, n_vH, n_px, n_py)), the dtype of
    ``storage`` and, for float16, that every value is finite (a NaN would make every
    comparison with the level false: neither inside nor outside). Reads float16 data once,
    one leading-axis slice at a time (no full-size temporary)."""
    if stored.dtype != STORED_DTYPES[storage]:
        return f"dtype {stored.dtype}, a {storage} bank stores {STORED_DTYPES[storage]}"
    if tuple(stored.shape) != tuple(shape):
        return f"shape {tuple(stored.shape)}, the bank's grid stores {tuple(shape)}"
    if stored.dtype.kind == "f":
        for part in stored.reshape((stored.shape[0], -1)):
            if not np.isfinite(part).all():
                return "non-finite values (NaN or infinity)"
    return None


def encode(values: np.ndarray, storage: str) -> np.ndarray:
    """Values (m, any shape) as stored: float16, or uint8 codes rounded down."""
    if storage == Storage.FLOAT16:
        return values.astype(np.float16)
    if storage != Storage.UINT8:
        raise ValueError(f"unknown storage {storage!r}")
    v = np.asarray(values, dtype=np.float64)
    codes = np.clip(np.floor((v - UINT8_OFFSET_M) / UINT8_STEP_M), 0, 255).astype(np.uint8)
    # the division may round across a code boundary: step down where decoding overshoots
    over = (decode(codes, storage) > v) & (codes > 0)
    codes[over] -= 1
    return codes


def decode(stored: np.ndarray, storage: str) -> np.ndarray:
    """Stored values or codes back to metres (float16 stays float16; uint8 -> float32)."""
    if storage == Storage.FLOAT16:
        return stored
    return (UINT8_OFFSET_M + UINT8_STEP_M * np.asarray(stored, dtype=np.float32)).astype(np.float32)


def mirror_psi_index(n_psi: int) -> np.ndarray:
    """(n_psi,) k -> index of -psi_k on the periodic grid psi_k = -pi + k 2 pi / n_psi."""
    return (-np.arange(n_psi)) % n_psi


def _is_int(k) -> bool:
    return isinstance(k, (int, np.integer))


def _mirror_reversed(component, n: int):
    """An index along an axis read reversed (j -> n - 1 - j): ints, arrays and slices."""
    if isinstance(component, slice):
        idx = np.arange(n)[component]
        if idx.size == 0:
            return slice(0, 0)
        step = -(int(idx[1]) - int(idx[0])) if idx.size > 1 else -1
        start = n - 1 - int(idx[0])
        stop = start + step * idx.size
        return slice(start, None if stop < 0 else stop, step)
    if _is_int(component):
        return n - 1 - (int(component) % n)
    return n - 1 - (np.asarray(component) % n)


class EntryView:
    """A stored entry read in the logical axis order (px, py, psi, vR, vH), in metres.

    Wraps the (memory-mapped) stored array, already transposed to the logical order:
    indexing decodes only what it reads, and ``mirror=True`` reads the entry as its mirror
    image (see the module docstring). Supports what the queries use: integers, integer
    arrays and slices per axis; a slice along psi of a mirrored entry only together with
    integers and slices elsewhere. ``np.asarray(view)`` decodes the whole entry.
    """

    def __init__(self, stored_logical: np.ndarray, storage: str, mirror: bool = False):
        if stored_logical.ndim != 5:
            raise ValueError(f"an entry has 5 axes, got shape {stored_logical.shape}")
        self._stored = stored_logical
        self.storage = storage
        self.mirror = mirror
        self.shape = stored_logical.shape
        self.ndim = 5
        self.size = stored_logical.size
        self.dtype = np.dtype(np.float16 if storage == Storage.FLOAT16 else np.float32)

    def __len__(self) -> int:
        return self.shape[0]

    def _key(self, key) -> tuple[tuple, np.ndarray | None, int]:
        """The key on the stored array, and a psi index to take afterwards (or None) at
        which result axis."""
        if not isinstance(key, tuple):
            key = (key,)
        if any(k is Ellipsis for k in key):
            i = key.index(Ellipsis)
            key = key[:i] + (slice(None),) * (self.ndim - len(key) + 1) + key[i + 1 :]
        key = list(key) + [slice(None)] * (self.ndim - len(key))
        if not self.mirror:
            return tuple(key), None, 0
        key[1] = _mirror_reversed(key[1], self.shape[1])
        n_psi = self.shape[2]
        psi = key[2]
        if isinstance(psi, slice):
            if any(not (_is_int(k) or isinstance(k, slice)) for k in key):
                raise IndexError("a psi slice of a mirrored entry with array indices elsewhere")
            take = mirror_psi_index(n_psi)[np.arange(n_psi)[psi]]
            key[2] = slice(None)
            axis = 2 - sum(_is_int(k) for k in key[:2])
            return tuple(key), take, axis
        key[2] = (
            int(mirror_psi_index(n_psi)[int(psi) % n_psi])
            if _is_int(psi)
            else mirror_psi_index(n_psi)[np.asarray(psi) % n_psi]
        )
        return tuple(key), None, 0

    def __getitem__(self, key):
        stored_key, take, axis = self._key(key)
        out = self._stored[stored_key]
        if take is not None:
            out = np.take(out, take, axis=axis)
        return decode(out, self.storage)

    def __array__(self, dtype=None, copy=None):
        out = np.asarray(self[...])
        return out if dtype is None else out.astype(dtype)
