"""The ``bayesbrt`` command line: thin Typer commands over the stage functions.

Each command parses options, builds the frozen config once, calls one stage function and
maps typed errors (:mod:`bayesbrt_cli.errors`) to one message and a documented exit code:
0 success, 1 nothing usable, 2 usage or config error, 3 an output (or the summary on
standard output) could not be written, 130 interrupted (Ctrl-C or SIGTERM).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, TypeVar

import typer
import typer.core

from bayesbrt_cli import __version__
from bayesbrt_cli.errors import (
    EXIT_INTERRUPTED,
    EXIT_NOTHING_USABLE,
    EXIT_OK,
    EXIT_OUTPUT,
    EXIT_USAGE,
    BayesbrtError,
    UsageError,
)
from bayesbrt_cli.processes import check_backend, discard_stdout, in_dropping_context
from bayesbrt_cli.vocab import (
    MONITORS,
    PROPOSED_MONITOR,
    SIM_MONITORS,
    Backend,
    HumanKind,
    PairRule,
    SceneKind,
)

EXIT_CODES = (
    f"Exit codes: {EXIT_OK} success; {EXIT_NOTHING_USABLE} nothing usable; "
    f"{EXIT_USAGE} usage or config error; {EXIT_OUTPUT} an output could not be written; "
    f"{EXIT_INTERRUPTED} interrupted (Ctrl-C or SIGTERM; a rerun resumes)."
)

T = TypeVar("T")
MAX_MESSAGES = 20


INTERRUPTS = (signal.SIGINT, signal.SIGTERM)
REDELIVER_S = 0.05  # a signal that lands where it would be dropped comes again this later


def _interrupt(signum: int, frame) -> None:
    """Ctrl-C and SIGTERM: KeyboardInterrupt, except inside a garbage-collection callback,
    a ``__del__`` or the import system (where it would be printed and dropped, and the
    stage would go on to exit 0): there the signal is sent again a moment later."""
    if in_dropping_context(frame):
        _redeliver(signum)
        return
    raise KeyboardInterrupt


def _redeliver(signum: int) -> None:
    timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
    timer.daemon = True
    timer.start()


@contextlib.contextmanager
def _interrupts() -> Iterator[None]:
    """While a stage runs, SIGTERM (``kill``, a batch scheduler's or a container's stop)
    stops it as Ctrl-C does (:func:`_interrupt`): finished parts kept, a rerun resumes,
    exit 130. An interrupt Python still drops (a weakref callback) is not printed and is
    delivered again. Not off the main thread, nor for a signal that is ignored (a
    background job's SIGINT); the previous handlers are restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in INTERRUPTS}
    for signum, handler in previous.items():
        if handler is not signal.SIG_IGN:
            signal.signal(signum, _interrupt)
    hook = sys.unraisablehook

    def unraisable(info) -> None:
        if info.exc_type is KeyboardInterrupt:
            _redeliver(signal.SIGINT)
        else:
            hook(info)

    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        sys.unraisablehook = hook
        for signum, handler in previous.items():
            if handler is not signal.SIG_IGN:
                signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


def _run(fn: Callable[[], T]) -> T:
    """Call a stage; typed errors become one message on stderr and their exit code;
    Ctrl-C and SIGTERM exit 130."""
    try:
        with _interrupts():
            return fn()
    except BayesbrtError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(err.exit_code) from None
    except UnicodeEncodeError as err:
        if "surrogates" not in str(err):
            raise
        # a file or folder name with bytes that are not UTF-8 reached pyarrow or Parquet,
        # which take UTF-8 names only (the stages refuse such names where they take them)
        typer.echo(
            "error: a file or folder name given is not UTF-8 text (it has bytes that are "
            "not UTF-8); rename it",
            err=True,
        )
        raise typer.Exit(EXIT_USAGE) from None
    except KeyboardInterrupt:
        typer.echo("interrupted; finished parts are kept and a rerun resumes", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None


_stdout_failed: list[OSError] = []  # the first failed write of this command's summary


def _echo(text: str) -> None:
    """One line of a command's summary on standard output. A standard output that cannot
    take it (a full disk, a closed pipe) does not stop the command (its outputs are
    files); later lines are dropped and the command ends as :func:`_summary_written`
    says."""
    if _stdout_failed:
        return
    try:
        typer.echo(text)
    except OSError as err:
        _stdout_failed.append(err)
        discard_stdout()  # the exit's flush must not fail again


def _summary_written(*_results, **_params) -> None:
    """After a command that succeeded: where its summary could not be written, one message
    on stderr and exit 3 (the files it wrote are complete); exit 0 where the reader left
    early (``| head``)."""
    if not _stdout_failed:
        return
    err = _stdout_failed[0]
    if isinstance(err, BrokenPipeError):
        raise typer.Exit(EXIT_OK)
    typer.echo(
        f"error: standard output: cannot write the summary ({_os_problem(err)}); "
        "the files written are complete",
        err=True,
    )
    raise typer.Exit(EXIT_OUTPUT)


def _os_problem(err: OSError) -> str:
    from bayesbrt_cli.formats.files import describe_os_error

    return describe_os_error(err)


# --- the command line's conventions ---------------------------------------------------


def _help_text(text: str | None, markup: bool) -> str | None:
    """A help text as written: each paragraph's lines joined (the help reflows them to
    the terminal), and where the help is drawn with Rich markup, square brackets escaped
    (``[pipeline] out`` would otherwise be read as a markup tag and vanish)."""
    if not text:
        return text
    paragraphs = [" ".join(p.split()) for p in re.split(r"\n\s*\n", text.strip())]
    text = "\n\n".join(paragraphs)
    # Rich's own escape (rich.markup.escape), without importing Rich for every command
    return _MARKUP_TAG.sub(r"\1\1\\\2", text) if markup else text


# what Rich reads as a markup tag: "[" and a letter, "#", "/" or "@" up to the next "]"
# (with the backslashes before it, which are doubled so that they stay backslashes)
_MARKUP_TAG = re.compile(r"(\\*)(\[[a-z#/@][^[]*?])")


class _Conventions:
    """What every command and the group share: help texts shown as written
    (:func:`_help_text`), and flags (``--quiet``, ``--help``) without a value metavar."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        markup = typer.core.HAS_RICH and self.rich_markup_mode == "rich"
        self.help = _help_text(self.help, markup)
        for param in self.params:
            param.help = _help_text(getattr(param, "help", None), markup)

    def get_params(self, ctx):
        # every parameter the help draws, the ones added after __init__ (--help, the
        # completion options) included: a boolean flag takes no value, so no <bool>
        params = super().get_params(ctx)
        for param in params:
            if getattr(param, "is_flag", False) and param.metavar is None:
                param.metavar = ""
        return params


class _Command(_Conventions, typer.core.TyperCommand):
    pass


class _Group(_Conventions, typer.core.TyperGroup):
    pass


def _choice_value(value):
    """An Enum option's member as the plain string the stages take (a StrEnum's value)."""
    return None if value is None else str(value)


def _names_of(known: tuple[str, ...], option: str):
    """The callback of an option naming some of ``known`` (comma-separated or repeated):
    a name not among them is Typer's usage error (exit 2) listing them; the values pass
    on as given (the command reads them with :func:`_names`)."""

    def check(values: list[str] | None) -> list[str] | None:
        given = [v.strip() for item in values or () for v in item.split(",")]
        unknown = [v for v in given if v and v not in known]
        if unknown:
            raise typer.BadParameter(
                f"{', '.join(map(repr, unknown))} is not one of {', '.join(known)}",
                param_hint=f"'{option}'",
            )
        return values

    return check


def _one_worker_count(workers: int | None, n_jobs: int | None) -> int:
    """The worker count of ``--workers`` / ``-j`` or of its hidden older name ``--n-jobs``
    (the same option; 1 where neither is given). Both given and different: UsageError."""
    if workers is not None and n_jobs is not None and workers != n_jobs:
        raise UsageError(
            f"--workers {workers} and --n-jobs {n_jobs}: --n-jobs is the older name of "
            "--workers; give one"
        )
    return next((v for v in (workers, n_jobs) if v is not None), 1)


def _workers(workers: int | None, n_jobs: int | None) -> int:
    """:func:`_one_worker_count` as a command's first step (a conflict exits 2)."""
    return _run(lambda: _one_worker_count(workers, n_jobs))


def _older_workers_name():
    """The hidden ``--n-jobs``: the older name of ``--workers``, still taken."""
    return typer.Option("--n-jobs", hidden=True, help="The older name of --workers.")


WORKERS_CAP = "at most one per core and per {} (more are lowered, with a message); default 1"
MONITORS_HELP = "Monitors, comma-separated or repeated, from: {} (default: {})."
RECIPE = "RECIPE"  # the metavar of every recipe file (run, sweep, simulate --recipe)


app = typer.Typer(
    name="bayesbrt",
    help=(
        "Evaluate confidence-aware game-theoretic HJ safety monitors on INTERACTION recordings.\n\n"
        f"{EXIT_CODES}"
    ),
    cls=_Group,
    no_args_is_help=True,
    add_completion=True,
    context_settings={"help_option_names": ["-h", "--help"]},
    pretty_exceptions_enable=False,
    result_callback=_summary_written,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"bayesbrt {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """bayesbrt command line."""
    _stdout_failed.clear()


@app.command(cls=_Command)
def ingest(
    paths: Annotated[
        list[Path], typer.Argument(help="INTERACTION CSV files or folders (searched recursively).")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    maps: Annotated[
        Path | None, typer.Option("--maps", help="Folder of lanelet2 maps named <scenario>.osm.")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Method config (TOML).")
    ] = None,
    one_per_pair: Annotated[
        bool,
        typer.Option(
            "--one-per-pair",
            help="Keep one role assignment per pair: the car with the lower track id is the robot.",
        ),
    ] = False,
    n_jobs: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            help="Files read in parallel processes, "
            + WORKERS_CAP.format("file")
            + "; -k: all cores but k - 1.",
        ),
    ] = None,
    n_jobs_older: Annotated[int | None, _older_workers_name()] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Turn recordings into pairwise robot/human interactions (Parquet)."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.stages.ingest import ingest as run_ingest

    n_jobs = _workers(n_jobs, n_jobs_older)
    cfg = _run(lambda: load_config(config))
    if one_per_pair:
        cfg = dataclasses.replace(
            cfg, ingest=dataclasses.replace(cfg.ingest, pair_rule=PairRule.LOWER_ID_ROBOT)
        )
    summary = _run(
        lambda: run_ingest(paths, out, cfg, maps_dir=maps, n_jobs=n_jobs, progress=not quiet)
    )
    for message in summary.messages[:MAX_MESSAGES]:
        typer.echo(message, err=True)
    if len(summary.messages) > MAX_MESSAGES:
        typer.echo(
            f"... {len(summary.messages) - MAX_MESSAGES} more in ingest_report.json", err=True
        )
    t = summary.report["totals"]
    classes = ", ".join(f"{k} {v}" for k, v in sorted(summary.report["path_classes"].items()))
    _echo(
        f"ingest: {t['files']} file(s) ({t.get('files_rejected', 0)} rejected, "
        f"{t.get('files_not_paired', 0)} not paired), {t['rows_read']} rows read, "
        f"{t['rows_kept']} kept, {t['rows_rejected']} rejected; {t['tracks_kept']} tracks; "
        f"{t['interactions']} interactions"
        + (f" ({classes})" if classes else "")
        + (
            f"; maps: {t['map_rows_on_lanelet']} of {t['map_rows_tested']} moving rows "
            f"tested on a lanelet ({t['files_with_map']} file(s) with a map)"
            if t.get("files_with_map")
            else ""
        )
        + (f"; {t['warnings']} warning(s)" if t.get("warnings") else "")
    )
    _echo(
        f"wrote {out / 'interactions.parquet'}, frames.parquet, reference_paths.parquet, route_hypotheses.parquet, ingest_report.json"
    )
    if t["interactions"] == 0:
        typer.echo("warning: no interaction met the pair thresholds", err=True)


@app.command("build-bank", cls=_Command)
def build_bank(
    config: Annotated[
        Path, typer.Option("--config", "-c", help="Method config (TOML), e.g. configs/demo.toml.")
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Bank folder (created; a rerun resumes).")
    ],
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            help="Processes solving batches in parallel (a local Dask cluster's size), "
            + WORKERS_CAP.format("stored entry")
            + ".",
        ),
    ] = None,
    n_jobs_older: Annotated[int | None, _older_workers_name()] = None,
    backend: Annotated[
        Backend,
        typer.Option(
            "--backend",
            help="loky: processes on this machine; dask: a Dask cluster.",
            callback=_choice_value,
        ),
    ] = Backend.LOKY,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Dask scheduler address (tcp://host:8786); the batches are solved there and "
            "written here. Without it, --backend dask starts a local cluster.",
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Precompute the bank of 5-D BRTs (backward reachable tubes), one per box of human
    control bounds."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.processes import HELPER_THREAD
    from bayesbrt_cli.stages.build_bank import build_bank as run_build

    workers = _workers(workers, n_jobs_older)
    _run(lambda: check_backend(backend, scheduler))  # before the config and any work
    cfg = _run(lambda: load_config(config))
    try:
        summary = _run(
            lambda: run_build(
                cfg,
                out,
                workers=workers,
                progress=not quiet,
                backend=backend,
                scheduler=scheduler,
            )
        )
    except typer.Exit as stop:
        import threading

        if (
            stop.exit_code == 130
            and workers == 1  # (worker processes need the normal exit's clean-up)
            and backend == Backend.LOKY
            and any(t.name == HELPER_THREAD and t.is_alive() for t in threading.enumerate())
        ):  # Ctrl-C while XLA compiles on the solver thread: a normal exit would wait for
            # it (seconds); every finished entry is on disk already (atomic writes)
            import os

            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        raise
    for message in summary.messages[:MAX_MESSAGES]:
        typer.echo(f"  {message}", err=True)
    if len(summary.messages) > MAX_MESSAGES:
        typer.echo(f"  ... {len(summary.messages) - MAX_MESSAGES} more in manifest.json", err=True)
    mono = summary.monotonicity
    _echo(
        f"build-bank: {summary.entries} BRTs on a {'x'.join(map(str, summary.grid_shape))} grid "
        f"({summary.entries_reused} reused, {summary.entries_rebuilt} "
        f"rebuilt), {summary.seconds_per_entry_mean:.2f} s "
        f"per BRT; monotonicity {'ok' if mono['ok'] else 'VIOLATED'} ({mono['pairs_checked']} pairs, "
        f"{mono['nesting_violations']} nesting violations, max value increase {mono['max_value_increase']:.3g})"
    )
    _echo(
        f"  storage: {summary.storage}, {summary.entries_stored} entries on disk"
        + (
            f" ({summary.entries_mirrored} more read as mirror images)"
            if summary.entries_mirrored
            else ""
        )
        + f", {summary.bytes_on_disk / 2**20:.1f} MiB"
    )
    closure = summary.closure
    if closure.get("points_lowered"):
        _echo(
            f"  monotone closure: {closure['entries_lowered']} wider entries lowered to their "
            f"narrower ones at {closure['points_lowered']} points ({closure['nesting_violations_fixed']} "
            f"nesting violations of the scheme fixed, largest lowering {closure['max_lowering']:.3g})"
        )
    for acc in summary.calibration_entries:
        field = acc.get("level_field")
        _echo(
            f"  entry {acc['entry']} vs reference: sign agreement {acc['sign_agreement']:.4f}, volume error "
            f"{acc['volume_error']:+.1%}, false-safe share {acc['false_safe_share']:.1%}; delta {acc['delta']:.3g} "
            f"over-approximates by {acc['over_approximation']:+.1%}"
            + (
                f", the level field by {field['over_approximation']:+.1%} "
                f"(coverage {field['coverage']:.2%})"
                if field
                else ""
            )
        )
    _echo(f"{summary.level_summary}; wrote {out / 'manifest.json'}")


@app.command("bank-info", cls=_Command)
def bank_info(
    bank: Annotated[Path, typer.Argument(help="Bank folder.")],
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            help="Draw a (px, py) slice to this file (.png, .pdf, .svg...; a missing parent "
            "folder is created).",
        ),
    ] = None,
    entry: Annotated[
        int | None,
        typer.Option("--entry", help="Entry drawn beside the full box (default: the last)."),
    ] = None,
    psi: Annotated[
        float | None, typer.Option("--psi", help="Slice: relative heading, rad (default 0).")
    ] = None,
    v_r: Annotated[
        float | None, typer.Option("--v-r", help="Slice: robot speed, m/s (default 6).")
    ] = None,
    v_h: Annotated[
        float | None, typer.Option("--v-h", help="Slice: human speed, m/s (default 6).")
    ] = None,
    verify: Annotated[
        bool,
        typer.Option(
            "--verify/--no-verify",
            help="Read every entry and the level field: checksums, shapes, dtypes, finite "
            "values (about a second per GB). --no-verify still checks every piece's bank "
            "identity, sidecar and header.",
        ),
    ] = True,
) -> None:
    """Print a bank's manifest once the bank verifies; optionally draw a slice (full box vs
    a chosen entry). A damaged bank exits 1 with the file and what is wrong; a bad slice
    option exits 2 before the bank is read; a figure that cannot be written exits 3."""
    import json as _json

    from bayesbrt_cli.stages.bank_info import bank_info as run_bank_info
    from bayesbrt_cli.stages.bank_info import draw_slice

    info = _run(lambda: run_bank_info(bank, plot, entry, psi, v_r, v_h, verify))
    _echo(_json.dumps(info.manifest, indent=2))
    checked = info.verified
    typer.echo(
        f"verified: {checked['entries_verified']} stored entries (checksums, shapes, dtypes, "
        f"finite values){' and the level field' if checked['level_field'] else ''}"
        if checked
        else "checked: bank identity, sidecars and headers of every entry (--no-verify: "
        "checksums not read)",
        err=True,
    )
    if info.slice is not None:
        written = _run(lambda: draw_slice(info))
        typer.echo(f"wrote {written}", err=True)


def _check_bank_folder(bank: Path) -> None:
    """InputError (exit 1) where ``bank`` is another stage's output folder
    (:func:`~bayesbrt_cli.formats.bank.check_bank_folder`)."""
    from bayesbrt_cli.formats.bank import check_bank_folder

    check_bank_folder(bank)


def _replay_config(config: Path | None, bank: Path):
    """The method config: --config, or the bank's own vehicle and reach sections."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.formats.bank import bank_config

    return load_config(config) if config is not None else bank_config(bank)


def _names(values: list[str] | None, option: str) -> tuple[str, ...] | None:
    """The names an option lists (comma-separated or repeated); None where it is not
    given (the default). Given but naming nothing (``--monitors ''``) or naming one twice
    (which would replay a monitor twice) is a UsageError: neither may pass for the default."""
    if not values:
        return None
    names = [v.strip() for item in values for v in item.split(",") if v.strip()]
    if not names:
        raise UsageError(
            f"{option} {', '.join(map(repr, values))} names nothing; "
            "leave the option out for the default"
        )
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"{option} names {', '.join(twice)} more than once")
    return tuple(names)


@app.command(cls=_Command)
def replay(
    interactions: Annotated[Path, typer.Argument(help="Ingest output folder.")],
    bank: Annotated[Path, typer.Option("--bank", help="Bank folder (build-bank).")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Replay folder (created; a rerun resumes).")
    ],
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Method config (TOML); default: the bank's own config."
        ),
    ] = None,
    monitors: Annotated[
        list[str] | None,
        typer.Option(
            "--monitors",
            metavar="NAME[,NAME...]",
            help=MONITORS_HELP.format(", ".join(MONITORS), "the config's replay.monitors"),
            callback=_names_of(MONITORS, "--monitors"),
        ),
    ] = None,
    n_jobs: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            help="Worker processes, " + WORKERS_CAP.format("shard to run") + ".",
        ),
    ] = None,
    n_jobs_older: Annotated[int | None, _older_workers_name()] = None,
    backend: Annotated[
        Backend,
        typer.Option(
            "--backend",
            help="loky: processes on this machine; dask: a Dask cluster.",
            callback=_choice_value,
        ),
    ] = Backend.LOKY,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Dask scheduler address (default: a local cluster)."),
    ] = None,
    limit: Annotated[
        int | None, typer.Option("--limit", help="At most this many interactions per scenario.")
    ] = None,
    scenarios: Annotated[
        list[str] | None,
        typer.Option(
            "--scenarios",
            metavar="NAME[,NAME...]",
            help="Only these scenarios, comma-separated or repeated.",
        ),
    ] = None,
    level: Annotated[
        float | None,
        typer.Option(
            "--level",
            help="A constant BRT level: {V <= level}; default the bank's calibrated level "
            "(its level field, or its scalar delta); 0 gives the raw set.",
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Replay interactions through every monitor: per-step records and per-interaction results."""
    from bayesbrt_cli.stages.replay import replay as run_replay

    n_jobs = _workers(n_jobs, n_jobs_older)
    _run(lambda: check_backend(backend, scheduler))  # before the config and any work
    _run(lambda: _check_bank_folder(bank))
    cfg = _run(lambda: _replay_config(config, bank))
    s = _run(
        lambda: run_replay(
            interactions,
            bank,
            out,
            cfg,
            monitors=_names(monitors, "--monitors"),
            n_jobs=n_jobs,
            backend=backend,
            scheduler=scheduler,
            limit=limit,
            scenarios=_names(scenarios, "--scenarios"),
            level=level,
            progress=not quiet,
        )
    )
    viol = ", ".join(f"{m} {v}" for m, v in s.violations.items())
    _echo(
        f"replay: {s.n_replayed} of {s.n_interactions} interactions replayed, {s.n_skipped} skipped "
        f"(reasons in skipped.parquet); {s.n_shards} shard(s), {s.n_shards_reused} reused; "
        f"violated: {viol}; {s.seconds:.1f} s"
    )
    _echo(f"wrote {out / 'results.parquet'}, steps/, manifest.json")


@app.command(cls=_Command)
def report(
    replay_dir: Annotated[Path, typer.Argument(help="Replay output folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Report folder.")],
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Method config (TOML); default: the replay's own config."
        ),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    html: Annotated[
        bool,
        typer.Option(
            "--html",
            help="Also write OUT/html/: index.html and a page per interaction (static files).",
        ),
    ] = False,
) -> None:
    """Aggregate replay results: summary.parquet, summary.md and figures."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.stages.report import report as run_report

    cfg = _run(lambda: load_config(config)) if config is not None else None
    result = _run(lambda: run_report(replay_dir, out, cfg, progress=not quiet, html=html))
    _echo(f"report: wrote {out / 'summary.md'}, summary.parquet, figures in {out / 'figures'}")
    if html:
        _echo(f"report: HTML report {out / 'html' / 'index.html'}")
    for monitor, values in result.headline.items():  # one readable line per monitor
        cells = (  # + 0.0: no "-0"
            f"{k} {v + 0.0:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in values.items()
        )
        _echo(f"  {monitor}: {', '.join(cells)}")


@app.command(cls=_Command)
def run(
    pipeline: Annotated[
        Path,
        typer.Argument(metavar=RECIPE, help="Pipeline recipe (TOML), e.g. pipelines/demo.toml."),
    ],
    data: Annotated[
        Path | None, typer.Option("--data", help="Fills {data} in the recipe's paths.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Overrides the recipe's [pipeline] out.")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
) -> None:
    """Run a pipeline recipe: ingest, build-bank, replay, report; current stages are skipped."""
    from bayesbrt_cli.stages.pipeline import load_recipe, run_pipeline

    recipe = _run(lambda: load_recipe(pipeline, data=data, out=out))
    _run(lambda: run_pipeline(recipe, progress=not quiet, echo=_echo))


@app.command(cls=_Command)
def sweep(
    recipe: Annotated[
        Path,
        typer.Argument(metavar=RECIPE, help="Sweep recipe (TOML), e.g. pipelines/sweep_dev.toml."),
    ],
    data: Annotated[
        Path | None, typer.Option("--data", help="Fills {data} in the recipe's paths.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Overrides the recipe's [sweep] out.")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
) -> None:
    """Run a sweep recipe: replay the same interactions through a list of human-model
    variants (shared ingest and banks, each step resumable); write one table, the
    trade-off figure and the default chosen by the rule stated in the table."""
    from bayesbrt_cli.stages.sweep import load_sweep, run_sweep

    plan = _run(lambda: load_sweep(recipe, data=data, out=out))
    _run(lambda: run_sweep(plan, progress=not quiet, echo=_echo))


@app.command(cls=_Command)
def simulate(
    scene: Annotated[
        SceneKind | None,
        typer.Option("--scene", help="The simulated scene.", callback=_choice_value),
    ] = None,
    human: Annotated[
        HumanKind | None,
        typer.Option(
            "--human",
            help="The simulated human: modeled (the monitors' model), noisy or unmodeled.",
            callback=_choice_value,
        ),
    ] = None,
    monitors: Annotated[
        list[str] | None,
        typer.Option(
            "--monitors",
            metavar="NAME[,NAME...]",
            help=MONITORS_HELP.format(", ".join(SIM_MONITORS), "full,bayes"),
            callback=_names_of(SIM_MONITORS, "--monitors"),
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output folder (a rerun resumes).")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Method config (TOML).")
    ] = None,
    bank: Annotated[
        Path | None,
        typer.Option(
            "--bank",
            help="Bank folder built under the config (default: OUT/bank; built if absent, only under --config).",
        ),
    ] = None,
    n: Annotated[
        int | None,
        typer.Option("--n", help="Interactions per monitor (default simulation.interactions)."),
    ] = None,
    recipe: Annotated[
        Path | None,
        typer.Option(
            "--recipe",
            metavar=RECIPE,
            help="Run a whole study recipe (pipelines/simulation.toml): Tables I-III.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            help="Processes sharing each row's initial conditions, "
            + WORKERS_CAP.format("interaction")
            + ".",
        ),
    ] = None,
    n_jobs_older: Annotated[int | None, _older_workers_name()] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Closed-loop simulated study: a planning robot, a simulated human, a monitor's safety filter."""
    from bayesbrt_cli.errors import UsageError
    from bayesbrt_cli.stages.simulate import run_study
    from bayesbrt_cli.stages.simulate import simulate as run_simulate

    workers = _workers(workers, n_jobs_older)
    if recipe is not None:

        def refuse_ignored() -> None:
            # a recipe names its own rows, config and bank: these options would be ignored
            given = (
                ("--scene", scene),
                ("--human", human),
                ("--monitors", monitors),
                ("--config", config),
                ("--bank", bank),
                ("--n", n),
            )
            ignored = [name for name, v in given if v is not None]
            if ignored:
                raise UsageError(
                    f"{', '.join(ignored)} with --recipe: the recipe names its rows, config, "
                    "bank and interactions (only --out and --workers apply)"
                )

        _run(refuse_ignored)
        result = _run(lambda: run_study(recipe, out=out, progress=not quiet, workers=workers))
        for text in result.tables_markdown:
            _echo(text)
        return

    def one():
        missing = [
            name
            for name, v in (("--scene", scene), ("--human", human), ("--out", out))
            if v is None
        ]
        if missing:
            raise UsageError(f"simulate needs {', '.join(missing)} (or --recipe)")
        if bank is not None:
            _check_bank_folder(bank)
        from bayesbrt_cli.config import load_config

        cfg = load_config(config)
        return run_simulate(
            scene,
            human,
            _names(monitors, "--monitors"),
            out,
            cfg,
            bank_dir=bank,
            n=n,
            progress=not quiet,
            workers=workers,
            config_given=config is not None,
        )

    summary = _run(one)
    for r in summary.rows:
        if r["monitor"] == PROPOSED_MONITOR:
            rip = ""
        elif not r["rip_pairs"]:  # RIP pairs a row with the bayes row of the same conditions
            rip = f", RIP({r['monitor']}) n/a (no bayes row to pair with)"
        else:
            rip = (
                f", RIP({r['monitor']}) {r['rip_mean_pct']:.2f} % "
                f"[{r['rip_lo_pct']:.2f}, {r['rip_hi_pct']:.2f}]"
            )
        _echo(
            f"simulate {r['scene']}/{r['human']}/{r['monitor']}: {r['interactions']} interactions, "
            f"CR {r['cr_pct']:.0f} % [{r['cr_lo_pct']:.0f}, {r['cr_hi_pct']:.0f}], "
            f"SOR {r['sor_pct']:.1f} % [{r['sor_lo_pct']:.1f}, {r['sor_hi_pct']:.1f}]{rip}"
        )
    _echo(f"wrote {out / 'summary.md'}, summary.parquet, rows/, steps/, figures/")


@app.command("fit-reward", cls=_Command)
def fit_reward(
    interactions: Annotated[Path, typer.Argument(help="Ingest output folder.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Weights file to write (a [human] TOML section).")
    ],
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Method config (TOML).")
    ] = None,
    holdout: Annotated[
        float, typer.Option("--holdout", help="Share of car pairs held out, in (0, 1).")
    ] = 0.2,
    limit: Annotated[
        int | None, typer.Option("--limit", help="At most this many car pairs per scenario.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Orders the pairs for the split.")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Learn the human's reward weights (max-entropy IRL); held-out log-likelihoods."""
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.stages.fit_reward import fit_reward as run_fit

    def one():
        cfg = load_config(config)
        return run_fit(
            interactions,
            out,
            cfg,
            holdout_fraction=holdout,
            seed=seed,
            limit=limit,
            progress=not quiet,
        )

    r = _run(one)
    held = r.heldout
    _echo(
        f"fit-reward: {r.n_train_windows} training / {r.n_holdout_windows} held-out windows "
        f"({r.n_train_interactions} / {r.n_holdout_interactions} interactions); "
        f"held-out mean log-likelihood per window: fitted {held.fitted:.4f}, "
        f"configured {held.default:.4f} (beta 1), {held.default_best_beta:.4f} "
        f"(best beta {r.best_beta:.3g}), uniform {held.uniform:.4f}"
    )
    weights = ", ".join(f"{f} {w:.4g}" for f, w in zip(r.features, r.fitted_weights, strict=True))
    _echo(f"fitted weights: {weights}")
    _echo(f"wrote {r.weights_toml} and {r.report_json}")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except BrokenPipeError:  # `bayesbrt ... | head`
        sys.exit(EXIT_OK)
    except (MemoryError, ImportError) as err:
        # a process memory limit (ulimit -v, a batch job's) too small to load the libraries
        # or to hold the data: nothing new was published (the outputs switch at the end)
        text = str(err)
        if isinstance(err, ImportError) and not (
            "failed to map segment" in text or "cannot allocate memory" in text.lower()
        ):
            raise
        typer.echo(
            "error: out of memory (the process's memory limit is too small; "
            f"{type(err).__name__}: {text[:200] or 'no detail'}); the previous outputs are kept",
            err=True,
        )
        sys.exit(EXIT_NOTHING_USABLE)
    except OSError as err:  # one no stage named (e.g. --help into a full disk)
        from bayesbrt_cli.formats.files import describe_os_error

        where = f"{err.filename}: " if err.filename else ""
        typer.echo(f"error: {where}{describe_os_error(err)}", err=True)
        sys.exit(EXIT_OUTPUT if err.errno in _WRITE_ERRNOS else EXIT_USAGE)


# errors only a write gives: an output (exit 3), never a bad option
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}


if __name__ == "__main__":
    main()
