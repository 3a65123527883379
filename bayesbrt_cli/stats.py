"""Interval estimates shared by the report and the simulated study. Pure numpy.

- :func:`bootstrap_means`, :func:`bootstrap_ratios`: resampled means and ratios, with the
  resampled positions passed in so that paired statistics share them;
- :func:`percentile_interval`: the percentile interval of bootstrap replicates;
- :func:`wilson_interval`: the Wilson score interval of a binomial proportion (a collision
  rate of 0 of 50 still has an upper bound: 7.1 % at 95 %);
- :func:`format_number`, :func:`format_interval`: how every table writes an estimate and
  its interval ("n/a" where one is missing).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "bootstrap_means",
    "bootstrap_ratios",
    "format_interval",
    "format_number",
    "percentile_interval",
    "wilson_interval",
]

_CHUNK_ELEMENTS = 1 << 22  # resample matrix elements held at once (32 MiB of float64)


def bootstrap_means(values: np.ndarray, indices_or_rng, samples: int | None = None) -> np.ndarray:
    """(B,) means of ``values`` (n,) over resamples; NaN entries are left out of each
    resample's mean (a resample with none left gives NaN).

    ``indices_or_rng`` is either a (B, n) integer array of resampled positions (shared by
    paired statistics) or a numpy Generator, with ``samples`` = B resamples drawn from it.
    """
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[0]
    if isinstance(indices_or_rng, np.random.Generator):
        if samples is None:
            raise ValueError("samples is needed with a Generator")
        indices = indices_or_rng.integers(0, n, size=(samples, n)) if n else None
    else:
        indices = np.asarray(indices_or_rng)
        samples = indices.shape[0]
    if n == 0:
        return np.full(samples, np.nan)
    ok = ~np.isnan(values)
    filled = np.where(ok, values, 0.0)
    out = np.empty(samples)
    rows = max(1, _CHUNK_ELEMENTS // max(n, 1))
    for start in range(0, samples, rows):
        block = indices[start : start + rows]
        total = filled[block].sum(1)
        count = ok[block].sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[start : start + rows] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out


def bootstrap_ratios(numerator: np.ndarray, denominator: np.ndarray, indices) -> np.ndarray:
    """(B,) sum(numerator) / sum(denominator) over each resample (B, n) of positions (NaN
    entries count as 0 in both; a resample with a zero denominator gives NaN)."""
    num = np.nan_to_num(np.asarray(numerator, dtype=np.float64))
    den = np.nan_to_num(np.asarray(denominator, dtype=np.float64))
    indices = np.asarray(indices)
    if num.shape[0] == 0:
        return np.full(indices.shape[0], np.nan)
    out = np.empty(indices.shape[0])
    rows = max(1, _CHUNK_ELEMENTS // max(num.shape[0], 1))
    for start in range(0, indices.shape[0], rows):
        block = indices[start : start + rows]
        total = den[block].sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[start : start + rows] = np.where(total > 0, num[block].sum(1) / total, np.nan)
    return out


def percentile_interval(boot: np.ndarray, confidence: float) -> tuple[float, float]:
    """The (lo, hi) percentile interval of bootstrap replicates (NaN replicates dropped;
    (NaN, NaN) when none is left)."""
    boot = np.asarray(boot, dtype=np.float64)
    boot = boot[~np.isnan(boot)]
    if boot.size == 0:
        return (float("nan"), float("nan"))
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """(lo, hi) Wilson score interval of the proportion ``successes`` / ``n`` (both in
    [0, 1]; (NaN, NaN) for n = 0). Unlike the normal approximation it stays inside [0, 1]
    and is not empty at 0 or n successes."""
    if n <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    z = _normal_quantile(0.5 + confidence / 2.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def _normal_quantile(q: float) -> float:
    """The standard normal's quantile at q in (0, 1), by bisection on erf (exact to 1e-12)."""
    if not 0.0 < q < 1.0:
        raise ValueError(f"q must be in (0, 1), got {q}")
    lo, hi = -40.0, 40.0
    for _ in range(200):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < q:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def format_number(value, digits: int = 1) -> str:
    """``value`` with ``digits`` decimals; "n/a" for a missing or non-finite one. A value
    that rounds to zero prints "0.0" when it is zero to 1e-9, else with one significant
    digit and its sign ("-0.02")."""
    if value is None or not np.isfinite(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    if float(text) != 0:
        return text
    if abs(value) < 1e-9:  # zero, or float noise about it: never "-0.0"
        return text.lstrip("-")
    # a small nonzero value keeps its sign and one significant digit, so that an interval
    # that excludes 0 never reads as if it touched it
    return f"{value:.1g}" if abs(value) >= 1e-4 else f"{value:.1e}"


def format_interval(value, lo, hi, digits: int = 1) -> str:
    """``value [lo, hi]``: an estimate with its 95 % interval, ``digits`` decimals; "n/a"
    alone when the estimate is missing, and "n/a" for a missing bound."""
    if value is None or not np.isfinite(value):
        return "n/a"
    return (
        f"{format_number(value, digits)} [{format_number(lo, digits)}, {format_number(hi, digits)}]"
    )
