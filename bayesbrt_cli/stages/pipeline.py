"""``bayesbrt run RECIPE``: ingest, build-bank, replay and report, chained.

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
    workers = 1                      # worker processes (n_jobs: its older name)

    [bank]
    workers = 1
    backend = "loky"                 # or "dask" (scheduler = "tcp://host:8786", optional)

    [replay]
    workers = 2
    limit = 200                      # interactions per scenario (optional)
    scenarios = []                   # optional
    backend = "loky"

    [report]
    html = true                      # also the browsable report OUT/report/html/ (optional)

The whole recipe is checked before any stage runs, and a bad one writes nothing: every
section, key and value (numbers within their ranges), the config and its presets, each
stage's options (backend, scheduler address, monitor names) when it is read
(:func:`load_recipe`), then what the data must hold (:func:`check_inputs`: the input
paths' recordings, the maps folder, the scenarios ``[replay] scenarios`` names); each
problem is one ConfigError naming the recipe and the key.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bayesbrt_cli import datasets
from bayesbrt_cli.config import (
    Bounds,
    Config,
    check_table,
    load_config,
    read_toml,
    with_presets,
)
from bayesbrt_cli.errors import BankError, ConfigError, UsageError
from bayesbrt_cli.formats.bank import (
    CALIBRATION_REVISION,
    SOLVER_REVISION,
    load_bank,
)
from bayesbrt_cli.formats.bank import VERSION as BANK_VERSION
from bayesbrt_cli.formats.files import write_atomic
from bayesbrt_cli.formats.keys import (
    bank_config_hash,
    ingest_config_hash,
    replay_config_hash,
    report_config_hash,
    stage_key,
)
from bayesbrt_cli.processes import check_backend
from bayesbrt_cli.vocab import PairRule, monitor_names

STAGES = ("ingest", "bank", "replay", "report")
# worker processes a recipe may ask for: the stages cap them by the work and the cores
_WORKERS = Bounds(1, 100_000, "processes", integer=True)
# a stage's worker count: `workers`, or its older name `n_jobs` (the same value)
WORKER_KEYS = ("workers", "n_jobs")
# the name each stage's options hold it under once read (what recipes named it before
# both were taken): the replay step's stage key hashes its options, so a recipe that
# renames the key keeps its stages current
STAGE_WORKER_KEY = {"ingest": "n_jobs", "bank": "workers", "replay": "n_jobs"}
RECIPE_KEYS: dict[str, dict[str, type | tuple[type, ...] | Bounds]] = {
    "pipeline": {"out": str, "config": str, "presets": list},
    "ingest": {
        "paths": list,
        "maps": str,
        "workers": _WORKERS,
        "n_jobs": _WORKERS,
        "one_per_pair": bool,
    },
    "bank": {"workers": _WORKERS, "n_jobs": _WORKERS, "backend": str, "scheduler": str},
    "replay": {
        "workers": _WORKERS,
        "n_jobs": _WORKERS,
        "limit": Bounds(1, 1_000_000_000, "interactions per scenario", integer=True),
        "scenarios": list,
        "backend": str,
        "scheduler": str,
        "monitors": list,
    },
    "report": {"html": bool},
}


def _strings(path: Path, where: str, values: list, allowed: tuple[str, ...] | None = None):
    """``values`` if it is a list of distinct strings (each one of ``allowed`` where
    given), else one ConfigError naming the recipe and ``where``."""
    bad = [v for v in values if not isinstance(v, str) or (allowed and v not in allowed)]
    if bad or len(set(values)) != len(values):
        known = f" from {', '.join(allowed)}" if allowed else ""
        raise ConfigError(f"{path}: {where} must be distinct names{known}, got {values!r}")
    return values


def one_worker_count(path: Path, section: str, opts: dict[str, Any]) -> None:
    """The section's worker count under :data:`STAGE_WORKER_KEY`'s name, in place, from
    ``workers`` or ``n_jobs`` (either; both only with the same value, else one
    ConfigError naming the recipe and the keys)."""
    given = {k: opts.pop(k) for k in WORKER_KEYS if k in opts}
    if len(set(given.values())) > 1:
        raise ConfigError(
            f"{path}: {section}.workers = {given['workers']} and {section}.n_jobs = "
            f"{given['n_jobs']}: n_jobs is the older name of workers; give one"
        )
    if given:
        opts[STAGE_WORKER_KEY[section]] = next(iter(given.values()))


def check_options(path: Path, options: dict[str, dict[str, Any]]) -> None:
    """The stages' options of a recipe (``[ingest]``, ``[bank]``, ``[replay]``), each as
    its stage would refuse it, before any stage runs: one ConfigError naming the recipe
    and the key (their types and numbers are :func:`check_table`'s). Each section's
    worker count is put under one name (:func:`one_worker_count`)."""
    for section in STAGE_WORKER_KEY:
        one_worker_count(path, section, options[section])
    _strings(path, "ingest.paths", options["ingest"].get("paths", []))
    for section in ("bank", "replay"):
        opts = options[section]
        try:
            check_backend(opts.get("backend", "loky"), opts.get("scheduler"))
        except UsageError as err:  # the stage's own rule, in the recipe's words
            text = str(err).replace("--backend", f"{section}.backend")
            text = text.replace("--scheduler", f"{section}.scheduler")
            raise ConfigError(f"{path}: {text}") from None
    replay = options["replay"]
    if "monitors" in replay:
        if not replay["monitors"]:
            raise ConfigError(f"{path}: replay.monitors must name at least one monitor")
        _strings(path, "replay.monitors", replay["monitors"], monitor_names())
    _strings(path, "replay.scenarios", replay.get("scenarios", []))


def data_scenarios(recipe: Recipe) -> list[str]:
    """The scenarios of the recordings the recipe's ``ingest.paths`` hold (as ingest
    names them), after checking that the paths hold recordings and that ``ingest.maps``
    is a folder: one ConfigError naming the recipe and the key otherwise."""
    data = datasets.layout(recipe.cfg.ingest.layout)
    try:
        files = datasets.discover_inputs(list(recipe.ingest_paths), layout=data)
    except UsageError as err:
        raise ConfigError(f"{recipe.source}: ingest.paths: {err}") from None
    if recipe.maps is not None and not recipe.maps.is_dir():
        raise ConfigError(
            f"{recipe.source}: ingest.maps = {str(recipe.maps)!r} is not a folder "
            f"(of <scenario>{data.map_suffix} files)"
        )
    return sorted({data.scenario(f) for f in files})


def check_inputs(recipe: Recipe) -> list[str]:
    """What the recipe needs of its data, before any stage runs (:func:`data_scenarios`)
    and every scenario ``[replay] scenarios`` names among them. Returns the scenarios the
    replay covers."""
    found = data_scenarios(recipe)
    wanted = recipe.options["replay"].get("scenarios") or []
    missing = [s for s in wanted if s not in found]
    if missing:
        raise ConfigError(
            f"{recipe.source}: replay.scenarios {missing!r} are not in the data "
            f"({', '.join(map(str, recipe.ingest_paths))} holds {', '.join(found)})"
        )
    return [s for s in found if s in set(wanted)] if wanted else found


@dataclass(frozen=True)
class Recipe:
    source: Path
    out: Path
    config_path: Path | None
    cfg: Config
    ingest_paths: tuple[Path, ...]
    maps: Path | None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)


def fill_path(value: str, data: Path | None, source: Path, key: str) -> Path:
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
        if section not in RECIPE_KEYS:
            raise ConfigError(
                f"{path}: unknown section [{section}] (known: {', '.join(RECIPE_KEYS)})"
            )
        check_table(path, section, values, RECIPE_KEYS[section], label=f"[{section}]")
    data = Path(data) if data is not None else None
    pipe = raw.get("pipeline", {})
    if out is None and "out" not in pipe:
        raise ConfigError(f"{path}: [pipeline] out is missing (or pass --out)")
    out_dir = Path(out) if out is not None else fill_path(pipe["out"], data, path, "pipeline.out")
    config_path = (
        fill_path(pipe["config"], data, path, "pipeline.config") if "config" in pipe else None
    )
    cfg = with_presets(load_config(config_path), pipe.get("presets", []), path, "pipeline.presets")
    ing = raw.get("ingest", {})
    if not ing.get("paths"):
        raise ConfigError(f"{path}: ingest.paths must name at least one file or folder")
    options = {s: dict(raw.get(s, {})) for s in STAGES}
    check_options(path, options)
    paths = tuple(fill_path(str(p), data, path, "ingest.paths") for p in ing["paths"])
    maps = fill_path(ing["maps"], data, path, "ingest.maps") if "maps" in ing else None
    return Recipe(
        source=path,
        out=out_dir,
        config_path=config_path,
        cfg=cfg,
        ingest_paths=paths,
        maps=maps,
        options=options,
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


def stamp_ok(folder: Path, key: str, outputs: tuple[str, ...]) -> bool:
    try:
        stamp = json.loads((folder / ".stage.json").read_text())
    except (OSError, ValueError):
        return False
    return stamp.get("key") == key and all((folder / o).exists() for o in outputs)


def _bank_readable(folder: Path) -> bool:
    """Whether the bank opens (its pieces share one identity, its files are whole): a
    stamped bank that does not (damaged, or written before identities) is built again,
    which reuses every entry that verifies."""

    try:
        _ = load_bank(folder).paper_oracle  # a sub-horizon bank's one-box bank too
    except BankError:
        return False
    return True


def write_stamp(folder: Path, key: str) -> None:
    write_atomic(folder / ".stage.json", lambda p: p.write_text(json.dumps({"key": key}) + "\n"))


@dataclass(frozen=True)
class PipelineSummary:
    """The output folders of :func:`run_pipeline` (``OUT/<stage>``), each current.

    Attributes:
        ingest_dir, bank_dir, replay_dir, report_dir: the stages' folders.
        report_html: ``report_dir/html/index.html`` when ``[report] html`` asked for the
            HTML report, else None.
    """

    ingest_dir: Path
    bank_dir: Path
    replay_dir: Path
    report_dir: Path
    report_html: Path | None = None

    def folder(self, stage: str) -> Path:
        """The folder of one of :data:`STAGES`."""
        return getattr(self, f"{stage}_dir")


def run_pipeline(
    recipe: Recipe, progress: bool = True, echo: Callable[[str], None] = print
) -> PipelineSummary:
    """Run the stages in order, skipping current ones, after checking the recipe's data
    (:func:`check_inputs`). Returns a :class:`PipelineSummary`: the output folders."""
    from bayesbrt_cli.stages.report import report

    check_inputs(recipe)
    cfg, opts, out = recipe.cfg, recipe.options, recipe.out
    dirs = {s: out / s for s in STAGES}
    ingest_key = ingest_step(recipe, dirs["ingest"], progress, echo)
    bank_key = bank_step(cfg, dirs["bank"], opts["bank"], progress, echo)
    replay_key = replay_step(
        cfg, dirs, opts["replay"], (ingest_key, bank_key), progress, echo, dirs["replay"]
    )
    html = bool(opts["report"].get("html", False))
    # the HTML pages are made from the same inputs: the key stays; a missing html/ reruns
    report_key = stage_key("report", replay_key, report_config_hash(cfg))
    expected = ("summary.parquet", "summary.md") + (("html/index.html",) if html else ())
    if stamp_ok(dirs["report"], report_key, expected):
        echo(f"run: report is current ({dirs['report']})")
    else:
        report(dirs["replay"], dirs["report"], cfg, progress=progress, html=html)
        write_stamp(dirs["report"], report_key)
    echo(f"run: summary {dirs['report'] / 'summary.md'}, figures in {dirs['report'] / 'figures'}")
    if html:
        echo(f"run: HTML report {dirs['report'] / 'html' / 'index.html'}")
    return PipelineSummary(
        ingest_dir=dirs["ingest"],
        bank_dir=dirs["bank"],
        replay_dir=dirs["replay"],
        report_dir=dirs["report"],
        report_html=dirs["report"] / "html" / "index.html" if html else None,
    )


def ingest_step(recipe: Recipe, folder: Path, progress: bool, echo) -> str:
    """Ingest the recipe's recordings into ``folder`` unless its stamp is current; the key."""
    from bayesbrt_cli.formats import ingest as ingest_format
    from bayesbrt_cli.stages.ingest import ingest

    cfg, opts = recipe.cfg, recipe.options["ingest"]
    data = datasets.layout(cfg.ingest.layout)
    # each key holds the stage's output format too: a new format makes the stage rerun
    key = stage_key(
        "ingest",
        ingest_format.VERSION,
        _fingerprint(recipe.ingest_paths, (data.recording_suffix,)),
        _fingerprint((recipe.maps,), (data.map_suffix,)) if recipe.maps else None,
        ingest_config_hash(cfg),
        opts.get("one_per_pair", False),
    )
    if stamp_ok(folder, key, ("interactions.parquet", "frames.parquet")):
        echo(f"run: ingest is current ({folder})")
        return key
    icfg = cfg
    if opts.get("one_per_pair"):
        icfg = dataclasses.replace(
            cfg, ingest=dataclasses.replace(cfg.ingest, pair_rule=PairRule.LOWER_ID_ROBOT)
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
    write_stamp(folder, key)
    return key


def bank_step(cfg: Config, folder: Path, opts: dict, progress: bool, echo) -> str:
    """Build the bank of ``cfg`` into ``folder`` unless its stamp is current; the key."""
    from bayesbrt_cli.stages.build_bank import build_bank

    key = stage_key(
        "bank", BANK_VERSION, SOLVER_REVISION, CALIBRATION_REVISION, bank_config_hash(cfg)
    )
    if stamp_ok(folder, key, ("manifest.json", "index.parquet")) and _bank_readable(folder):
        echo(f"run: bank is current ({folder})")
        return key
    summary = build_bank(
        cfg,
        folder,
        workers=opts.get("workers", 1),
        progress=progress,
        backend=opts.get("backend", "loky"),
        scheduler=opts.get("scheduler"),
    )
    echo(f"run: bank built, {summary.entries} BRTs, {summary.level_summary}")
    write_stamp(folder, key)
    return key


def replay_step(
    cfg: Config, dirs: dict, r: dict, keys: tuple, progress: bool, echo, folder: Path
) -> str:
    """Replay ``dirs["ingest"]`` on ``dirs["bank"]`` into ``folder`` with the replay
    options ``r`` unless its stamp is current; the key (``keys``: the inputs' keys)."""
    from bayesbrt_cli.formats.replay import VERSION as REPLAY_VERSION
    from bayesbrt_cli.stages.replay import replay

    key = stage_key("replay", REPLAY_VERSION, *keys, replay_config_hash(cfg), r)
    if stamp_ok(folder, key, ("results.parquet", "manifest.json")):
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
    write_stamp(folder, key)
    return key


# ---------------------------------------------------------------------------------------
# bayesbrt sweep: the dev set through a list of human-model variants
# ---------------------------------------------------------------------------------------
