"""The ``simulate`` stage: rows of closed-loop interactions (scene x human x monitor), the
paper's Tables I-III side by side with ours, figures. Reads a bank, writes files.

Layout of an output folder::

    rows/<scene>__<human>__<monitor>.parquet   one row per interaction (RESULTS_SCHEMA)
    steps/<scene>__<human>__<monitor>.parquet  one row per step (STEPS_SCHEMA)
    summary.parquet, summary.md                 every (scene, human, monitor) run here
    table1_roundabout.*, table2_highway.*, table3_ablations.*  (when their rows exist)
    figures/<scene>__<human>_trajectories.{png,pdf}, ..._belief.{png,pdf}

The folder is the study's own: its ``.lock`` names ``simulate``, and another stage's
output folder (or one inside it) is refused before anything is written
(:func:`bayesbrt_cli.formats.files.folder_lock`); the default bank ``OUT/bank`` is the one
other stage's folder it holds. A row's two files are written atomically and carry a run key (the config hash, the number
of interactions, the bank's config hash and entry checksums, the level): a rerun skips
every row whose files are current (resumable per row), and recomputes rows made with
another bank.

Metrics (Sec. VI "Metrics"): CR = share of interactions with a collision (%); SOR = share
of steps on which the safety controller is active, averaged over interactions (%);
RIP(i) = (R_R(Bayes) - R_R(i)) / |R_R(i)| x 100 per initial condition, mean and sample
standard deviation over the initial conditions both monitors ran.
"""

from __future__ import annotations

import math
import time
import zlib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bayesbrt_cli.config import (
    Config,
    SimulationConfig,
    bounds_of,
    check_table,
    load_config,
    read_toml,
    with_presets,
)
from bayesbrt_cli.errors import ConfigError, UsageError
from bayesbrt_cli.formats.bank import CALIBRATION_REVISION, SOLVER_REVISION, load_bank, revisions
from bayesbrt_cli.formats.files import (
    folder_lock,
    remove_leftovers,
    save_figure,
    write_atomic,
    write_parquet,
)
from bayesbrt_cli.formats.keys import config_hash, simulate_run_key
from bayesbrt_cli.formats.study import RESULTS_SCHEMA, STATE_COLUMNS, STEPS_SCHEMA
from bayesbrt_cli.processes import cap_workers, check_workers, run_in_workers
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.simulate.humans import human_type
from bayesbrt_cli.simulate.loop import closed_loop_monitors, run_interaction
from bayesbrt_cli.simulate.scenes import make_scene
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stats import (
    bootstrap_means,
    format_interval,
    format_number,
    percentile_interval,
    wilson_interval,
)
from bayesbrt_cli.vocab import (
    HUMAN_KINDS,
    PROPOSED_MONITOR,
    REFERENCE_MONITOR,
    SCENES,
    HumanKind,
    Monitor,
    SceneKind,
    monitor_spec,
)

__all__ = [
    "PAPER_TABLE_III",
    "PAPER_TABLE_I_II",
    "load_recipe",
    "open_study_bank",
    "recipe_config",
    "run_study",
    "simulate",
    "summarize",
]


# the paper's Tables I-III (Tian et al. 2022): CR %, SOR %, RIP mean and std %
PAPER_TABLE_I_II = {
    ("roundabout", "modeled"): (0, 23.3, 0, 4.7, 27.75, 4.03),
    ("roundabout", "noisy"): (0, 29.8, 0, 7.3, 18.26, 3.96),
    ("roundabout", "unmodeled"): (0, 42.1, 0, 41.7, 0.06, 0.19),
    ("highway", "modeled"): (0, 28.3, 0, 9.2, 24.26, 6.16),
    ("highway", "noisy"): (0, 43.2, 0, 17.4, 14.83, 4.22),
    ("highway", "unmodeled"): (0, 64.8, 0, 62.3, 0.13, 0.08),
}
PAPER_TABLE_III = {
    (Monitor.LAMBDA_ONLY, HumanKind.UNMODELED): (25, 11.3, 9.18, 2.9),
    (Monitor.BETA_NO_GAME, HumanKind.MODELED): (0, 24.7, 29.18, 3.63),
}


# ----------------------------------------------------------------------------- one row


def _row_name(scene: str, human: str, monitor: str) -> str:
    return f"{scene}__{human}__{monitor}"


def _run_key(cfg: Config, bank, n: int) -> str:
    """What a row's files depend on: the config, the number of interactions, and the bank
    itself (its config hash, every entry's checksum, the level used), so that a bank
    rebuilt or replaced under the same config is never read through stale rows."""
    level_key = _level(bank, cfg).key
    return simulate_run_key(cfg, n, bank.manifest.get("config_hash"), bank.sha256, level_key)


def _current(path: Path, run_key: str) -> bool:
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return False
    return meta.get(b"run_key") == run_key.encode()


def _steps_rows(scene, human, monitor, k, r, dt) -> dict[str, list]:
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


def _interactions(scene, human, monitor, bank, cfg: Config, ks) -> list[tuple[dict, dict]]:
    """The results row and the step columns of interactions ``ks`` of one row."""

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
        out.append((row, _steps_rows(scene, human, monitor, k, r, dt)))
    return out


def run_row(
    scene, human, monitor, bank, cfg: Config, out: Path, n: int, progress: bool, workers: int = 1
):
    """Simulate ``n`` interactions of one (scene, human, monitor) row and write its two
    files; reuse them when current. With ``workers`` > 1 the initial conditions are split
    over that many processes (each opens the bank once and compiles once); the tables are
    the same as with one. Returns the row's results table."""
    from tqdm import tqdm

    name = _row_name(scene, human, monitor)
    res_path, steps_path = out / "rows" / f"{name}.parquet", out / "steps" / f"{name}.parquet"
    run_key = _run_key(cfg, bank, n)
    if _current(res_path, run_key) and _current(steps_path, run_key):
        return pq.read_table(res_path)
    results: dict[str, list] = {f.name: [] for f in RESULTS_SCHEMA}
    steps: dict[str, list] = {f.name: [] for f in STEPS_SCHEMA}
    bar = tqdm(total=n, desc=name, unit="interaction", disable=not progress, leave=False)
    if workers <= 1 or n == 1:
        done = []
        for k in range(n):
            done += _interactions(scene, human, monitor, bank, cfg, [k])
            bar.update()
    else:
        chunks = [list(range(n))[i::workers] for i in range(workers)]
        calls = [
            (_interactions, (scene, human, monitor, bank.folder, cfg, ks)) for ks in chunks if ks
        ]
        done = []
        for part in run_in_workers(calls, len(calls)):
            done += part
            bar.update(len(part))
        done.sort(key=lambda rs: rs[0]["interaction"])
    bar.close()
    for row, cols in done:
        for key, value in row.items():
            results[key].append(value)
        for key, value in cols.items():
            steps[key].extend(value)
    meta = {
        b"config_hash": config_hash(cfg).encode(),
        b"interactions": str(n).encode(),
        b"bank": str(bank.folder).encode(),
        b"run_key": run_key.encode(),
        b"units": b"m, rad, m/s, m/s^2, rad/s; override_rate a share; reward dimensionless",
    }
    table = pa.Table.from_pydict(results, schema=RESULTS_SCHEMA)
    step_table = pa.Table.from_pydict(steps, schema=STEPS_SCHEMA)
    for path, t in ((steps_path, step_table), (res_path, table)):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet(path, t, meta)
    return table.replace_schema_metadata(meta)


# ----------------------------------------------------------------------------- metrics


BOOTSTRAP_SAMPLES = 10_000
CONFIDENCE = 0.95


def _rng(*names: str) -> np.random.Generator:
    """The bootstrap's generator, seeded by the row's names only (reruns give the same
    intervals)."""

    return np.random.default_rng([zlib.crc32("|".join(names).encode())])


def _mean_interval(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean of ``values`` (resampling the initial
    conditions); (NaN, NaN) for none, (v, v) for one."""

    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return (math.nan, math.nan)
    return percentile_interval(bootstrap_means(values, rng, BOOTSTRAP_SAMPLES), CONFIDENCE)


def rip_values(bayes: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(n,) RIP (%) per initial condition: (R_bayes - R_other) / |R_other| x 100, paired
    (the same initial condition under both monitors); non-finite ones (R_other = 0) left
    out."""
    with np.errstate(divide="ignore", invalid="ignore"):
        rip = 100.0 * (np.asarray(bayes, float) - np.asarray(other, float)) / np.abs(other)
    return rip[np.isfinite(rip)]


def summarize(results) -> list[dict]:
    """Per (scene, human, monitor): interactions; CR % with its 95 % Wilson interval; SOR %
    (mean over interactions of the share of steps overridden) with a 95 % bootstrap
    interval; the mean reward; and RIP of the Bayesian monitor over this one (%: mean,
    sample std and a 95 % bootstrap interval over the initial conditions both ran: paired)."""

    df = results.to_pandas() if hasattr(results, "to_pandas") else results
    rows = []
    for (scene, human, monitor), g in df.groupby(["scene", "human", "monitor"], sort=False):
        bayes = df[(df.scene == scene) & (df.human == human) & (df.monitor == PROPOSED_MONITOR)]
        rip = np.array([])
        if monitor != PROPOSED_MONITOR and len(bayes):
            both = g.merge(bayes, on="interaction", suffixes=("", "_bayes"))
            rip = rip_values(both["reward_bayes"].to_numpy(), both["reward"].to_numpy())
        n, collided = int(len(g)), int(g["collided"].sum())
        cr_lo, cr_hi = wilson_interval(collided, n, CONFIDENCE)
        sor = 100.0 * g["override_rate"].to_numpy(dtype=np.float64)
        sor_lo, sor_hi = _mean_interval(sor, _rng(scene, human, monitor, "sor"))
        rip_lo, rip_hi = _mean_interval(rip, _rng(scene, human, monitor, "rip"))
        rows.append(
            {
                "scene": scene,
                "human": human,
                "monitor": monitor,
                "interactions": n,
                "collisions": collided,
                "cr_pct": 100.0 * collided / n,
                "cr_lo_pct": 100.0 * cr_lo,
                "cr_hi_pct": 100.0 * cr_hi,
                "sor_pct": float(sor.mean()),
                "sor_lo_pct": sor_lo,
                "sor_hi_pct": sor_hi,
                "overridden_interactions": int((sor > 0).sum()),
                "reward_mean": float(g["reward"].mean()),
                "rip_pairs": int(rip.size),
                "rip_mean_pct": float(rip.mean()) if rip.size else math.nan,
                "rip_std_pct": float(rip.std(ddof=1)) if rip.size > 1 else math.nan,
                "rip_lo_pct": rip_lo,
                "rip_hi_pct": rip_hi,
            }
        )
    return rows


def _interval(r: dict, name: str, digits: int = 1) -> str:
    """A summary row's ``name`` estimate with its interval (``name``_pct, _lo_pct, _hi_pct)."""
    return format_interval(r[f"{name}_pct"], r[f"{name}_lo_pct"], r[f"{name}_hi_pct"], digits)


def _rip_cell(r: dict, prefix: str = "rip") -> str:
    cell = format_interval(r[f"{prefix}_mean_pct"], r[f"{prefix}_lo_pct"], r[f"{prefix}_hi_pct"], 2)
    return cell if cell == "n/a" else f"{cell} sd {format_number(r[f'{prefix}_std_pct'], 2)}"


def _lookup(summary: list[dict], scene, human, monitor) -> dict | None:
    for r in summary:
        if (r["scene"], r["human"], r["monitor"]) == (scene, human, monitor):
            return r
    return None


def table_i_ii(summary: list[dict], scene: str) -> list[dict]:
    """Table I (roundabout) or II (highway): ours and the paper's per human type."""
    rows = []
    for human in HUMAN_KINDS:
        full, bayes = (
            _lookup(summary, scene, human, m) for m in (REFERENCE_MONITOR, PROPOSED_MONITOR)
        )
        if full is None or bayes is None:
            continue
        p = PAPER_TABLE_I_II[(scene, human)]
        rows.append(
            {
                "scene": scene,
                "human": human,
                "interactions": min(full["interactions"], bayes["interactions"]),
                **{
                    f"{m}_{k}": r[k]
                    for m, r in ((REFERENCE_MONITOR, full), (PROPOSED_MONITOR, bayes))
                    for k in ("cr_pct", "cr_lo_pct", "cr_hi_pct", "sor_pct", "sor_lo_pct")
                    + ("sor_hi_pct",)
                },
                "rip_full_pairs": full["rip_pairs"],
                "rip_full_mean_pct": full["rip_mean_pct"],
                "rip_full_std_pct": full["rip_std_pct"],
                "rip_full_lo_pct": full["rip_lo_pct"],
                "rip_full_hi_pct": full["rip_hi_pct"],
                "paper_full_cr_pct": float(p[0]),
                "paper_full_sor_pct": p[1],
                "paper_bayes_cr_pct": float(p[2]),
                "paper_bayes_sor_pct": p[3],
                "paper_rip_full_mean_pct": p[4],
                "paper_rip_full_std_pct": p[5],
            }
        )
    return rows


def table_iii(summary: list[dict]) -> list[dict]:
    """Table III: the ablations in the roundabout (lambda-only vs an unmodeled human,
    beta-no-game vs a modeled one)."""
    rows = []
    for (monitor, human), p in PAPER_TABLE_III.items():
        r = _lookup(summary, SceneKind.ROUNDABOUT, human, monitor)
        if r is None:
            continue
        rows.append(
            {
                "scene": str(SceneKind.ROUNDABOUT),
                "monitor": str(monitor),
                "human": str(human),
                "interactions": r["interactions"],
                **{
                    k: r[k]
                    for k in ("cr_pct", "cr_lo_pct", "cr_hi_pct", "sor_pct", "sor_lo_pct")
                    + ("sor_hi_pct", "rip_pairs", "rip_mean_pct", "rip_std_pct")
                    + ("rip_lo_pct", "rip_hi_pct")
                },
                "paper_cr_pct": float(p[0]),
                "paper_sor_pct": p[1],
                "paper_rip_mean_pct": p[2],
                "paper_rip_std_pct": p[3],
            }
        )
    return rows


def _md_i_ii(rows: list[dict], title: str) -> str:
    lines = [
        f"### {title}",
        "",
        "Ours [95 % interval] (paper's). CR: collision rate % (Wilson interval); SOR: safety "
        "override rate %, mean over interactions (bootstrap interval); RIP(Full): reward "
        "improvement % of the Bayesian BRT over the full BRT, per initial condition (paired), "
        "mean [bootstrap interval] and sample std. The paper: 20 interactions per row.",
        "",
        "| human | n | Full CR | Full SOR | Bayes CR | Bayes SOR | RIP(Full) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        cells = []
        for m in (REFERENCE_MONITOR, PROPOSED_MONITOR):
            cells.append(f"{_interval(r, f'{m}_cr', 0)} ({r[f'paper_{m}_cr_pct']:g})")
            cells.append(f"{_interval(r, f'{m}_sor')} ({r[f'paper_{m}_sor_pct']:g})")
        lines.append(
            f"| {r['human']} | {r['interactions']} | " + " | ".join(cells) + " | "
            f"{_rip_cell(r, 'rip_full')} "
            f"({r['paper_rip_full_mean_pct']:g} +- {r['paper_rip_full_std_pct']:g}) |"
        )
    return "\n".join(lines) + "\n"


def _md_iii(rows: list[dict]) -> str:
    lines = [
        "### Table III: ablations, roundabout",
        "",
        "Ours [95 % interval] (paper's). RIP(i): reward improvement % of the Bayesian BRT over "
        "monitor i, paired over the same initial conditions.",
        "",
        "| monitor | human | n | CR | SOR | RIP(i) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {monitor_spec(r['monitor']).table_label} | {r['human']} | {r['interactions']} "
            f"| {_interval(r, 'cr', 0)} ({r['paper_cr_pct']:g}) "
            f"| {_interval(r, 'sor')} ({r['paper_sor_pct']:g}) "
            f"| {_rip_cell(r)} ({r['paper_rip_mean_pct']:g} +- {r['paper_rip_std_pct']:g}) |"
        )
    return "\n".join(lines) + "\n"


def _md_summary(rows: list[dict]) -> str:
    lines = [
        "| scene | human | monitor | n | CR % | SOR % | overridden | mean R_R | RIP(monitor) % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['human']} | {r['monitor']} | {r['interactions']} "
            f"| {_interval(r, 'cr', 0)} | {_interval(r, 'sor')} | {r['overridden_interactions']} "
            f"| {format_number(r['reward_mean'], 2)} | {_rip_cell(r)} |"
        )
    return "\n".join(lines) + "\n"


def _write_table(rows: list[dict], base: Path, markdown: str, cfg: Config) -> list[Path]:
    parquet, md = base.with_suffix(".parquet"), base.with_suffix(".md")
    # snappy, pyarrow's default: these small tables were always written so
    write_parquet(
        parquet,
        pa.Table.from_pylist(rows),
        {"config_hash": config_hash(cfg), "units": "percent"},
        compression="snappy",
    )
    write_atomic(md, lambda p: p.write_text(markdown))
    return [parquet, md]


# ----------------------------------------------------------------------------- figures


def _save(fig, base: Path) -> list[Path]:
    """The study's figures: PNG and PDF at 130 dpi."""
    return save_figure(fig, base, ("png", "pdf"), dpi=130)


def _figures(out: Path, scene: str, human: str, monitors, bank, cfg: Config) -> list[Path]:
    import pandas as pd

    from bayesbrt_cli.simulate import figures

    frames = []
    for m in monitors:
        path = out / "steps" / f"{_row_name(scene, human, m)}.parquet"
        if path.exists():
            frames.append(pq.read_table(path).to_pandas())
    if not frames:
        return []
    steps = pd.concat(frames, ignore_index=True)
    written = []
    for k in range(cfg.simulation.figure_interactions):
        one = steps[steps["interaction"] == k]
        if one.empty:
            continue
        sc = make_scene(scene, cfg.simulation, k)
        level = _level(bank, cfg)
        fig = figures.trajectory_figure(
            one, sc, bank, level, cfg.simulation.slice_times, cfg.vehicle
        )
        written += _save(fig, out / "figures" / f"{scene}__{human}__{k:02d}_trajectories")
        bay = one[one["monitor"] == PROPOSED_MONITOR]
        if len(bay):
            fig = figures.belief_figure(bay, list(cfg.human.betas))
            written += _save(fig, out / "figures" / f"{scene}__{human}__{k:02d}_belief")
    return written


def _level(bank, cfg: Config):
    """The :class:`~bayesbrt_cli.reach.levels.Level` of the study: the bank's calibrated
    one, or the raw set's 0."""

    return bank.level if cfg.simulation.calibrated_level else Level.constant(0.0)


# ----------------------------------------------------------------------------- entries


def _check_names(scene: str, human: str, monitors) -> tuple[str, ...]:

    if scene not in SCENES:
        raise UsageError(f"unknown scene {scene!r} (known: {', '.join(SCENES)})")
    if human not in HUMAN_KINDS:
        raise UsageError(f"unknown human type {human!r} (known: {', '.join(HUMAN_KINDS)})")
    monitors = tuple(monitors) if monitors else (str(REFERENCE_MONITOR), str(PROPOSED_MONITOR))
    known = closed_loop_monitors()
    bad = [m for m in monitors if m not in known]
    if bad or len(set(monitors)) != len(monitors):
        raise UsageError(
            f"--monitors must be distinct names from {', '.join(known)}, got {list(monitors)!r}"
        )
    return monitors


def refuse_unconfigured_build(folder: Path, ask: str) -> None:
    """Refuse (UsageError, before anything is written) to build or re-solve the bank at
    ``folder`` under a config nobody named: the built-in defaults are the paper's grid,
    a long build. ``ask``: the option or recipe key that names a config."""
    found = revisions(folder)
    if found == (SOLVER_REVISION, CALIBRATION_REVISION):
        return
    what = "holds no bank" if found is None else "holds a bank of an older solver revision"
    r = Config().reach
    raise UsageError(
        f"{folder} {what}; simulate builds one only under a config it is given ({ask}): "
        f"the built-in defaults are the paper's {r.n_px}x{r.n_py}x{r.n_psi}x{r.n_v}x{r.n_v} "
        "grid, a long build. Name the config to build it under, e.g. configs/simulation.toml "
        "(the study's)"
    )


def open_study_bank(bank_dir: Path | None, out: Path, cfg: Config, progress: bool):
    """The bank at ``bank_dir`` (default ``out/bank``), built there first if absent,
    solved by an older solver revision (``build_bank`` then re-solves its entries) or
    calibrated by an older calibration revision (then only recalibrated)."""

    folder = Path(bank_dir) if bank_dir is not None else out / "bank"
    # absent or unreadable: build (a foreign folder is refused there)
    if revisions(folder) != (SOLVER_REVISION, CALIBRATION_REVISION):
        build_bank(cfg, folder, progress=progress)
    return load_bank(folder, cfg)


def simulate(
    scene: str,
    human: str,
    monitors,
    out: str | Path,
    cfg: Config,
    bank_dir: str | Path | None = None,
    n: int | None = None,
    progress: bool = True,
    workers: int = 1,
    config_given: bool = True,
) -> list[dict]:
    """``bayesbrt simulate``: one scene and human type through every monitor asked for
    (default full and bayes); writes the rows, ``summary.parquet``/``.md`` and figures.
    Returns the summary rows (:func:`summarize`). Without ``config_given`` (no
    ``--config``: ``cfg`` is the built-in defaults) a bank that would have to be built is
    refused (:func:`refuse_unconfigured_build`)."""
    monitors = _check_names(scene, human, monitors)
    check_workers(workers)
    n = cfg.simulation.interactions if n is None else n
    # the bounds simulation.interactions declares: --n 10**20 would never finish
    problem = bounds_of(SimulationConfig, "interactions").problem("--n", n)
    if problem:
        raise UsageError(problem)
    workers = cap_workers(workers, n, "--workers", ("interaction", "interactions"))
    out = Path(out)
    if not config_given:
        refuse_unconfigured_build(Path(bank_dir) if bank_dir else out / "bank", "--config")
    with folder_lock(out, "simulate"):  # another stage's folder is refused, nothing written
        remove_leftovers(out, ("rows", "steps", "figures"))
        return _simulate(scene, human, monitors, out, cfg, bank_dir, n, progress, workers)


def _simulate(scene, human, monitors, out: Path, cfg: Config, bank_dir, n, progress, workers):
    """:func:`simulate` while it holds the output folder's lock."""
    bank = open_study_bank(Path(bank_dir) if bank_dir else None, out, cfg, progress)
    tables = [run_row(scene, human, m, bank, cfg, out, n, progress, workers) for m in monitors]
    summary = summarize(pa.concat_tables(tables))
    _write_table(summary, out / "summary", _md_summary(summary), cfg)
    _figures(out, scene, human, monitors, bank, cfg)
    return summary


STUDY_KEYS = {
    "out": str,
    "config": str,
    "presets": list,  # overlays on the config, in order (configs/presets/)
    "bank": str,
    "interactions": bounds_of(SimulationConfig, "interactions"),  # overrides that setting
}
ROW_KEYS = {"scene": str, "human": str, "monitors": list}


def load_recipe(path: str | Path) -> dict:
    """A simulation recipe (pipelines/simulation.toml): ``[simulation]`` out, config,
    optional presets (overlaid on the config in order, as a pipeline's), bank, optional
    interactions; ``[[rows]]`` scene, human, monitors."""
    path = Path(path)
    data = read_toml(path, "simulation recipe")
    head = data.get("simulation")
    rows = data.get("rows")
    if not isinstance(head, dict) or not isinstance(rows, list) or not rows:
        raise ConfigError(f"{path}: needs a [simulation] table and at least one [[rows]] entry")
    check_table(path, "simulation", head, STUDY_KEYS, label="[simulation]")
    for i, row in enumerate(rows):
        check_table(path, f"rows[{i}]", row, ROW_KEYS)
        if "scene" not in row:
            raise ConfigError(f"{path}: rows[{i}] needs scene, human, monitors; got {row!r}")
        _check_names(row["scene"], row.get("human", ""), row.get("monitors"))
    n = head.get("interactions")
    if n is not None and n < 1:
        raise ConfigError(f"{path}: [simulation] interactions must be an integer >= 1, got {n!r}")
    return {
        "out": Path(head.get("out", "out/simulation")),
        "config": head.get("config"),
        "presets": list(head.get("presets", [])),
        "bank": head.get("bank"),
        "interactions": n,
        "rows": rows,
    }


def recipe_config(recipe: dict, recipe_path: str | Path) -> Config:
    """The study's config: the recipe's config file (None: the defaults) with its presets
    overlaid in order; a bad config or preset is one ConfigError naming the recipe."""
    cfg = load_config(recipe["config"])
    return with_presets(cfg, recipe["presets"], Path(recipe_path), "simulation.presets")


def run_study(
    recipe_path: str | Path,
    out: str | Path | None = None,
    progress: bool = True,
    workers: int = 1,
) -> dict:
    """Every row of a recipe, then Tables I-III (Parquet and Markdown) and the figures."""
    check_workers(workers)
    recipe = load_recipe(recipe_path)
    cfg = recipe_config(recipe, recipe_path)
    out = Path(out) if out is not None else recipe["out"]
    if recipe["config"] is None:
        bank = Path(recipe["bank"]) if recipe["bank"] else out / "bank"
        refuse_unconfigured_build(bank, f"config in {recipe_path} [simulation]")
    with folder_lock(out, "simulate"):  # another stage's folder is refused, nothing written
        remove_leftovers(out, ("rows", "steps", "figures"))
        return _study(recipe, cfg, out, progress, workers)


def _study(recipe: dict, cfg: Config, out: Path, progress: bool, workers: int) -> dict:
    """:func:`run_study` while it holds the output folder's lock."""
    n = recipe["interactions"] or cfg.simulation.interactions
    workers = cap_workers(workers, n, "--workers", ("interaction", "interactions"))
    bank = open_study_bank(Path(recipe["bank"]) if recipe["bank"] else None, out, cfg, progress)
    tables = []
    for row in recipe["rows"]:
        monitors = _check_names(row["scene"], row["human"], row.get("monitors"))
        tables += [
            run_row(row["scene"], row["human"], m, bank, cfg, out, n, progress, workers)
            for m in monitors
        ]
        _figures(out, row["scene"], row["human"], monitors, bank, cfg)
    summary = summarize(pa.concat_tables(tables))
    written = _write_table(summary, out / "summary", _md_summary(summary), cfg)
    texts = []
    for scene, name, title in (
        ("roundabout", "table1_roundabout", "Table I: roundabout merge"),
        ("highway", "table2_highway", "Table II: highway lane change"),
    ):
        rows = table_i_ii(summary, scene)
        if rows:
            texts.append(_md_i_ii(rows, title))
            written += _write_table(rows, out / name, texts[-1], cfg)
    rows = table_iii(summary)
    if rows:
        texts.append(_md_iii(rows))
        written += _write_table(rows, out / "table3_ablations", texts[-1], cfg)
    header = (
        f"# Simulated study\n\nconfig {recipe['config']}"
        + "".join(f" + {p}" for p in recipe["presets"])
        + f" (hash {cfg.hash}), bank {bank.folder}, "
        f"{n} interactions per row, BRT level {_level(bank, cfg).describe()} + band "
        f"{cfg.simulation.safety_band_m:g}.\n\n"
    )
    write_atomic(out / "tables.md", lambda p: p.write_text(header + "\n".join(texts)))
    return {"summary": summary, "tables": texts, "written": written}
