"""The reader of the INTERACTION dataset's track CSVs: one file -> one canonical,
validated :class:`~bayesbrt_cli.interaction.tracks.TrackTable`.

Layouts recognised from the header (not from the file name):

* ``recorded``: ``track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width``
  (``recorded_trackfiles/<scenario>/vehicle_tracks_NNN.csv``);
* ``cases``: the same columns after a leading ``case_id`` (prediction split files
  ``<scenario>_train.csv`` / ``_val.csv`` / ``_test*.csv``; ids may be written as floats,
  ``1.0``; frame ids restart in each case);
* ``pedestrian``: 8 columns without ``psi_rad,length,width`` (ids like ``P1``): recognised,
  counted and not paired.

Every row is either kept or rejected with a reason and the line it came from. The fast
path parses with pyarrow; a file that pyarrow cannot parse strictly (ragged rows,
non-numeric fields, blank lines, quotes, bare carriage returns) goes through a
line-by-line path that names each bad line. A line ends at LF, CRLF or a bare CR (as
pyarrow and Python's universal newlines read them; line numbers count every one), and
each line is one row: a quote never continues a field onto the next line, so an
unbalanced quote rejects its own line and nothing after it. Nothing here raises for a
bad *row*; a file that cannot be used at all raises
:class:`~bayesbrt_cli.errors.InputError`.

Hostile input: rows outside physical bounds (``[ingest]``: positions, speeds, sizes,
headings) are rejected before any arithmetic can overflow; a line too long to be a row or
with bytes that are not UTF-8 is rejected alone (named by its line), the rest kept. A file
whose header is not a recording's is refused by name and reason, never quoted: only a
recognised recording's cells are quoted, cut to :data:`QUOTE_CHARS`.
"""

from __future__ import annotations

import csv
import io
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from bayesbrt_cli.config import IngestConfig
from bayesbrt_cli.errors import InputError
from bayesbrt_cli.interaction.tracks import FileReadResult, TrackTable

RECORDED_COLUMNS = (
    "track_id",
    "frame_id",
    "timestamp_ms",
    "agent_type",
    "x",
    "y",
    "vx",
    "vy",
    "psi_rad",
    "length",
    "width",
)
CASES_COLUMNS = ("case_id", *RECORDED_COLUMNS)
PEDESTRIAN_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy")
NUMERIC_COLUMNS = tuple(c for c in CASES_COLUMNS if c != "agent_type")
INTEGER_COLUMNS = ("case_id", "track_id", "frame_id", "timestamp_ms")
VEHICLE_AGENT_TYPES = frozenset({"car", "truck", "bus", "truck_bus", "vehicle"})

FRAME_PERIOD_MS = 100  # 10 Hz: timestamp_ms == 100 * frame_id (+ a constant per file)
HEAD_BYTES = 1 << 16  # read first: header, emptiness, binary checks
BLOCK_BYTES = 1 << 22  # pyarrow's blocks; a longer line sends the file to the slow path
MAX_LINE_CHARS = 1 << 16  # a row is ~100 characters; below csv's field limit (131072)
QUOTE_CHARS = 40  # a cell or column name of a recognised recording is quoted up to this
MAX_ID = 1 << 53  # ids and times above are not exact as floats (and 100 * frame_id overflows)

_SPLIT_SUFFIX = re.compile(r"^(?P<scenario>.+?)_(train|val|test|obs)(_.*)?$")
_LINE_BREAK = re.compile(rb"\r\n|\r|\n")
# csv's own words for a line it cannot read, in a recording's terms
_CSV_PROBLEMS = {
    "unexpected end of data": "a quote is not closed on its line",
    "',' expected after '\"'": "text after a closing quote",
}


def scenario_name(path: Path) -> str:
    """Scenario from the folder (``.../DR_USA_Roundabout_FT/vehicle_tracks_000.csv``) or the
    file name (``DR_USA_Roundabout_FT_val.csv``, ``..._val_sample.csv``)."""
    stem = path.stem
    if stem.startswith(("vehicle_tracks", "pedestrian_tracks")):
        return path.parent.name or stem
    match = _SPLIT_SUFFIX.match(stem)
    return match.group("scenario") if match else stem


def _looks_binary(head: bytes) -> bool:
    """A NUL byte in the first line (the header: UTF-16 text, an image), or a quarter
    undecodable or control bytes: a latin-1 header, or a bad byte or a stray NUL in a row,
    is text with a bad line, not binary (such lines are rejected one at a time)."""
    if b"\x00" in head[: _first_line_end(head)[0]]:
        return True
    text = head.decode("utf-8", errors="replace")
    controls = sum(head.count(bytes([c])) for c in range(32) if c not in (9, 10, 12, 13))
    return text.count("\ufffd") + controls > len(head) / 4


def _binary_kind(head: bytes) -> str:
    """Why a file that :func:`_looks_binary` is refused, in words that say what to do where
    it is a common wrapping of a CSV: compressed, or text in UTF-16 (a spreadsheet's
    "Unicode text"); the recordings are UTF-8."""
    if head.startswith(b"\x1f\x8b"):
        return "gzip-compressed, not a CSV text file: decompress it (gunzip) first"
    if head.startswith((b"PK\x03\x04", b"\xfd7zXZ", b"BZh", b"\x28\xb5\x2f\xfd")):
        return "a compressed archive, not a CSV text file: extract it first"
    even, odd = head[0:512:2], head[1:512:2]
    if head.startswith((b"\xff\xfe", b"\xfe\xff")) or (
        len(head) >= 4 and (even.count(0) > len(even) * 0.9 or odd.count(0) > len(odd) * 0.9)
    ):
        return "UTF-16 text, not UTF-8: save the CSV as UTF-8"
    return "binary content, not a CSV text file"


def _first_line_end(data: bytes) -> tuple[int, int]:
    """(end of the first line, start of the second) in ``data``: its first LF, CRLF or bare
    CR; (len, len) where it has none."""
    match = _LINE_BREAK.search(data)
    return (match.start(), match.end()) if match else (len(data), len(data))


def _quoted(text: str) -> str:
    """``repr`` of a recognised recording's cell or column name, cut to QUOTE_CHARS."""
    return repr(text[:QUOTE_CHARS]) + ("..." if len(text) > QUOTE_CHARS else "")


def _recognised(names: list[str], expected: tuple[str, ...]) -> bool:
    """A recording's header: at least half of its columns, track_id or frame_id among them
    (one misspelt column is a recording with a bad header, /etc/passwd is not)."""
    present = set(names) & set(expected)
    return 2 * len(present) >= len(expected) and bool(present & {"track_id", "frame_id"})


def _header_layout(path: str, header: list[str]) -> tuple[str, list[str]]:
    """Return (layout, notes) or raise InputError naming the missing columns.

    The header is quoted only where it is a recording's (see :func:`_recognised`); a file
    that is not one is refused by name and reason, its content never echoed."""
    names = [h.strip() for h in header]
    present = set(names)
    if "psi_rad" not in present and set(PEDESTRIAN_COLUMNS) <= present:
        expected: tuple[str, ...] = PEDESTRIAN_COLUMNS
    else:
        expected = CASES_COLUMNS if "case_id" in present else RECORDED_COLUMNS
    if not _recognised(names, expected):
        for sep in (";", "\t", "|") if len(names) == 1 else ():
            split = [n.strip() for n in names[0].split(sep)]
            if _recognised(split, RECORDED_COLUMNS):
                raise InputError(
                    path,
                    "line 1",
                    f"wrong delimiter: fields appear separated by {sep!r}, expected ','",
                )
        lacks = [c for c in RECORDED_COLUMNS if c not in present]
        raise InputError(
            path,
            "file",
            f"not an INTERACTION recording: its header lacks the columns {','.join(lacks)}"
            + " ("
            + ("" if len(lacks) == len(RECORDED_COLUMNS) else f"of {','.join(RECORDED_COLUMNS)}, ")
            + "optionally after case_id)",
        )
    dup = sorted(n for n, c in Counter(names).items() if c > 1)
    if dup:
        listed = ", ".join(_quoted(n) for n in dup[:5])
        raise InputError(path, "line 1", f"duplicated column names in header: {listed}")
    if expected is PEDESTRIAN_COLUMNS:
        return "pedestrian", []
    missing = [c for c in expected if c not in present]
    extra = [n for n in names if n not in expected]
    if missing:
        unknown = f"; unrecognised: {', '.join(_quoted(n) for n in extra[:5])}" if extra else ""
        raise InputError(
            path,
            "line 1",
            f"header is missing column(s) {', '.join(missing)}; expected "
            f"{','.join(RECORDED_COLUMNS)} (optionally after case_id){unknown}",
        )
    notes = []
    if extra:
        more = f" and {len(extra) - 5} more" if len(extra) > 5 else ""
        notes.append(f"ignored extra column(s): {', '.join(map(_quoted, extra[:5]))}{more}")
    return ("cases" if "case_id" in present else "recorded"), notes


def fast_parse(
    path: Path, read_options: pacsv.ReadOptions, names: list[str], int_ids: bool = True
) -> dict[str, np.ndarray] | None:
    """Strict pyarrow parse; ``None`` when the file needs the line-by-line path.

    With ``int_ids`` the id and time columns are parsed as int64 (faster than floats, and no
    float-to-int copies later); a file that writes them as floats (``1.0``, the prediction
    split) is parsed again with them as float64."""
    types = {
        n: (pa.dictionary(pa.int32(), pa.string()) if n == "agent_type" else pa.float64())
        for n in names
    }
    if int_ids:
        types.update({n: pa.int64() for n in names if n in INTEGER_COLUMNS})
    wanted = [n for n in names if n in NUMERIC_COLUMNS or n == "agent_type"]
    convert = pacsv.ConvertOptions(
        column_types={n: types[n] for n in wanted},
        include_columns=wanted,  # extra columns are ignored: not even converted
        strings_can_be_null=False,
        quoted_strings_can_be_null=False,
    )
    try:
        return _stream_columns(path, read_options, convert)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return fast_parse(path, read_options, names, int_ids=False) if int_ids else None


def _stream_columns(
    path: Path, read_options: pacsv.ReadOptions, convert: pacsv.ConvertOptions
) -> dict[str, np.ndarray] | None:
    """The file's columns as numpy arrays, parsed block by block straight into them.

    Streaming keeps Arrow's memory at a few blocks and writes each value once, where a
    whole-file Arrow table converted to numpy held and touched every value twice (on 5 M rows
    1.05 GiB resident at the end of the parse instead of 0.72; fresh pages are what this
    project's virtual machines pay most for). ``None`` when a numeric field is empty (the
    line-by-line path names it)."""
    numeric = [n for n in convert.include_columns if n != "agent_type"]
    out = {n: np.empty(0, convert.column_types[n].to_pandas_dtype()) for n in numeric}
    kind_codes = np.empty(0, np.int32)
    kinds: dict[str, int] = {}  # agent_type string -> code, over all blocks
    size = path.stat().st_size
    n_rows = 0
    reader = pacsv.open_csv(path, read_options=read_options, convert_options=convert)
    for batch in reader:
        m = batch.num_rows
        if n_rows + m > kind_codes.shape[0]:  # grow: rows per block times blocks, then 1.5x
            capacity = (
                int(1.05 * m * size / read_options.block_size) + m
                if n_rows == 0
                else int(1.5 * kind_codes.shape[0])
            )
            capacity = max(capacity, n_rows + m)
            out = {n: grown_buffer(a, n_rows, capacity) for n, a in out.items()}
            kind_codes = grown_buffer(kind_codes, n_rows, capacity)
        for name in numeric:
            column = batch.column(name)
            if column.null_count:
                return None  # an empty field: let the slow path name it
            out[name][n_rows : n_rows + m] = column.to_numpy()
        column = batch.column("agent_type")  # each block has its own dictionary
        codes = [kinds.setdefault(k, len(kinds)) for k in column.dictionary.to_pylist()]
        kind_codes[n_rows : n_rows + m] = np.asarray(codes, np.int32)[column.indices.to_numpy()]
        n_rows += m
    columns: dict = {n: a[:n_rows] for n, a in out.items()}
    columns["agent_type"] = (list(kinds), kind_codes[:n_rows])
    return columns


def grown_buffer(array: np.ndarray, n_used: int, capacity: int) -> np.ndarray:
    """A ``capacity``-long array starting with ``array[:n_used]`` (the rest unwritten: pages
    that are never written are never resident)."""
    grown = np.empty(capacity, array.dtype)
    grown[:n_used] = array[:n_used]
    return grown


def slow_parse(
    result: FileReadResult, text: str, names: list[str], first_line: int
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Line-by-line parse naming every bad line; returns parseable rows and their lines.

    ``text`` is decoded with ``surrogateescape``: a line holding bytes that are not UTF-8 is
    rejected, and so is one longer than :data:`MAX_LINE_CHARS`. Lines end at LF, CRLF or a
    bare CR, and each is parsed as one row on its own (strict quoting): an unclosed quote
    or text after a closing quote rejects that line alone, where a reader over the whole
    text would continue the quoted field over the lines after it and lose them."""
    wanted = [(i, n) for i, n in enumerate(names) if n in NUMERIC_COLUMNS or n == "agent_type"]
    values: dict[str, list] = {n: [] for _, n in wanted}
    lines: list[int] = []
    # universal newlines: \n, \r\n and a bare \r end a line, as pyarrow reads them
    for offset, text_line in enumerate(io.StringIO(text, newline=None)):
        line = first_line + offset
        if len(text_line) > MAX_LINE_CHARS:
            result.reject_row(
                line,
                "line too long",
                f"{len(text_line)} characters, more than {MAX_LINE_CHARS}: not a row",
            )
            continue
        if not text_line.isascii() and not _is_utf8(text_line):
            result.reject_row(line, "not UTF-8 text", "the line has bytes that are not UTF-8")
            continue
        if not text_line.strip():
            continue  # blank line
        try:
            row = next(csv.reader([text_line.rstrip("\n")], strict=True), [])
        except csv.Error as err:
            problem = _CSV_PROBLEMS.get(str(err), str(err))
            result.reject_row(line, "unparseable line", f"{problem}; the line is not a row")
            continue
        if not row or (len(row) == 1 and not row[0].strip()):
            continue  # blank line
        if len(row) != len(names):
            result.reject_row(
                line, "wrong number of fields", f"expected {len(names)} fields, got {len(row)}"
            )
            continue
        parsed = {}
        for i, name in wanted:
            cell = row[i].strip()
            if name == "agent_type":
                parsed[name] = cell
                continue
            if not cell:
                result.reject_row(line, "empty value", f"column {name} is empty")
                break
            try:
                parsed[name] = float(cell)
            except ValueError:
                result.reject_row(
                    line, "non-numeric value", f"column {name}: {_quoted(cell)} is not a number"
                )
                break
        else:
            for name, v in parsed.items():
                values[name].append(v)
            lines.append(line)
    columns: dict = {
        n: np.asarray(v, dtype=np.float64) for n, v in values.items() if n != "agent_type"
    }
    kinds = sorted(set(values["agent_type"]))
    lookup = {k: i for i, k in enumerate(kinds)}
    columns["agent_type"] = (
        kinds,
        np.array([lookup[k] for k in values["agent_type"]], dtype=np.int64),
    )
    return columns, np.asarray(lines, dtype=np.int64)


def _is_utf8(text: str) -> bool:
    """Whether ``text`` (decoded with ``surrogateescape``) had only UTF-8 bytes."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _median_position(x: np.ndarray, y: np.ndarray, keep: np.ndarray) -> tuple[float, float]:
    """Median (x, y) of the kept rows, from every k-th row (at most ~65 k of them): the
    centre of a site-sized box, which needs no exact median (nor a copy of 5 M rows)."""
    step = max(1, x.shape[0] >> 16)
    sample = keep[::step]
    if not sample.any():  # every sampled row rejected: use all kept rows
        step, sample = 1, keep
    return float(np.median(x[::step][sample])), float(np.median(y[::step][sample]))


def _outside(col: np.ndarray, low: float, high: float) -> np.ndarray | None:
    """Rows of ``col`` outside [low, high], or ``None`` when there are none: two reductions
    instead of two masks on a clean file (a NaN, already rejected, builds the mask)."""
    if col.size == 0 or (col.min() >= low and col.max() <= high):
        return None
    return (col < low) | (col > high)


def _reject_out_of_bounds(reject, columns: dict[str, np.ndarray], keep, ic: IngestConfig) -> None:
    """Physically impossible rows (``[ingest]`` bounds), before any arithmetic on them:
    1e308 would overflow differences and fake interactions. ~60 ms on 5 M clean
    rows."""
    x, y = columns["x"], columns["y"]
    bound = ic.max_abs_position_m
    far = [m for m in (_outside(x, -bound, bound), _outside(y, -bound, bound)) if m is not None]
    if far:
        reject(np.logical_or.reduce(far), "position out of bounds", f"|x| or |y| > {bound:g} m")
    if keep.any():
        cx, cy = _median_position(x, y, keep)
        e = ic.max_offset_from_median_m
        far = [
            m for m in (_outside(x, cx - e, cx + e), _outside(y, cy - e, cy + e)) if m is not None
        ]
        if far:
            reject(
                np.logical_or.reduce(far),
                "position far from the recording",
                f"x or y is more than {e:g} m from the file's median position ({cx:.0f}, {cy:.0f})",
            )
    vx, vy, v_max = columns["vx"], columns["vy"], ic.max_speed_mps
    if vx.size and not (
        max(vx.max(), -vx.min()) ** 2 + max(vy.max(), -vy.min()) ** 2 <= v_max**2
    ):  # squares, not hypot (7x slower); an overflow to inf is rejected all the same
        reject(vx * vx + vy * vy > v_max**2, "speed out of bounds", f"speed > {v_max:g} m/s")
    length, width = columns["length"], columns["width"]
    odd = [
        m
        for m in (
            _outside(length, ic.min_length_m, ic.max_length_m),
            _outside(width, ic.min_width_m, ic.max_width_m),
        )
        if m is not None
    ]
    if odd:
        reject(
            np.logical_or.reduce(odd),
            "size out of bounds",
            f"length not in [{ic.min_length_m:g}, {ic.max_length_m:g}] m "
            f"or width not in [{ic.min_width_m:g}, {ic.max_width_m:g}] m",
        )
    psi = _outside(columns["psi_rad"], -ic.max_abs_heading_rad, ic.max_abs_heading_rad)
    if psi is not None:
        reject(psi, "heading out of bounds", f"|psi_rad| > {ic.max_abs_heading_rad:.4g} rad")


def _validate_rows(
    result: FileReadResult,
    columns: dict[str, np.ndarray],
    lines: np.ndarray,
    layout: str,
    ic: IngestConfig,
) -> TrackTable | None:
    """Vectorised row checks; every rejected row is counted with its reason."""
    n = lines.shape[0]
    keep = np.ones(n, dtype=bool)

    def reject(mask: np.ndarray, reason: str, detail: str) -> None:
        mask = mask & keep
        if mask.any():
            result.reject_rows(lines[mask], reason, detail)
            keep[mask] = False

    if layout == "recorded":
        columns["case_id"] = np.full(n, -1, dtype=np.int64)
    for name in NUMERIC_COLUMNS:
        col = columns[name]
        if col.dtype.kind == "f":  # ids parsed as integers are finite integers already
            reject(~np.isfinite(col), "non-finite value", f"column {name} is NaN or infinite")
    for name in INTEGER_COLUMNS:
        col = columns[name]
        if col.dtype.kind != "f":
            continue
        with np.errstate(invalid="ignore"):
            reject(
                np.isfinite(col) & (col != np.round(col)),
                "non-integer id",
                f"column {name} is not an integer",
            )
    for name in INTEGER_COLUMNS:  # before the float ids' casts (1e308 does not fit int64)
        col = columns[name]
        reject((col >= MAX_ID) | (col <= -MAX_ID), "id out of range", f"|{name}| >= 2**53")
    reject(columns["timestamp_ms"] < 0, "negative timestamp", "timestamp_ms is negative")
    reject(columns["frame_id"] < 0, "negative frame id", "frame_id is negative")
    reject(columns["track_id"] < 0, "negative track id", "track_id is negative")
    reject(
        (columns["length"] <= 0) | (columns["width"] <= 0),
        "non-positive size",
        "length or width is not positive",
    )
    with np.errstate(over="ignore", invalid="ignore"):  # rows rejected above may be inf/NaN
        _reject_out_of_bounds(reject, columns, keep, ic)
    kinds, kind_index = columns["agent_type"]
    vehicle_kinds = np.array([str(k).strip().lower() in VEHICLE_AGENT_TYPES for k in kinds])
    is_vehicle = vehicle_kinds[kind_index] if len(kinds) else np.zeros(n, dtype=bool)
    if (~is_vehicle & keep).any():
        bad = sorted({str(k) for k, ok in zip(kinds, vehicle_kinds, strict=True) if not ok})[:5]
        listed = ", ".join(map(_quoted, bad))
        reject(~is_vehicle, "not a vehicle", f"agent_type {listed} is not a car")
    if not keep.any():
        return None
    pick = (lambda v: v) if keep.all() else (lambda v: v[keep])  # no copies when all is well
    table = TrackTable(
        case_id=pick(columns["case_id"]).astype(np.int64, copy=False),
        track_id=pick(columns["track_id"]).astype(np.int64, copy=False),
        frame_id=pick(columns["frame_id"]).astype(np.int64, copy=False),
        timestamp_ms=pick(columns["timestamp_ms"]).astype(np.int64, copy=False),
        x_m=pick(columns["x"]),
        y_m=pick(columns["y"]),
        vx_mps=pick(columns["vx"]),
        vy_mps=pick(columns["vy"]),
        psi_rad=pick(columns["psi_rad"]),
        length_m=pick(columns["length"]),
        width_m=pick(columns["width"]),
        line=pick(lines),
    )
    columns.clear()
    # sort if needed (stable: for duplicates the earlier line wins)
    dc, dt, df = np.diff(table.case_id), np.diff(table.track_id), np.diff(table.frame_id)
    in_order = (dc > 0) | ((dc == 0) & ((dt > 0) | ((dt == 0) & (df >= 0))))
    if not in_order.all():
        if layout == "recorded":  # split files are ordered by frame by design
            result.notes.append("rows were not sorted by (track_id, frame_id); sorted them")
        table = table.take(np.lexsort((table.line, table.frame_id, table.track_id, table.case_id)))
        dc, dt, df = np.diff(table.case_id), np.diff(table.track_id), np.diff(table.frame_id)
    dup = np.concatenate([[False], (dc == 0) & (dt == 0) & (df == 0)])
    del dc, dt, df
    if dup.any():
        result.reject_rows(
            table.line[dup],
            "duplicated (track_id, frame_id)",
            "a row for this track and frame came earlier; kept the first",
        )
        table = table.take(~dup)
    # timestamps: one constant offset per file from 100 ms per frame
    offset = table.timestamp_ms - FRAME_PERIOD_MS * table.frame_id
    typical = int(np.median(offset))
    off = np.abs(offset - typical) > 1
    if off.any():
        result.reject_rows(
            table.line[off],
            "timestamp inconsistent with frame_id",
            f"timestamp_ms is not {FRAME_PERIOD_MS} * frame_id + {typical} (non-monotonic or wrong clock)",
        )
        table = table.take(~off)
    return table


def _file_contains(path: Path, token: bytes, chunk: int = 1 << 24) -> bool:
    """Whether the file contains ``token``, reading it in chunks (bounded memory)."""
    with path.open("rb") as f:
        tail = b""
        while block := f.read(chunk):
            if token in tail + block[: len(token)] or token in block:
                return True
            tail = block[-len(token) + 1 :] if len(token) > 1 else b""
    return False


def _quotes_and_bare_crs(path: Path, chunk: int = 1 << 24) -> tuple[bool, int]:
    """Whether the file has a quote, and how many of its CR bytes are not followed by LF,
    in one pass (bounded memory; a chunk without either costs two memchr)."""
    quote, count = False, 0
    with path.open("rb") as f:
        carry = b""
        while block := f.read(chunk):
            block = carry + block
            carry = block[-1:] if block.endswith(b"\r") else b""  # its LF may come next
            if carry:
                block = block[:-1]
            quote = quote or b'"' in block
            if b"\r" in block:
                count += block.count(b"\r") - block.count(b"\r\n")
        count += len(carry)
    return quote, count


def _ids_look_integer(data: bytes, names: list[str]) -> bool:
    """Whether the first data row writes its ids as plain integers (``12``, not ``12.0``)."""
    row = data[: _first_line_end(data)[0]].split(b",")
    ids = [row[i].strip() for i, n in enumerate(names) if n in INTEGER_COLUMNS and i < len(row)]
    return bool(ids) and all(v.lstrip(b"-").isdigit() for v in ids)


def _pedestrian_ids(path: Path, read_options: pacsv.ReadOptions, bom: bool) -> list:
    """The track id of every row of a pedestrian file (they are counted, not paired)."""
    try:
        return pacsv.read_csv(
            path,
            read_options=read_options,
            convert_options=pacsv.ConvertOptions(
                include_columns=["track_id"], column_types={"track_id": pa.string()}
            ),
            parse_options=pacsv.ParseOptions(invalid_row_handler=lambda row: "skip"),
        ).column("track_id")
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # a line over a block, bytes not UTF-8
        lines = path.read_bytes()[3 if bom else 0 :].split(b"\n")[1:]
        return [line.split(b",", 1)[0].strip() for line in lines if line.strip()]


def read_track_file(path: str | Path, ic: IngestConfig | None = None) -> FileReadResult:
    """Read and validate one INTERACTION CSV; ``ic`` gives the rows' physical bounds (the
    defaults when ``None``).

    Raises :class:`InputError` when the file cannot be used at all (unreadable, binary,
    empty, no header, wrong delimiter, not a recording's header); bad rows are rejected and
    counted in the returned result instead.
    """
    ic = IngestConfig() if ic is None else ic
    path = Path(path)
    name = str(path)
    result = FileReadResult(path=name, layout="unknown", scenario=scenario_name(path))
    try:
        with path.open("rb") as f:
            head = f.read(HEAD_BYTES)
            size = path.stat().st_size
    except OSError as err:
        raise InputError(name, "file", f"cannot read ({err.strerror or err})") from None
    whole = len(head) == size  # the head is the whole file
    if not head.strip() and (whole or not path.read_bytes().strip()):
        raise InputError(name, "file", "empty file")
    bom = head.startswith(b"\xef\xbb\xbf")
    if bom:
        head = head[3:]
        result.notes.append("UTF-8 byte-order mark skipped")
    if _looks_binary(head[:8192]):
        raise InputError(name, "file", _binary_kind(head))
    header_end, body_start = _first_line_end(head)  # LF, CRLF or a bare CR
    if header_end == len(head) and not whole:
        raise InputError(name, "line 1", f"no line break in the first {HEAD_BYTES} bytes")
    header_text = head[:header_end].decode("utf-8", errors="replace")
    try:  # within HEAD_BYTES: below csv's field limit
        header = next(csv.reader([header_text], strict=True), [])
    except csv.Error as err:
        problem = _CSV_PROBLEMS.get(str(err), str(err))
        raise InputError(name, "line 1", f"the header cannot be read as CSV: {problem}") from None
    layout, notes = _header_layout(name, header)  # latin-1 names: unrecognised -> refused
    result.layout = layout
    if "\ufffd" in header_text:
        result.notes.append("header is not UTF-8 text (its bad bytes were replaced)")
    result.notes.extend(notes)
    names = [h.strip() for h in header]
    if header_end == len(head) or (whole and not head[body_start:].strip()):
        raise InputError(name, "file", "header only, no data rows")
    quote, bare_cr = _quotes_and_bare_crs(path)
    if bare_cr:
        result.notes.append(
            f"{bare_cr} line(s) end with a bare carriage return (CR), read as line breaks "
            "(line numbers count them)"
        )
    # pyarrow reads the file itself (no copy of it in memory); it skips a BOM and the header
    read_options = pacsv.ReadOptions(column_names=names, skip_rows=1, block_size=BLOCK_BYTES)
    if layout == "pedestrian":
        ids = _pedestrian_ids(path, read_options, bom)
        result.rows_read = len(ids)
        result.pedestrian_tracks = len(set(ids)) if isinstance(ids, list) else len(ids.unique())
        result.notes.append(
            f"pedestrian/bicycle tracks recognised ({result.pedestrian_tracks} tracks, "
            f"{result.rows_read} rows); not paired"
        )
        return result
    columns = (
        None  # quotes and bare CRs: the line-by-line path (one row per line, exact numbers)
        if bare_cr or quote
        else fast_parse(path, read_options, names, _ids_look_integer(head[body_start:], names))
    )
    pa.default_memory_pool().release_unused()  # parse buffers back to the OS, not kept pooled
    if columns is not None:
        n_rows = len(columns["frame_id"])
        notes = list(result.notes)
        result.rows_read = n_rows
        result.table = _validate_rows(
            result, columns, np.arange(2, n_rows + 2, dtype=np.int64), layout, ic
        )
        # line numbers assume no blank lines (pyarrow skips them): checked only when a row
        # was rejected, and then the line-by-line path names the exact lines
        if not result.rejected_row_count or not (
            _file_contains(path, b"\n\n") or _file_contains(path, b"\n\r\n")
        ):
            return result
        result.table, result.notes = None, notes
        result.rejections.clear()
        result.rejected_row_counts.clear()
    data = path.read_bytes()[3 if bom else 0 :]
    text = data[_first_line_end(data)[1] :].decode("utf-8", errors="surrogateescape")
    del data
    columns, lines = slow_parse(result, text, names, first_line=2)
    result.rows_read = len(lines) + result.rejected_row_count
    if len(lines):
        result.table = _validate_rows(result, columns, lines, layout, ic)
    return result
