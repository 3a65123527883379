"""One row of the simulated study run (a scene, a human type, a monitor): its initial
conditions through the closed loop (:func:`~bayesbrt_cli.simulate.loop.run_interaction`),
each one's results row and step columns, and the level the study reads the bank at. The
stage (:mod:`bayesbrt_cli.stages.simulate`) splits the initial conditions over workers,
and writes and resumes the rows."""

from __future__ import annotations

import time

import numpy as np

from bayesbrt_cli.config import Config
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.study import STATE_COLUMNS
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.simulate.humans import human_type
from bayesbrt_cli.simulate.loop import Interaction, run_interaction
from bayesbrt_cli.simulate.scenes import make_scene
from bayesbrt_cli.vocab import HUMAN_KINDS, SCENES

__all__ = ["run_interactions", "step_columns", "study_level"]


def step_columns(
    scene: str, human: str, monitor: str, k: int, r: Interaction, dt: float
) -> dict[str, list]:
    """Interaction ``k``'s step table as columns (STEPS_SCHEMA's names, in its order): one
    value per step of ``r``; ``dt``: the step in seconds."""
    n = len(r.values)
    cols: dict[str, list] = {
        "scene": [scene] * n,
        "human": [human] * n,
        "monitor": [monitor] * n,
        "interaction": [k] * n,
        "step": list(range(n)),
        "time_s": list(np.arange(n) * dt),
    }
    for car, states in (("robot", r.robot_states[:-1]), ("human", r.human_states[:-1])):
        for j, c in enumerate(STATE_COLUMNS):
            cols[f"{car}_{c}"] = states[:, j].tolist()
    cols["robot_accel_mps2"] = r.robot_controls[:, 0].tolist()
    cols["robot_steer_rad"] = r.robot_controls[:, 1].tolist()
    cols["human_accel_mps2"] = r.human_controls[:, 0].tolist()
    cols["human_yaw_rate_radps"] = r.human_controls[:, 1].tolist()
    for j, c in enumerate(["px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"]):
        cols[c] = r.relative_states[:, j].tolist()
    cols["value_m"] = r.values.tolist()
    cols["override"] = r.overrides.tolist()
    for j, c in enumerate(["a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps"]):
        cols[c] = r.boxes[:, j].tolist()
    cols["entry"] = r.entries.tolist()
    cols["n_kept"] = r.n_kept.tolist()
    cols["belief"] = [list(b) for b in r.beliefs] if r.beliefs.shape[1] else [None] * n
    return cols


_BANKS: dict = {}  # a worker's open banks, by (folder, config hash): opened once per process


def run_interactions(
    scene: str, human: str, monitor: str, bank, cfg: Config, ks: list[int]
) -> list[tuple[dict, dict]]:
    """Interactions ``ks`` (initial conditions) of one (scene, human, monitor) row, in
    order: each one's results row (RESULTS_SCHEMA's names) and step columns
    (:func:`step_columns`). ``bank``: an open bank, or its folder (in a worker process,
    which opens it once)."""
    if not hasattr(bank, "grid"):  # a folder, in a worker process
        key = (str(bank), cfg.hash)
        if key not in _BANKS:
            _BANKS[key] = load_bank(bank, cfg)
        bank = _BANKS[key]
    ht = human_type(human, cfg.simulation)
    dt = cfg.ingest.frame_period_s
    out = []
    for k in ks:
        sc = make_scene(scene, cfg.simulation, k)
        t0 = time.perf_counter()
        r = run_interaction(
            sc,
            ht,
            monitor,
            bank,
            cfg,
            (cfg.simulation.seed, SCENES.index(scene), HUMAN_KINDS.index(human), k),
        )
        row = {
            "scene": scene,
            "human": human,
            "monitor": monitor,
            "interaction": k,
            "collided": r.collided,
            "collision_step": r.collision_step,
            "override_rate": r.override_rate,
            "reward": r.reward,
            "n_steps": len(r.values),
            "min_value_m": float(np.min(r.values)),
            "level_m": r.level,
            "seconds": time.perf_counter() - t0,
        }
        out.append((row, step_columns(scene, human, monitor, k, r, dt)))
    return out


def study_level(bank, cfg: Config) -> Level:
    """The :class:`~bayesbrt_cli.reach.levels.Level` of the study: the bank's calibrated
    one, or the raw set's 0."""

    return bank.level if cfg.simulation.calibrated_level else Level.constant(0.0)
