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
]
FORBIDDEN = {"pandas", "pyarrow", "matplotlib", "typer", "tqdm", "joblib"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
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
