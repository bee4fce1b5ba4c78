"""Writing result files: one JSON convention and one atomic writer.

JSON. Files are strict JSON (``json.loads`` in any language reads them): a NaN is written as
``null`` and an infinity as the string ``"inf"`` or ``"-inf"`` (``float()`` reads them back);
numpy scalars and arrays become numbers and lists, tuples lists, dictionary keys strings.
:func:`to_jsonable` does the conversion, :func:`dumps_json` the writing (it refuses anything
that would not be strict JSON), :func:`write_json` writes a file atomically.

Hashes. :func:`file_sha256` is the one file hash the project records (contract cards, the
environment estimator's info, the results' hashes).

Atomic writes. :func:`write_text_atomic` writes through a temporary file in the same folder,
flushed to disk, then renamed over the target, so that a reader, or a run resumed after a
crash, sees either the old file or the whole new one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "dumps_json",
    "file_sha256",
    "float_from_json",
    "to_jsonable",
    "write_json",
    "write_text_atomic",
]


def to_jsonable(obj: Any) -> Any:
    """``obj`` with NaN -> ``None``, +-inf -> ``"inf"`` / ``"-inf"``, numpy values -> Python
    values, tuples -> lists and keys -> strings, recursively."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def float_from_json(value: Any) -> float:
    """A float written by :func:`to_jsonable` read back: ``None`` -> NaN, ``"inf"`` -> inf."""
    return math.nan if value is None else float(value)


def dumps_json(obj: Any, *, indent: int | None = 2, sort_keys: bool = False) -> str:
    """Strict JSON text of :func:`to_jsonable` ``(obj)``, ending in a newline."""
    return json.dumps(to_jsonable(obj), indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"


def write_json(
    path: str | Path, obj: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> Path:
    """Write :func:`dumps_json` ``(obj)`` to ``path`` atomically; returns the path."""
    return write_text_atomic(Path(path), dumps_json(obj, indent=indent, sort_keys=sort_keys))


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` through a temporary file in the
    same folder, flushed and synced to disk, then renamed over ``path``; the folder is made if
    needed. Readable by everyone (like a file written the ordinary way)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes the file private
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
