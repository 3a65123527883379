"""File helpers shared by the stages: checksums and atomic writes (no numerics)."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["sha256_file", "temporary_name", "write_atomic"]


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file, read in 4 MiB blocks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def temporary_name(path: Path) -> Path:
    """A hidden sibling of ``path`` for this process; renamed into place when complete."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp)`` on a temporary sibling, then rename it to ``path``: readers see
    the old file or the whole new one, never a half-written one."""
    tmp = temporary_name(path)
    write(tmp)
    os.replace(tmp, path)
