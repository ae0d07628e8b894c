"""Reading user CSV files with errors that say what is wrong, never a pandas traceback."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

__all__ = ["read_csv"]


def read_csv(path: str | Path, required: Sequence[str], what: str, error: type[Exception] = ValueError) -> pd.DataFrame:
    """Read ``path`` and check that it has the ``required`` columns.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    required : sequence of str
        Column names that must be present.
    what : str
        What the file is, for messages ("a torque file").
    error : type of Exception
        Raised, with a one-line message, when the file is missing, unreadable or lacks a column.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: no such file")
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise error(f"{path}: missing column(s) {', '.join(missing)}; {what} needs {', '.join(required)}")
    return df
