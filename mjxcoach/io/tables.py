"""Reading the CSV files people give the stages (study rounds, questionnaires; the text
columns of coded sessions): in chunks, as strings, with line numbers, one-line errors."""

from __future__ import annotations

import contextlib
import csv
import os
import re
import warnings

import numpy as np
import pandas as pd

from mjxcoach.config import InputError


class DataError(InputError):
    """A data file is malformed; the message names the row and column."""


def strip_text(column: pd.Series) -> pd.Series:
    """``column.str.strip()`` done once per distinct value (a coded column holds few: 0/1, the
    seconds, the ids, the groups), so a large file costs one hashing pass, not a Python call
    per cell."""
    codes, values = pd.factorize(column)
    stripped = np.array([str(v).strip() for v in values], dtype=object)
    return pd.Series(stripped[codes] if len(values) else np.array([], object), index=column.index)


CHUNK_ROWS = 20_000  # rows parsed at a time: a large file costs memory by the chunk


# what reading a CSV with pandas may raise; csv_error turns each into a one-line DataError
READ_ERRORS = (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError)


def csv_error(path, error: Exception, columns) -> DataError:
    """The one-line DataError for what pandas raised reading ``path`` (one of
    :data:`READ_ERRORS`); ``columns``: the header an empty file should have had."""
    if isinstance(error, pd.errors.EmptyDataError):
        return DataError(f"{path}: empty file; expected a header line with {', '.join(columns)}")
    if isinstance(error, FileNotFoundError):
        return DataError(f"{path}: no such file")
    if isinstance(error, UnicodeDecodeError):
        return DataError(f"{path}: not a UTF-8 text file ({error.reason} at byte {error.start})")
    if isinstance(error, pd.errors.ParserError):
        long = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(error))
        if long:
            expected, line, saw = long.groups()
            return DataError(f"{path}: line {line} has {saw} fields, more than the header's "
                             f"{expected}")
        why = " ".join(str(error).split())  # pandas' message may span lines; ours is one line
        return DataError(f"{path}: not a readable CSV ({why})")
    return DataError(f"{path}: cannot be read ({getattr(error, 'strerror', None) or error})")


def iter_csv_columns(path: os.PathLike, columns, numeric=(), chunk_rows=None):
    """A CSV's ``columns`` (others are not kept) in frames of ``chunk_rows`` rows (default
    ``CHUNK_ROWS``), each indexed by line number in the file (the header is line 1, as in
    :mod:`mjxcoach.imitation.data`; blank lines are dropped but counted). Every cell is a
    string as written (no NaN conversion), but a column of ``numeric`` that parses as numbers
    throughout a chunk comes as numbers. Every one of ``columns`` must be present; an
    unreadable file is a :class:`DataError`."""
    wanted = set(columns)
    try:
        header = pd.read_csv(path, nrows=0)
    except READ_ERRORS as e:
        raise csv_error(path, e, columns) from None
    missing = [c for c in columns if c not in {str(h).strip() for h in header.columns}]
    text = {h: str for h in header.columns if str(h).strip() not in set(numeric)}
    # every column is read (pandas' usecols would drop a long row's extra fields silently), so a
    # row longer than the header is an error naming its line; only ``columns`` are kept
    options = dict(keep_default_na=False, skipinitialspace=True, skip_blank_lines=False,
                   dtype=text, index_col=False)
    try:
        with pd.read_csv(path, chunksize=chunk_rows or CHUNK_ROWS, **options) as reader:
            for frame in _chunks(reader, path, len(header.columns)):
                if missing:  # after the first chunk: an unreadable one says so first
                    break
                frame.columns = [str(c).strip() for c in frame.columns]
                frame = frame.loc[:, [c in wanted for c in frame.columns]]
                frame.index = frame.index + 2
                blank = np.ones(len(frame), bool)
                for name in frame.columns:
                    if pd.api.types.is_numeric_dtype(frame[name]):  # no cell blank
                        blank[:] = False
                    else:
                        frame[name] = strip_text(frame[name])
                        blank &= (frame[name] == "").to_numpy()
                yield frame[~blank]
    except READ_ERRORS as e:
        raise csv_error(path, e, columns) from None
    if missing:
        raise DataError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                        f"{', '.join(columns)}")


@contextlib.contextmanager
def _long_first_row(path, fields: int):
    """pandas' parsing with ``index_col=False``: a first row longer than the header is its
    ParserWarning (it would drop the extra fields), here an error naming line 2 (a later long
    row is its ParserError, :func:`csv_error`'s). Scoped to the parsing, not the caller's code."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", pd.errors.ParserWarning)
        try:
            yield
        except pd.errors.ParserWarning:
            raise DataError(f"{path}: line 2 has {_fields_of_line_2(path)} fields, more than "
                            f"the header's {fields}") from None


def _fields_of_line_2(path) -> int:
    """How many fields the first row after the header has (CSV quoting as pandas reads it)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f, skipinitialspace=True)
        next(reader)
        return len(next(reader))


def _chunks(reader, path, fields: int):
    """The reader's frames, each parsed under :func:`_long_first_row`."""
    while True:
        with _long_first_row(path, fields):
            frame = next(reader, None)
        if frame is None:
            return
        yield frame


def read_csv(path, columns, **options) -> pd.DataFrame:
    """A whole CSV as ``pd.read_csv(path, **options)`` reads it, a row longer than the header
    and any unreadable file a one-line :class:`DataError` naming its line (``columns``: the
    header an empty file should have had)."""
    try:
        fields = len(pd.read_csv(path, nrows=0).columns)
        with _long_first_row(path, fields):
            return pd.read_csv(path, index_col=False, **options)
    except READ_ERRORS as e:
        raise csv_error(path, e, columns) from None
