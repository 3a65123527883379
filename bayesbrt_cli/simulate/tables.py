"""The simulated study's tables (Tian et al. 2022, Sec. VI "Metrics"), pure numpy/pandas:
a row's results (one row per interaction: formats/study.RESULTS_SCHEMA) summarized per
(scene, human, monitor), Tables I-III beside the paper's, and their Markdown.

CR = share of interactions with a collision (%, 95 % Wilson interval); SOR = share of
steps on which the safety controller is active, averaged over interactions (%, 95 %
percentile-bootstrap interval over the initial conditions); RIP(i) = (R_R(Bayes) -
R_R(i)) / |R_R(i)| x 100 per initial condition, mean and sample standard deviation over
the initial conditions both monitors ran (paired). The bootstrap's generator is seeded by
the row's names only, so a rerun writes the same intervals.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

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
    HumanKind,
    Monitor,
    SceneKind,
    monitor_spec,
)

__all__ = [
    "BOOTSTRAP_SAMPLES",
    "CONFIDENCE",
    "PAPER_TABLE_III",
    "PAPER_TABLE_I_II",
    "rip_values",
    "summarize",
    "summary_markdown",
    "table_i_ii",
    "table_i_ii_markdown",
    "table_iii",
    "table_iii_markdown",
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


def table_i_ii_markdown(rows: list[dict], title: str) -> str:
    """Table I or II (:func:`table_i_ii`) as Markdown under the heading ``title``."""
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


def table_iii_markdown(rows: list[dict]) -> str:
    """Table III (:func:`table_iii`) as Markdown."""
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


def summary_markdown(rows: list[dict]) -> str:
    """The summary (:func:`summarize`) as a Markdown table."""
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
