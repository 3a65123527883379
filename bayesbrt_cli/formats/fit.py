"""The fit-reward stage's outputs: a weights file and its report.

* ``<out>.toml``: a valid ``[human]`` section (every setting of the config fitted with,
  the fitted ``weights``), its first line :data:`WEIGHTS_HEADER`, the held-out metrics as
  comments (:func:`weights_toml`); read back by :func:`read_weights`.
* ``<stem>_report.json`` beside it (:func:`report_path`): the report, ``format``
  :data:`VERSION`.

Both are written atomically (:func:`write_fit`); :func:`written_by_fit_reward` tells one
of them from a file another tool wrote, which a rerun must not replace.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from bayesbrt_cli.config import HumanConfig, read_toml
from bayesbrt_cli.formats.files import write_atomic, write_json

__all__ = [
    "VERSION",
    "WEIGHTS_HEADER",
    "read_weights",
    "report_path",
    "toml_value",
    "weights_toml",
    "write_fit",
    "written_by_fit_reward",
]

VERSION = "bayesbrt-fit-reward-1"
WEIGHTS_HEADER = "# bayesbrt fit-reward:"  # the first line of every weights file written here


def written_by_fit_reward(path: Path) -> bool:
    """Whether the existing ``path`` is a weights file (its first line WEIGHTS_HEADER) or a
    report (``format`` VERSION) of fit-reward, which a rerun may replace."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    if text.startswith(WEIGHTS_HEADER):
        return True
    try:
        data = json.loads(text)
    except ValueError:
        return False
    return isinstance(data, dict) and data.get("format") == VERSION


def report_path(out_toml: Path) -> Path:
    """The JSON report beside the weights file: ``<stem>_report.json``."""
    out_toml = Path(out_toml)
    return out_toml.with_name(f"{out_toml.stem}_report.json")


def toml_value(value) -> str:
    """A config value in TOML (bool, int, float, str, or a list of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def weights_toml(human: HumanConfig, report: dict) -> str:
    """The ``[human]`` section with the fitted weights; the report's metrics as comments."""
    held = report["heldout_mean_log_likelihood"]
    best = report["default_best_beta"]
    lines = [
        f"{WEIGHTS_HEADER} the human's reward weights by maximum-entropy IRL over the",
        "# finite choice sets (follower model, the robot's recorded future; beta = 1 absorbed",
        "# into the weights' scale). Every other [human] setting is the one fitted with.",
        f"# interactions: {report['interactions']}",
        f"# {report['n_train_interactions']} training / {report['n_holdout_interactions']} held-out "
        f"interactions ({report['n_train_pairs']} / {report['n_holdout_pairs']} pairs), "
        f"{report['n_train_windows']} / {report['n_holdout_windows']} windows, "
        f"{report['n_candidates']} candidates + the observation; config hash {report['config_hash']}",
        "# held-out mean log-likelihood per window:",
        f"#   fitted weights           {held['fitted']:.4f}",
        f"#   configured, beta = 1     {held['default']:.4f}",
        f"#   configured, beta = {best['beta']:<7.4g} {held['default_best_beta']:.4f} (best on the training windows)",
        f"#   uniform (beta -> 0)      {held['uniform']:.4f}",
        f"# fit: {report['fit']['iterations']} Newton iterations, converged "
        f"{str(report['fit']['converged']).lower()}, l2 = {report['fit']['l2']:g}",
        f"# configured weights: {toml_value(tuple(report['default_weights']))}",
        "[human]",
    ]
    for f in dataclasses.fields(HumanConfig):
        lines.append(f"{f.name} = {toml_value(getattr(human, f.name))}")
    return "\n".join(lines) + "\n"


def write_fit(out_toml: Path, text: str, report: dict) -> None:
    """The weights file (``text``, from :func:`weights_toml`) and, beside it, the report."""
    out_toml = Path(out_toml)
    out_toml.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out_toml, lambda p: p.write_text(text, encoding="utf-8"))
    write_json(report_path(out_toml), report, indent=2)


def read_weights(path: Path) -> tuple[float, ...]:
    """The fitted weights of a weights file (its ``[human] weights``)."""
    return tuple(read_toml(path, "fitted weights")["human"]["weights"])
