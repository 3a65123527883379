"""The INTERACTION dataset's layout: ``*.csv`` track files (``recorded_trackfiles/<scenario>/
vehicle_tracks_NNN.csv`` or the prediction splits ``<scenario>_train.csv``...), read by
:func:`~.reader.read_track_file`, the scenario from the folder or the file name
(:func:`~.reader.scenario_name`), the maps ``<scenario>.osm``."""

from __future__ import annotations

from pathlib import Path

from bayesbrt_cli.config import Config
from bayesbrt_cli.datasets import DatasetLayout
from bayesbrt_cli.datasets.interaction.reader import read_track_file, scenario_name
from bayesbrt_cli.interaction.tracks import FileReadResult

__all__ = ["INTERACTION", "read_recording"]


def read_recording(path: Path, cfg: Config) -> FileReadResult:
    """One INTERACTION CSV under the ingest config's row bounds."""
    return read_track_file(path, cfg.ingest)


INTERACTION = DatasetLayout(
    name="interaction",
    read=read_recording,
    scenario=scenario_name,
    recording_suffix=".csv",
    map_suffix=".osm",
)
