"""The sweep's table: a journal of finished points, and runs.csv / runs.parquet sorted by grid index.

``runs.jsonl`` gets one line per point as it finishes (flushed), so an interrupted sweep keeps
every finished point and ``--resume`` knows which are left.  Floats are written with ``repr``,
which reads back to the same number: the table is exact.
"""
from __future__ import annotations

import contextlib
import csv
import json
import os
from pathlib import Path

from ..core.errors import SceneError
from ..fileio import atomic_path, write_text_atomic
from .columns import RECORD_COLUMNS

JOURNAL = "runs.jsonl"
#: a record is well under 2 kB, and a grid has at most 10 000 points
MAX_JOURNAL_BYTES = 64 * 2 ** 20


def columns(parameter_names) -> list:
    return ["index", *parameter_names, *RECORD_COLUMNS]


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


class OutputError(OSError):
    """Writing one of the sweep's files failed (a full disk, a file too large); names the file."""

    def __init__(self, path, exc: OSError):
        super().__init__(exc.errno, exc.strerror or str(exc), str(path))
        self.path = Path(path)

    def __str__(self) -> str:
        return f"writing {str(self.path)!r} failed ({self.strerror})"


@contextlib.contextmanager
def writing(path):
    """Turn an ``OSError`` while writing ``path`` into an ``OutputError`` naming it."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(path, exc) from None


class JournalError(SceneError):
    """A journal line that does not belong to this sweep's grid."""


def append_record(out_dir, record: dict) -> None:
    path = Path(out_dir) / JOURNAL
    with writing(path), open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps({k: _jsonable(v) for k, v in record.items()}) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _jsonable_values(values: dict) -> dict:
    return json.loads(json.dumps({k: _jsonable(v) for k, v in values.items()}))


def read_journal(out_dir, repair: bool = False, points=None, fingerprint=None) -> dict:
    """Grid index -> record of every finished point.

    A torn last line (the sweep killed while writing it) is skipped; ``repair=True`` also drops
    it from the file, so that the next record does not continue it.  With ``points`` (the
    grid) and ``fingerprint`` (the manifest's), every other line must prove it is one of this
    grid's points: this sweep's fingerprint, an index in the grid, that point's values, once;
    anything else is a ``JournalError`` naming the line, and the file is left as it is.
    """
    path = Path(out_dir) / JOURNAL
    records = {}
    if not path.exists():
        return records
    if not path.is_file():  # a FIFO or a device would hang or never end
        raise JournalError(f"--resume: {path} is not a regular file (not a sweep journal)")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_JOURNAL_BYTES + 1)
        if len(raw) > MAX_JOURNAL_BYTES:
            raise JournalError(f"--resume: {path} is larger than {MAX_JOURNAL_BYTES // 2 ** 20} MiB "
                               f"(a sweep's journal is far smaller)")
        lines = raw.decode("utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise JournalError(f"--resume: cannot read {path} ({' '.join(str(exc).split())})") from None
    good = []
    for number, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
            index = record["index"]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, RecursionError):
            if number == len(lines):  # torn by a kill mid-write: that point simply runs again
                continue
            if points is None:
                continue
            raise JournalError(f"--resume: {path} line {number} is not a sweep record "
                               f"(remove it, or start a new sweep)") from None
        if points is not None:
            _check_record(path, number, record, points, fingerprint, records)
        elif isinstance(index, bool) or not isinstance(index, int):
            continue
        records[index] = record
        good.append(line)
    if repair and len(good) != len(lines):
        with writing(path):
            write_text_atomic(path, "".join(line + "\n" for line in good))
    return records


def _check_record(path, number, record, points, fingerprint, records) -> None:
    where = f"--resume: {path} line {number}"
    if record.get("sweep") != fingerprint:
        raise JournalError(f"{where} belongs to another sweep (its grid fingerprint "
                           f"{record.get('sweep')!r} is not this sweep.toml's {fingerprint!r}); "
                           f"remove the foreign lines, or resume the sweep they came from")
    index = record["index"]
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(points):
        raise JournalError(f"{where}: index must be an integer in 0..{len(points) - 1} (got {index!r})")
    if index in records:
        raise JournalError(f"{where}: point {index} is recorded twice")
    expected = _jsonable_values(points[index].values)
    if any(record.get(k) != v for k, v in expected.items()):
        raise JournalError(f"{where}: point {index}'s values {({k: record.get(k) for k in expected})} "
                           f"are not the grid's {expected}")
    if record.get("status") not in ("ok", "diverged", "error"):
        raise JournalError(f"{where}: status must be ok, diverged or error (got {record.get('status')!r})")


def sorted_rows(records: dict, parameter_names) -> list:
    cols = columns(parameter_names)
    return [{c: records[i].get(c) for c in cols} for i in sorted(records)]


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return ",".join(_cell(v) for v in value)
    return str(value)


def write_csv(path, rows, cols) -> None:
    """runs.csv, whole or not at all: a failed write leaves the previous table as it was."""
    with writing(path), atomic_path(path) as temp, open(temp, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in cols])


def write_parquet(path, rows, cols) -> bool:
    """runs.parquet where pyarrow is installed; False (nothing written) where it is not."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data = {}
    for c in cols:
        values = [row.get(c) for row in rows]
        if any(isinstance(v, float) for v in values) and all(
                v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values):
            values = [None if v is None else float(v) for v in values]  # 1e3 and 1500.0 in one column
        data[c] = values
    with writing(path), atomic_path(path) as temp:
        pq.write_table(pa.table(data), temp)
    return True
