"""The campaign's manifest: one complete JSON line per finished (trial, controller).

``manifest.jsonl`` is appended by the coordinator as results arrive, one ``write`` of a whole
line each, flushed, and fsync'ed after every batch. So an interrupted campaign (Ctrl-C, a
killed coordinator) leaves complete lines and at most one torn last line, which ``open``
cuts off before appending again. A key (index, controller) is written at most once: a
result that comes again (a batch Dask ran a second time after a worker died) is dropped,
and resume runs exactly the keys that have no line.

A line holds ``index``, ``controller``, ``seed`` (the campaign's), ``status``
(ok | diverged | failed), ``error``, ``dispersions`` (every dispersed value as the trial
used it, under the scenario key it sets), ``metrics``, ``wall_s`` (the trial's share of
its batch's wall time, from a steady clock [s]), ``worker`` and ``e_norm_1hz`` (|e| at 1 Hz).
Non-finite numbers are written as null (strict JSON).
"""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

MANIFEST = "manifest.jsonl"
CSV_NAME = "manifest.csv"
FIELDS = ("index", "controller", "seed", "status", "error", "dispersions", "metrics",
          "wall_s", "worker", "e_norm_1hz")
STATUSES = ("ok", "diverged", "failed")

Key = tuple[int, str]


class ManifestError(ValueError):
    """A manifest line is not what this module writes (names the line)."""


def plain(value: Any) -> Any:
    """``value`` as JSON-ready Python: numpy scalars and arrays to numbers and lists, tuples
    to lists, non-finite floats to None."""
    # the usual leaves first, by exact type: no ABC checks (a trial's record: 78 -> 12 µs,
    # most of it the 1 Hz |e| series)
    kind = type(value)
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is int or kind is str or value is None:
        return value
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


#: a record as a worker sends it to the coordinator: (index, controller, status, its line)
Packed = tuple[int, str, str, str]


def pack(record: Mapping[str, Any]) -> Packed:
    """A record packed for the coordinator: its key, its status and its manifest line (made
    on the worker, so the coordinator writes it as it came, without building or parsing the
    record)."""
    return (int(record["index"]), str(record["controller"]), str(record["status"]),
            line_of(record))


def line_of(record: Mapping[str, Any]) -> str:
    """One manifest line (no newline) of a record; ManifestError if a field is missing."""
    missing = [f for f in FIELDS if f not in record]
    if missing:
        raise ManifestError(f"record of trial {record.get('index')!r}: missing "
                            f"{', '.join(missing)}")
    if record["status"] not in STATUSES:
        raise ManifestError(f"status: {record['status']!r} is not one of "
                            f"{', '.join(STATUSES)}")
    return json.dumps({f: plain(record[f]) for f in FIELDS}, allow_nan=False,
                      separators=(",", ":"))


def _lines(path: Path) -> Iterator[tuple[int, bytes, dict[str, Any]]]:
    """(byte offset, line, record) of each complete line of a manifest, read as a stream (a
    torn last line, without its newline, is left out); ManifestError for a complete line
    that is not JSON. Memory: one line at a time, whatever the campaign's size."""
    if not path.is_file():
        return
    with open(path, "rb") as f:
        offset = 0
        for i, raw in enumerate(f):
            if not raw.endswith(b"\n"):  # the piece after the last newline is torn
                return
            line = raw[:-1]
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                raise ManifestError(f"{path}: line {i + 1} is not JSON") from None
            yield offset, line, rec
            offset += len(raw)


def _complete_end(path: Path) -> tuple[set[Key], int]:
    """The keys of a manifest's complete lines and the byte length those lines take."""
    keys: set[Key] = set()
    end = 0
    for offset, line, rec in _lines(path):
        keys.add((int(rec["index"]), str(rec["controller"])))
        end = offset + len(line) + 1
    return keys, end


def read(path: Path | str) -> Iterator[dict[str, Any]]:
    """The records of a manifest (a folder or the file), in written order, each key once."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    seen: set[Key] = set()
    for _offset, _line, rec in _lines(path):
        key = (int(rec["index"]), str(rec["controller"]))
        if key not in seen:
            seen.add(key)
            yield rec


def done_keys(path: Path | str) -> set[Key]:
    """(index, controller) of every complete line."""
    return {(int(r["index"]), str(r["controller"])) for r in read(path)}


class ManifestWriter:
    """Appends records, each key once (use in a ``with`` block)."""

    def __init__(self, folder: Path | str) -> None:
        self.path = Path(folder) / MANIFEST
        self.done, end = _complete_end(self.path)
        self.n_written = 0
        self.n_duplicates = 0
        self._file: IO[bytes] = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        if self._file.tell() != end:  # cut a torn last line off
            self._file.truncate(end)
            self._file.seek(end)

    def __enter__(self) -> ManifestWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def append(self, records: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
        """Write the records whose key has no line yet; returns those written."""
        records = list(records)
        written = {(p[0], p[1]) for p in self.append_packed([pack(r) for r in records])}
        return [r for r in records if (int(r["index"]), str(r["controller"])) in written]

    def append_packed(self, packed: Iterable[Packed]) -> list[Packed]:
        """``append`` for records a worker packed (``pack``): the line is written as it came,
        without parsing it (the coordinator's memory then holds no record objects).

        Parameters
        ----------
        packed : iterable of (index, controller, status, line)
            Packed records.

        Returns
        -------
        list
            The packed records written (those whose key had no line yet).
        """
        written = []
        for p in packed:
            key = (int(p[0]), str(p[1]))
            if key in self.done:
                self.n_duplicates += 1
                continue
            self._file.write(p[3].encode("utf-8") + b"\n")
            self._file.flush()
            self.done.add(key)
            written.append(p)
        if written:
            os.fsync(self._file.fileno())
        self.n_written += len(written)
        return written

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def missing(folder: Path | str, trials: int, controllers: Iterable[str]) -> list[Key]:
    """The (index, controller) keys of a campaign that have no manifest line, in order."""
    done = done_keys(folder) if (Path(folder) / MANIFEST).is_file() else set()
    return [(i, c) for c in controllers for i in range(trials) if (i, c) not in done]


def flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Add the leaves of nested mappings and lists to ``out`` under dotted names
    (``plant.J_B[0]``, below ``prefix``; "" at the top), in traversal order."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            flatten(f"{prefix}[{i}]", v, out)
    else:
        out[prefix] = value


def flat_row(rec: Mapping[str, Any]) -> dict[str, Any]:
    """A manifest record as one CSV row: dispersions and metrics flattened
    (``plant.J_B[0]``, ``metrics.theta_hat_final.Jxx``), |e| samples left out."""
    row: dict[str, Any] = {f: rec[f] for f in ("index", "controller", "seed", "status",
                                               "wall_s", "worker", "error")}
    flatten("", {k: v for k, v in rec["dispersions"].items()}, row)
    m: dict[str, Any] = {}
    flatten("", rec["metrics"], m)
    row.update({f"metrics.{k}": v for k, v in m.items()})
    return row


def write_csv(folder: Path | str) -> Path:
    """manifest.csv beside manifest.jsonl, the same table, sorted by controller and index.

    Each line is parsed once: its flat row goes to a spill file (its values, pickled, under
    one of the few column layouts the rows have), then the rows are written in key order
    from there. Memory: one row and a (key, offset) per key, whatever the campaign's size (a
    100,000-trial manifest held as rows took the coordinator to 883 MB). Parsing every line
    twice, as this did before, took 1.35 s for 10,000 trials here (the spill: 0.88 s).
    """
    folder = Path(folder)
    order: list[tuple[str, int, int]] = []
    keys: set[Key] = set()
    columns: dict[str, int] = {}  # column -> its place, in order of first appearance
    layouts: dict[tuple[str, ...], int] = {}
    out = folder / CSV_NAME
    with tempfile.TemporaryFile(dir=folder) as spill:
        for _offset, _line, rec in _lines(folder / MANIFEST):
            key = (int(rec["index"]), str(rec["controller"]))
            if key in keys:
                continue
            keys.add(key)
            row = flat_row(rec)
            names = tuple(row)
            layout = layouts.get(names)
            if layout is None:
                layout = layouts[names] = len(layouts)
                for k in names:
                    columns.setdefault(k, len(columns))
            order.append((key[1], key[0], spill.tell()))
            pickle.dump((layout, tuple(row.values())), spill, pickle.HIGHEST_PROTOCOL)
        order.sort()
        places = [[columns[k] for k in names] for names in layouts]  # in layout order
        with open(out, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(columns)
            for _c, _i, pos in order:
                spill.seek(pos)
                layout, values = pickle.load(spill)
                cells: list[Any] = [""] * len(columns)
                for j, v in zip(places[layout], values, strict=True):
                    cells[j] = v
                w.writerow(cells)
    return out
