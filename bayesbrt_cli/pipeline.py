"""``bayesbrt run PIPELINE.toml``: ingest, build-bank, replay and report, chained.

A recipe names the data, the method config and the outputs; every relative path in it is
relative to the current folder (run from the repository root). ``{data}`` in a path is
replaced by ``--data``. Each stage writes a stamp (``<out>/<stage>/.stage.json``) holding
the key of what it was run from: its inputs' fingerprints, the config sections it reads
and its options; a stage whose stamp matches and whose outputs exist is skipped. The
stages themselves also resume (ingest per file, the bank per entry, replay per shard), so
an interrupted run continues where it stopped.

Recipe layout::

    [pipeline]
    out = "out/demo"                 # stage outputs go to out/ingest, out/bank, ...
    config = "configs/demo.toml"     # the method config (optional: built-in defaults)
    presets = []                     # optional: overlays on it, in order (configs/presets/)

    [ingest]
    paths = ["data/sample/recorded_trackfiles"]
    maps = "data/sample/maps"        # optional
    n_jobs = 1

    [bank]
    workers = 1

    [replay]
    n_jobs = 2
    limit = 200                      # interactions per scenario (optional)
    scenarios = []                   # optional
    backend = "loky"

    [report]                         # no options yet
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bayesbrt_cli.config import Config, config_from_dict, load_config, read_toml
from bayesbrt_cli.errors import BankError, ConfigError
from bayesbrt_cli.files import write_atomic
from bayesbrt_cli.stats import format_interval

STAGES = ("ingest", "bank", "replay", "report")
_KEYS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "pipeline": {"out": str, "config": str, "presets": list},
    "ingest": {"paths": list, "maps": str, "n_jobs": int, "one_per_pair": bool},
    "bank": {"workers": int},
    "replay": {
        "n_jobs": int,
        "limit": int,
        "scenarios": list,
        "backend": str,
        "scheduler": str,
        "monitors": list,
    },
    "report": {},
}


@dataclass(frozen=True)
class Recipe:
    source: Path
    out: Path
    config_path: Path | None
    cfg: Config
    ingest_paths: tuple[Path, ...]
    maps: Path | None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)


def _fill(value: str, data: Path | None, source: Path, key: str) -> Path:
    if "{data}" in value:
        if data is None:
            raise ConfigError(f"{source}: {key} = {value!r} uses {{data}}; pass --data DIR")
        value = value.replace("{data}", str(data))
    return Path(value)


def load_recipe(path: str | Path, data: str | Path | None = None, out: str | Path | None = None):
    """Read and validate a recipe; unknown sections or keys are errors."""
    path = Path(path)
    raw = read_toml(path, "pipeline recipe")
    for section, values in raw.items():
        if section not in _KEYS:
            raise ConfigError(f"{path}: unknown section [{section}] (known: {', '.join(_KEYS)})")
        _check_table(path, section, values, _KEYS[section], label=f"[{section}]")
    data = Path(data) if data is not None else None
    pipe = raw.get("pipeline", {})
    if out is None and "out" not in pipe:
        raise ConfigError(f"{path}: [pipeline] out is missing (or pass --out)")
    out_dir = Path(out) if out is not None else _fill(pipe["out"], data, path, "pipeline.out")
    config_path = _fill(pipe["config"], data, path, "pipeline.config") if "config" in pipe else None
    cfg = _with_presets(load_config(config_path), pipe.get("presets", []), path, "pipeline.presets")
    ing = raw.get("ingest", {})
    if not ing.get("paths"):
        raise ConfigError(f"{path}: ingest.paths must name at least one file or folder")
    paths = tuple(_fill(str(p), data, path, "ingest.paths") for p in ing["paths"])
    maps = _fill(ing["maps"], data, path, "ingest.maps") if "maps" in ing else None
    return Recipe(
        source=path,
        out=out_dir,
        config_path=config_path,
        cfg=cfg,
        ingest_paths=paths,
        maps=maps,
        options={s: dict(raw.get(s, {})) for s in STAGES},
    )


def _fingerprint(paths: tuple[Path, ...], suffixes: tuple[str, ...]) -> list:
    """(path, size, mtime) of every input file under the paths: cheap change detection."""
    out = []
    for p in paths:
        files = sorted(f for f in p.rglob("*") if f.suffix in suffixes) if p.is_dir() else [p]
        for f in files:
            try:
                st = f.stat()
            except OSError:
                out.append([str(f), None, None])
                continue
            out.append([str(f), st.st_size, st.st_mtime_ns])
    return out


def _key(*parts: Any) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _stamp_ok(folder: Path, key: str, outputs: tuple[str, ...]) -> bool:
    try:
        stamp = json.loads((folder / ".stage.json").read_text())
    except (OSError, ValueError):
        return False
    return stamp.get("key") == key and all((folder / o).exists() for o in outputs)


def _bank_readable(folder: Path) -> bool:
    """Whether the bank opens (its pieces share one identity, its files are whole): a
    stamped bank that does not (damaged, or written before identities) is built again,
    which reuses every entry that verifies."""
    from bayesbrt_cli.bank import load_bank

    try:
        load_bank(folder)
    except BankError:
        return False
    return True


def _stamp(folder: Path, key: str) -> None:
    write_atomic(folder / ".stage.json", lambda p: p.write_text(json.dumps({"key": key}) + "\n"))


def run_pipeline(
    recipe: Recipe, progress: bool = True, echo: Callable[[str], None] = print
) -> dict:
    """Run the stages in order, skipping current ones. Returns the output folders."""
    from bayesbrt_cli.report.stage import report

    cfg, opts, out = recipe.cfg, recipe.options, recipe.out
    dirs = {s: out / s for s in STAGES}
    ingest_key = _ingest_stage(recipe, dirs["ingest"], progress, echo)
    bank_key = _bank_stage(cfg, dirs["bank"], opts["bank"], progress, echo)
    replay_key = _replay_stage(
        cfg, dirs, opts["replay"], (ingest_key, bank_key), progress, echo, dirs["replay"]
    )
    report_key = _key("report", replay_key, cfg.section_hash("report"))
    if _stamp_ok(dirs["report"], report_key, ("summary.parquet", "summary.md")):
        echo(f"run: report is current ({dirs['report']})")
    else:
        report(dirs["replay"], dirs["report"], cfg, progress=progress)
        _stamp(dirs["report"], report_key)
    echo(f"run: summary {dirs['report'] / 'summary.md'}, figures in {dirs['report'] / 'figures'}")
    return dirs


def _ingest_stage(recipe: Recipe, folder: Path, progress: bool, echo) -> str:
    """Ingest the recipe's recordings into ``folder`` unless its stamp is current; the key."""
    from bayesbrt_cli.ingest_format import SCHEMA_VERSION
    from bayesbrt_cli.interaction.ingest import ingest

    cfg, opts = recipe.cfg, recipe.options["ingest"]
    # each key holds the stage's output format too: a new format makes the stage rerun
    key = _key(
        "ingest",
        SCHEMA_VERSION,
        _fingerprint(recipe.ingest_paths, (".csv",)),
        _fingerprint((recipe.maps,), (".osm",)) if recipe.maps else None,
        cfg.section_hash("vehicle", "ingest"),
        opts.get("one_per_pair", False),
    )
    if _stamp_ok(folder, key, ("interactions.parquet", "frames.parquet")):
        echo(f"run: ingest is current ({folder})")
        return key
    icfg = cfg
    if opts.get("one_per_pair"):
        import dataclasses

        icfg = dataclasses.replace(
            cfg, ingest=dataclasses.replace(cfg.ingest, pair_rule="lower_id_robot")
        )
    summary = ingest(
        list(recipe.ingest_paths),
        folder,
        icfg,
        maps_dir=recipe.maps,
        n_jobs=opts.get("n_jobs", 1),
        progress=progress,
    )
    echo(f"run: ingest wrote {summary.report['totals']['interactions']} interactions")
    _stamp(folder, key)
    return key


def _bank_stage(cfg: Config, folder: Path, opts: dict, progress: bool, echo) -> str:
    """Build the bank of ``cfg`` into ``folder`` unless its stamp is current; the key."""
    from bayesbrt_cli.bank import (
        BANK_FORMAT,
        CALIBRATION_REVISION,
        SOLVER_REVISION,
        bank_config_hash,
        build_bank,
        level_summary,
    )

    key = _key("bank", BANK_FORMAT, SOLVER_REVISION, CALIBRATION_REVISION, bank_config_hash(cfg))
    if _stamp_ok(folder, key, ("manifest.json", "index.parquet")) and _bank_readable(folder):
        echo(f"run: bank is current ({folder})")
        return key
    manifest = build_bank(cfg, folder, workers=opts.get("workers", 1), progress=progress)
    echo(f"run: bank built, {manifest['entries']} BRTs, {level_summary(manifest)}")
    _stamp(folder, key)
    return key


def _replay_stage(
    cfg: Config, dirs: dict, r: dict, keys: tuple, progress: bool, echo, folder: Path
) -> str:
    """Replay ``dirs["ingest"]`` on ``dirs["bank"]`` into ``folder`` with the replay
    options ``r`` unless its stamp is current; the key (``keys``: the inputs' keys)."""
    from bayesbrt_cli.replay import REPLAY_FORMAT, replay, replay_config_hash

    key = _key("replay", REPLAY_FORMAT, *keys, replay_config_hash(cfg), r)
    if _stamp_ok(folder, key, ("results.parquet", "manifest.json")):
        echo(f"run: replay is current ({folder})")
        return key
    s = replay(
        dirs["ingest"],
        dirs["bank"],
        folder,
        cfg,
        monitors=tuple(r["monitors"]) if "monitors" in r else None,
        n_jobs=r.get("n_jobs", 1),
        backend=r.get("backend", "loky"),
        scheduler=r.get("scheduler"),
        limit=r.get("limit"),
        scenarios=tuple(r["scenarios"]) if r.get("scenarios") else None,
        progress=progress,
    )
    echo(
        f"run: replayed {s.n_replayed} of {s.n_interactions} interactions "
        f"({s.n_skipped} skipped) in {s.seconds:.0f} s"
    )
    _stamp(folder, key)
    return key


# ---------------------------------------------------------------------------------------
# bayesbrt sweep: the dev set through a list of human-model variants (issue 15)
# ---------------------------------------------------------------------------------------

LEAVE_ONE_SCENARIO_OUT = "leave_one_scenario_out"
_SWEEP_KEYS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "sweep": {
        "out": str,
        "config": str,
        "max_box_miss_pct": (int, float),
        "fit_limit": int,
    },
    "ingest": _KEYS["ingest"],
    "bank": _KEYS["bank"],
    "replay": _KEYS["replay"],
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
        return self.cfg.human.control_estimate == "causal"

    @property
    def online(self) -> bool:
        """The human's route from the map (hypotheses), not from its recorded future."""
        return self.cfg.human.route_source == "map"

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


def overlay(base: dict[str, Any], preset: dict[str, Any]) -> dict[str, Any]:
    """``base`` (a config's dict) with each of ``preset``'s sections' keys replacing it."""
    out = {k: dict(v) for k, v in base.items()}
    for section, values in preset.items():
        if not isinstance(values, dict):
            out[section] = values  # config_from_dict names the bad section
            continue
        out.setdefault(section, {}).update(values)
    return out


def _check_table(path: Path, where: str, values: Any, keys: dict, label: str | None = None) -> None:
    """One table of a recipe: a table (``label`` names it, else ``where``), only ``keys``,
    each of its type; one ConfigError naming the file and the key otherwise."""
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: {label or where} must be a table")
    for key, value in values.items():
        if key not in keys:
            raise ConfigError(
                f"{path}: unknown key {where}.{key} (known: {', '.join(keys) or 'none'})"
            )
        want = keys[key]
        if not isinstance(value, want) or (want is int and isinstance(value, bool)):
            name = getattr(want, "__name__", "number")
            raise ConfigError(f"{path}: {where}.{key} must be {name}, got {value!r}")


def _with_presets(
    cfg: Config, presets: list, path: Path, where: str, what: str = "preset"
) -> Config:
    """``cfg`` with each preset file's sections overlaid in order (:func:`overlay`); a
    preset that is not a file name, missing, unreadable or invalid is one ConfigError
    naming the recipe, ``where`` it is listed and the preset's own problem."""
    for preset in presets:
        if not isinstance(preset, str):
            raise ConfigError(f"{path}: {where} must be a file or a list of files, got {preset!r}")
        try:
            cfg = config_from_dict(overlay(cfg.to_dict(), read_toml(preset, what)), source=preset)
        except ConfigError as err:
            raise ConfigError(f"{path}: {where}: {err}") from None
    return cfg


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
        _check_table(path, section, values, _SWEEP_KEYS[section])
    sweep = raw.get("sweep", {})
    data_dir = Path(data) if data is not None else None
    if out is None and "out" not in sweep:
        raise ConfigError(f"{path}: [sweep] out is missing (or pass --out)")
    out_dir = Path(out) if out is not None else _fill(sweep["out"], data_dir, path, "sweep.out")
    config_path = (
        _fill(sweep["config"], data_dir, path, "sweep.config") if "config" in sweep else None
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
        ingest_paths=tuple(_fill(str(p), data_dir, path, "ingest.paths") for p in ing["paths"]),
        maps=_fill(ing["maps"], data_dir, path, "ingest.maps") if "maps" in ing else None,
        options={s: dict(raw.get(s, {})) for s in STAGES},
    )
    entries = raw.get("variants")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: no [[variants]]; name at least one")
    variants, seen = [], set()
    for k, entry in enumerate(entries):
        where = f"variants[{k}]"
        _check_table(path, where, entry, _VARIANT_KEYS)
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
        cfg = _with_presets(base, given, path, f"{where}.preset", f"preset of variant {name!r}")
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
    bound = float(sweep.get("max_box_miss_pct", 5.0))
    if not (0.0 <= bound <= 100.0):
        raise ConfigError(f"{path}: sweep.max_box_miss_pct must be in [0, 100], got {bound!r}")
    fit_limit = sweep.get("fit_limit")
    if fit_limit is not None and fit_limit < 1:
        raise ConfigError(f"{path}: sweep.fit_limit must be >= 1, got {fit_limit!r}")
    return Sweep(
        recipe=recipe, variants=tuple(variants), max_box_miss_pct=bound, fit_limit=fit_limit
    )


def _scenarios_of(ingest_dir: Path) -> list[str]:
    import pyarrow.parquet as pq

    from bayesbrt_cli.files import current_generation

    source = current_generation(ingest_dir) or ingest_dir
    table = pq.read_table(source / "interactions.parquet", columns=["scenario"])
    return sorted(set(table.column("scenario").to_pylist()))


def _fitted_config(
    variant: Variant, ingest_dir: Path, train: list[str], folder: Path, fit_limit, progress, echo
) -> Config:
    """The variant's config with weights fitted (fit-reward) on the ``train`` scenarios,
    cached in ``folder`` under a key of the inputs."""
    import dataclasses

    from bayesbrt_cli.fit_reward import FIT_FORMAT, fit_reward

    cfg = variant.cfg
    key = _key("fit", FIT_FORMAT, _fit_inputs(cfg), sorted(train), fit_limit, _stamp_of(ingest_dir))
    weights_toml = folder / "weights.toml"
    if not _stamp_ok(folder, key, ("weights.toml",)):
        report = fit_reward(
            ingest_dir,
            weights_toml,
            cfg,
            limit=fit_limit,
            progress=progress,
            scenarios=tuple(train),
        )
        echo(
            f"sweep: {variant.name}: weights fitted on {len(train)} scenario(s), "
            f"{report['n_train_windows']} windows"
        )
        _stamp(folder, key)
    human = read_toml(weights_toml, "fitted weights")["human"]
    return dataclasses.replace(
        cfg, human=dataclasses.replace(cfg.human, weights=tuple(human["weights"]))
    )


_BELIEF_ONLY = (
    "betas",
    "lambda_only_beta",
    "epsilon",
    "prune_rule",
    "cumulative_mass",
    "mixing",
    "mixing_weight",
)


def _fit_inputs(cfg: Config) -> dict:
    """What a reward fit depends on: the vehicle, ingest and human sections without the
    belief's settings (the fit scores windows at beta = 1), so variants that differ only in
    their belief share one fit."""
    human = {k: v for k, v in cfg.to_dict()["human"].items() if k not in _BELIEF_ONLY}
    return {"sections": cfg.section_hash("vehicle", "ingest"), "human": human}


def fit_folder(out: Path, cfg: Config, scenario: str) -> Path:
    """Where the sweep keeps the weights fitted for ``scenario`` (on the others)."""
    return out / "fits" / _key(_fit_inputs(cfg))[:16] / scenario


def _stamp_of(folder: Path) -> str | None:
    try:
        return json.loads((folder / ".stage.json").read_text()).get("key")
    except (OSError, ValueError):
        return None


def run_sweep(sweep: Sweep, progress: bool = True, echo: Callable[[str], None] = print) -> dict:
    """Ingest once, build each distinct bank once, replay every variant (per scenario with
    its own fitted weights for a leave-one-scenario-out variant), then write the sweep's
    table (``sweep.parquet``, ``sweep.md``) and trade-off figure. Every step is stamped
    and resumes like ``run``. Returns the output paths and the chosen default."""
    from bayesbrt_cli.bank import bank_config_hash

    recipe, out = sweep.recipe, sweep.recipe.out
    r = dict(recipe.options["replay"])
    ingest_dir = out / "ingest"
    ingest_key = _ingest_stage(recipe, ingest_dir, progress, echo)
    scenarios = _scenarios_of(ingest_dir)
    if r.get("scenarios"):
        scenarios = [s for s in scenarios if s in set(r["scenarios"])]
    banks: dict[str, tuple[Path, str]] = {}
    replays: dict[str, list[Path]] = {}
    for variant in sweep.variants:
        bank_hash = bank_config_hash(variant.cfg)
        if bank_hash not in banks:
            folder = out / "banks" / bank_hash[:16]
            banks[bank_hash] = (
                folder,
                _bank_stage(variant.cfg, folder, recipe.options["bank"], progress, echo),
            )
        bank_dir, bank_key = banks[bank_hash]
        dirs = {"ingest": ingest_dir, "bank": bank_dir}
        here = out / "variants" / variant.name
        if variant.fit is None:
            echo(f"sweep: variant {variant.name}")
            _replay_stage(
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
            _replay_stage(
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


def _write_sweep(sweep: Sweep, replays: dict[str, list[Path]], echo) -> dict:
    import pandas as pd

    from bayesbrt_cli.report.aggregate import choose_default, paper_findings, sweep_table
    from bayesbrt_cli.report.figures import tradeoff_figure
    from bayesbrt_cli.report.stage import findings_markdown, read_replay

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
    return {
        "table": parquet,
        "markdown": md,
        "figure": fig_path,
        "chosen": chosen,
        "reason": reason,
    }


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
    full = table[table["monitor"] == "full"].set_index(["variant", "scenario"])
    for _, row in table[table["monitor"] == "bayes"].iterrows():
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
