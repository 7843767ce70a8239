"""Tick-log export: MATLAB .mat and a clean CSV, streamed from the log file in bounded memory.

The .mat is MATLAB level 5 (what ``scipy.io.loadmat`` and MATLAB read): one column vector per log
column plus ``units``. Each column is written as its own compressed element, built from per-column
scratch files filled in one pass over the CSV, so memory stays at one chunk of rows whatever the
log's length. Every output goes through :func:`pneumo_cli.runfolder.open_output`: all or nothing,
and a symlink or a device is written through, never replaced.
"""

from __future__ import annotations

import struct
import tempfile
import zlib
from pathlib import Path

from pneumo_cli.recorder import COLUMNS, UNITS, iter_csv
from pneumo_cli.runfolder import RunFolderError, open_output

MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX, MI_COMPRESSED = 1, 5, 6, 9, 14, 15
MX_DOUBLE_CLASS = 6
BLOCK = 1 << 20


def _units_for(names) -> list[str]:
    unit = dict(zip(COLUMNS, UNITS))
    return [f"{name} [{unit.get(name, '')}]" for name in names]


def _matrix_header(name: str, n: int) -> bytes:
    """The miMATRIX element of an n-by-1 double column, up to the start of its data."""
    raw = name.encode("ascii")
    padded = raw + b"\0" * (-len(raw) % 8)
    body = (
        struct.pack("<II", MI_UINT32, 8) + struct.pack("<II", MX_DOUBLE_CLASS, 0)
        + struct.pack("<II", MI_INT32, 8) + struct.pack("<ii", n, 1)
        + struct.pack("<II", MI_INT8, len(raw)) + padded
        + struct.pack("<II", MI_DOUBLE, 8 * n)
    )
    return struct.pack("<II", MI_MATRIX, len(body) + 8 * n) + body


MI_UINT16, MX_CHAR_CLASS = 4, 4


def _mat_header() -> bytes:
    """The 128-byte level 5 header: text, no subsystem data, version 0x0100, little-endian ('IM')."""
    text = b"MATLAB 5.0 MAT-file, written by pneumo"
    return text.ljust(116, b" ") + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"


def _char_matrix(name: str, rows: list[str]) -> bytes:
    """An n-by-L char array (each row padded with spaces, as MATLAB stores a char matrix), UTF-16
    code units in column-major order."""
    width = max((len(r) for r in rows), default=0)
    padded = [r.ljust(width) for r in rows]
    codes = [ord(padded[i][j]) for j in range(width) for i in range(len(rows))]
    if any(c > 0xFFFF for c in codes):
        raise ValueError(f"{name}: a character outside the basic plane")
    data = struct.pack(f"<{len(codes)}H", *codes)
    raw = name.encode("ascii")
    body = (
        struct.pack("<II", MI_UINT32, 8) + struct.pack("<II", MX_CHAR_CLASS, 0)
        + struct.pack("<II", MI_INT32, 8) + struct.pack("<ii", len(rows), width)
        + struct.pack("<II", MI_INT8, len(raw)) + raw + b"\0" * (-len(raw) % 8)
        + struct.pack("<II", MI_UINT16, len(data)) + data + b"\0" * (-len(data) % 8)
    )
    return struct.pack("<II", MI_MATRIX, len(body)) + body


def _write_units(handle, names) -> None:
    """The file header and the ``units`` char matrix ("t [s]", ...), uncompressed: a few hundred
    bytes, which compressing would not shrink."""
    handle.write(_mat_header())
    handle.write(_char_matrix("units", _units_for(names)))


def _column_files(csv_path: Path, scratch: Path) -> tuple[list[str], list, int]:
    header: list[str] = []
    files: list = []
    rows = 0
    for header, table in iter_csv(csv_path):
        if not files:
            files = [tempfile.TemporaryFile(dir=scratch) for _ in header]
        for i, handle in enumerate(files):
            handle.write(table[:, i].astype("<f8").tobytes())
        rows += len(table)
    return header, files, rows


def write_mat_from_csv(path: Path, csv_path: Path, compress: bool = True) -> int:
    """Write ``path`` (.mat) from the tick log at ``csv_path``; returns the number of rows.
    Raises :class:`~pneumo_cli.recorder.LogError` on a malformed log (nothing is written then)."""
    path = Path(path)
    scratch = Path(path).parent if Path(path).parent.is_dir() else Path(tempfile.gettempdir())
    try:
        header, files, rows = _column_files(csv_path, scratch if _writable(scratch) else Path(tempfile.gettempdir()))
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        return write_mat_from_column_files(path, header, files, rows, compress)
    finally:
        for column in files:
            column.close()


def write_mat_from_column_files(path: Path, names: list[str], files: list, rows: int, compress: bool = True) -> int:
    """Write ``path`` (.mat) from one binary file of little-endian doubles per column (``rows``
    each), as :func:`write_mat_from_csv` does from the scratch files it fills; returns ``rows``.
    A streamed compiled run gathers its columns so (``pneumo_cli.fast.logfile.StreamedRun``)."""
    path = Path(path)
    scratch = path.parent if path.parent.is_dir() else Path(tempfile.gettempdir())

    def blocks_of(i: int, name: str):
        files[i].flush()
        files[i].seek(0)
        return _blocks(files[i], _matrix_header(name, rows))

    _write_elements(path, names, blocks_of, compress, scratch if _writable(scratch) else None)
    return rows


def write_mat_columns(path: Path, columns: dict, compress: bool = True) -> int:
    """Write ``path`` (.mat) from columns in memory, in :data:`COLUMNS` order, in the same layout
    as :func:`write_mat_from_csv`; returns the number of rows. A compiled run passes its table
    as ``log.csv`` holds it (``pneumo_cli.fast.csvformat.as_logged``), so both files agree."""
    import numpy as np

    names = [name for name in COLUMNS if name in columns] + [name for name in columns if name not in COLUMNS]
    rows = len(columns[names[0]]) if names else 0

    def blocks_of(_i: int, name: str):
        return _matrix_header(name, rows), np.ascontiguousarray(columns[name], dtype="<f8").tobytes()

    _write_elements(Path(path), names, blocks_of, compress, None)
    return rows


def _write_elements(path: Path, names: list[str], blocks_of, compress: bool, scratch: Path | None) -> None:
    """The header, ``units`` and one element per name (``blocks_of(i, name)``: its bytes in blocks)."""
    try:
        with open_output(path, "wb") as target:
            # A pipe or a terminal cannot seek back to patch sizes: build the file aside, then copy.
            out = target if _seekable(target) else tempfile.TemporaryFile(dir=scratch)
            _write_units(out, names)
            for i, name in enumerate(names):
                _put_element(out, blocks_of(i, name), compress)
            if out is not target:
                out.seek(0)
                while block := out.read(BLOCK):
                    target.write(block)
                out.close()
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _put_element(out, blocks, compress: bool) -> None:
    """One element from its bytes in blocks, as an miCOMPRESSED element (its size patched in after)
    or as it is."""
    if not compress:
        for block in blocks:
            out.write(block)
        return
    tag_at = out.tell()
    out.write(struct.pack("<II", MI_COMPRESSED, 0))
    packer = zlib.compressobj(6)
    size = 0
    for block in blocks:
        data = packer.compress(block)
        size += len(data)
        out.write(data)
    data = packer.flush()
    size += len(data)
    out.write(data)
    end = out.tell()
    out.seek(tag_at)
    out.write(struct.pack("<II", MI_COMPRESSED, size))
    out.seek(end)


def _blocks(column, head: bytes):
    yield head
    while True:
        block = column.read(BLOCK)
        if not block:
            return
        yield block


def _seekable(handle) -> bool:
    try:
        return handle.seekable()
    except (OSError, ValueError):
        return False


def _writable(folder: Path) -> bool:
    import os

    return os.access(folder, os.W_OK | os.X_OK)


def write_mat(path: Path, log: dict) -> None:
    """A log already in memory to .mat (scipy's writer)."""
    from scipy.io import savemat

    data = {name: log[name] for name in COLUMNS if name in log}
    data["units"] = _units_for(COLUMNS)
    try:
        with open_output(path, "wb") as handle:
            savemat(handle, data, do_compression=_seekable(handle), oned_as="column")
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None


def write_csv_from_csv(path: Path, csv_path: Path) -> int:
    """A clean copy of the tick log (10 significant digits), streamed chunk by chunk."""
    import numpy as np

    rows = 0
    try:
        with open_output(path, "w", newline="") as out:
            for header, table in iter_csv(csv_path):
                if rows == 0:
                    out.write(",".join(header) + "\n")
                if len(table):
                    np.savetxt(out, table, delimiter=",", fmt="%.10g")
                rows += len(table)
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return rows


def write_csv(path: Path, log: dict) -> None:
    """A log already in memory to CSV."""
    import numpy as np

    names = [n for n in COLUMNS if n in log]
    table = np.column_stack([log[n] for n in names]) if names else np.zeros((0, 0))
    try:
        with open_output(path, "w", newline="") as out:
            out.write(",".join(names) + "\n")
            if table.size:
                np.savetxt(out, table, delimiter=",", fmt="%.10g")
    except OSError as exc:
        raise RunFolderError(f"{path}: cannot write: {exc.strerror or exc}") from None


def plot_log(log: dict, folder: Path, **options) -> list[Path]:
    """:func:`pneumo_cli.plots.plot_run` with Agg drawing long lines in chunks of 1000 vertices:
    a long run's dense (decimated) trace then costs about the memory of a short one's."""
    import matplotlib

    from pneumo_cli import plots

    with matplotlib.rc_context({"agg.path.chunksize": 1000}):
        return plots.plot_run(log, folder, **options)
