"""Signal files: CSV with units in the header, read into SI arrays and written at full precision.

The format of ``servo-design simulate`` (its ``--command`` and ``--reference``
inputs and its ``trajectory.csv`` output), and of measured data read back by
the identification work:

- UTF-8 text (a leading byte-order mark is allowed), at most :data:`MAX_BYTES`;
  lines starting with ``#`` before the header are comments;
- a header row naming each column with its unit in brackets, e.g.
  ``t [s], u_v [-], r [mm], F_ext [kN]``; ``-`` means dimensionless; any unit the
  project's pint registry reads is accepted if it has the expected dimension;
- one row per sample, comma separated, every value a finite number; the time
  column ``t`` strictly increasing from ``t >= 0``.

Pressures are gauge and a positive ``F_ext`` opposes extension, as in the
plant. Columns not asked for are ignored, so a ``trajectory.csv`` can be read
back as a reference. Like the config layer, this is a boundary where unit
strings are seen; everything returned is SI. Every problem is one
:class:`DataFileError` line naming the file, and the row (its line number in
the file, the header being row 1 without comments) and column.
"""
from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pint

from .config import ConfigError, expected
from .units import Q_, ureg

#: Largest signal file accepted [bytes] (a config is limited to config.MAX_BYTES; data files are longer).
MAX_BYTES = 20_000_000
#: Fewest samples of a signal file (a piecewise-linear signal needs two).
MIN_ROWS = 2

_HEADER = re.compile(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*\[([^\[\]]*)\]\s*")


class DataFileError(ConfigError):
    """A signal file that cannot be used: one line ``<file>: [row N, column C: ]<problem>`` (exit 2 in the CLI)."""


def _unit(text: str) -> str:
    """A header's unit as pint reads it ('-' and '1' are dimensionless)."""
    text = text.strip()
    return "" if text in ("-", "1") else text


def _factor(path: str, column: str, unit: str, si: str) -> float:
    """Multiplier from the column's ``unit`` to ``si`` [-]; a wrong or unreadable unit is an error."""
    where = f"{path}: column {column} [{unit}]"
    try:
        q = Q_(1.0, _unit(unit)) if _unit(unit) else Q_(1.0, ureg.dimensionless)
        if q.units.dimensionality != Q_(1.0, si or ureg.dimensionless).units.dimensionality:
            kind = format(q.units, "~") or "dimensionless"
            raise DataFileError(path, f"{where}: unit {kind} has the wrong dimension, expected {expected(si)}"
                                      + (" (write [-] for dimensionless)" if not si else ""))
        return float(q.to(si or ureg.dimensionless).magnitude)
    except DataFileError:
        raise
    except (pint.PintError, ValueError, TypeError, AttributeError, AssertionError):
        raise DataFileError(path, f"{where}: cannot read the unit {unit.strip()!r}, expected {expected(si)}"
                            ) from None


def _columns(required: Mapping[str, str]) -> str:
    """``t [s], u_v [-]``: the expected header, for messages."""
    return ", ".join(f"{k} [{u or '-'}]" for k, u in required.items())


def _read_text(path: Path) -> str:
    shown = str(path)
    try:
        if path.is_dir():
            raise DataFileError(shown, f"{shown}: is a directory, expected a CSV file")
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise DataFileError(shown, f"{shown}: file is {size / 1e6:.1f} MB, expected at most "
                                       f"{MAX_BYTES / 1e6:g} MB")
        with path.open("rb") as fh:          # an endless stream (a pipe, /dev/zero) is read only this far
            raw = fh.read(MAX_BYTES + 1)
    except OSError as e:
        raise DataFileError(shown, f"{shown}: cannot read the file ({e.strerror or e})") from None
    if len(raw) > MAX_BYTES:
        raise DataFileError(shown, f"{shown}: file is more than {MAX_BYTES / 1e6:g} MB, expected at most "
                                   f"{MAX_BYTES / 1e6:g} MB")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataFileError(shown, f"{shown}: not UTF-8 text (byte {e.start})") from None


def _header(path: str, row: list[str], line: int) -> list[tuple[str, str]]:
    cols = []
    for k, cell in enumerate(row, 1):
        m = _HEADER.fullmatch(cell)
        if m is None:
            name = cell.strip()[:40]
            raise DataFileError(path, f"{path}: row {line}, column {k}: {name!r} is not a name with its unit in "
                                      "brackets, expected e.g. 't [s]', 'u_v [-]', 'r [mm]'")
        if m.group(1) in (c for c, _ in cols):
            raise DataFileError(path, f"{path}: row {line}: column {m.group(1)} is given twice, expected each "
                                      "column once")
        cols.append((m.group(1), m.group(2).strip()))
    return cols


def read_header(path: str | Path) -> list[tuple[str, str]]:
    """The (name, unit as written) columns of a signal CSV's header, to decide what to read from it.

    Raises
    ------
    DataFileError
        As :func:`read_signals` for an unreadable file or header.
    """
    shown = str(path)
    lines = _read_text(Path(path)).splitlines()
    start = 0
    while start < len(lines) and (not lines[start].strip() or lines[start].lstrip().startswith("#")):
        start += 1
    if start == len(lines):
        raise DataFileError(shown, f"{shown}: empty, expected a header row such as 't [s], u_v [-]' and data rows")
    try:
        row = next(csv.reader(io.StringIO(lines[start])))
    except (csv.Error, StopIteration) as e:
        raise DataFileError(shown, f"{shown}: not a CSV file ({e})") from None
    return _header(shown, row, start + 1)


def read_signals(path: str | Path, required: Mapping[str, str], optional: Mapping[str, str] | None = None
                 ) -> dict[str, np.ndarray]:
    """Read a signal CSV; return the asked-for columns in SI.

    Parameters
    ----------
    path : path
        The CSV file (format: module docstring).
    required : mapping
        Column name -> its SI unit (``"s"``, ``"m"``, ``""`` for dimensionless); each
        must be present. A column ``t`` is the time: strictly increasing, >= 0.
    optional : mapping, optional
        Columns read when present, likewise.

    Returns
    -------
    dict
        Name -> float array (SI), for every required and every present optional column.

    Raises
    ------
    DataFileError
        One line naming the file (and row and column): empty, too big, not UTF-8,
        a missing column, a unit of the wrong dimension, a value that is not a
        finite number, times not increasing.
    """
    p = Path(path)
    shown = str(path)
    optional = dict(optional or {})
    wanted = {**optional, **required}
    text = _read_text(p)
    lines = text.splitlines()
    start = 0
    while start < len(lines) and (not lines[start].strip() or lines[start].lstrip().startswith("#")):
        start += 1
    if start == len(lines):
        raise DataFileError(shown, f"{shown}: empty, expected a header row such as "
                                   f"'{_columns(required)}' and data rows")
    reader = csv.reader(io.StringIO("\n".join(lines[start:])))
    try:
        rows = list(reader)
    except csv.Error as e:
        raise DataFileError(shown, f"{shown}: not a CSV file ({e})") from None
    cols = _header(shown, rows[0], start + 1)
    names = [c for c, _ in cols]
    missing = [k for k in required if k not in names]
    if missing:
        raise DataFileError(shown, f"{shown}: no column {', '.join(missing)}, expected columns "
                                   f"{_columns(required)} (found: "
                                   f"{', '.join(f'{c} [{u}]' for c, u in cols)})")
    factors = {c: _factor(shown, c, u, wanted[c]) for c, u in cols if c in wanted}
    data = [(start + 2 + i, r) for i, r in enumerate(rows[1:]) if any(cell.strip() for cell in r)]
    if len(data) < MIN_ROWS:
        raise DataFileError(shown, f"{shown}: {len(data)} data row{'s' if len(data) != 1 else ''}, expected at "
                                   f"least {MIN_ROWS} samples below the header")
    values = {c: np.empty(len(data)) for c in factors}
    index = {c: names.index(c) for c in factors}
    for n, (line, row) in enumerate(data):
        if len(row) != len(cols):
            raise DataFileError(shown, f"{shown}: row {line}: {len(row)} values, expected {len(cols)} (one per "
                                       "column of the header)")
        for c, k in index.items():
            cell = row[k].strip()
            try:
                v = float(cell)
            except ValueError:
                raise DataFileError(shown, f"{shown}: row {line}, column {c} [{cols[k][1]}]: {cell[:40]!r} is not "
                                           "a number") from None
            if not math.isfinite(v):
                raise DataFileError(shown, f"{shown}: row {line}, column {c} [{cols[k][1]}]: {cell[:40]} is not a "
                                           "finite number")
            values[c][n] = v * factors[c]
    if "t" in values:
        _check_time(shown, values["t"], [line for line, _ in data], cols[index["t"]][1])
    return values


def _check_time(path: str, t: np.ndarray, lines: list[int], unit: str) -> None:
    if t[0] < 0:
        raise DataFileError(path, f"{path}: row {lines[0]}, column t [{unit}]: {t[0]:g} s is negative, expected "
                                  "times >= 0")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataFileError(path, f"{path}: row {lines[k]}, column t [{unit}]: {t[k]:.17g} s is not after the "
                                  f"previous row's {t[k - 1]:.17g} s, expected strictly increasing times")


def write_signals(path: str | Path, columns: Sequence[tuple[str, str, np.ndarray]]) -> None:
    """Write ``(name, unit, values)`` columns as a signal CSV; floats with ``repr`` (they read back exactly).

    ``unit`` is written in the brackets as given; use ``"-"`` for dimensionless.
    """
    arrays = [np.asarray(v, float).ravel() for _, _, v in columns]
    n = {a.size for a in arrays}
    if len(n) != 1:
        raise ValueError(f"write_signals: columns of different lengths {sorted(n)}, expected one length")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([f"{name} [{unit or '-'}]" for name, unit, _ in columns])
        for row in zip(*arrays):
            w.writerow([repr(float(v)) for v in row])
