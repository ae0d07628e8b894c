"""The results store of a sweep: one JSON file per part, read back without running any code.

A finished part is ``DIR/parts/<key>.json``, written through a temporary file and a rename
(:func:`atomic_write`) as soon as its job finishes, so an interrupted sweep resumes where it
stopped. Results folders get shared, so a part file is data, never code: it is plain JSON
(Python's dialect, which writes the non-finite floats as ``NaN``, ``Infinity``, ``-Infinity``;
floats are written as the shortest repr that reads back to the same double), and nothing in this
tool unpickles a file. A part file is::

    {"format": "microgrip-bench-part", "schema": 3, "key": "<20 hex digits>",
     "seeds": [0, 1],
     "rows": [{"dt_s": 0.0005, "error": "", "n_updates": 981, "c_hat": 1.2e-05, ...}, ...],
     "curve": null or {"t": [...], "c_rel_err": [...], "k_rel_err": [...]}}

with one row per seed, in the order of ``seeds``, each row's keys in the order the run produced
them (the table's column order depends on it). On load (:meth:`PartStore.load`) the format tag,
the schema version, the key (against the file's name and the planned part), the seeds, every
row's columns (names among the known ones, all of them in a successful run, value types) and the
curve's columns are checked. A file that fails any check (truncated, corrupt, foreign, another
part's, an older schema) is not used: :meth:`PartStore.scan` reports it in one line and the part
is recomputed, so the reports are those of a clean run. Pickled parts of older versions
(``<key>.pkl``) are never opened.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from microgrip.errors import InputError

from .metrics import CURVE_COLUMNS
from .plan import Part

__all__ = ["SCHEMA_VERSION", "FORMAT", "PartStore", "atomic_write", "atomic_text", "encode_part", "decode_part"]

#: Version of the part file's layout; a file of another version is recomputed.
#: 3: JSON. (1 and 2 were pickle files; they are never opened now.)
SCHEMA_VERSION = 3
#: The ``format`` tag of a part file.
FORMAT = "microgrip-bench-part"
_STRING_COLUMNS = ("error", "grip")


def atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Write ``path`` via ``write(tmp_path)`` to a temporary file beside it, then rename it over.

    The folder is created if needed; on any failure (or an interrupt) the temporary file is
    removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


# -- encoding ---------------------------------------------------------------------------------------
def _plain(value):
    """numpy scalars as Python ones for JSON; anything else is a bug of the caller."""
    if isinstance(value, (np.bool_, np.integer, np.floating)):
        return value.item()
    raise TypeError(f"a part holds numbers, booleans and strings only, got {type(value).__name__}")


def encode_part(key: str, payload: dict) -> str:
    """The JSON text of part ``key``'s ``payload`` (as :func:`~benchmarks.execute.run_job` makes it).

    Parameters
    ----------
    key : str
        The part's key.
    payload : dict
        ``{"seeds": (...), "rows": [dict per seed], "curve": DataFrame or None}``.
    """
    curve = payload["curve"]
    doc = {"format": FORMAT, "schema": SCHEMA_VERSION, "key": key, "seeds": [int(s) for s in payload["seeds"]],
           "rows": payload["rows"],
           "curve": None if curve is None else {c: curve[c].to_numpy(float).tolist() for c in curve.columns}}
    return json.dumps(doc, default=_plain, separators=(",", ":")) + "\n"


def _is_number(v) -> bool:
    return isinstance(v, (int, float))  # bool is an int: booleans are numbers here


def decode_part(text: str, part: Part, columns: Iterable[str]) -> dict:
    """The payload of ``part`` from the JSON ``text`` of its file, after every check.

    Parameters
    ----------
    text : str
        The file's content.
    part : Part
        The planned part it must be: its key and seeds.
    columns : iterable of str
        Every column a row may have (:func:`benchmarks.execute.row_columns`); a successful row
        (empty ``error``) must have all of them.

    Returns
    -------
    dict
        ``{"seeds": tuple, "rows": [dict per seed], "curve": DataFrame or None}``.

    Raises
    ------
    microgrip.errors.InputError
        The text is not a part file of this schema, or not ``part``'s; the message says why.
    """
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise InputError(f"truncated or not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError("not a microgrip part file (no 'format': 'microgrip-bench-part')")
    if doc.get("schema") != SCHEMA_VERSION:
        raise InputError(f"schema {doc.get('schema')!r}, this microgrip reads schema {SCHEMA_VERSION}")
    if doc.get("key") != part.key:
        raise InputError(f"holds part {doc.get('key')!r}, not {part.key!r}")
    seeds = doc.get("seeds")
    if not isinstance(seeds, list) or seeds != list(part.seeds):
        raise InputError(f"seeds {seeds!r}, the part has {list(part.seeds)!r}")
    rows = doc.get("rows")
    if not isinstance(rows, list) or len(rows) != len(seeds):
        raise InputError(f"needs one row per seed ({len(seeds)}), got {rows!r:.60}")
    known = tuple(columns)
    allowed = set(known)
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise InputError(f"row {i} is not an object")
        unknown = [c for c in row if c not in allowed]
        if unknown:
            raise InputError(f"row {i} has unknown column(s) {unknown[:5]}")
        for c in _STRING_COLUMNS:
            if not isinstance(row.get(c), str):
                raise InputError(f"row {i}: {c!r} must be a string")
        if row["error"] == "":
            missing = [c for c in known if c not in row]
            if missing:
                raise InputError(f"row {i} (a successful run) misses column(s) {missing[:5]}")
        bad = [c for c, v in row.items() if c not in _STRING_COLUMNS and not _is_number(v)]
        if bad:
            raise InputError(f"row {i}: column(s) {bad[:5]} must be numbers")
    curve = doc.get("curve")
    if curve is not None:
        if not part.curve:
            raise InputError("has a convergence curve, the part keeps none")
        if not isinstance(curve, dict) or list(curve) != list(CURVE_COLUMNS):
            raise InputError(f"curve columns must be {list(CURVE_COLUMNS)}")
        cols = list(curve.values())
        if not all(isinstance(v, list) and len(v) == len(cols[0]) and all(_is_number(x) for x in v) for v in cols):
            raise InputError("curve columns must be number lists of one length")
        curve = pd.DataFrame({c: np.array(v, dtype=float) for c, v in curve.items()})
    return {"seeds": tuple(seeds), "rows": rows, "curve": curve}


# -- the store ----------------------------------------------------------------------------------
class PartStore:
    """The parts of one results folder, ``root`` (``DIR/parts``).

    Parameters
    ----------
    root : path
        The folder of the part files (created on the first save).
    columns : iterable of str
        Every column a row may have (:func:`benchmarks.execute.row_columns` of the grid's bands).
    """

    def __init__(self, root: str | Path, columns: Iterable[str]):
        self.root = Path(root)
        self.columns = tuple(columns)

    def path(self, key: str) -> Path:
        """The file of part ``key``."""
        return self.root / f"{key}.json"

    def save(self, key: str, payload: dict, part: Part) -> dict:
        """Write ``payload`` as part ``key`` (atomically) and return it as a resume will read it.

        Returning the decoded text, not ``payload``, makes a computed part and a reused one
        indistinguishable in the reports.
        """
        text = encode_part(key, payload)
        atomic_text(self.path(key), text)
        return decode_part(text, part, self.columns)

    def load(self, part: Part) -> dict:
        """The stored payload of ``part``.

        Raises
        ------
        FileNotFoundError
            It is not stored.
        microgrip.errors.InputError
            Its file cannot be used (the message says why).
        """
        path = self.path(part.key)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise InputError(f"unreadable ({exc.strerror or exc})") from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("truncated or not JSON (not UTF-8 text)") from None
        return decode_part(text, part, self.columns)

    def scan(self, parts: Iterable[Part]) -> tuple[dict[str, dict], list[str]]:
        """The usable stored payloads among ``parts``, and one note per file that is not usable.

        Returns
        -------
        (payloads, notes)
            ``payloads``: key -> payload of the parts whose file passed every check. ``notes``:
            one line per part file set aside (it is recomputed and overwritten), and one line
            for the pickled parts of an older version if there are any (never opened).
        """
        payloads: dict[str, dict] = {}
        notes: list[str] = []
        for part in parts:
            if part.key in payloads:
                continue
            try:
                payloads[part.key] = self.load(part)
            except FileNotFoundError:
                continue
            except InputError as exc:
                notes.append(f"ignoring {self._show(self.path(part.key))}: {exc}; recomputing it")
        legacy = sorted(self.root.glob("*.pkl")) if self.root.is_dir() else []
        if legacy:
            notes.append(f"ignoring {len(legacy)} pickled part file(s) of an older version in {self.root} "
                         f"(never opened: delete them); parts without a JSON file are recomputed")
        return payloads, notes

    def _show(self, path: Path) -> str:
        return f"{self.root.name}/{path.name}"

