"""The ``bank-info`` stage: a bank checked (every piece's identity, sidecar and header;
with ``verify`` every entry's checksum and values), its manifest to print, and a (px, py)
slice of it drawn (the full box beside a chosen entry)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from bayesbrt_cli.errors import OutputError, UsageError
from bayesbrt_cli.formats.bank import Bank, check_bank_folder, load_bank
from bayesbrt_cli.formats.files import describe_os_error, write_atomic


@dataclass(frozen=True)
class BankSlice:
    """The (px, py) slice ``bank-info --plot`` draws: the full box (entry 0) beside
    ``entry``, at relative heading ``psi_rad`` (rad, in [-pi, pi]) and the speeds
    ``v_r_mps``, ``v_h_mps`` (m/s, on the bank's grid), into ``plot`` as ``fmt``."""

    plot: Path
    fmt: str
    entry: int
    psi_rad: float
    v_r_mps: float
    v_h_mps: float


@dataclass(frozen=True)
class BankInfo:
    """A checked bank: its manifest less the config (what ``bank-info`` prints), what
    :meth:`~bayesbrt_cli.formats.bank.Bank.verify` read (None: not verified), the bank
    itself and the slice asked for (None: no ``--plot``)."""

    folder: Path
    manifest: dict
    verified: dict | None
    bank: Bank
    slice: BankSlice | None


def plot_format(plot: Path) -> str:
    """The figure format ``--plot`` names by its suffix (png, pdf, svg...: matplotlib's);
    UsageError for a folder, no suffix or an unknown one (matplotlib would add .png to
    the name, or fail after the work)."""
    from matplotlib.backend_bases import FigureCanvasBase

    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    if plot.is_dir():
        raise UsageError(f"--plot {plot} is a folder: give a file, e.g. {plot / 'slice.png'}")
    fmt = plot.suffix.lower().lstrip(".")
    if fmt not in formats:
        raise UsageError(
            f"--plot {plot}: "
            + (f"unknown figure format .{fmt}" if fmt else "no file suffix")
            + f"; use one of {', '.join('.' + f for f in formats)}"
        )
    return fmt


def _slice_value(option: str, value: float | None, default: float, lo: float, hi: float) -> float:
    """A slice speed for ``--plot``: finite and on the bank's grid, [lo, hi] m/s (UsageError
    otherwise); unset, ``default`` brought onto the grid."""
    if value is None:
        return min(max(default, lo), hi)
    if not math.isfinite(value) or not lo <= value <= hi:
        raise UsageError(
            f"{option} must be a speed on the bank's grid, {lo:g}-{hi:g} m/s; got {value}"
        )
    return value


def bank_info(
    bank: str | Path,
    plot: Path | None = None,
    entry: int | None = None,
    psi: float | None = None,
    v_r: float | None = None,
    v_h: float | None = None,
    verify: bool = True,
) -> BankInfo:
    """Check the bank at ``bank`` and the slice asked for. A bad slice option is a
    UsageError before the bank is read; another stage's folder an InputError; a damaged
    bank a BankError (the file and what is wrong); the slice is checked against the bank
    before the long verify (``verify``: every entry's checksum, shape, dtype and finite
    values, and the level field; without it every piece's identity, sidecar and header)."""
    bank = Path(bank)
    options = (("--entry", entry), ("--psi", psi), ("--v-r", v_r), ("--v-h", v_h))
    given = [name for name, value in options if value is not None]
    fmt = None
    if plot is None:
        if given:
            raise UsageError(f"{', '.join(given)} without --plot: they choose the slice it draws")
    else:
        if psi is not None and not math.isfinite(psi):
            raise UsageError(f"--psi must be a finite angle in rad, got {psi}")
        fmt = plot_format(plot)
    check_bank_folder(bank)
    b = load_bank(bank)
    chosen = None
    if plot is not None:
        n = len(b.boxes)
        if entry is not None and not 0 <= entry < n:
            raise UsageError(f"--entry {entry}: {bank} has {n} entries, 0-{n - 1}")
        g = b.grid
        chosen = BankSlice(
            plot,
            fmt,
            n - 1 if entry is None else entry,
            math.remainder(psi or 0.0, 2 * math.pi),  # the heading axis is periodic
            _slice_value("--v-r", v_r, 6.0, g.lo[3], g.hi[3]),
            _slice_value("--v-h", v_h, 6.0, g.lo[4], g.hi[4]),
        )
    checked = b.verify() if verify else None
    manifest = dict(b.manifest)
    manifest.pop("config", None)
    return BankInfo(bank, manifest, checked, b, chosen)


def draw_slice(info: BankInfo) -> Path:
    """Draw ``info``'s slice to its file (a missing parent folder is created); OutputError
    where it cannot be written. Returns the file."""
    from bayesbrt_cli.report.figures import bank_slice_figure

    s = info.slice
    fig = bank_slice_figure(info.bank, [0, s.entry], s.psi_rad, s.v_r_mps, s.v_h_mps)
    try:
        s.plot.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):  # a file where a folder must be
        raise OutputError(s.plot.parent, "a file is in the way of the folder") from None
    except OSError as err:
        raise OutputError(s.plot.parent, describe_os_error(err)) from None
    write_atomic(s.plot, lambda tmp: fig.savefig(tmp, format=s.fmt, dpi=120))
    return s.plot
