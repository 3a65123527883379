"""Dataset layouts: how the recordings of one dataset are found, read and mapped.

A :class:`DatasetLayout` says which files in the given paths are recordings
(:meth:`DatasetLayout.discover`: every file whose name ends in ``recording_suffix``,
folders searched recursively), how one is read into the general track record
(``read(path, cfg) ->`` :class:`~bayesbrt_cli.interaction.tracks.FileReadResult`, its
:class:`~bayesbrt_cli.interaction.tracks.TrackTable` and what was rejected), which scenario
it belongs to (``scenario(path)``), and where its scenario's lanelet2 map lies in a maps
folder (:meth:`DatasetLayout.map_for`: ``<scenario><map_suffix>``). Everything after the
read (cleaning, controls, pairs, reference paths, the tables) is the dataset's no more.

:func:`discover_inputs` finds a layout's recordings in the given paths (sorted, each file
once), :func:`recording_names` names each one (``<scenario>/<file stem>``, unique; a copy
of another left out) and :func:`missing_map_warnings` says which scenarios a maps folder
has no map for.

The ingest config names its layout (``[ingest] layout``, ``"interaction"`` by default:
:mod:`bayesbrt_cli.datasets.interaction`); :func:`register_layout` adds another
(docs/ARCHITECTURE.md, "Adding a dataset layout").
"""

from __future__ import annotations

import errno
import os
import stat
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import ConfigError, MapError, UsageError
from bayesbrt_cli.formats.files import printable, sha256_file, utf8_problem
from bayesbrt_cli.interaction.tracks import FileReadResult

__all__ = [
    "DatasetLayout",
    "discover_inputs",
    "find_files",
    "layout",
    "layout_names",
    "missing_map_warnings",
    "recording_names",
    "register_layout",
]


@dataclass(frozen=True)
class DatasetLayout:
    """One dataset's recordings: their files, their reader, their scenarios and maps."""

    name: str  # what ``[ingest] layout`` names
    # one recording -> its validated rows (raises InputError where the file is unusable)
    read: Callable[[Path, Config], FileReadResult]
    scenario: Callable[[Path], str]  # the scenario a recording file belongs to
    recording_suffix: str = ".csv"  # how a recording's file name ends
    map_suffix: str = ".osm"  # a scenario's lanelet2 map: <scenario><map_suffix>

    def discover(self, paths: Sequence[str | Path], warnings: list[str]) -> list[Path]:
        """The recording files named or under ``paths`` (:func:`find_files`), unsorted;
        what a folder holds but cannot be read is one warning each in ``warnings``."""
        return find_files(paths, self.recording_suffix, warnings)

    def map_for(self, scenario: str, maps_dir: Path | None) -> Path | None:
        """``maps_dir/<scenario><map_suffix>``, ``None`` where there is none (recorded
        paths then).

        Raises :class:`MapError` where that name exists but is not a file (a folder, a
        device): silently using no map there would change every reference path."""
        if maps_dir is None:
            return None
        candidate = maps_dir / f"{scenario}{self.map_suffix}"
        if candidate.is_file():
            return candidate
        what = f"a lanelet2 {self.map_suffix} map"
        if candidate.is_dir():
            raise MapError(str(candidate), "", f"is a folder, not a file ({what})")
        if candidate.exists():
            raise MapError(str(candidate), "", f"is not a regular file ({what})")
        return None


_LAYOUTS: dict[str, DatasetLayout] = {}


def _registry() -> dict[str, DatasetLayout]:
    """The layouts, the built-in one loaded on first use (its reader imports pyarrow's CSV)."""
    if "interaction" not in _LAYOUTS:
        from bayesbrt_cli.datasets.interaction.layout import INTERACTION

        _LAYOUTS.setdefault(INTERACTION.name, INTERACTION)
    return _LAYOUTS


def register_layout(dataset: DatasetLayout) -> DatasetLayout:
    """Add a layout under its name (registering the same layout again is no change);
    raises ValueError where another layout has that name. Returns the layout."""
    layouts = _registry()
    known = layouts.get(dataset.name)
    if known is not None and known != dataset:
        raise ValueError(f"a dataset layout named {dataset.name!r} is registered already")
    layouts[dataset.name] = dataset
    return dataset


def layout(name: str) -> DatasetLayout:
    """The layout ``[ingest] layout`` names; ConfigError for one that is not registered."""
    layouts = _registry()
    if name not in layouts:
        raise ConfigError(
            f"ingest.layout = {name!r} is not a dataset layout (known: {', '.join(layouts)})"
        )
    return layouts[name]


def layout_names() -> tuple[str, ...]:
    return tuple(_registry())


# ---------------------------------------------------------------------------------------
# discovery
# ---------------------------------------------------------------------------------------


def find_files(paths: Sequence[str | Path], suffix: str, warnings: list[str]) -> list[Path]:
    """Expand files and folders (recursively, following symbolic links to folders once)
    into the files whose name ends in ``suffix``; a file named itself is taken whatever its
    name. UsageError for a path that does not exist.

    What a folder holds but cannot be used is skipped with one warning each, appended to
    ``warnings``: a folder that cannot be read, a link to a missing file or in a loop of
    links, a file of that name that is not a regular file."""
    found: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found.extend(_files_under(p, suffix, warnings))
        elif p.is_file():
            found.append(p)
        else:
            raise UsageError(f"{p}: no such file or folder")
    return found


def _files_under(top: Path, suffix: str, warnings: list[str]) -> list[Path]:
    """The ``suffix`` files under ``top``; every folder visited once (a link loop ends),
    and by its own path before any link to it (the scenario is the folder's name)."""
    found: list[Path] = []
    seen: set[tuple[int, int]] = set()
    stack, linked = [top], []
    while stack or linked:
        folder = stack.pop() if stack else linked.pop(0)
        try:
            st = folder.stat()
            if (st.st_dev, st.st_ino) in seen:
                continue  # reached again through a link: its files are listed already
            seen.add((st.st_dev, st.st_ino))
            with os.scandir(folder) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as err:
            warnings.append(
                f"{folder}: cannot read the folder ({err.strerror or err}); "
                "the files in it are not ingested"
            )
            continue
        for entry in entries:
            path = Path(entry.path)
            try:
                is_dir = entry.is_dir()  # follows a link
            except OSError:
                is_dir = False
            if is_dir:
                (linked if entry.is_symlink() else stack).append(path)
            elif entry.name.endswith(suffix):
                problem = _not_a_regular_file(path)
                if problem is None:
                    found.append(path)
                else:
                    warnings.append(f"{path}: {problem}; skipped")
    return found


def _not_a_regular_file(path: Path) -> str | None:
    """Why ``path`` (a recording's name in a searched folder) cannot be read as a file, or
    ``None``."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        if path.is_symlink():
            return f"a symbolic link to {os.readlink(path)}, which does not exist"
        return "vanished while the folder was searched"
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "a symbolic link in a loop of links (it leads to no file)"
        return f"cannot be examined ({err.strerror or err})"
    except RuntimeError:  # pragma: no cover - pathlib's own loop detection
        return "a symbolic link in a loop of links (it leads to no file)"
    return None if stat.S_ISREG(mode) else "not a regular file"


def discover_inputs(
    paths: list[str | Path], warnings: list[str] | None = None, layout: DatasetLayout | None = None
) -> list[Path]:
    """The recording files of ``layout`` (the INTERACTION layout's CSVs by default) named
    or under ``paths`` (:meth:`~bayesbrt_cli.datasets.DatasetLayout.discover`), sorted,
    duplicates (the same file by another path) removed.

    What a folder holds but cannot be used is skipped with one warning each, appended to
    ``warnings`` (a folder that cannot be read, a broken link, not a regular file), and so
    is a file whose name is not UTF-8."""
    warnings = [] if warnings is None else warnings
    layout = layout or _registry()["interaction"]  # (the parameter hides layout())
    found = layout.discover(paths, warnings)
    unique = sorted({q.resolve(): q for q in found}.values(), key=lambda q: str(q))
    for q in [q for q in unique if utf8_problem(q)]:  # pyarrow and Parquet take UTF-8 names
        warnings.append(f"{printable(q)}: {utf8_problem(q)}; skipped")
        unique.remove(q)
    if not unique:
        why = f" ({'; '.join(warnings[:3])})" if warnings else ""
        raise UsageError(
            f"no {layout.recording_suffix} files found in {', '.join(map(printable, paths))}{why}"
        )
    return unique


def recording_names(
    files: list[Path], scenario: Callable[[Path], str]
) -> tuple[list[str], dict[int, str]]:
    """Each file's recording name, unique over ``files``, and the copies left out.

    A recording is ``<scenario>/<file stem>`` (``SAMPLE_Merge/vehicle_tracks_000``): its
    interactions' ids start with it. Files that would share one are told apart by content:
    a byte-for-byte copy of an earlier file is left out (returned: index -> message naming
    both; its interactions would count twice), and different recordings get the name
    ``<scenario>/<path from the folder their paths share, without .csv>``
    (``SAMPLE_Merge/a/SAMPLE_Merge/vehicle_tracks_000``); ``scenario``: the layout's."""
    names = [f"{scenario(f)}/{f.stem}" for f in files]
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        groups.setdefault(name, []).append(i)
    copies: dict[int, str] = {}
    for name, members in groups.items():
        if len(members) < 2:
            continue
        first_of: dict[str, int] = {}
        distinct = []
        for i in members:
            try:
                digest = sha256_file(files[i])
            except OSError:  # unreadable: rejected when read, never a copy
                digest = f"unreadable {i}"
            if digest in first_of:
                copies[i] = (
                    f"{files[i]}: file: the same content as {files[first_of[digest]]}, "
                    "which is ingested; this copy is left out (its interactions would "
                    "count twice)"
                )
            else:
                first_of[digest] = i
                distinct.append(i)
        if len(distinct) < 2:
            continue
        root = Path(os.path.commonpath([files[i].absolute().parent for i in distinct]))
        for i in distinct:
            relative = files[i].absolute().relative_to(root).with_suffix("")
            names[i] = f"{name.split('/', 1)[0]}/{relative.as_posix()}"
    return names, copies


def missing_map_warnings(
    files: list[Path],
    map_paths: list[Path | None],
    maps: Path | None,
    copies: dict[int, str],
    layout: DatasetLayout,
) -> list[str]:
    """One warning per scenario that ``--maps`` has no map for (its cars keep their
    recorded paths): a folder of the wrong maps must not pass unnoticed."""
    if maps is None:
        return []
    missing = Counter(
        layout.scenario(f)
        for i, (f, m) in enumerate(zip(files, map_paths, strict=True))
        if m is None and i not in copies
    )
    return [
        f"{maps}: no map {scenario}{layout.map_suffix} for scenario {scenario} ({n} file(s)): its cars "
        "keep their recorded paths"
        for scenario, n in sorted(missing.items())
    ]
