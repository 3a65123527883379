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
    PACKAGE / "vocab.py",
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
        "from bayesbrt_cli.human import monitors\n"
        "monitors._trace\n"
    )
    assert len(_private_imports(probe)) == 2


def _package_imports(path: Path) -> set[str]:
    """The bayesbrt_cli modules ``path`` imports (``from bayesbrt_cli.x import y`` counts
    as ``bayesbrt_cli.x.y`` where y is a module), anywhere in it."""
    found = set()
    for name in _imports(path, full=True):
        if name.startswith("bayesbrt_cli"):
            found.add(name)
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("bayesbrt_cli"):
            for a in node.names:
                target = PACKAGE.parent.joinpath(*f"{node.module}.{a.name}".split("."))
                if target.with_suffix(".py").exists():
                    found.add(f"{node.module}.{a.name}")
    return found


def _module(path: Path) -> str:
    return ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")
# the stages that run other stages: the pipeline and the sweep run them all, the study
# builds its own bank
ORCHESTRATORS = {
    "bayesbrt_cli.stages.pipeline": {"*"},
    "bayesbrt_cli.stages.sweep": {"*"},
    "bayesbrt_cli.stages.simulate": {"bayesbrt_cli.stages.build_bank"},
}


def _allowed(module: str, target: str) -> bool:
    """The layering (docs/ARCHITECTURE.md): cli (and api) -> stages -> formats, adapters -> config,
    vocab, errors and the numerical core; evaluate (one interaction's monitors against a
    bank) beside adapters, which it imports, and no format or adapter imports it; the core
    (reach, human) imports only itself and vocab; nothing imports a stage but the CLI and
    the orchestrators."""
    if module in ("bayesbrt_cli.cli", "bayesbrt_cli.__main__", "bayesbrt_cli.api"):
        return True  # the API's facade (api.py) sits at the command line's level
    if target == "bayesbrt_cli.api":
        return False  # only the package's lazy exports load it
    if target.startswith("bayesbrt_cli.stages.") or target == "bayesbrt_cli.cli":
        allowed = ORCHESTRATORS.get(module, set())
        return "*" in allowed or target in allowed
    if module.startswith(("bayesbrt_cli.reach.", "bayesbrt_cli.human.")):
        return target.startswith(("bayesbrt_cli.reach", "bayesbrt_cli.human", "bayesbrt_cli.vocab"))
    if module in ("bayesbrt_cli.vocab", "bayesbrt_cli.errors"):
        return False
    if module == "bayesbrt_cli.config":
        return target in ("bayesbrt_cli.errors", "bayesbrt_cli.vocab")
    if module.startswith("bayesbrt_cli.formats.") or module == "bayesbrt_cli.adapters":
        return not target.startswith(
            ("bayesbrt_cli.adapters", "bayesbrt_cli.stages", "bayesbrt_cli.evaluate")
        )
    if module == "bayesbrt_cli.evaluate":  # beside the adapters, over formats and the core
        return not target.startswith("bayesbrt_cli.stages")
    return True


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_every_import_follows_the_layering(path: Path) -> None:
    module = _module(path)
    bad = [t for t in sorted(_package_imports(path)) if not _allowed(module, t)]
    assert not bad, (module, bad)


def test_the_layering_check_sees_a_forbidden_arrow(tmp_path: Path) -> None:
    """The check itself: a probe of each forbidden kind is caught."""
    assert not _allowed("bayesbrt_cli.stages.replay", "bayesbrt_cli.stages.build_bank")
    assert not _allowed("bayesbrt_cli.formats.bank", "bayesbrt_cli.stages.build_bank")
    assert not _allowed("bayesbrt_cli.human.monitors", "bayesbrt_cli.config")
    assert not _allowed("bayesbrt_cli.config", "bayesbrt_cli.formats.replay")
    assert _allowed("bayesbrt_cli.stages.simulate", "bayesbrt_cli.stages.build_bank")
    assert not _allowed("bayesbrt_cli.stages.replay", "bayesbrt_cli.api")
    assert not _allowed("bayesbrt_cli.evaluate", "bayesbrt_cli.stages.replay")
    assert not _allowed("bayesbrt_cli.formats.replay", "bayesbrt_cli.evaluate")
    assert not _allowed("bayesbrt_cli.adapters", "bayesbrt_cli.evaluate")
    assert _allowed("bayesbrt_cli.evaluate", "bayesbrt_cli.adapters")
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from bayesbrt_cli.stages import build_bank\nimport bayesbrt_cli.stages.replay\n"
    )
    assert _package_imports(probe) >= {
        "bayesbrt_cli.stages.build_bank",
        "bayesbrt_cli.stages.replay",
    }


def test_stages_sit_on_one_floor_one_file_per_command() -> None:
    """Every command's stage is a module of stages/, and no stage lives elsewhere."""
    stages = {p.stem for p in (PACKAGE / "stages").glob("*.py") if p.name != "__init__.py"}
    assert stages == {
        "ingest", "build_bank", "bank_info", "replay", "report", "fit_reward", "simulate", "sweep",
        "pipeline",
    }  # fmt: skip
    stray = [
        str(p.relative_to(PACKAGE))
        for p in PACKAGE.rglob("*.py")
        if p.parent.name != "stages"
        and p.stem in ("stage", "pipeline", "bank", "replay")
        and p.parent.name != "formats"
    ]
    assert not stray, stray


def test_the_core_takes_no_config() -> None:
    """reach/ and human/ receive arrays, scalars and their own dataclasses: no module of
    theirs names the Config type or reads a config section (``cfg.human``...)."""
    for path in [*(PACKAGE / "reach").glob("*.py"), *(PACKAGE / "human").glob("*.py")]:
        text = path.read_text()
        assert "Config" not in text.replace("HumanConfig", "").replace("Configuration", ""), path
        for section in ("cfg.human", "cfg.reach", "cfg.vehicle", "cfg.ingest"):
            assert section not in text, (path, section)


def test_the_cli_reads_no_file_itself() -> None:
    """The CLI parses options, calls a stage and prints its summary; a bank's manifest or a
    stage's outputs are read by their own format module (formats.bank.bank_config, ...)."""
    tree = ast.parse((PACKAGE / "cli.py").read_text())
    calls = {
        node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
    }
    assert not calls & {"read_text", "read_bytes", "open", "load", "loads"}, calls


# libraries slow to import: a module imports them (or a module that does) inside the
# function that needs them, so that a command loads only what it uses
HEAVY = {"jax", "jaxlib", "matplotlib", "pandas", "dask", "distributed", "tqdm", "joblib"}


def _module_file(name: str) -> Path | None:
    path = PACKAGE.parent.joinpath(*name.split("."))
    if path.with_suffix(".py").exists():
        return path.with_suffix(".py")
    return path / "__init__.py" if (path / "__init__.py").exists() else None


def _top_level_imports(path: Path) -> set[str]:
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(
                f"{node.module}.{a.name}"
                for a in node.names
                if _module_file(f"{node.module}.{a.name}")
            )
    return names


def _heavy_libraries(name: str, seen: set[str] | None = None) -> set[str]:
    """The heavy libraries that importing ``name`` loads (its packages' __init__ included)."""
    seen = set() if seen is None else seen
    if name.split(".")[0] in HEAVY:
        return {name.split(".")[0]}
    if not name.startswith("bayesbrt_cli") or name in seen:
        return set()
    seen.add(name)
    parts = name.split(".")
    files = [_module_file(".".join(parts[:i])) for i in range(1, len(parts) + 1)]
    found: set[str] = set()
    for path in filter(None, files):
        for target in _top_level_imports(path):
            found |= _heavy_libraries(target, seen)
    return found


def test_an_import_inside_a_function_defers_a_heavy_library() -> None:
    """Imports sit at the top of a module, except where the imported module loads a heavy
    library the module itself does not (then the import waits for the function that
    needs it), the CLI's (each command imports its own stage) and fcntl (POSIX only)."""
    lazy_for_nothing = []
    for path in MODULES:
        if path.name == "cli.py":
            continue
        own = _heavy_libraries(_module(path))
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.FunctionDef):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, ast.Import):
                    names = [a.name for a in sub.names]
                elif isinstance(sub, ast.ImportFrom) and sub.module:
                    names = [sub.module] + [
                        f"{sub.module}.{a.name}"
                        for a in sub.names
                        if _module_file(f"{sub.module}.{a.name}")
                    ]
                else:
                    continue
                if names[0] == "fcntl":
                    continue
                if not set().union(*(_heavy_libraries(n) for n in names)) - own:
                    lazy_for_nothing.append(f"{path.relative_to(PACKAGE)}:{sub.lineno} {names[0]}")
    assert not lazy_for_nothing, lazy_for_nothing


def test_ingest_loads_no_jax() -> None:
    """Ingest forks its file workers on Linux, which is safe only without JAX's threads."""
    assert "jax" not in _heavy_libraries("bayesbrt_cli.stages.ingest")
