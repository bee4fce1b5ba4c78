"""Hashes of the result files of ``percorr reproduce``, to check that a change of the code left
what percorr computes unchanged.

Usage::

    python benchmarks/results_hashes.py results/ > before.txt     # before the change
    python benchmarks/results_hashes.py results/ > after.txt      # after it, same command
    diff before.txt after.txt

Every CSV, JSON, NPZ and Parquet file under the folder is hashed (SHA-256, first 16 hex
digits). JSON files, and the JSON metadata inside NPZ files, are hashed after dropping the
keys whose name starts with ``seconds`` (the wall-clock timings the invariant set records),
so two runs of the same code hash the same.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _scrub(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _scrub(v) for k, v in obj.items() if not str(k).startswith("seconds")}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    return obj


def _h(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def file_hash(path: Path) -> str:
    if path.suffix == ".json":
        return _h(json.dumps(_scrub(json.loads(path.read_text())), sort_keys=True).encode())
    if path.suffix == ".npz":
        parts = []
        with np.load(path, allow_pickle=False) as z:
            for key in sorted(z.files):
                a = z[key]
                if key == "metadata" and a.dtype.kind == "U":
                    parts.append(key + json.dumps(_scrub(json.loads(str(a))), sort_keys=True))
                else:
                    raw = np.ascontiguousarray(a).tobytes()
                    parts.append(f"{key}{a.dtype}{a.shape}{_h(raw)}")
        return _h("".join(parts).encode())
    return _h(path.read_bytes())


def main(folder: str) -> None:
    root = Path(folder)
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.suffix in (".csv", ".json", ".npz", ".parquet"):
            print(f"{file_hash(path)}  {path.relative_to(root)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results")
