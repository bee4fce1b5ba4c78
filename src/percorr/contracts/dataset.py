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

``y`` may also list h's confidence about its frame (columns ``c_*``, which ``percorr collect``
logs by default): a contract reads the columns it was fitted on
(:meth:`PairDataset.contract_view`), one over the observation alone drops them
(:meth:`PairDataset.observation_only`). Other columns (time, ...) are allowed and ignored. Names
are free, but state columns named as in :data:`percorr.types.STATE_NAMES` let
:class:`~percorr.runtime.RuntimeCorrector` place them in the state vector without further
configuration (another layout is ``state_names=`` there).

**Groups** (episodes): pairs logged along one episode are correlated, so a split that puts pairs
of one episode in training and in test alike measures an optimistic held-out coverage. The
metadata entry ``"groups"`` names an integer column holding each pair's episode (optional; a file
without it but with an integer column ``episode``, as ``percorr collect`` writes, reads that one).
:attr:`PairDataset.groups` holds it, :meth:`PairDataset.split` with ``by="groups"`` cuts whole
episodes, and the conformance reports give a cluster-bootstrap interval over episodes beside the
Clopper-Pearson one.

Writing your own D (numpy arrays from any logger)::

    ds = PairDataset(Y, X, E, y_names=("y_theta", "y_d_L", "y_d_F"),
                     x_names=("theta", "d_L", "d_F"), e_names=("fog", "rain"),
                     units={"y_d_F": "m", "d_F": "m"}, groups=episode_ids)
    ds.to_parquet("D.parquet")        # percorr fit-ppc D.parquet ... reads it

Optionally the key ``percorr.info`` holds a second JSON object describing where the data came from
(for ``percorr collect``: weathers, tracks, seed, number of pairs, version); it is read back into
:attr:`PairDataset.info` and never used for fitting.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from percorr.errors import ConfigError
from percorr.types import CONFIDENCE_PREFIX, FloatArray, IntArray

__all__ = [
    "DATASET_INFO_KEY",
    "DATASET_METADATA_KEY",
    "DATASET_SCHEMA_VERSION",
    "GROUP_COLUMN",
    "PairDataset",
    "load_dataset",
]

DATASET_METADATA_KEY = "percorr.dataset"
DATASET_INFO_KEY = "percorr.info"
DATASET_SCHEMA_VERSION = 1
GROUP_COLUMN = "episode"  # the groups' column when the metadata names none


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
        E: ``(n, de) float64`` environment parameters (``de`` may be 0; ``None``: none).
        y_names, x_names, e_names: column names, one per array column.
        units: optional unit strings by column name.
        info: optional JSON-serialisable description of the data's origin (not used for fitting).
        groups: optional ``(n,) int64`` group (episode) of each pair; pairs of one group are
            kept together by ``split(..., by="groups")`` and resampled together by the
            cluster-bootstrap intervals.
    """

    Y: FloatArray
    X: FloatArray
    E: FloatArray
    y_names: tuple[str, ...]
    x_names: tuple[str, ...]
    e_names: tuple[str, ...] = ()
    units: dict[str, str] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    groups: IntArray | None = None

    def __post_init__(self) -> None:
        Y = _as_2d(self.Y, "Y", None)
        n = Y.shape[0]
        if n == 0:
            raise ConfigError("a data set needs at least one pair")
        X = _as_2d(self.X, "X", n)
        E = np.zeros((n, 0)) if self.E is None else _as_2d(self.E, "E", n)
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
        if self.groups is not None:
            object.__setattr__(self, "groups", _as_groups(self.groups, n))

    @property
    def n_groups(self) -> int:
        """Distinct groups (episodes); ``len(self)`` when the pairs have none."""
        return len(self) if self.groups is None else int(np.unique(self.groups).size)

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
            None if self.groups is None else self.groups[idx],
        )

    def with_groups(self, groups: IntArray | Sequence[int] | None) -> PairDataset:
        """The same pairs with ``groups`` (``(n,)`` integers, e.g. episode ids) or none."""
        return PairDataset(
            self.Y,
            self.X,
            self.E,
            self.y_names,
            self.x_names,
            self.e_names,
            dict(self.units),
            dict(self.info),
            None if groups is None else np.asarray(groups),
        )

    def concat(self, other: PairDataset) -> PairDataset:
        """The pairs of ``self`` then those of ``other`` (same columns). Groups are kept apart:
        ``other``'s ids are shifted past ``self``'s, so an episode of one never merges with an
        episode of the other; both need groups, or neither."""
        for role in ("y_names", "x_names", "e_names"):
            if getattr(self, role) != getattr(other, role):
                raise ConfigError(
                    f"cannot concatenate data sets with different {role}: "
                    f"{list(getattr(self, role))} and {list(getattr(other, role))}"
                )
        if (self.groups is None) != (other.groups is None):
            raise ConfigError("concatenate data sets that both have groups, or neither")
        groups = None
        if self.groups is not None and other.groups is not None:
            shift = int(self.groups.max()) + 1 - int(other.groups.min())
            groups = np.concatenate([self.groups, other.groups + shift])
        return PairDataset(
            np.concatenate([self.Y, other.Y]),
            np.concatenate([self.X, other.X]),
            np.concatenate([self.E, other.E]),
            self.y_names,
            self.x_names,
            self.e_names,
            {**self.units, **other.units},
            dict(self.info),
            groups,
        )

    def select_y(self, names: Sequence[str]) -> PairDataset:
        """The same pairs with only the y columns ``names``, in that order (e.g. the ones a
        contract reads from a data set that logged more)."""
        missing = [n for n in names if n not in self.y_names]
        if missing or not names:
            raise ConfigError(f"no y columns {missing or list(names)} among {list(self.y_names)}")
        idx = [self.y_names.index(n) for n in names]
        return dataclasses.replace(self, Y=self.Y[:, idx], y_names=tuple(names))

    def observation_only(self) -> PairDataset:
        """The same pairs without h's confidence columns (``c_*``, which ``percorr collect``
        logs beside h's observation): the inputs of a contract over ``y`` alone."""
        names = [n for n in self.y_names if not n.startswith(CONFIDENCE_PREFIX)]
        return self if len(names) == len(self.y_names) else self.select_y(names)

    def contract_view(self, y_names: Sequence[str], what: str = "the data set") -> PairDataset:
        """The same pairs with the y columns a contract reads, ``y_names``, in its order (a data
        set may log more, e.g. h's confidence columns that only some contracts read).

        Raises:
            ConfigError: a column is missing; the message names it (and, for h's confidence
                columns, how ``percorr collect`` logs them).
        """
        missing = [n for n in y_names if n not in self.y_names]
        if missing:
            hint = (
                "; percorr collect logs h's confidence columns unless --no-confidence"
                if any(n.startswith(CONFIDENCE_PREFIX) for n in missing)
                else ""
            )
            raise ConfigError(
                f"{what} lacks the contract's y columns {missing} (it has "
                f"{list(self.y_names)}){hint}"
            )
        return self if tuple(self.y_names) == tuple(y_names) else self.select_y(y_names)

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
            self.groups,
        )

    def split(
        self,
        fractions: Sequence[float],
        rng: np.random.Generator,
        *,
        by: Literal["rows", "groups"] = "rows",
    ) -> tuple[PairDataset, ...]:
        """Cut the pairs into parts of the given fractions, at random (``rng``).

        ``by="rows"`` (default) shuffles the rows: right for independent pairs, optimistic for
        pairs logged along episodes (neighbouring pairs of one episode land in train and test
        alike). ``by="groups"`` shuffles the groups (:attr:`groups`, e.g. episodes) and gives
        each part whole groups, cutting where the running count of pairs crosses each fraction:
        the parts' sizes then match the fractions only up to a group's size.

        ``fractions`` must be positive and sum to 1 (within 1e-9); the last part takes the rounding
        remainder. Example: ``train, cal, test = ds.split((0.6, 0.2, 0.2), rng, by="groups")``.
        """
        fr = np.asarray(fractions, dtype=np.float64)
        if fr.ndim != 1 or fr.size == 0 or np.any(fr <= 0) or abs(float(fr.sum()) - 1.0) > 1e-9:
            raise ConfigError(
                f"split fractions must be positive and sum to 1, got {list(fractions)}"
            )
        if by == "groups":
            return self._split_groups(fr, rng)
        if by != "rows":
            raise ConfigError(f"split by must be 'rows' or 'groups', got {by!r}")
        perm = rng.permutation(len(self))
        cuts = np.floor(np.cumsum(fr)[:-1] * len(self)).astype(np.int64)
        parts = np.split(perm, cuts)
        if any(p.size == 0 for p in parts):
            raise ConfigError(
                f"{len(self)} pairs are too few for split fractions {list(fractions)}"
            )
        return tuple(self.subset(p) for p in parts)

    def _split_groups(self, fr: FloatArray, rng: np.random.Generator) -> tuple[PairDataset, ...]:
        if self.groups is None:
            raise ConfigError(
                "split(by='groups') needs groups: build the PairDataset with groups= (episode "
                "ids), or write D with an 'episode' column"
            )
        ids, inverse, sizes = np.unique(self.groups, return_inverse=True, return_counts=True)
        if ids.size < fr.size:
            raise ConfigError(
                f"{ids.size} groups are too few for {fr.size} parts (each part needs whole groups)"
            )
        order = rng.permutation(ids.size)
        ends = np.cumsum(sizes[order])
        targets = np.cumsum(fr)[:-1] * len(self)
        cuts = []
        lo = 1
        for k, t in enumerate(targets):
            # the group boundary nearest the target, leaving a group for every part after it
            hi = ids.size - (len(targets) - k)
            c = int(np.clip(np.argmin(np.abs(ends - t)) + 1, lo, hi))
            cuts.append(c)
            lo = c + 1
        part_of_group = np.empty(ids.size, dtype=np.int64)
        for k, grp in enumerate(np.split(order, cuts)):
            part_of_group[grp] = k
        part = part_of_group[inverse]
        return tuple(self.subset(np.flatnonzero(part == k)) for k in range(fr.size))

    # -- files -----------------------------------------------------------------------------
    def to_parquet(
        self,
        path: str | Path,
        extra: Mapping[str, np.ndarray] | None = None,
        *,
        groups_column: str = GROUP_COLUMN,
    ) -> None:
        """Write the documented Parquet schema (float64 columns + ``percorr.dataset`` metadata).

        ``extra``: further ``(n,)`` columns (time, ...) written as they are and ignored by
        :func:`load_dataset`. ``info`` goes under ``percorr.info`` when not empty. The groups, if
        any, go to the column ``groups_column`` (named in the metadata).
        """
        cols: dict[str, np.ndarray] = {}
        for arr, names in ((self.Y, self.y_names), (self.X, self.x_names), (self.E, self.e_names)):
            for j, c in enumerate(names):
                cols[c] = arr[:, j]
        if self.groups is not None:
            if groups_column in cols or groups_column in (extra or {}):
                raise ConfigError(
                    f"the groups column {groups_column!r} clashes with another column; pass "
                    "groups_column= another name"
                )
            cols[groups_column] = self.groups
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
        if self.groups is not None:
            meta["groups"] = groups_column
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
    groups = _read_groups(table, meta, p)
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
        groups,
    )


def _as_groups(groups: object, n: int) -> IntArray:
    g = np.asarray(groups)
    if g.shape != (n,):
        raise ConfigError(f"groups must have shape ({n},) (one per pair), got {g.shape}")
    if g.dtype.kind in "iu":
        return g.astype(np.int64)
    if g.dtype.kind == "f":
        if not np.all(np.isfinite(g)) or not np.all(g == np.round(g)):
            raise ConfigError("groups must be integers (episode ids); got non-integer values")
        return g.astype(np.int64)
    if g.dtype.kind == "b":
        return g.astype(np.int64)
    raise ConfigError(f"groups must be integers (episode ids), got dtype {g.dtype}")


def _read_groups(table: pa.Table, meta: Mapping[str, Any], path: Path) -> IntArray | None:
    """The groups column named by the metadata, else an integer ``episode`` column, else none."""
    name = meta.get("groups")
    if name is None:
        if GROUP_COLUMN not in table.column_names:
            return None
        col = table.column(GROUP_COLUMN)
        if not pa.types.is_integer(col.type) or col.null_count:
            return None
        return np.asarray(col.to_numpy(), dtype=np.int64)
    if not isinstance(name, str) or name not in table.column_names:
        raise ConfigError(f"{path}: metadata names the groups column {name!r}, which is missing")
    col = table.column(name)
    if col.null_count:
        raise ConfigError(f"{path}: groups column {name!r} has null values")
    try:
        return _as_groups(col.to_numpy(), table.num_rows)
    except ConfigError as exc:
        raise ConfigError(f"{path}: groups column {name!r}: {exc}") from None
