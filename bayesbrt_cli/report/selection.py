"""Which interactions and steps the report draws, and how a belief's flat layout reads
(roles x betas): the choices behind the slice, belief and box figures."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd

from bayesbrt_cli.errors import BankError
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR, ROLES

__all__ = [
    "replayed_level",
    "DEFAULT_BETAS",
    "SLICE_MONITORS",
    "belief_axes",
    "choose_interactions",
    "safe_name",
    "slice_steps",
]

DEFAULT_ROLES = ROLES
DEFAULT_BETAS = (0.1, 1.0, 20.0)
SLICE_MONITORS = (REFERENCE_MONITOR, PROPOSED_MONITOR, ORACLE_MONITOR)


def belief_axes(
    labels: bytes | None, n: int, betas: tuple[float, ...] = DEFAULT_BETAS
) -> tuple[list[str], list[float]]:
    """Roles and betas of a flattened role-major belief from the shard's ``belief_labels``
    metadata (a JSON list like ["leader/0.1", ...] or {"roles": [...], "betas": [...]});
    else the design's roles (leader first) x ``betas`` (the config's ``human.betas``)."""
    try:
        data = json.loads(labels) if labels else None
    except ValueError:
        data = None
    if isinstance(data, dict) and PROPOSED_MONITOR in data:  # the replay's {monitor: labels}
        data = data[PROPOSED_MONITOR]
    if isinstance(data, dict) and "roles" in data and "betas" in data:
        roles, betas = [str(r) for r in data["roles"]], [float(b) for b in data["betas"]]
        if len(roles) * len(betas) == n:
            return roles, betas
    if isinstance(data, list) and len(data) == n and all(isinstance(x, str) for x in data):
        pairs = []
        for label in data:
            numbers = re.findall(r"[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?", label)
            words = re.findall(r"[A-Za-z_]+", label.replace("beta", " "))
            if numbers and words:
                pairs.append((words[0], float(numbers[-1])))
        roles = list(dict.fromkeys(r for r, _ in pairs))
        betas = list(dict.fromkeys(b for _, b in pairs))
        if len(pairs) == n and len(roles) * len(betas) == n:
            return roles, betas
    if n == len(DEFAULT_ROLES) * len(betas):
        return list(DEFAULT_ROLES), [float(b) for b in betas]
    return ["all roles"], [float(i) for i in range(n)]


def choose_interactions(results: pd.DataFrame, k: int) -> list[tuple[str, str]]:
    """(scenario, interaction_id) of the interactions drawn in the slice and belief
    figures, deterministically: the ``k`` with the largest mean-area difference between
    full and bayes (ties by id), plus the first interaction bayes violated (by scenario
    and id) when none of those is violated by it. Without both monitors: the first ``k``
    interactions by scenario and id."""
    frame = results.astype({"scenario": str, "interaction_id": str})
    keys = ["scenario", "interaction_id"]
    areas = frame.pivot_table(index=keys, columns="monitor", values="mean_area_m2", aggfunc="first")
    if REFERENCE_MONITOR in areas and PROPOSED_MONITOR in areas:
        diff = (areas[REFERENCE_MONITOR] - areas[PROPOSED_MONITOR]).fillna(-np.inf).rename("diff")
        order = diff.reset_index().sort_values(["diff", *keys], ascending=[False, True, True])
        chosen = list(order[keys].itertuples(index=False, name=None))[:k]
        violated = frame[(frame["monitor"] == PROPOSED_MONITOR) & frame["violated"]].sort_values(
            keys
        )
        picks = list(violated[keys].itertuples(index=False, name=None))
        if picks and not set(picks) & set(chosen):
            chosen.append(picks[0])
        return chosen
    return sorted(set(frame[keys].itertuples(index=False, name=None)))[:k]


def slice_steps(steps: pd.DataFrame, n: int) -> list[int]:
    """``n`` steps spread evenly over those where any drawn monitor has a row; bayes's
    breach step is always among them."""
    drawn = steps[steps["monitor"].isin(SLICE_MONITORS)]
    pool = np.unique((drawn if len(drawn) else steps)["step"].to_numpy())
    picks = sorted(set(pool[np.linspace(0, len(pool) - 1, min(n, len(pool))).round().astype(int)]))
    breach = steps[(steps["monitor"] == PROPOSED_MONITOR) & steps["inside"]]["step"]
    if len(breach) and int(breach.iloc[0]) not in picks:
        b = int(breach.iloc[0])
        picks[int(np.argmin([abs(p - b) for p in picks]))] = b
        picks = sorted(set(picks))
    return [int(p) for p in picks]


def safe_name(interaction: str) -> str:
    """A file-name-safe form of an interaction id."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", interaction).strip("_") or "interaction"


def replayed_level(bank, manifest: dict):
    """The :class:`~bayesbrt_cli.reach.levels.Level` the replay used, for the slice figures:
    its constant, or the bank's field when it is still the one replayed (BankError if not)."""
    from bayesbrt_cli.reach.levels import Level  # imports JAX: not at module level

    if manifest.get("level_kind", "constant") != "field":
        return Level.constant(float(manifest["level"]))
    level = bank.level
    if level.key != manifest.get("level_key"):
        raise BankError(
            f"{bank.folder}: its level field is not the one replayed (recalibrated since?)"
        )
    return level
