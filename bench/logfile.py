"""Per-tick log: the column set, a preallocated recorder for the 1 kHz path, CSV write and read.

``log.csv`` is one header line of column names, then one row per tick, comma separated, each
value printed with ``'%.10g'`` (10 significant digits; ``nan``/``inf`` as such). All values SI.
Any column list is accepted: the loop on the bus writes its timing columns in place of the
truth columns, and a reader never requires either.
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Iterator, Sequence
from os import PathLike
from pathlib import Path

import numpy as np

from bench.tick_record import TickRecord
from rac_core.controller import TELEMETRY


def log_name(telemetry: str) -> str:
    """The log's column for a ``TELEMETRY`` name: ``th1`` -> ``theta1_hat``, ``eta_h`` ->
    ``eta_hat``; ``sigma`` as it is."""
    if telemetry.startswith("th") and telemetry[2:].isdigit():
        return f"theta{telemetry[2:]}_hat"
    if telemetry.endswith("_h"):
        return telemetry[:-2] + "_hat"
    return telemetry


#: What the loop knows at a tick: time, reference and state (what the controller used),
#: command, pressures (``TickRecord``'s fields but its telemetry).
TICK_COLUMNS: tuple[str, ...] = TickRecord._fields[:-1]
#: The controller's telemetry (``rac_core.controller.TELEMETRY``, in its order).
CONTROLLER_COLUMNS: tuple[str, ...] = tuple(log_name(n) for n in TELEMETRY)
#: The plant's true state: offline runs only.
TRUTH_COLUMNS: tuple[str, ...] = ("y_true", "v_true", "a_true")
LOG_COLUMNS: tuple[str, ...] = (*TICK_COLUMNS, *CONTROLLER_COLUMNS, *TRUTH_COLUMNS)
"""Columns of ``log.csv`` (docs/architecture.md); ``y, v, a`` are what the controller used."""

FLOAT_FORMAT = "%.10g"
CSV_CHUNK_ROWS = 10_000  # rows turned into Python floats at a time when writing

StrPath = str | PathLike[str]


class TickLogFull(IndexError):
    """A TickLog was appended to beyond the capacity it was created with."""


def _check_columns(columns: Sequence[str]) -> tuple[str, ...]:
    cols = tuple(columns)
    if not cols:
        raise ValueError("a log needs at least one column")
    for c in cols:
        if not isinstance(c, str) or not c or c != c.strip() or any(ch in c for ch in ',"\n\r'):
            raise ValueError(f"bad column name {c!r}: non-empty, no comma, quote or newline")
    if len(set(cols)) != len(cols):
        dup = sorted({c for c in cols if cols.count(c) > 1})
        raise ValueError(f"duplicate column names: {dup}")
    return cols


class Log:
    """A finished log: ``log["y"]`` is a numpy column, ``.columns``, ``len(log)`` rows.

    ``data`` is the (rows, columns) float64 array; columns are views into it.
    """

    __slots__ = ("_data", "_index", "columns")

    def __init__(self, columns: Sequence[str], data: np.ndarray) -> None:
        self.columns = _check_columns(columns)
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] != len(self.columns):
            raise ValueError(f"data shape {data.shape} does not match {len(self.columns)} columns")
        self._data = data
        self._index = {c: i for i, c in enumerate(self.columns)}

    @property
    def data(self) -> np.ndarray:
        return self._data

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._data[:, self._index[name]]
        except KeyError:
            raise KeyError(f"no column {name!r} in log (has {', '.join(self.columns)})") from None

    def get(self, name: str, default: np.ndarray | None = None) -> np.ndarray | None:
        return self[name] if name in self._index else default

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def keys(self) -> tuple[str, ...]:
        return self.columns

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:
        return self._data.shape[0]

    def __repr__(self) -> str:
        return f"Log({len(self)} rows, {len(self.columns)} columns)"

    def write_csv(self, path: StrPath) -> None:
        write_csv(path, self.columns, self._data)


class TickLog:
    """Preallocated recorder: ``append(row)`` once per tick, no allocation on the hot path.

    Rows are packed with one precompiled ``struct`` straight into a preallocated float64
    numpy array (about 0.5 us per 25-column row here, half the cost of ``a[i] = row``).
    A row must have exactly ``len(columns)`` numbers (``ValueError`` otherwise). The capacity
    is fixed: appending row ``n_rows + 1`` raises ``TickLogFull`` (the log never reallocates
    mid-run), so size it for the whole run, e.g. ``ceil(duration/dt) + 1``.
    """

    __slots__ = ("_buf", "_columns", "_end", "_off", "_pack", "_row_bytes", "_view")

    def __init__(self, n_rows: int, columns: Sequence[str] = LOG_COLUMNS) -> None:
        if n_rows < 0:
            raise ValueError(f"n_rows must be >= 0, got {n_rows}")
        self._columns = _check_columns(columns)
        self._buf = np.full((int(n_rows), len(self._columns)), np.nan)
        st = struct.Struct(f"={len(self._columns)}d")
        self._pack = st.pack_into
        self._row_bytes = st.size
        self._view = memoryview(self._buf).cast("B")
        self._off = 0
        self._end = self._buf.nbytes

    def append(self, row: Sequence[float]) -> None:
        """Record one tick's values, in column order (plain floats or ints)."""
        off = self._off
        if off >= self._end:
            raise TickLogFull(
                f"TickLog full: capacity {self._buf.shape[0]} rows; size it for the whole run"
            )
        try:
            self._pack(self._view, off, *row)
        except struct.error as exc:
            raise ValueError(
                f"row of {len(row)} values for {len(self._columns)} columns: {exc}"
            ) from None
        self._off = off + self._row_bytes

    @property
    def columns(self) -> tuple[str, ...]:
        return self._columns

    @property
    def capacity(self) -> int:
        return self._buf.shape[0]

    def __len__(self) -> int:
        return self._off // self._row_bytes

    def array(self) -> np.ndarray:
        """The rows recorded so far, (len, columns); a view, not a copy."""
        return self._buf[: len(self)]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.to_log()[name]

    def __contains__(self, name: object) -> bool:
        return name in self._columns

    def to_log(self) -> Log:
        """The recorded rows as a ``Log`` (shares memory with this recorder)."""
        return Log(self._columns, self.array())

    def write_csv(self, path: StrPath) -> None:
        write_csv(path, self._columns, self.array())


def write_csv(path: StrPath, columns: Sequence[str], data: np.ndarray) -> None:
    """Write a header line and one ``'%.10g'`` row per tick."""
    cols = _check_columns(columns)
    data = np.asarray(data, dtype=float).reshape(-1, len(cols))
    fmt = ",".join([FLOAT_FORMAT] * len(cols)) + "\n"
    with open(path, "w", encoding="ascii", newline="") as f:
        f.write(",".join(cols) + "\n")
        for start in range(0, len(data), CSV_CHUNK_ROWS):  # bounded memory for long runs
            f.writelines(fmt % r for r in map(tuple, data[start:start + CSV_CHUNK_ROWS].tolist()))


def read_csv(path: StrPath) -> Log:
    """Read a ``log.csv`` with any column set; a malformed row raises ``ValueError``."""
    path = Path(path)
    with open(path, encoding="ascii", newline="") as f:
        try:
            header = f.readline().strip()
            if not header:
                raise ValueError("empty file, expected a header line of column names")
            cols = _check_columns([c.strip() for c in header.split(",")])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
                data = np.loadtxt(f, delimiter=",", dtype=float, ndmin=2)
        except ValueError as exc:  # numpy names the row (counted after the header)
            why = str(exc).split("; use `usecols`")[0]
            raise ValueError(f"{path}: {why}") from None
    if data.size == 0:
        data = np.empty((0, len(cols)))
    if data.shape[1] != len(cols):
        raise ValueError(f"{path}: rows have {data.shape[1]} values, header {len(cols)} columns")
    return Log(cols, data)
