"""The Python API's one convenience above the stages: one interaction of an ingest folder
through the monitors, as ``replay`` computes it (docs/api.md).

Everything else a researcher needs is a name the package exports as it is
(:mod:`bayesbrt_cli`): :func:`~bayesbrt_cli.formats.bank.load_bank` and the
:class:`~bayesbrt_cli.formats.bank.Bank`'s queries,
:func:`~bayesbrt_cli.formats.replay.read_replay`,
:func:`~bayesbrt_cli.config.load_config`. This module sits at the command line's level:
it reads through ``formats`` and calls replay's evaluation (:mod:`bayesbrt_cli.evaluate`),
and nothing imports it but the package's lazy exports.
"""

from __future__ import annotations

from pathlib import Path

from bayesbrt_cli.config import Config, load_config
from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.evaluate import interaction_trace
from bayesbrt_cli.formats.ingest import (
    InteractionData,
    ingest_generation,
    load_interactions,
    read_interaction_data,
)
from bayesbrt_cli.human.monitors import MonitorTrace

__all__ = ["trace_interaction"]


def trace_interaction(
    ingest_dir: str | Path,
    interaction_id: str,
    cfg: Config | str | Path | None = None,
    monitors: tuple[str, ...] | None = None,
) -> tuple[InteractionData, MonitorTrace]:
    """One interaction of an ingest folder and its monitors' trace, as ``replay`` computes
    it (the model built for ``ingest.frame_period_s``; with ``human.route_source = "map"``
    the union of the boxes over the map's route hypotheses).

    Args:
      ingest_dir: the ``--out`` folder of ``bayesbrt ingest`` (its current generation is
        read).
      interaction_id: a value of ``interactions.parquet``'s ``interaction_id`` column.
      cfg: the config, or a TOML file's path; ``None``: the defaults. Its ``[vehicle]``
        and ``[ingest]`` must be the ones the folder was made with (OtherConfigError).
      monitors: names from :data:`bayesbrt_cli.vocab.MONITORS`; ``None``:
        ``cfg.replay.monitors``.
    Returns:
      (the interaction's data: ``frames`` maps each frame column to an (F,) array, m, rad,
      m/s, dataset frame; the trace: for each monitor ``boxes[m]`` (S, 4) [a_lo, a_hi,
      w_lo, w_hi] m/s^2, rad/s over the horizon, ``sub_boxes[m]`` (S, J, 4) per
      sub-horizon, ``beliefs[m]`` (S, K) for the model monitors, ``frames`` (S,) the
      index into the F frames of each of the S = max(0, F - 2H) steps,
      H = round(human.horizon_s / ingest.frame_period_s)).
    Raises:
      UsageError when the folder holds no interaction of that id (the message lists a
      few that it holds).
    """
    if not isinstance(cfg, Config):
        cfg = load_config(cfg)
    folder = ingest_generation(ingest_dir)
    rows, paths = load_interactions(folder, cfg)
    chosen = rows[rows["interaction_id"] == interaction_id]
    if chosen.empty:
        some = ", ".join(map(repr, rows["interaction_id"].head(3)))
        raise UsageError(
            f"{ingest_dir}: no interaction {interaction_id!r} among its {len(rows)} "
            f"(for example {some or 'none'})"
        )
    (data,) = read_interaction_data(folder, chosen.head(1), paths)
    wanted = tuple(monitors or cfg.replay.monitors)
    return data, interaction_trace(data, cfg, wanted, cfg.ingest.frame_period_s)
