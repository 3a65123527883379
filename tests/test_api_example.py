"""The Python API (docs/api.md): ``import bayesbrt_cli`` loads no heavy library and every
exported name resolves; examples/api_tour.py runs on the embedded sample and prints what
it promises."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("jax", "pandas", "matplotlib", "pyarrow", "tqdm", "joblib")


def _python(code_or_args: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    return subprocess.run(
        [sys.executable, *code_or_args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize("package", ["bayesbrt_cli", "bayesbrt"])
def test_importing_the_package_loads_no_heavy_library(package: str, tmp_path: Path) -> None:
    code = (
        f"import sys, {package} as p\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
        "print(sorted(set(p.__all__) - set(dir(p))))\n"
    )
    done = _python(["-c", code], tmp_path, 60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["[]", "[]"]


def test_every_exported_name_resolves() -> None:
    import bayesbrt
    import bayesbrt_cli

    assert "load_bank" in bayesbrt_cli.__all__ and "read_replay" in bayesbrt_cli.__all__
    for name in bayesbrt_cli.__all__:
        assert getattr(bayesbrt, name) is getattr(bayesbrt_cli, name), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        bayesbrt_cli.nope  # noqa: B018


def test_the_api_tour_runs_and_prints_what_it_promises(tmp_path: Path, tiny_bank_dir: Path) -> None:
    done = _python(
        [str(REPO / "examples" / "api_tour.py"), "--out", str(tmp_path / "out"),
         "--bank", str(tiny_bank_dir)],
        tmp_path,
        300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert re.search(r"^bank: \d+ entries, grid \(17, 17, 12, 5, 5\)", text, re.M), text
    areas = re.search(r"area ([\d.]+) m\^2 \(full box ([\d.]+) m\^2\)", text)
    assert areas, text
    assert 0 < float(areas[1]) <= float(areas[2])  # a smaller box's BRT lies inside the full's
    assert re.search(r"^replay: 2 interactions, results \(10, \d+\)", text, re.M), text
    assert re.search(r"^trace: SAMPLE_\S+: \d+ steps", text, re.M), text
    assert re.search(r"^trace vs replay: [1-9]\d* steps, the same boxes: True$", text, re.M), text
    assert (tmp_path / "out" / "replay" / "manifest.json").is_file()


def test_tracing_an_unknown_interaction_names_some_that_exist(tmp_path: Path) -> None:
    import bayesbrt_cli as bb

    cfg = bb.load_config(REPO / "configs" / "tiny.toml")
    sample = REPO / "data" / "sample"
    bb.ingest([sample / "recorded_trackfiles" / "SAMPLE_Merge"], tmp_path / "ingest", cfg,
              progress=False)  # fmt: skip
    with pytest.raises(
        bb.UsageError, match=r"no interaction 'nope' among its \d+ \(for example 'SAMPLE_Merge"
    ):
        bb.trace_interaction(tmp_path / "ingest", "nope", cfg)
