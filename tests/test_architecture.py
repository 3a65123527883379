"""House rules that keep the layers apart (DESIGN.md section 2, STYLE.md practice 9)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bayesbrt_cli"
# pure numerical modules: numpy (and jax) only, no pandas/pyarrow/matplotlib, no I/O stages
PURE = [
    PACKAGE / "interaction" / "kinematics.py",
    PACKAGE / "interaction" / "pairs.py",
    PACKAGE / "interaction" / "geometry.py",
    *sorted((PACKAGE / "reach").glob("*.py")),
    *sorted((PACKAGE / "human").glob("*.py")),
    PACKAGE / "figure_style.py",
    PACKAGE / "stats.py",
]
FORBIDDEN = {"pandas", "pyarrow", "matplotlib", "typer", "tqdm", "joblib"}


def _imports(path: Path, full: bool = False) -> set[str]:
    """Top-level packages a module imports (anywhere in it, functions included), or with
    ``full`` the whole dotted module names."""
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name if full else a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module if full else node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", PURE, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_the_numerical_core_imports_no_io_or_plotting_library(path: Path) -> None:
    assert not (_imports(path) & FORBIDDEN)


def test_only_the_cli_exits_the_process() -> None:
    for path in PACKAGE.rglob("*.py"):
        if path.name in ("cli.py", "__main__.py"):
            continue
        text = path.read_text()
        assert "sys.exit" not in text and "typer.Exit" not in text, path


def _private_imports(path: Path) -> list[str]:
    """``from bayesbrt_cli.x import _name`` and ``module._name`` for a bayesbrt module."""
    tree = ast.parse(path.read_text())
    modules: set[str] = set()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules.update(
                a.asname or a.name for a in node.names if a.name.startswith("bayesbrt_cli")
            )
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("bayesbrt_cli"):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    found.append(f"{path.name}:{node.lineno} imports {node.module}.{a.name}")
                target = PACKAGE.parent.joinpath(*f"{node.module}.{a.name}".split("."))
                if target.with_suffix(".py").exists() or target.is_dir():
                    modules.add(a.asname or a.name)  # a module imported by name
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            found.append(f"{path.name}:{node.lineno} uses {node.value.id}.{node.attr}")
    return found


def test_the_package_uses_none_of_its_private_names_across_modules() -> None:
    found = [hit for path in sorted(PACKAGE.rglob("*.py")) for hit in _private_imports(path)]
    assert not found, found


def test_tests_benchmarks_and_scripts_use_only_public_names() -> None:
    """What a test needs is part of the module's interface: it is public and documented."""
    root = PACKAGE.parent
    paths = [p for d in ("tests", "benchmarks", "scripts") for p in sorted((root / d).glob("*.py"))]
    found = [hit for path in paths for hit in _private_imports(path)]
    assert not found, found


def test_the_private_name_check_sees_both_forms(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from bayesbrt_cli.reach.query import _hidden\n"
        "from bayesbrt_cli import monitors\n"
        "monitors._trace\n"
    )
    assert len(_private_imports(probe)) == 2


# stage -> stage arrows that were removed (issue 17) and must not come back: a stage reads
# another stage's outputs through their format module (ingest_format, replay_format), the
# figures share figure_style, errors live in errors.py
NO_ARROWS = [
    ("fit_reward.py", "bayesbrt_cli.replay"),
    ("report/stage.py", "bayesbrt_cli.bank", "BankError"),
    ("pipeline.py", "bayesbrt_cli.bank", "BankError"),
    ("simulate/figures.py", "bayesbrt_cli.report"),
    ("simulate/stage.py", "bayesbrt_cli.report"),
    ("report/figures.py", "bayesbrt_cli.simulate"),
]


@pytest.mark.parametrize("arrow", NO_ARROWS, ids=lambda a: f"{a[0]}->{a[1]}")
def test_removed_arrows_between_stages_stay_removed(arrow) -> None:
    path, target, *names = arrow
    tree = ast.parse((PACKAGE / path).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            assert not any(a.name.startswith(target) for a in node.names), (path, target)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(target):
            imported = {a.name for a in node.names}
            assert names and not imported & set(names), (path, node.module, imported)


def test_the_cli_reads_no_file_itself() -> None:
    """The CLI parses options, calls a stage and prints its summary; a bank's manifest or a
    stage's outputs are read by their own module (bank.bank_config, ...)."""
    tree = ast.parse((PACKAGE / "cli.py").read_text())
    calls = {
        node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
    }
    assert not calls & {"read_text", "read_bytes", "open", "load", "loads"}, calls
