"""The fit-reward stage: the human's reward weights by maximum-entropy IRL on the ingested
interactions (``bayesbrt_cli.human.irl``), with held-out log-likelihoods.

1. The interactions (``bayesbrt ingest``'s folder, under the same ingest config) are
   grouped into pairs (both role assignments of two cars: scenario, file, case and the two
   track ids) and split by pair: the pairs sorted by a hash of (seed, pair), the first
   ``holdout_fraction`` of them held out (at least one), so a car's windows never land on
   both sides. The split is deterministic and does not depend on the order of the files.
2. Every ``window_stride``-th frame of an interaction whose window [i, i + H] holds only
   valid frames is a window: the human's recorded controls over T against its choice set at
   i, under the follower model with the robot's recorded future (``irl`` docstring).
3. The weights of ``cfg.human.features`` are fitted on the training windows (the others
   stay 0), started from and penalised toward ``cfg.human.weights``.
4. Held out: the mean log-likelihood per window of the fitted weights, of the configured
   weights at beta = 1, at each of ``cfg.human.betas`` and at their best beta (fitted on
   the training windows), and of the uniform distribution (beta -> 0: log 1 / (K + 1)).

Outputs: ``out_toml``, a valid ``[human]`` section (the whole section of ``cfg`` with the
fitted ``weights``; the metrics as comments), and ``<stem>_report.json`` beside it; both
written atomically. Before any work, either is refused (exit 2) where it lies in another
stage's output folder (an ingest folder's ``interactions.parquet``, a bank's
``manifest.json``) or is an existing file that fit-reward did not write (a config); an
ingest table that is not the one published with the others is refused (exit 1).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pandas as pd

from bayesbrt_cli import __version__
from bayesbrt_cli.adapters import cached_human_model, horizon_steps, monitor_settings
from bayesbrt_cli.config import Config, config_from_dict
from bayesbrt_cli.errors import ConfigError, InputError, NothingUsableError, UsageError
from bayesbrt_cli.formats.files import refuse_foreign_output, verify_generation
from bayesbrt_cli.formats.fit import (
    VERSION,
    report_path,
    weights_toml,
    write_fit,
    written_by_fit_reward,
)
from bayesbrt_cli.formats.ingest import (
    ingest_generation,
    load_interactions,
    pair_trajectory,
    read_interaction_data,
)
from bayesbrt_cli.formats.keys import config_hash
from bayesbrt_cli.human import irl
from bayesbrt_cli.human.game import Frame
from bayesbrt_cli.human.monitors import frames_of
from bayesbrt_cli.vocab import FEATURES

__all__ = [
    "FitSummary",
    "LogLikelihoods",
    "fit_reward",
    "pair_key",
    "split_pairs",
]

WINDOW_STRIDE = 5  # frames between windows (0.5 s at 10 Hz): neighbours share 3/4 of T
L2 = 1e-3  # penalty per window toward the configured weights
MIN_TRAIN_WINDOWS = 20
CHUNK = 32  # frames per compiled feature batch (one program for every interaction)


@dataclass(frozen=True)
class LogLikelihoods:
    """Mean log-likelihood per window (nats, <= 0) of the recorded controls on one side
    of the split.

    Attributes:
        fitted: under the fitted weights at beta = 1.
        default: under the configured weights at beta = 1.
        default_best_beta: under the configured weights at the best beta (fitted on the
            training windows).
        default_betas: under the configured weights at each of ``cfg.human.betas``
            (keyed by the beta as ``f"{beta:g}"``).
        uniform: of the uniform distribution over the K + 1 choices, log 1 / (K + 1).
    """

    fitted: float
    default: float
    default_best_beta: float
    default_betas: Mapping[str, float]
    uniform: float


@dataclass(frozen=True)
class FitSummary:
    """What :func:`fit_reward` wrote and its headline numbers.

    Attributes:
        weights_toml: the ``[human]`` section written (``out_toml``).
        report_json: the report written beside it (:func:`report_path`).
        features: the fitted features (``cfg.human.features``), in order.
        fitted_weights: one per feature, rounded to 6 significant digits as written.
        default_weights: the configured weights of those features (the start point).
        best_beta: the scale of the configured weights fitted on the training windows.
        heldout, train: the mean log-likelihoods per window on each side of the split.
        converged: whether the fit met its tolerance.
        n_train_windows, n_holdout_windows: windows on each side.
        n_train_interactions, n_holdout_interactions: interactions on each side.
        n_skipped: interactions without a usable window.
        seconds: wall time of the fit (s).
        report: the report exactly as ``report_json`` holds it (read-only at the top).
    """

    weights_toml: Path
    report_json: Path
    features: tuple[str, ...]
    fitted_weights: tuple[float, ...]
    default_weights: tuple[float, ...]
    best_beta: float
    heldout: LogLikelihoods
    train: LogLikelihoods
    converged: bool
    n_train_windows: int
    n_holdout_windows: int
    n_train_interactions: int
    n_holdout_interactions: int
    n_skipped: int
    seconds: float
    report: Mapping[str, object]


def _log_likelihoods(scores: dict) -> LogLikelihoods:
    return LogLikelihoods(
        fitted=scores["fitted"],
        default=scores["default"],
        default_best_beta=scores["default_best_beta"],
        default_betas=MappingProxyType(dict(scores["default_betas"])),
        uniform=scores["uniform"],
    )


def pair_key(row) -> str:
    """The unordered pair of cars; the recording by file name, not path, so that the
    split does not depend on where the data lie."""
    a, b = sorted((int(row.robot_track_id), int(row.human_track_id)))
    return f"{row.scenario}|{Path(row.source_file).name}|{int(row.case_id)}|{a}-{b}"


def split_pairs(rows: pd.DataFrame, holdout_fraction: float, seed: int) -> pd.Series:
    """(n,) bool, True for the held-out interactions of ``rows`` (INTERACTIONS_SCHEMA):
    whole pairs, ordered by sha256(seed, pair), the first round(fraction x pairs) held
    out, at least one, at most all but one."""
    keys = rows.apply(pair_key, axis=1)
    pairs = sorted(set(keys), key=lambda k: hashlib.sha256(f"{seed}/{k}".encode()).hexdigest())
    if len(pairs) < 2:
        raise NothingUsableError(
            f"{len(pairs)} pair(s) of cars: at least 2 are needed to hold one out"
        )
    n_hold = min(len(pairs) - 1, max(1, round(holdout_fraction * len(pairs))))
    held = set(pairs[:n_hold])
    return keys.isin(held)


def _select(rows: pd.DataFrame, limit: int | None) -> pd.DataFrame:
    """Sorted by id; with ``limit``, the first ``limit`` pairs per scenario (both role
    assignments of each), so every scenario is represented."""
    rows = rows.sort_values("interaction_id", kind="stable").reset_index(drop=True)
    if limit is None:
        return rows
    keys = rows.apply(pair_key, axis=1)
    keep = []
    for _, group in rows.groupby("scenario", sort=True):
        first = list(dict.fromkeys(keys[group.index]))[:limit]
        keep.append(group[keys[group.index].isin(first)])
    return pd.concat(keep).sort_values("interaction_id", kind="stable").reset_index(drop=True)


def _skip_reason(frames: dict, horizon_steps: int) -> str | None:
    ids = frames["frame_id"]
    if ids.size == 0:
        return "no frames"
    if np.any(np.diff(ids) != 1):
        return "frames are not consecutive"
    if ids.size < horizon_steps + 1:
        return f"too short: {ids.size} frames, {horizon_steps + 1} needed for one window of T"
    return None


def _windows(data, cfg: Config, n_steps: int, stride: int):
    """The Frame fields (numpy, leading axis the windows) of one interaction's windows, or
    None if it has none with only valid frames."""

    traj = pair_trajectory(data, cfg.ingest.frame_period_s)
    frames, window_ok = frames_of(traj, monitor_settings(cfg), n_steps)
    n_games = traj.n_frames - n_steps
    starts = np.arange(0, n_games, stride)
    starts = starts[window_ok[starts]]
    if starts.size == 0:
        return None
    return [np.asarray(a)[starts] for a in frames]


def _features(windows: list[list[np.ndarray]], model, cfg: Config, n_steps: int, progress: bool):
    """(N, K + 1, F) float32 features of all windows, in fixed chunks of CHUNK frames (the
    last padded by repeating its final window): one compilation for the whole run."""
    from tqdm.auto import tqdm

    fields = [np.concatenate([w[j] for w in windows]) for j in range(len(Frame._fields))]
    n = fields[0].shape[0]
    out = []
    for lo in tqdm(
        range(0, n, CHUNK), desc="fit-reward features", unit="chunk", disable=not progress
    ):
        idx = np.minimum(np.arange(lo, lo + CHUNK), n - 1)
        frame = Frame(*(f[idx] for f in fields))
        phi = irl.batch_features(
            frame, model, n_steps, cfg.human.n_circles, cfg.human.safety_stride
        )
        out.append(np.asarray(phi)[: min(CHUNK, n - lo)])
    return np.concatenate(out)


def fit_reward(
    interactions_dir: str | Path,
    out_toml: str | Path,
    cfg: Config,
    holdout_fraction: float = 0.2,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = True,
    window_stride: int = WINDOW_STRIDE,
    l2: float = L2,
    scenarios: tuple[str, ...] | None = None,
) -> FitSummary:
    """Fit the human's reward weights on ingested interactions (module docstring).

    Args:
      interactions_dir: the output folder of ``bayesbrt ingest`` (made under ``cfg``'s
        ingest and vehicle sections).
      out_toml: the weights file to write; the report goes to :func:`report_path`.
      holdout_fraction: in (0, 1), the share of pairs held out.
      seed: orders the pairs for the split.
      limit: at most this many pairs per scenario (None: all).
      window_stride: frames between windows (>= 1).
      l2: the penalty toward ``cfg.human.weights`` (>= 0, per window).
      scenarios: fit on these scenarios only (None: all); a leave-one-scenario-out fit
        passes every scenario but the one it is for.
    Returns:
      A :class:`FitSummary` (its ``report``: what the JSON holds).
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    if not (isinstance(holdout_fraction, float | int) and 0.0 < holdout_fraction < 1.0):
        raise UsageError(f"--holdout must be in (0, 1), got {holdout_fraction!r}")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit must be >= 1, got {limit}")
    if window_stride < 1:
        raise UsageError(f"window_stride must be >= 1, got {window_stride}")
    if not (math.isfinite(l2) and l2 >= 0):
        raise UsageError(f"l2 must be a finite number >= 0, got {l2!r}")
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, got {seed}")
    folder, out_toml = Path(interactions_dir), Path(out_toml)
    for target in (out_toml, report_path(out_toml)):
        refuse_foreign_output(target, "fit-reward", file=True, ours=written_by_fit_reward)
    source = ingest_generation(folder)
    verify_generation(
        source,
        ("interactions.parquet", "reference_paths.parquet", "route_hypotheses.parquet"),
        shown=folder,
    )
    rows, paths = load_interactions(source, cfg)
    if rows.empty:
        raise NothingUsableError(f"{folder}: no interactions to fit on")
    if scenarios is not None:
        rows = rows[rows["scenario"].isin(list(scenarios))]
        if rows.empty:
            raise NothingUsableError(f"{folder}: no interactions of {', '.join(scenarios)}")
    rows = _select(rows, limit)
    held = split_pairs(rows, holdout_fraction, seed).to_numpy()

    period = cfg.ingest.frame_period_s
    n_steps = horizon_steps(cfg, period)
    data = read_interaction_data(source, rows, paths)
    windows: dict[bool, list] = {True: [], False: []}
    window_ids: dict[bool, list[str]] = {True: [], False: []}
    skipped: dict[str, str] = {}
    for d, h in tqdm(
        list(zip(data, held, strict=True)),
        desc="fit-reward windows",
        unit="interaction",
        disable=not progress,
    ):
        reason = _skip_reason(d.frames, n_steps)
        w = None if reason else _windows(d, cfg, n_steps, window_stride)
        if w is None:
            skipped[d.interaction_id] = reason or "no window of T with only valid frames"
            continue
        windows[bool(h)].append(w)
        window_ids[bool(h)] += [d.interaction_id] * len(w[0])
    n_train = sum(len(w[0]) for w in windows[False])
    n_hold = sum(len(w[0]) for w in windows[True])
    if n_train < MIN_TRAIN_WINDOWS or n_hold < 1:
        raise NothingUsableError(
            f"{folder}: too few windows to fit on: {n_train} training (>= {MIN_TRAIN_WINDOWS} "
            f"needed), {n_hold} held out (>= 1 needed) from {len(rows)} interaction(s), "
            f"{len(skipped)} without a window"
        )

    model = cached_human_model(cfg, period)
    phi = {h: _features(windows[h], model, cfg, n_steps, progress) for h in (False, True)}
    for h in (False, True):
        bad = ~np.all(np.isfinite(phi[h]), axis=(1, 2))
        if bad.any():
            first = window_ids[h][int(np.argmax(bad))]
            raise InputError(
                str(folder / "frames.parquet"),
                f"interaction {first}",
                f"non-finite reward features in {int(bad.sum())} window(s) "
                f"(check its sizes, paths and states)",
            )

    active = np.array([FEATURES.index(f) for f in cfg.human.features], dtype=np.int64)
    all_default = np.asarray(cfg.human.weight_vector(), dtype=np.float64)
    default = all_default[active]
    train, test = phi[False][..., active], phi[True][..., active]
    fit = irl.fit_weights(train, default, l2=l2)
    # the file's numbers are the ones scored: round first
    fitted = np.array([float(f"{w:.6g}") for w in fit.weights])
    best_beta = irl.fit_scale(default, train)
    uniform = -math.log(train.shape[1])

    def scores(features: np.ndarray) -> dict:
        return {
            "fitted": irl.mean_log_likelihood(fitted, features),
            "default": irl.mean_log_likelihood(default, features),
            "default_best_beta": irl.mean_log_likelihood(best_beta * default, features),
            "default_betas": {
                f"{b:g}": irl.mean_log_likelihood(b * default, features) for b in cfg.human.betas
            },
            "uniform": uniform,
        }

    held_rows, train_rows = rows[held], rows[~held]
    report = {
        "format": VERSION,
        "bayesbrt_version": __version__,
        "config_hash": config_hash(cfg),
        "interactions": str(folder.resolve()),
        "weights_file": str(out_toml),
        "model": "follower (the robot's recorded future), beta = 1",
        "features": list(cfg.human.features),
        "default_weights": default.tolist(),
        "fitted_weights": fitted.tolist(),
        "default_best_beta": {"beta": best_beta},
        "heldout_mean_log_likelihood": scores(test),
        "train_mean_log_likelihood": scores(train),
        "fit": {
            "iterations": fit.iterations,
            "converged": fit.converged,
            "projected_gradient": fit.projected_gradient,
            "objective": fit.objective,
            "l2": l2,
        },
        "holdout_fraction": holdout_fraction,
        "seed": seed,
        "limit": limit,
        "window_stride": window_stride,
        "n_candidates": int(train.shape[1] - 1),
        "n_interactions": len(rows),
        "n_train_interactions": int((~held).sum()),
        "n_holdout_interactions": int(held.sum()),
        "n_train_pairs": int(train_rows.apply(pair_key, axis=1).nunique()),
        "n_holdout_pairs": int(held_rows.apply(pair_key, axis=1).nunique()),
        "n_train_windows": n_train,
        "n_holdout_windows": n_hold,
        "n_skipped": len(skipped),
        "skipped_reasons": pd.Series(list(skipped.values()), dtype=object).value_counts().to_dict(),
        "holdout_interactions": held_rows["interaction_id"].tolist(),
        "seconds": 0.0,
    }
    human = dataclasses.replace(cfg.human, weights=tuple(float(w) for w in fitted))
    text = weights_toml(human, report)
    try:  # the file must load as it is
        config_from_dict(tomllib.loads(text), source=str(out_toml))
    except (ConfigError, tomllib.TOMLDecodeError) as err:  # pragma: no cover - a bug here
        raise RuntimeError(f"fit-reward wrote an invalid [human] section: {err}") from err
    report["seconds"] = round(time.perf_counter() - t0, 2)
    write_fit(out_toml, text, report)
    return FitSummary(
        weights_toml=out_toml,
        report_json=report_path(out_toml),
        features=tuple(report["features"]),
        fitted_weights=tuple(report["fitted_weights"]),
        default_weights=tuple(report["default_weights"]),
        best_beta=best_beta,
        heldout=_log_likelihoods(report["heldout_mean_log_likelihood"]),
        train=_log_likelihoods(report["train_mean_log_likelihood"]),
        converged=bool(fit.converged),
        n_train_windows=n_train,
        n_holdout_windows=n_hold,
        n_train_interactions=report["n_train_interactions"],
        n_holdout_interactions=report["n_holdout_interactions"],
        n_skipped=len(skipped),
        seconds=report["seconds"],
        report=MappingProxyType(report),
    )
