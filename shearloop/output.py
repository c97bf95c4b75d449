"""Writing simulation output: sample rows (CSV or Parquet) and summaries (JSON).

Rows are dicts keyed by :data:`sim_server.simulation.COLUMNS`. The CSV writer writes the header
when it is opened and flushes every row, so an interrupted run keeps every completed sample. The
Parquet writer needs ``pyarrow`` (not a dependency of this project); it keeps the rows in memory
and writes the file when closed (also on interruption), since a Parquet file is only readable once
its footer is written.
"""
from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

__all__ = [
    "OutputError",
    "RowWriter",
    "CsvRowWriter",
    "ParquetRowWriter",
    "open_row_writer",
    "check_writable",
    "json_safe",
    "write_summary_json",
    "atomic_file",
]

ROW_FORMATS = (".csv", ".parquet")


class OutputError(ValueError):
    """An output file cannot be written; ``str(err)`` is the user-facing message."""


def _plain(v: Any) -> Any:
    """numpy scalars -> Python int/float/bool; other values unchanged."""
    if isinstance(v, bool):
        return v
    if hasattr(v, "item") and callable(v.item) and getattr(v, "shape", None) == ():
        return v.item()
    return v


@contextmanager
def atomic_file(path: str | os.PathLike[str], mode: str = "w", **open_kw: Any) -> Iterator[Any]:
    """Write ``path`` whole or not at all: yields a temporary file beside it (``.tmp-*``), which is
    flushed, fsynced, made ``0644`` and renamed onto ``path`` when the block ends cleanly; on any
    exception (or a kill) ``path`` keeps its old content and the temporary is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent)
    try:
        with os.fdopen(fd, mode, **open_kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable(path: str | os.PathLike[str], what: str) -> Path:
    """Fail early (OutputError) when ``path`` cannot be created, before a long run starts."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OutputError(f"{what} '{p}': is a directory")
    if not parent.is_dir():
        raise OutputError(f"{what} '{p}': directory '{parent}' does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{what} '{p}': directory '{parent}' is not writable")
    return p


class RowWriter:
    """Base class: ``write(row)`` per sample, ``close()`` at the end (idempotent)."""

    path: Path
    rows_written: int = 0

    def write(self, row: Mapping[str, Any]) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def __enter__(self) -> "RowWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CsvRowWriter(RowWriter):
    """CSV with a header of ``columns``; every row is flushed as soon as it is written."""

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str]):
        self.path = check_writable(path, "--out")
        self.columns = list(columns)
        try:
            self._fh = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"--out '{self.path}': cannot open: {exc.strerror or exc}") from None
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.columns)
        self._fh.flush()
        self.rows_written = 0

    def write(self, row: Mapping[str, Any]) -> None:
        self._csv.writerow([_plain(row.get(c, math.nan)) for c in self.columns])
        self._fh.flush()
        self.rows_written += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


def _require_pyarrow() -> Any:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise OutputError(
            "writing .parquet needs pyarrow, which is not installed; "
            "write .csv instead (--out FILE.csv) or install it (pip install pyarrow)"
        ) from None
    import pyarrow

    return pyarrow


class ParquetRowWriter(RowWriter):
    """Parquet file of ``columns`` (needs pyarrow); written on ``close()``."""

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str]):
        self._pa = _require_pyarrow()
        self.path = check_writable(path, "--out")
        self.columns = list(columns)
        self._rows: list[dict[str, Any]] = []
        self._closed = False
        self.rows_written = 0

    def write(self, row: Mapping[str, Any]) -> None:
        self._rows.append({c: _plain(row.get(c, math.nan)) for c in self.columns})
        self.rows_written += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        import pyarrow.parquet as pq

        pa = self._pa
        table = pa.table({c: [r[c] for r in self._rows] for c in self.columns}) if self._rows else \
            pa.table({c: pa.array([], type=pa.float64()) for c in self.columns})
        try:
            pq.write_table(table, self.path)
        except OSError as exc:
            raise OutputError(f"--out '{self.path}': cannot write: {exc}") from None


def open_row_writer(path: str | os.PathLike[str], columns: Sequence[str]) -> RowWriter:
    """A writer chosen by the file extension (.csv or .parquet)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return CsvRowWriter(path, columns)
    if suffix == ".parquet":
        return ParquetRowWriter(path, columns)
    got = f"'{suffix}'" if suffix else "no extension"
    raise OutputError(f"--out '{path}': unsupported file type ({got}); use FILE.csv or FILE.parquet")


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` that strict JSON can hold: NaN/inf -> None, numpy scalars -> Python."""
    obj = _plain(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):
        return json_safe(obj.tolist())
    return obj


def write_summary_json(path: str | os.PathLike[str], summary: Mapping[str, Any]) -> Path:
    p = check_writable(path, "--summary-json")
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False, sort_keys=False)
    try:
        p.write_text(text + "\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"--summary-json '{p}': cannot write: {exc.strerror or exc}") from None
    return p


def read_csv_rows(path: str | os.PathLike[str]) -> list[dict[str, float]]:
    """Rows of a CSV written by :class:`CsvRowWriter`, values as floats (for tests and tools)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
