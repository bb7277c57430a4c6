"""The sweep's table: a journal of finished points, and runs.csv / runs.parquet sorted by grid index.

``runs.jsonl`` gets one line per point as it finishes (flushed), so an interrupted sweep keeps
every finished point and ``--resume`` knows which are left.  Floats are written with ``repr``,
which reads back to the same number: the table is exact.
"""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from .columns import RECORD_COLUMNS

JOURNAL = "runs.jsonl"


def columns(parameter_names) -> list:
    return ["index", *parameter_names, *RECORD_COLUMNS]


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


def append_record(out_dir, record: dict) -> None:
    with open(Path(out_dir) / JOURNAL, "a", encoding="utf-8") as f:
        f.write(json.dumps({k: _jsonable(v) for k, v in record.items()}) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_journal(out_dir, repair: bool = False) -> dict:
    """Grid index -> record of every finished point.

    A torn line (the sweep killed while writing it) is skipped; ``repair=True`` also drops it
    from the file, so that the next record does not continue it.
    """
    path = Path(out_dir) / JOURNAL
    records = {}
    if not path.exists():
        return records
    good = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
            index = int(record["index"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        records[index] = record
        good.append(line)
    if repair:
        path.write_text("".join(line + "\n" for line in good), encoding="utf-8")
    return records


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
    with open(path, "w", newline="", encoding="utf-8") as f:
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
    pq.write_table(pa.table(data), path)
    return True
