"""The command line by the conventions of Click and Typer tools: help texts shown as
written (square brackets kept), fixed choices listed and refused by Typer, one name for
the worker count (``--workers``/``-j``; ``--n-jobs`` and a recipe's ``n_jobs`` still
taken), the short options, every exit code in the top-level help, and worker counts
capped by the work."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

from bayesbrt_cli import errors
from bayesbrt_cli.cli import app
from bayesbrt_cli.errors import ConfigError, NothingUsableError
from bayesbrt_cli.stages.pipeline import load_recipe
from bayesbrt_cli.stages.sweep import load_sweep
from bayesbrt_cli.vocab import BACKENDS, HUMAN_KINDS, MONITORS, SCENES, SIM_MONITORS
from tests.conftest import TINY_CONFIG, one_error_line

COMMANDS = sorted(typer.main.get_command(app).commands)
WIDE = {"COLUMNS": "200"}  # one help row per line: the assertions read whole lines


def _invoke(*args: str, env: dict | None = None):
    return CliRunner().invoke(app, list(args), env={**WIDE, **(env or {})})


def _help(*command: str) -> str:
    result = _invoke(*command, "-h")
    assert result.exit_code == 0, result.output
    return result.output


def _flat(text: str) -> str:
    """The help's words, without the panels' borders."""
    return " ".join(text.replace("│", " ").split())


# --- help texts ---------------------------------------------------------------------------


def test_every_command_takes_h_for_help() -> None:
    assert {"ingest", "build-bank", "replay", "run", "simulate"} <= set(COMMANDS)
    assert "Commands" in _help()
    for command in COMMANDS:
        assert "Usage:" in _help(command), command


def test_square_brackets_in_help_texts_are_kept() -> None:
    assert "Overrides the recipe's [pipeline] out." in _flat(_help("run"))
    assert "Overrides the recipe's [sweep] out." in _flat(_help("sweep"))
    assert "(a [human] TOML section)" in _flat(_help("fit-reward"))


def test_no_help_shows_a_bool_metavar_and_flags_take_no_value() -> None:
    for command in ["", *COMMANDS]:
        text = _help(*([command] if command else []))
        assert "<bool>" not in text, command
    assert re.search(r"--quiet\s+-q\s+No progress bar", _help("replay"))


def test_every_exit_code_is_in_the_top_level_help() -> None:
    codes = sorted(getattr(errors, n) for n in dir(errors) if n.startswith("EXIT_"))
    assert codes == [0, 1, 2, 3, 130]
    listed = re.search(r"Exit codes: (.*?)\.", _flat(_help())).group(1)
    assert [int(c) for c in re.findall(r"(?:^|; )(\d+) ", listed)] == codes


def test_recipes_are_named_recipe_everywhere() -> None:
    for command in ("run", "sweep"):
        assert re.search(r"Usage: .* \{?RECIPE\}?", _help(command)), command
    assert re.search(r"--recipe\s+RECIPE", _help("simulate"))


def test_the_short_options_exist_where_their_long_ones_do() -> None:
    shorts = {"--out": "-o", "--config": "-c", "--workers": "-j", "--quiet": "-q"}
    command_group = typer.main.get_command(app)
    for name in COMMANDS:
        params = command_group.commands[name].params
        for param in params:
            for long, short in shorts.items():
                if long in param.opts:
                    assert short in param.opts, (name, long)
    assert "--install-completion" in _help()  # shell completion is on


# --- fixed choices ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("command", "option", "choices"),
    [
        ("replay", "--backend", BACKENDS),
        ("build-bank", "--backend", BACKENDS),
        ("simulate", "--scene", SCENES),
        ("simulate", "--human", HUMAN_KINDS),
    ],
)
def test_a_fixed_choice_lists_its_values_in_the_help(command, option, choices) -> None:
    row = next(line for line in _help(command).splitlines() if re.match(rf"\W*{option} ", line))
    assert f"<{'|'.join(choices)}>" in row, row


def test_the_monitors_option_lists_the_registered_monitors() -> None:
    assert ", ".join(MONITORS) in _flat(_help("replay"))
    assert ", ".join(SIM_MONITORS) in _flat(_help("simulate"))
    for command in ("replay", "simulate", "build-bank"):
        assert "<list[str]>" not in _help(command)


@pytest.mark.parametrize(
    "args",
    [
        ("replay", "i", "--bank", "b", "-o", "o", "--backend", "nope"),
        ("build-bank", "-c", "c.toml", "-o", "o", "--backend", "nope"),
        ("simulate", "--scene", "nope"),
        ("simulate", "--human", "nope"),
        ("replay", "i", "--bank", "b", "-o", "o", "--monitors", "full,nope"),
        ("simulate", "--monitors", "least_conservative", "--monitors", "nope"),
    ],
)
def test_a_bad_choice_is_typers_usage_error_in_one_line(args) -> None:
    result = _invoke(*args)
    assert result.exit_code == 2, result.output
    said = [line for line in result.output.splitlines() if "'nope'" in line]
    assert len(said) == 1 and "is not one of" in said[0], result.output
    assert "Traceback" not in result.output


def test_monitors_stay_comma_separated_or_repeated(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _stopped_stage(monkeypatch, "bayesbrt_cli.stages.replay", "replay")
    for given in (["--monitors", "full,bayes"], ["--monitors", "full", "--monitors", "bayes"]):
        result = _invoke("replay", "i", "--bank", "b", "-o", "o", "-c", str(TINY_CONFIG), *given)
        assert result.exit_code == 1, result.output
        assert seen.pop()["monitors"] == ("full", "bayes")


# --- one worker count ---------------------------------------------------------------------


def _stopped_stage(monkeypatch: pytest.MonkeyPatch, module: str, name: str) -> list[dict]:
    """Replace a stage function by one that records its keyword arguments and stops the
    command (exit 1) before any work."""
    seen: list[dict] = []

    def stage(*args, **kwargs):
        seen.append(kwargs)
        raise NothingUsableError("stopped before any work")

    monkeypatch.setattr(f"{module}.{name}", stage)
    return seen


STAGES = {
    "ingest": (("ingest", "in", "-o", "o"), "bayesbrt_cli.stages.ingest", "ingest", "n_jobs"),
    "build-bank": (
        ("build-bank", "-c", str(TINY_CONFIG), "-o", "b"),
        "bayesbrt_cli.stages.build_bank",
        "build_bank",
        "workers",
    ),
    "replay": (
        ("replay", "i", "--bank", "b", "-o", "o", "-c", str(TINY_CONFIG)),
        "bayesbrt_cli.stages.replay",
        "replay",
        "n_jobs",
    ),
    "simulate": (
        ("simulate", "--scene", "roundabout", "--human", "modeled", "-o", "s"),
        "bayesbrt_cli.stages.simulate",
        "simulate",
        "workers",
    ),
}


@pytest.mark.parametrize("command", sorted(STAGES))
def test_workers_j_and_the_hidden_n_jobs_are_one_option(
    command: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    args, module, function, keyword = STAGES[command]
    seen = _stopped_stage(monkeypatch, module, function)
    for given in (
        [],
        ["--workers", "3"],
        ["-j", "3"],
        ["--n-jobs", "3"],
        ["--workers", "3", "--n-jobs", "3"],
    ):
        result = _invoke(*args, *given)
        assert result.exit_code == 1, (given, result.output)
        assert seen.pop()[keyword] == (3 if given else 1), given
    text = _help(command)
    assert "--workers" in text and "-j" in text and "--n-jobs" not in text
    result = _invoke(*args, "--workers", "2", "--n-jobs", "3")
    assert result.exit_code == 2 and not seen
    assert "--workers 2 and --n-jobs 3" in one_error_line(result.output)


RUN_RECIPE = """[pipeline]
out = "o"
[ingest]
paths = ["x"]
{ingest}
[bank]
{bank}
[replay]
{replay}
"""


@pytest.mark.parametrize("key", ["workers", "n_jobs"])
def test_a_recipe_takes_workers_or_n_jobs_and_its_stage_keys_stay(key: str, tmp_path: Path) -> None:
    path = tmp_path / "r.toml"
    path.write_text(RUN_RECIPE.format(**{s: f"{key} = 2" for s in ("ingest", "bank", "replay")}))
    options = load_recipe(path).options
    # one name per section, the one its stage key has always hashed
    assert options["ingest"]["n_jobs"] == 2 and "workers" not in options["ingest"]
    assert options["bank"] == {"workers": 2}
    assert options["replay"] == {"n_jobs": 2}
    both = RUN_RECIPE.format(ingest="", bank="", replay="workers = 2\nn_jobs = 2")
    path.write_text(both)
    assert load_recipe(path).options["replay"] == {"n_jobs": 2}


@pytest.mark.parametrize("section", ["ingest", "bank", "replay"])
def test_a_recipe_with_two_different_worker_counts_is_refused(section: str, tmp_path: Path) -> None:
    path = tmp_path / "r.toml"
    lines = {s: "" for s in ("ingest", "bank", "replay")}
    lines[section] = "workers = 2\nn_jobs = 3"
    path.write_text(RUN_RECIPE.format(**lines))
    with pytest.raises(ConfigError) as err:
        load_recipe(path)
    assert str(path) in str(err.value)
    assert f"{section}.workers = 2 and {section}.n_jobs = 3" in str(err.value)


def test_a_sweep_recipe_takes_either_name_and_refuses_two_counts(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    text = '[sweep]\nout = "o"\n[ingest]\npaths = ["x"]\n[replay]\n{}\n[[variants]]\nname = "a"\n'
    path.write_text(text.format("workers = 2"))
    assert load_sweep(path).recipe.options["replay"] == {"n_jobs": 2}
    path.write_text(text.format("workers = 2\nn_jobs = 1"))
    with pytest.raises(ConfigError, match=r"replay\.workers = 2 and replay\.n_jobs = 1"):
        load_sweep(path)


def test_the_shipped_recipes_use_workers() -> None:
    repo = Path(__file__).resolve().parents[1]
    for recipe in sorted((repo / "pipelines").glob("*.toml")):
        assert not re.search(r"^n_jobs\s*=", recipe.read_text(), flags=re.M), recipe
    assert "--n-jobs" not in (repo / "Makefile").read_text()


# --- worker counts capped by the work -----------------------------------------------------


def test_replay_with_100000_workers_and_one_interaction_caps_the_pool_and_says_so(
    tmp_path: Path, good_csv: Path, tiny_bank_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.stages import replay as replay_module

    ingest = tmp_path / "ingest"
    made = _invoke("ingest", str(good_csv.parent), "-o", str(ingest), "-c", str(TINY_CONFIG), "-q")
    assert made.exit_code == 0, made.output
    capped_to: list[int] = []  # what replay's cap gave
    pools: list[int] = []  # the size of each worker pool replay started
    cap_workers, run_in_workers = replay_module.cap_workers, replay_module.run_in_workers

    def cap(*args, **kwargs):
        capped_to.append(cap_workers(*args, **kwargs))
        return capped_to[-1]

    def pool(calls, n_jobs, *args, **kwargs):
        pools.append(n_jobs)
        return run_in_workers(calls, n_jobs, *args, **kwargs)

    monkeypatch.setattr(replay_module, "cap_workers", cap)
    monkeypatch.setattr(replay_module, "run_in_workers", pool)
    result = _invoke(
        "replay", str(ingest), "--bank", str(tiny_bank_dir), "-o", str(tmp_path / "r"),
        "--workers", "100000", "--limit", "1", "-q",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert capped_to == [1] and pools == []  # one shard: run here, no worker process started
    capped = [line for line in result.output.splitlines() if "capped" in line]
    assert len(capped) == 1 and re.fullmatch(
        r"--workers 100000 capped to 1 \(\d+ cores?, 1 shard to run\)", capped[0]
    ), result.output
