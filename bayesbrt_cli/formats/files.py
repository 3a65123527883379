"""File helpers shared by the stages (no numerics): checksums, atomic writes, and output
folders published as whole generations.

A stage whose output is a *set* of files (ingest: interactions, frames, paths, report)
writes the set into a staging folder and publishes it with one atomic rename of a
symbolic link::

    OUT/_generations/<id>/...        one complete set per generation
    OUT/current -> _generations/<id> the one switch (os.replace of a symlink)
    OUT/<name>  -> current/<name>    fixed links, so OUT/interactions.parquet just works

so that a reader of ``OUT`` sees either the old complete set or the new complete set at
every moment: an interrupted, failed or killed run leaves the old set as it was. A
reader that opens several tables resolves ``current`` once (:func:`current_generation`)
and reads them all from that generation. The previous generation is kept beside the
current one, so that a reader which resolved it just before a switch can finish. Each
generation is sealed with the SHA-256 of its files (:data:`SEAL_FILE`), which readers
check (:func:`verify_generation`): a file copied over one of them from another run is
refused, not read as this run's.

Every stage claims its output through one rule, :func:`refuse_foreign_output` (called by
:func:`folder_lock`, and by the stages whose output is a file): no stage writes into
another stage's output folder, or into a folder inside one.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import pyarrow.parquet as pq

from bayesbrt_cli.errors import InputError, OutputError, UsageError

__all__ = [
    "CURRENT_LINK",
    "GENERATIONS_FOLDER",
    "SEAL_FILE",
    "current_generation",
    "folder_lock",
    "folder_owner",
    "link_or_copy",
    "publish_generation",
    "refuse_foreign_output",
    "remove_leftovers",
    "sha256_file",
    "stage_generation",
    "temporary_name",
    "save_figure",
    "verify_generation",
    "write_atomic",
    "write_json",
    "write_parquet",
]

GENERATIONS_FOLDER = "_generations"
CURRENT_LINK = "current"
STAGING_PREFIX = ".staging-"
LOCK_FILE = ".lock"
# a generation's record of the SHA-256 of the files it was published with
SEAL_FILE = "checksums.json"
SEAL_FORMAT = "bayesbrt-checksums-1"
# temporary names this package writes (see temporary_name): ".<name>.tmp-<pid>"
_TEMPORARY = re.compile(r"^\..+\.tmp-\d+$")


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


def is_temporary_name(name: str) -> bool:
    """Whether ``name`` is one of :func:`temporary_name`'s."""
    return bool(_TEMPORARY.match(name))


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp)`` on a temporary sibling, then rename it to ``path``: readers see
    the old file or the whole new one, never a half-written one. A failed write (a full
    disk, no permission) removes the temporary file, leaves ``path`` as it was and raises
    :class:`OutputError` naming ``path``."""
    path = Path(path)
    tmp = temporary_name(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(path, describe_os_error(err)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_json(
    path: Path, obj: object, *, indent: int | None = None, allow_nan: bool = True
) -> None:
    """``obj`` as JSON in ``path``, atomically (:func:`write_atomic`): on one line without
    ``indent`` (a bank's sidecars), else indented and ending in a newline (reports)."""
    text = json.dumps(obj, indent=indent, allow_nan=allow_nan)
    if indent is not None:
        text += "\n"
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_parquet(
    path: Path,
    table,
    metadata: dict[str, str] | dict[bytes, bytes],
    **write_options,
) -> None:
    """Write the pyarrow ``table`` to ``path`` atomically with ``metadata`` as its schema's
    metadata (text keys and values, replacing any the table carries, such as pandas'
    index notes; it must hold the ``config_hash`` of what made the table, which every
    reader checks, and should say its ``units``). ``write_options`` go
    to ``pyarrow.parquet.write_table`` (default: zstd). The one Parquet writer of every
    stage."""

    meta = {
        (k.encode() if isinstance(k, str) else k): (v.encode() if isinstance(v, str) else v)
        for k, v in metadata.items()
    }
    if b"config_hash" not in meta:
        raise ValueError(f"{path}: a table is written with the config_hash of what made it")
    table = table.replace_schema_metadata(meta)
    options = {"compression": "zstd", **write_options}
    write_atomic(path, lambda p: pq.write_table(table, p, **options))


def save_figure(fig, base: Path, formats: tuple[str, ...] = ("png",), dpi: int = 150) -> list[Path]:
    """Write the matplotlib ``fig`` as ``base.<fmt>`` for each of ``formats``, each
    atomically (its folder made if absent), and close it, written or not; the paths."""
    import matplotlib.pyplot as plt

    paths = []
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
        for fmt in formats:
            path = base.with_suffix(f".{fmt}")
            write_atomic(path, lambda p, fmt=fmt: fig.savefig(p, format=fmt, dpi=dpi))
            paths.append(path)
    finally:
        plt.close(fig)
    return paths


def utf8_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be named in the outputs, or None: a name with bytes that are not
    UTF-8 (Python holds them as surrogates) cannot go into Parquet, JSON reports or
    pyarrow's file paths, which are UTF-8."""
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        return "the path is not UTF-8 text (it has bytes that are not UTF-8); rename it"
    return None


def printable(path: str | Path) -> str:
    """``path`` for a message: bytes that are not UTF-8 shown as U+FFFD."""
    return str(path).encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def describe_os_error(err: OSError) -> str:
    """What went wrong in words, without the (often missing or temporary) file name."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on the device"
    if err.errno == errno.EFBIG:
        return "file too large for the file system or the process's limit"
    if err.strerror:
        return err.strerror
    text = str(err)
    if re.fullmatch(r"\d+ requested and \d+ written", text):  # numpy's short write
        return f"the device accepted only part of the data ({text}): is the disk full?"
    return text or type(err).__name__


def link_or_copy(source: Path, target: Path) -> None:
    """A hard link of ``source`` at ``target`` (no copy of the data); a copy where the file
    system has no hard links. A failure raises :class:`OutputError` naming ``target``."""
    try:
        try:
            os.link(source, target)
        except OSError as err:
            if err.errno not in (errno.EPERM, errno.EXDEV, errno.EMLINK, errno.ENOTSUP):
                raise
            shutil.copy2(source, target)
    except OSError as err:
        raise OutputError(target, describe_os_error(err)) from None


# ---------------------------------------------------------------------------------------
# generations
# ---------------------------------------------------------------------------------------


# the stages that own an output folder (named in its .lock) and what else marks a folder as
# one's output where it has no .lock (the stage's own resumable cache)
STAGES = ("ingest", "build-bank", "replay", "report", "simulate")
STAGE_MARKERS = {
    "ingest": "_parts",
    "replay": "shards",
    "build-bank": "entries",
    "simulate": "rows",
}
# a stage's folder may hold the folders of these stages (simulate's default bank OUT/bank)
NESTED_STAGES = {"simulate": ("build-bank",)}
# a sub-horizon bank's one-box bank (the paper's oracle, one box over T) lives in this
# folder of it: the one place a bank nests in a bank
ORACLE_BANK_FOLDER = "oracle"
# the lock cannot be taken because another process holds it (the other errnos: the folder
# cannot be locked at all)
_BUSY = (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES)


def _lock_owner(folder: Path) -> str | None:
    """The stage named in ``folder/.lock`` (its first line), or None (absent, unreadable)."""
    try:
        with (folder / LOCK_FILE).open(encoding="utf-8", errors="replace") as handle:
            owner = handle.readline().strip()
    except OSError:
        return None
    return owner or None


def _has_marker(folder: Path, stage: str) -> bool:
    marker = folder / STAGE_MARKERS[stage]
    if stage == "simulate":  # "rows" is a common name: only with a study row's file in it
        try:
            return marker.is_dir() and any(marker.glob("*__*__*.parquet"))
        except OSError:
            return False
    return marker.exists()


def folder_owner(folder: Path) -> str | None:
    """The stage whose output ``folder`` is: the one its ``.lock`` names, else the one whose
    cache (STAGE_MARKERS) it holds; None for a folder of no stage (or absent)."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    owner = _lock_owner(folder)
    if owner:
        return owner
    return next((s for s in STAGE_MARKERS if _has_marker(folder, s)), None)


def _ancestors(path: Path) -> list[Path]:
    """The folders above ``path``, as given and with links resolved (``OUT/steps`` is a
    link into ``OUT/_generations/``), nearest first, each once."""
    seen: dict[str, Path] = {}
    candidates = [Path(os.path.abspath(path))]
    try:
        candidates.append(Path(path).resolve())
    except (OSError, RuntimeError):  # a link loop: the path as given is enough
        pass
    for p in candidates:
        for parent in p.parents:
            seen.setdefault(str(parent), parent)
    return list(seen.values())


def refuse_foreign_output(
    path: Path,
    stage: str,
    *,
    file: bool = False,
    ours: Callable[[Path], bool] | None = None,
) -> None:
    """The one rule for every stage's output, checked before anything is written: raise
    :class:`UsageError` (exit 2) where writing ``path`` for ``stage`` would shadow or
    replace what another stage wrote.

    A folder output (``file=False``) is refused when it is a file, when it is another
    stage's output folder (:func:`folder_owner`), or when it lies inside one (a folder
    above it, or above what its links resolve to, has a ``.lock`` naming a stage; only
    NESTED_STAGES may nest, such as a study's bank). A file output (``file=True``) is
    refused when it is a folder, when the folder it is in (or one above) is any stage's
    output, and when it exists and ``ours(path)`` says this stage did not write it.
    A path the OS cannot even look up (a name or path too long, a folder above it that
    cannot be searched) is an :class:`OutputError` (exit 3) naming it; a path that is not
    UTF-8 text (:func:`utf8_problem`) a UsageError."""
    path = Path(path)
    problem = utf8_problem(path)
    if problem:
        raise UsageError(f"{printable(path)}: {problem}")
    try:
        os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        pass  # a new path (or a file in the way, which creating it names)
    except OSError as err:  # ENAMETOOLONG, EACCES: pathlib's checks would raise a bare errno
        raise OutputError(path, describe_os_error(err)) from None
    if file:
        if path.is_dir():
            raise UsageError(f"{path}: the output must be a file, and this is a folder")
        parent_owner = folder_owner(path.parent)
        if parent_owner:
            raise UsageError(
                f"{path}: this is in the output folder of `bayesbrt {parent_owner}` "
                f"({path.parent}), whose files {stage} would replace; give {stage} a path "
                "outside it"
            )
    else:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{path}: the output must be a folder, and this is a file")
        owner = folder_owner(path)
        if owner and owner != stage:
            raise UsageError(
                f"{path}: this is the output folder of `bayesbrt {owner}`; "
                f"give {stage} a folder of its own"
            )
    # a sub-horizon bank's own one-box bank: OUT/oracle of a bank, as given or resolved
    own_oracle = (
        (Path(os.path.abspath(path)).parent, Path(os.path.realpath(path)).parent)
        if stage == "build-bank" and path.name == ORACLE_BANK_FOLDER
        else ()
    )
    for above in _ancestors(path):
        owner = _lock_owner(above) if above.is_dir() else None
        if owner == "build-bank" and above in own_oracle:
            continue
        if owner in STAGES and stage not in NESTED_STAGES.get(owner, ()):
            raise UsageError(
                f"{path}: this is inside the output folder of `bayesbrt {owner}` ({above}); "
                f"give {stage} a {'path' if file else 'folder'} outside it"
            )
    if file and ours is not None and (path.exists() or path.is_symlink()) and not ours(path):
        raise UsageError(
            f"{path}: exists and was not written by {stage}, which does not replace it; "
            "remove it or choose another path"
        )


@contextlib.contextmanager
def folder_lock(folder: Path, stage: str) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (its ``.lock`` file, which names ``stage``) while
    ``stage`` writes into it. Refused with :class:`UsageError` (exit 2), before anything is
    written: a folder another stage's output would be shadowed or replaced in
    (:func:`refuse_foreign_output`), and a second writer (instead of interleaving its
    files). A folder that cannot be made or locked for an OS reason (read-only, a file
    system without locks, a ``.lock`` that is not a file) raises :class:`OutputError`
    (exit 3) naming the folder. Where the platform has no ``fcntl`` the folder is not
    locked, but still checked."""
    folder = Path(folder)
    refuse_foreign_output(folder, stage)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(folder, describe_os_error(err)) from None
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    try:
        handle = (folder / LOCK_FILE).open("a+", encoding="utf-8")
    except OSError as err:
        raise OutputError(
            folder, f"its lock file {LOCK_FILE} cannot be opened: {describe_os_error(err)}"
        ) from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in _BUSY:
                raise UsageError(
                    f"{folder}: another {stage} is writing into this folder; wait for it to finish"
                ) from None
            raise OutputError(
                folder, f"its lock file {LOCK_FILE} cannot be locked: {describe_os_error(err)}"
            ) from None
        try:
            try:
                handle.seek(0)
                owner = handle.readline().strip()
                if not owner:
                    handle.write(stage + "\n")
                    handle.flush()
            except OSError as err:
                raise OutputError(
                    folder / LOCK_FILE, f"naming the folder's stage: {describe_os_error(err)}"
                ) from None
            if owner and owner != stage:
                raise UsageError(
                    f"{folder}: this is the output folder of `bayesbrt {owner}`; "
                    f"give {stage} a folder of its own"
                )
            yield
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(handle, fcntl.LOCK_UN)


def current_generation(folder: Path) -> Path | None:
    """The folder of ``folder``'s current generation, resolved once; ``None`` where the
    folder holds no published generation (an older layout or none at all)."""
    link = Path(folder) / CURRENT_LINK
    if not link.is_symlink():
        return None
    target = link.resolve()
    return target if target.is_dir() else None


@contextlib.contextmanager
def stage_generation(folder: Path) -> Iterator[Path]:
    """A new, empty staging folder for the next generation of ``folder``; write the set
    into it and :func:`publish_generation` it inside the ``with``. What is not published
    by the end (an error on the way, or a run that keeps the old set) is removed."""
    root = Path(folder) / GENERATIONS_FOLDER
    root.mkdir(parents=True, exist_ok=True)
    staged = root / f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
    staged.mkdir()
    try:
        yield staged
    finally:
        if staged.exists():  # not published
            shutil.rmtree(staged, ignore_errors=True)


def publish_generation(
    folder: Path,
    staged: Path,
    names: tuple[str, ...],
    owned: Callable[[str], bool],
    keep: int = 2,
    checksums: dict[str, str] | None = None,
) -> Path:
    """Make the complete set in ``staged`` the current generation of ``folder``.

    Renames ``staged`` to a new generation id, switches ``current`` to it in one atomic
    rename, makes every name of ``names`` a fixed link ``folder/name -> current/name`` and
    removes all but the newest ``keep`` generations. Files this package did not write are
    never deleted: ``owned(name)`` says which entries of a published folder (such as
    ``frames.parquet/``) are the stage's own; any other entry found there (a user's notes)
    is carried into the new generation as a hard link before the switch, and an old
    generation keeps whatever it holds that was not carried. An older layout's real file
    or folder under one of ``names`` is replaced the same way.

    The generation is sealed: its :data:`SEAL_FILE` holds the SHA-256 of every file of
    ``names`` at its top, and ``checksums`` (relative path -> SHA-256) of files further
    down that the stage has checksummed already (replay's ``steps/NNNNN.parquet``), so
    that a reader can tell the files published together from one copied over them
    (:func:`verify_generation`). Returns the published generation's folder."""
    folder = Path(folder)
    root = folder / GENERATIONS_FOLDER
    gen_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}-{secrets.token_hex(3)}"
    published = root / gen_id
    owned_or_seal = _with_seal(owned)
    try:
        for name in names:
            _carry_foreign(folder / name, staged / name, owned)
        _seal(staged, names, checksums or {}, _lock_owner(folder))
        os.replace(staged, published)
        link = folder / CURRENT_LINK
        tmp_link = temporary_name(link)
        with contextlib.suppress(FileNotFoundError):
            tmp_link.unlink()
        os.symlink(Path(GENERATIONS_FOLDER) / gen_id, tmp_link)
        aside = None
        if link.exists() and not link.is_symlink():  # a copy (copytree follows links)
            aside = link.with_name(f"{CURRENT_LINK}.before-{gen_id}")
            os.replace(link, aside)
        os.replace(tmp_link, link)  # the switch
        if aside is not None:
            _remove_owned(aside, published, owned_or_seal)
        for name in names:
            _fixed_link(folder / name, Path(CURRENT_LINK) / name, published / name, owned)
    except OSError as err:
        raise OutputError(folder, f"publishing the new outputs: {describe_os_error(err)}") from None
    generations = sorted(
        (p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")),
        key=lambda p: p.name,
    )
    older = [p for p in generations if p.name != gen_id]
    for old in older[: max(0, len(generations) - keep)]:
        _remove_owned(old, published, owned_or_seal)
    return published


def _with_seal(owned: Callable[[str], bool]) -> Callable[[str], bool]:
    """``owned``, and the seal of a generation (which this package wrote too)."""
    return lambda name: name == SEAL_FILE or owned(name)


def _seal(staged: Path, names: tuple[str, ...], checksums: dict[str, str], stage) -> None:
    """Write the seal of the staged generation (see :func:`publish_generation`)."""
    sha = {
        name: sha256_file(staged / name)
        for name in names
        if (staged / name).is_file() and not (staged / name).is_symlink()
    }
    sha.update({k: v for k, v in checksums.items() if (staged / k).is_file()})
    text = json.dumps(
        {"format": SEAL_FORMAT, "stage": stage, "sha256": dict(sorted(sha.items()))}, indent=1
    )
    write_atomic(staged / SEAL_FILE, lambda p: p.write_text(text + "\n", encoding="utf-8"))


def verify_generation(generation: Path, names: Iterable[str], shown: Path | None = None) -> bool:
    """Check the files of a published generation that a reader is about to read against
    the generation's seal (:func:`publish_generation`): each of ``names`` (a file, or a
    folder: every sealed file in it) that exists must have the SHA-256 it was published
    with. A file copied over it from another run, or edited since, raises
    :class:`InputError` naming it as ``shown/<name>`` (the folder the user gave) with
    exit code 1. Returns False where the generation has no seal (an older layout, a copy
    made with ``copytree``, or published before seals): there is nothing to check
    against, and the reader falls back on its own consistency checks."""
    generation = Path(generation)
    seal_path = generation / SEAL_FILE
    try:
        seal = json.loads(seal_path.read_text(encoding="utf-8"))
        recorded = seal["sha256"]
        if not isinstance(recorded, dict):
            raise TypeError("sha256 is not a table")
    except FileNotFoundError:
        return False
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        raise InputError(
            str((shown or generation) / SEAL_FILE), "", f"not a readable seal ({err})"
        ) from None
    stage = seal.get("stage") or "the stage that wrote it"
    wanted = tuple(names)
    for rel, digest in recorded.items():
        if not any(rel == n or rel.startswith(f"{n}/") for n in wanted):
            continue
        path = generation / rel
        if not path.is_file():
            continue  # the reader names a missing file itself
        try:
            found = sha256_file(path)
        except OSError as err:
            raise InputError(str((shown or generation) / rel), "", describe_os_error(err)) from None
        if found != digest:
            raise InputError(
                str((shown or generation) / rel),
                "checksum",
                f"not the file this folder's `bayesbrt {stage}` published with the others "
                f"(its SHA-256 differs from the one in {SEAL_FILE}): copied from another run "
                f"or edited since; rerun {stage} into this folder",
            )
    return True


def _carry_foreign(source: Path, target: Path, owned: Callable[[str], bool]) -> None:
    """Hard-link the entries of the folder ``source`` that the stage does not own into the
    staged folder ``target`` (where it has no entry of that name)."""
    if not source.is_dir() or not target.is_dir():
        return
    for entry in source.iterdir():
        if owned(entry.name) or is_temporary_name(entry.name):
            continue
        dest = target / entry.name
        if dest.exists() or dest.is_symlink():
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, dest, symlinks=True, copy_function=link_or_copy)
        elif entry.is_symlink():
            os.symlink(os.readlink(entry), dest)
        else:
            link_or_copy(entry, dest)


def _remove_owned(path: Path, current: Path, owned: Callable[[str], bool]) -> None:
    """Remove an old generation (or an older layout's folder): the stage's own files, and
    other files only where the current generation holds the same file (carried there by
    :func:`_carry_foreign`); empty folders go too, anything else stays."""
    if path.is_symlink() or path.is_file():
        path.unlink()
        return
    for entry in list(path.iterdir()):
        twin = current / entry.name
        if entry.is_dir() and not entry.is_symlink():
            if owned(entry.name) or twin.is_dir():
                _remove_owned(entry, twin, owned)
            continue
        carried = twin.exists() and not entry.is_symlink() and os.path.samefile(entry, twin)
        if owned(entry.name) or is_temporary_name(entry.name) or carried or entry.is_symlink():
            with contextlib.suppress(OSError):
                entry.unlink()
    with contextlib.suppress(OSError):
        path.rmdir()  # only when empty


def _fixed_link(path: Path, target: Path, published: Path, owned: Callable[[str], bool]) -> None:
    """``path`` becomes the symlink ``target``; an older layout's real file or folder there
    is removed (its foreign entries were carried into ``published``)."""
    if path.is_symlink():
        if Path(os.readlink(path)) == target:
            return
        path.unlink()
    elif path.exists():
        _remove_owned(path, published, owned)
        if path.exists():  # something of the user's that could not be carried: set aside
            os.replace(path, path.with_name(f"{path.name}.before-{published.name}"))
    tmp = temporary_name(path)
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, path)


def remove_leftovers(folder: Path, subfolders: tuple[str, ...] = ()) -> int:
    """Remove what an interrupted run of this package left in ``folder``: its temporary
    files (``.<name>.tmp-<pid>``, also one level down in each of ``subfolders``) and
    unpublished staging folders. Only names this package writes are touched. Call it
    while holding :func:`folder_lock`. Returns how many were removed."""
    folder = Path(folder)
    removed = 0
    places = [folder] + [
        sub for name in subfolders if (folder / name).is_dir() for sub in (folder / name).iterdir()
    ]
    places += [folder / name for name in subfolders if (folder / name).is_dir()]
    for place in places:
        if not place.is_dir() or place.is_symlink():
            continue
        for f in place.iterdir():
            if is_temporary_name(f.name) and (f.is_file() or f.is_symlink()):
                with contextlib.suppress(OSError):
                    f.unlink()
                    removed += 1
    root = folder / GENERATIONS_FOLDER
    if root.is_dir():
        for staged in root.iterdir():
            if staged.name.startswith(STAGING_PREFIX) and staged.is_dir():
                shutil.rmtree(staged, ignore_errors=True)
                removed += 1
    return removed
