"""The data set ``D = {(y_i, (x_i, e_i))}`` as arrays and as a Parquet file.

File schema (Parquet, one row per pair):

* one ``float32``/``float64`` column per observation component, per state component and per
  environment parameter, no nulls, no NaN or infinities;
* the key ``percorr.dataset`` in the schema metadata, a JSON object::

      {"schema_version": 1,
       "y": ["y_theta", "y_d_L", "y_d_F"],                 # model input, in this order
       "x": ["p_E", "p_F", "v_E", "v_F", "theta", "d_L", "d_F"],   # ground-truth state
       "e": ["fog_density", "precipitation", ...],          # environment (may be empty)
       "units": {"y_theta": "rad", "d_F": "m", ...}}        # optional, free text

Other columns (episode id, time, ...) are allowed and ignored. Names are free, but state columns
named as in :data:`percorr.types.STATE_NAMES` let :class:`~percorr.contracts.RuntimeCorrector`
place them in the state vector without further configuration.

Optionally the key ``percorr.info`` holds a second JSON object describing where the data came from
(for ``percorr collect``: weathers, tracks, seed, number of pairs, version); it is read back into
:attr:`PairDataset.info` and never used for fitting.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from percorr.errors import ConfigError
from percorr.types import FloatArray, IntArray

__all__ = [
    "DATASET_INFO_KEY",
    "DATASET_METADATA_KEY",
    "DATASET_SCHEMA_VERSION",
    "PairDataset",
    "load_dataset",
]

DATASET_METADATA_KEY = "percorr.dataset"
DATASET_INFO_KEY = "percorr.info"
DATASET_SCHEMA_VERSION = 1


def _as_2d(a: object, name: str, n: int | None) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0 and n is not None:
        arr = arr.reshape(n, 0)
    if arr.ndim != 2:
        raise ConfigError(f"{name} must be a 2-D array (n, d), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ConfigError(f"{name} has {arr.shape[0]} rows, expected {n}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ConfigError(f"{name} contains NaN or infinite values (first at row {bad})")
    return arr


@dataclass(frozen=True)
class PairDataset:
    """Pairs ``(y_i, (x_i, e_i))`` held as three row-aligned arrays.

    Attributes:
        Y: ``(n, dy) float64`` observations (the contract's input).
        X: ``(n, dx) float64`` ground-truth states, units as in ``units``.
        E: ``(n, de) float64`` environment parameters (``de`` may be 0).
        y_names, x_names, e_names: column names, one per array column.
        units: optional unit strings by column name.
        info: optional JSON-serialisable description of the data's origin (not used for fitting).
    """

    Y: FloatArray
    X: FloatArray
    E: FloatArray
    y_names: tuple[str, ...]
    x_names: tuple[str, ...]
    e_names: tuple[str, ...] = ()
    units: dict[str, str] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        Y = _as_2d(self.Y, "Y", None)
        n = Y.shape[0]
        if n == 0:
            raise ConfigError("a data set needs at least one pair")
        X = _as_2d(self.X, "X", n)
        E = _as_2d(self.E, "E", n)
        object.__setattr__(self, "Y", Y)
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "E", E)
        for arr, names, role in (
            (Y, self.y_names, "y"),
            (X, self.x_names, "x"),
            (E, self.e_names, "e"),
        ):
            object.__setattr__(self, f"{role}_names", tuple(names))
            if len(names) != arr.shape[1]:
                raise ConfigError(
                    f"{len(names)} {role} names for {arr.shape[1]} {role} columns: {list(names)}"
                )
        all_names = (*self.y_names, *self.x_names, *self.e_names)
        dup = sorted({c for c in all_names if all_names.count(c) > 1})
        if dup:
            raise ConfigError(f"column names must be unique across y, x and e; repeated: {dup}")
        if Y.shape[1] == 0 or X.shape[1] == 0:
            raise ConfigError("a data set needs at least one y column and one x column")

    def __len__(self) -> int:
        return int(self.Y.shape[0])

    # -- selection -------------------------------------------------------------------------
    def subset(self, index: IntArray | Sequence[int]) -> PairDataset:
        """The rows ``index`` (in that order) as a new data set."""
        idx = np.asarray(index, dtype=np.int64)
        return PairDataset(
            self.Y[idx],
            self.X[idx],
            self.E[idx],
            self.y_names,
            self.x_names,
            self.e_names,
            dict(self.units),
            dict(self.info),
        )

    def select_state(self, names: Sequence[str]) -> PairDataset:
        """Keep only the state columns ``names`` (the dimensions a contract covers)."""
        missing = [c for c in names if c not in self.x_names]
        if missing:
            raise ConfigError(
                f"unknown state column(s) {missing}; the data set has {list(self.x_names)}"
            )
        if not names:
            raise ConfigError("select at least one state column")
        cols = [self.x_names.index(c) for c in names]
        return PairDataset(
            self.Y,
            self.X[:, cols],
            self.E,
            self.y_names,
            tuple(names),
            self.e_names,
            dict(self.units),
            dict(self.info),
        )

    def split(
        self, fractions: Sequence[float], rng: np.random.Generator
    ) -> tuple[PairDataset, ...]:
        """Shuffle the rows with ``rng`` and cut them into parts of the given fractions.

        ``fractions`` must be positive and sum to 1 (within 1e-9); the last part takes the rounding
        remainder. Example: ``train, cal, test = ds.split((0.6, 0.2, 0.2), rng)``.
        """
        fr = np.asarray(fractions, dtype=np.float64)
        if fr.ndim != 1 or fr.size == 0 or np.any(fr <= 0) or abs(float(fr.sum()) - 1.0) > 1e-9:
            raise ConfigError(
                f"split fractions must be positive and sum to 1, got {list(fractions)}"
            )
        perm = rng.permutation(len(self))
        cuts = np.floor(np.cumsum(fr)[:-1] * len(self)).astype(np.int64)
        parts = np.split(perm, cuts)
        if any(p.size == 0 for p in parts):
            raise ConfigError(
                f"{len(self)} pairs are too few for split fractions {list(fractions)}"
            )
        return tuple(self.subset(p) for p in parts)

    # -- files -----------------------------------------------------------------------------
    def to_parquet(self, path: str | Path, extra: Mapping[str, np.ndarray] | None = None) -> None:
        """Write the documented Parquet schema (float64 columns + ``percorr.dataset`` metadata).

        ``extra``: further ``(n,)`` columns (episode id, time, ...) written as they are and
        ignored by :func:`load_dataset`. ``info`` goes under ``percorr.info`` when not empty.
        """
        cols: dict[str, np.ndarray] = {}
        for arr, names in ((self.Y, self.y_names), (self.X, self.x_names), (self.E, self.e_names)):
            for j, c in enumerate(names):
                cols[c] = arr[:, j]
        for c, values in (extra or {}).items():
            col = np.asarray(values)
            if c in cols:
                raise ConfigError(f"extra column {c!r} clashes with a y, x or e column")
            if col.shape != (len(self),):
                raise ConfigError(
                    f"extra column {c!r} has shape {col.shape}, expected ({len(self)},)"
                )
            cols[c] = col
        meta = {
            "schema_version": DATASET_SCHEMA_VERSION,
            "y": list(self.y_names),
            "x": list(self.x_names),
            "e": list(self.e_names),
            "units": {k: v for k, v in self.units.items() if k in cols},
        }
        schema_meta = {DATASET_METADATA_KEY: json.dumps(meta)}
        if self.info:
            try:
                schema_meta[DATASET_INFO_KEY] = json.dumps(self.info, sort_keys=True)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"data set info is not JSON-serialisable: {exc}") from exc
        table = pa.table(cols).replace_schema_metadata(schema_meta)
        pq.write_table(table, str(path))


def _role_list(meta: dict[str, object], role: str, path: Path) -> list[str]:
    val = meta.get(role, [] if role == "e" else None)
    if not isinstance(val, list) or not all(isinstance(c, str) for c in val):
        raise ConfigError(f"{path}: metadata entry {role!r} must be a list of column names")
    return list(val)


def load_dataset(path: str | Path) -> PairDataset:
    """Read and validate a data set file written in the schema described in this module.

    Raises:
        ConfigError: naming exactly what is wrong (not Parquet, no metadata, unknown schema
            version, a missing column, a non-float column, nulls, NaN or infinite values).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"data set file not found: {p}")
    try:
        table = pq.read_table(str(p))
    except (pa.ArrowInvalid, OSError) as exc:
        raise ConfigError(f"{p}: not a readable Parquet file ({exc})") from exc
    raw_meta = (table.schema.metadata or {}).get(DATASET_METADATA_KEY.encode())
    if raw_meta is None:
        raise ConfigError(
            f"{p}: no {DATASET_METADATA_KEY!r} metadata naming the y, x and e columns "
            "(write the file with PairDataset.to_parquet)"
        )
    try:
        meta = json.loads(raw_meta.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{p}: {DATASET_METADATA_KEY!r} metadata is not valid JSON") from exc
    if not isinstance(meta, dict):
        raise ConfigError(f"{p}: {DATASET_METADATA_KEY!r} metadata must be a JSON object")
    version = meta.get("schema_version")
    if version != DATASET_SCHEMA_VERSION:
        raise ConfigError(
            f"{p}: data set schema_version {version!r} is not supported "
            f"(expected {DATASET_SCHEMA_VERSION})"
        )
    roles = {r: _role_list(meta, r, p) for r in ("y", "x", "e")}
    arrays: dict[str, FloatArray] = {}
    for role, names in roles.items():
        cols = []
        for c in names:
            if c not in table.column_names:
                raise ConfigError(
                    f"{p}: missing {role} column {c!r} (file has {table.column_names})"
                )
            col = table.column(c)
            if not pa.types.is_floating(col.type):
                raise ConfigError(
                    f"{p}: column {c!r} has dtype {col.type}, expected float32 or float64"
                )
            if col.null_count:
                raise ConfigError(f"{p}: column {c!r} has {col.null_count} null value(s)")
            vals = col.to_numpy().astype(np.float64)
            bad = ~np.isfinite(vals)
            if bad.any():
                raise ConfigError(
                    f"{p}: column {c!r} has {int(bad.sum())} NaN/infinite value(s), "
                    f"first at row {int(np.argmax(bad))}"
                )
            cols.append(vals)
        arrays[role] = (
            np.stack(cols, axis=1) if cols else np.zeros((table.num_rows, 0), dtype=np.float64)
        )
    units = meta.get("units", {})
    if not isinstance(units, dict):
        raise ConfigError(f"{p}: metadata entry 'units' must be an object")
    if table.num_rows == 0:
        raise ConfigError(f"{p}: the data set has no rows")
    info: dict[str, Any] = {}
    raw_info = (table.schema.metadata or {}).get(DATASET_INFO_KEY.encode())
    if raw_info is not None:
        try:
            loaded = json.loads(raw_info.decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{p}: {DATASET_INFO_KEY!r} metadata is not valid JSON") from exc
        if not isinstance(loaded, dict):
            raise ConfigError(f"{p}: {DATASET_INFO_KEY!r} metadata must be a JSON object")
        info = loaded
    return PairDataset(
        arrays["y"],
        arrays["x"],
        arrays["e"],
        tuple(roles["y"]),
        tuple(roles["x"]),
        tuple(roles["e"]),
        {str(k): str(v) for k, v in units.items()},
        info,
    )
