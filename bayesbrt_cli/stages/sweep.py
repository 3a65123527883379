"""``bayesbrt sweep RECIPE``: one ingest, each distinct bank once, every variant's
replay (per scenario with weights fitted on the others for a leave-one-scenario-out
variant), then the sweep's table and trade-off figure. Each step is stamped and resumes
like ``bayesbrt run`` (:mod:`bayesbrt_cli.stages.pipeline`, whose steps it reuses)."""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from bayesbrt_cli.config import (
    Bounds,
    Config,
    check_table,
    load_config,
    read_toml,
    with_presets,
)
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.formats import fit
from bayesbrt_cli.formats.files import current_generation, write_atomic
from bayesbrt_cli.formats.keys import bank_config_hash, fit_inputs, stage_key
from bayesbrt_cli.stages.pipeline import (
    RECIPE_KEYS,
    STAGES,
    Recipe,
    bank_step,
    check_inputs,
    check_options,
    fill_path,
    ingest_step,
    replay_step,
    stamp_ok,
    write_stamp,
)
from bayesbrt_cli.stats import format_interval
from bayesbrt_cli.vocab import PROPOSED_MONITOR, REFERENCE_MONITOR, ControlEstimate, RouteSource

LEAVE_ONE_SCENARIO_OUT = "leave_one_scenario_out"


_SWEEP_KEYS: dict[str, dict[str, type | tuple[type, ...] | Bounds]] = {
    "sweep": {
        "out": str,
        "config": str,
        "max_box_miss_pct": Bounds(0, 100, "% of steps"),
        "fit_limit": Bounds(1, 1_000_000_000, "pairs per scenario", integer=True),
    },
    "ingest": RECIPE_KEYS["ingest"],
    "bank": RECIPE_KEYS["bank"],
    "replay": RECIPE_KEYS["replay"],
}


_VARIANT_KEYS: dict[str, type | tuple[type, ...]] = {
    "name": str,
    "preset": (str, list),  # one overlay file, or several applied in order
    "fit": str,
    "in_sample": bool,
    "cites": str,
}


_VARIANT_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,47}$")


@dataclass(frozen=True)
class Variant:
    """One point of the sweep: the base config overlaid with its presets' sections."""

    name: str
    cfg: Config
    presets: tuple[Path, ...]  # overlays, applied in order over the base config
    fit: str | None  # LEAVE_ONE_SCENARIO_OUT: weights fitted per scenario on the others
    in_sample: bool  # weights fitted on the evaluated interactions themselves
    cites: str

    @property
    def causal(self) -> bool:
        return self.cfg.human.control_estimate == ControlEstimate.CAUSAL

    @property
    def online(self) -> bool:
        """The human's route from the map (hypotheses), not from its recorded future."""
        return self.cfg.human.route_source == RouteSource.MAP

    @property
    def eligible(self) -> bool:
        """Whether the rule may choose it: causal inputs, the map's route hypotheses and no
        in-sample weights (what a monitor online could do, scored out of sample)."""
        return self.causal and self.online and not self.in_sample


@dataclass(frozen=True)
class Sweep:
    recipe: Recipe  # the shared stages (ingest, the base bank) and the replay options
    variants: tuple[Variant, ...]
    max_box_miss_pct: float
    fit_limit: int | None


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` wrote and the default its rule chose.

    Attributes:
        sweep_parquet: ``OUT/sweep.parquet``, one row per (variant, scenario, monitor).
        sweep_md: ``OUT/sweep.md``: the rule, the variants and the table.
        tradeoff_png: ``OUT/tradeoff.png``, the trade-off figure.
        chosen_variant: the variant the rule chose, or None when none qualifies.
        reason: why (the sentence ``sweep.md`` states).
    """

    sweep_parquet: Path
    sweep_md: Path
    tradeoff_png: Path
    chosen_variant: str | None
    reason: str


def load_sweep(path: str | Path, data: str | Path | None = None, out: str | Path | None = None):
    """Read and validate a sweep recipe (format in docs/pipelines.md, "bayesbrt sweep"); unknown sections
    or keys, a missing or invalid preset, and duplicate names are errors."""
    path = Path(path)
    raw = read_toml(path, "sweep recipe")
    for section, values in raw.items():
        if section == "variants":
            continue
        if section not in _SWEEP_KEYS:
            known = ", ".join([*_SWEEP_KEYS, "variants"])
            raise ConfigError(f"{path}: unknown section [{section}] (known: {known})")
        check_table(path, section, values, _SWEEP_KEYS[section])
    sweep = raw.get("sweep", {})
    data_dir = Path(data) if data is not None else None
    if out is None and "out" not in sweep:
        raise ConfigError(f"{path}: [sweep] out is missing (or pass --out)")
    out_dir = Path(out) if out is not None else fill_path(sweep["out"], data_dir, path, "sweep.out")
    config_path = (
        fill_path(sweep["config"], data_dir, path, "sweep.config") if "config" in sweep else None
    )
    ing = raw.get("ingest", {})
    if not ing.get("paths"):
        raise ConfigError(f"{path}: ingest.paths must name at least one file or folder")
    base = load_config(config_path)
    recipe = Recipe(
        source=path,
        out=out_dir,
        config_path=config_path,
        cfg=base,
        ingest_paths=tuple(fill_path(str(p), data_dir, path, "ingest.paths") for p in ing["paths"]),
        maps=fill_path(ing["maps"], data_dir, path, "ingest.maps") if "maps" in ing else None,
        options={s: dict(raw.get(s, {})) for s in STAGES},
    )
    check_options(path, recipe.options)
    entries = raw.get("variants")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: no [[variants]]; name at least one")
    variants, seen = [], set()
    for k, entry in enumerate(entries):
        where = f"variants[{k}]"
        check_table(path, where, entry, _VARIANT_KEYS)
        name = entry.get("name")
        if not isinstance(name, str) or not _VARIANT_NAME.match(name):
            raise ConfigError(
                f"{path}: {where}.name must be 1-48 of a-z, 0-9, '_' and '-', got {name!r}"
            )
        if name in seen:
            raise ConfigError(f"{path}: {where}.name {name!r} is used twice")
        seen.add(name)
        fit = entry.get("fit")
        if fit is not None and fit != LEAVE_ONE_SCENARIO_OUT:
            raise ConfigError(
                f"{path}: {where}.fit must be {LEAVE_ONE_SCENARIO_OUT!r}, got {fit!r}"
            )
        given = entry.get("preset", [])
        given = [given] if isinstance(given, str) else given
        cfg = with_presets(base, given, path, f"{where}.preset", f"preset of variant {name!r}")
        presets = tuple(Path(p) for p in given)
        variants.append(
            Variant(
                name=name,
                cfg=cfg,
                presets=presets,
                fit=fit,
                in_sample=bool(entry.get("in_sample", False)),
                cites=str(entry.get("cites", "")),
            )
        )
    return Sweep(
        recipe=recipe,
        variants=tuple(variants),
        max_box_miss_pct=float(sweep.get("max_box_miss_pct", 5.0)),  # its range: check_table
        fit_limit=sweep.get("fit_limit"),
    )


def _check_loso(sweep: Sweep, scenarios: list[str], where: str) -> None:
    """A leave-one-scenario-out variant needs at least two scenarios (each fitted on the
    others): one ConfigError naming the recipe's first such variant otherwise."""
    for k, variant in enumerate(sweep.variants):
        if variant.fit == LEAVE_ONE_SCENARIO_OUT and len(scenarios) < 2:
            raise ConfigError(
                f"{sweep.recipe.source}: variants[{k}].fit = {LEAVE_ONE_SCENARIO_OUT!r} "
                f"(variant {variant.name!r}) fits each scenario's weights on the other "
                f"scenarios and needs at least 2; {where} {len(scenarios)}"
                f"{': ' + ', '.join(scenarios) if scenarios else ''}"
            )


def check_sweep_inputs(sweep: Sweep) -> list[str]:
    """What the sweep needs of its data, before any stage runs: the recipe's
    (:func:`~bayesbrt_cli.stages.pipeline.check_inputs`) and at least two scenarios for a
    leave-one-scenario-out variant. Returns the scenarios the replays cover."""
    scenarios = check_inputs(sweep.recipe)
    named = sweep.recipe.options["replay"].get("scenarios")
    _check_loso(sweep, scenarios, "replay.scenarios leaves" if named else "the data holds")
    return scenarios


def _scenarios_of(ingest_dir: Path) -> list[str]:

    source = current_generation(ingest_dir) or ingest_dir
    table = pq.read_table(source / "interactions.parquet", columns=["scenario"])
    return sorted(set(table.column("scenario").to_pylist()))


def _fitted_config(
    variant: Variant, ingest_dir: Path, train: list[str], folder: Path, fit_limit, progress, echo
) -> Config:
    """The variant's config with weights fitted (fit-reward) on the ``train`` scenarios,
    cached in ``folder`` under a key of the inputs."""

    from bayesbrt_cli.stages.fit_reward import fit_reward

    cfg = variant.cfg
    key = stage_key(
        "fit", fit.VERSION, fit_inputs(cfg), sorted(train), fit_limit, _stamp_of(ingest_dir)
    )
    weights_toml = folder / "weights.toml"
    if not stamp_ok(folder, key, ("weights.toml",)):
        fitted = fit_reward(
            ingest_dir,
            weights_toml,
            cfg,
            limit=fit_limit,
            progress=progress,
            scenarios=tuple(train),
        )
        echo(
            f"sweep: {variant.name}: weights fitted on {len(train)} scenario(s), "
            f"{fitted.n_train_windows} windows"
        )
        write_stamp(folder, key)
    weights = fit.read_weights(weights_toml)
    return dataclasses.replace(cfg, human=dataclasses.replace(cfg.human, weights=weights))


def fit_folder(out: Path, cfg: Config, scenario: str) -> Path:
    """Where the sweep keeps the weights fitted for ``scenario`` (on the others)."""
    return out / "fits" / stage_key(fit_inputs(cfg))[:16] / scenario


def _stamp_of(folder: Path) -> str | None:
    try:
        return json.loads((folder / ".stage.json").read_text()).get("key")
    except (OSError, ValueError):
        return None


def run_sweep(
    sweep: Sweep, progress: bool = True, echo: Callable[[str], None] = print
) -> SweepSummary:
    """Ingest once, build each distinct bank once, replay every variant (per scenario with
    its own fitted weights for a leave-one-scenario-out variant), then write the sweep's
    table (``sweep.parquet``, ``sweep.md``) and trade-off figure. Every step is stamped
    and resumes like ``run``. Returns a :class:`SweepSummary`: the output paths and the
    chosen default."""

    check_sweep_inputs(sweep)  # before any stage: a bad recipe writes nothing
    recipe, out = sweep.recipe, sweep.recipe.out
    r = dict(recipe.options["replay"])
    ingest_dir = out / "ingest"
    ingest_key = ingest_step(recipe, ingest_dir, progress, echo)
    scenarios = _scenarios_of(ingest_dir)
    if r.get("scenarios"):
        scenarios = [s for s in scenarios if s in set(r["scenarios"])]
    # scenarios whose files gave no interaction are known only now: before any bank
    _check_loso(sweep, scenarios, "the ingest found interactions in")
    banks: dict[str, tuple[Path, str]] = {}
    replays: dict[str, list[Path]] = {}
    for variant in sweep.variants:
        bank_hash = bank_config_hash(variant.cfg)
        if bank_hash not in banks:
            folder = out / "banks" / bank_hash[:16]
            banks[bank_hash] = (
                folder,
                bank_step(variant.cfg, folder, recipe.options["bank"], progress, echo),
            )
        bank_dir, bank_key = banks[bank_hash]
        dirs = {"ingest": ingest_dir, "bank": bank_dir}
        here = out / "variants" / variant.name
        if variant.fit is None:
            echo(f"sweep: variant {variant.name}")
            replay_step(
                variant.cfg, dirs, r, (ingest_key, bank_key), progress, echo, here / "replay"
            )
            replays[variant.name] = [here / "replay"]
            continue
        replays[variant.name] = []
        for scenario in scenarios:
            echo(
                f"sweep: variant {variant.name}, {scenario} (its weights from the other scenarios)"
            )
            train = [s for s in scenarios if s != scenario]
            cfg = _fitted_config(
                variant,
                ingest_dir,
                train,
                fit_folder(out, variant.cfg, scenario),
                sweep.fit_limit,
                progress,
                echo,
            )
            folder = here / "replay" / scenario
            replay_step(
                cfg,
                dirs,
                {**r, "scenarios": [scenario]},
                (ingest_key, bank_key),
                progress,
                echo,
                folder,
            )
            replays[variant.name].append(folder)
    return _write_sweep(sweep, replays, echo)


def _write_sweep(sweep: Sweep, replays: dict[str, list[Path]], echo) -> SweepSummary:
    import pandas as pd

    from bayesbrt_cli.formats.replay import read_replay
    from bayesbrt_cli.report.aggregate import (
        choose_default,
        findings_markdown,
        paper_findings,
        sweep_table,
    )
    from bayesbrt_cli.report.figures import tradeoff_figure

    out, cfg = sweep.recipe.out, sweep.recipe.cfg
    results = {
        name: pd.concat([read_replay(f)[1] for f in folders], ignore_index=True)
        for name, folders in replays.items()
    }
    table = sweep_table(
        results, cfg.report.bootstrap_samples, cfg.report.bootstrap_seed, cfg.report.confidence
    )
    eligible = {v.name: v.eligible for v in sweep.variants}
    chosen, reason = choose_default(table, eligible, sweep.max_box_miss_pct)
    parquet, md, fig_path = out / "sweep.parquet", out / "sweep.md", out / "tradeoff.png"
    write_atomic(parquet, lambda p: table.to_parquet(p, index=False))
    text = _sweep_markdown(sweep, table, chosen, reason)
    if chosen is not None:
        mine = table[table["variant"] == chosen].drop(columns="variant")
        text += (
            "\n".join(
                ["", f"## The paper's four findings for the chosen default ({chosen})", ""]
                + findings_markdown(paper_findings(mine))
            )
            + "\n"
        )
    write_atomic(md, lambda p: p.write_text(text))
    fig = tradeoff_figure(table, chosen)
    write_atomic(fig_path, lambda p: fig.savefig(p, format="png", dpi=130))
    echo(f"sweep: {md}, {parquet}, {fig_path}; default: {reason}")
    return SweepSummary(
        sweep_parquet=parquet,
        sweep_md=md,
        tradeoff_png=fig_path,
        chosen_variant=chosen,
        reason=reason,
    )


def _sweep_markdown(sweep: Sweep, table, chosen: str | None, reason: str) -> str:
    def ci(row, name: str) -> str:
        return format_interval(row[name], row[f"{name}_ci_lo"], row[f"{name}_ci_hi"])

    lines = [
        "# Sweep: human-model variants on the same interactions",
        "",
        "The rule, fixed before the run: among the variants with causal inputs, the map's "
        "route hypotheses and no in-sample weights, the one with the largest pooled paired over-conservatism "
        f"reduction against full whose pooled box-miss rate is at most "
        f"{sweep.max_box_miss_pct:g} % of steps.",
        "",
        f"**Chosen: {reason}.**" if chosen else f"**No variant chosen: {reason}.**",
        "",
        "| variant | causal controls | human's route | in-sample | follows |",
        "| --- | --- | --- | --- | --- |",
    ]
    for v in sweep.variants:
        route = "map hypotheses" if v.online else "recorded (upper bound)"
        lines.append(
            f"| {v.name} | {'yes' if v.causal else 'no (upper bound)'} | {route} "
            f"| {'yes' if v.in_sample else 'no'} | {v.cites or '-'} |"
        )
    lines += [
        "",
        "Per variant and scenario, the bayes monitor (brackets: 95 % bootstrap intervals "
        "over interactions; paired: over the steps both it and full replayed):",
        "",
        "| variant | scenario | interactions | paired vs full (pp) | box miss % | violation % "
        "| full violation % | over-conservatism % |",
        "| --- | --- | ---: | --- | --- | --- | --- | --- |",
    ]
    full = table[table["monitor"] == REFERENCE_MONITOR].set_index(["variant", "scenario"])
    for _, row in table[table["monitor"] == PROPOSED_MONITOR].iterrows():
        f = (
            full.loc[(row["variant"], row["scenario"])]
            if (row["variant"], row["scenario"]) in full.index
            else None
        )
        lines.append(
            f"| {row['variant']} | {row['scenario']} | {row['n_interactions']} "
            f"| {ci(row, 'paired_overconservatism_vs_full_pct')} | {ci(row, 'box_miss_pct')} "
            f"| {ci(row, 'violation_pct')} | {ci(f, 'violation_pct') if f is not None else 'n/a'} "
            f"| {ci(row, 'mean_overconservatism_pct')} |"
        )
    return "\n".join(lines) + "\n"
