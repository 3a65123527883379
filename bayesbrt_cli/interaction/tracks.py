"""The general record of one recording's tracks, whatever its dataset layout
(``bayesbrt_cli/datasets/``): what a layout's reader returns and the per-file transform
(:mod:`bayesbrt_cli.interaction.transform`) reads.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MAX_LISTED_REJECTIONS", "FileReadResult", "Rejection", "TrackTable"]

MAX_LISTED_REJECTIONS = 200  # per file in the report; every rejection is still counted


@dataclass
class Rejection:
    """One rejected row, track or file: where and why."""

    place: str  # "line 17", "track 4", "file"
    reason: str  # short category used for counting, e.g. "non-numeric value"
    message: str  # the full sentence

    def to_dict(self) -> dict[str, str]:
        return {"place": self.place, "reason": self.reason, "message": self.message}


@dataclass
class TrackTable:
    """Validated rows of one file, sorted by (case_id, track_id, frame_id).

    All arrays have shape (N,). Units: metres, m/s, radians, milliseconds. ``case_id`` is -1
    for a recording without cases (INTERACTION's recorded layout). ``line`` is the 1-based line of the row in the source file.
    """

    case_id: np.ndarray  # int64
    track_id: np.ndarray  # int64
    frame_id: np.ndarray  # int64
    timestamp_ms: np.ndarray  # int64
    x_m: np.ndarray  # float64
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    psi_rad: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    line: np.ndarray  # int64

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    def take(self, index: np.ndarray) -> TrackTable:
        return TrackTable(**{k: v[index] for k, v in self.__dict__.items()})


@dataclass
class FileReadResult:
    """What reading one file produced: the kept table (``None`` if nothing), counts, reasons."""

    path: str
    # the file's form within its dataset (INTERACTION: "recorded" | "cases" | "pedestrian"),
    # "unknown" where not recognised; "pedestrian": counted, not paired
    layout: str
    scenario: str
    rows_read: int = 0
    table: TrackTable | None = None
    rejections: list[Rejection] = field(default_factory=list)
    rejected_row_counts: Counter = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)
    pedestrian_tracks: int = 0

    @property
    def rejected_row_count(self) -> int:
        return sum(self.rejected_row_counts.values())

    @property
    def rows_kept(self) -> int:
        return 0 if self.table is None else len(self.table)

    def reject_row(self, line: int, reason: str, detail: str) -> None:
        """Record one rejected row (1-based source line); ``detail`` ends the message."""
        self.rejected_row_counts[reason] += 1
        if len(self.rejections) < MAX_LISTED_REJECTIONS:
            self.rejections.append(Rejection(f"line {int(line)}", reason, f"{reason}: {detail}"))

    def reject_rows(self, lines: np.ndarray, reason: str, detail: str) -> None:
        """Record rejected rows sharing one reason and detail."""
        lines = np.asarray(lines)
        self.rejected_row_counts[reason] += int(lines.size)
        room = max(MAX_LISTED_REJECTIONS - len(self.rejections), 0)
        for line in lines[:room]:
            self.rejections.append(Rejection(f"line {int(line)}", reason, f"{reason}: {detail}"))
