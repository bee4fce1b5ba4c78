"""The contract's fixed maps of its input y and of its state target x (stored with the contract).

Why: the learned perception says "no lead seen" as ``d_F = NO_LEAD_DISTANCE`` (1000 m), far outside
the range of real distances (0-100 m). Fed to a network as a number, a few such rows dominate the
column's mean and standard deviation, squash every real distance into a sliver of the normalised
range, and ask the network to extrapolate a straight line to 1000 m. The true gap has the same
problem on the target side: when the lead is beyond the sensor range its true ``d_F`` can be
hundreds of metres, values that y carries no information about and that would set the scale of
the ``d_F`` column in training and in the conformal score.

The transform (one frozen value, applied identically in ``fit``, ``conformalize`` and
``predict_set``, so callers always pass raw y and raw x):

* **Input**: every *capped input column* ``c`` with cap ``a`` becomes ``min(c, a)`` and gains a
  0/1 feature ``<c>_seen`` that is 1 when ``c < sentinel / 2`` (the rule of
  :func:`percorr.types.lead_seen`). A "not seen" row thus reads ``(a, 0)``: a distance at the far
  end of the real range plus a flag the network can switch on. Feature order: the y columns in
  their order (capped where listed), then one flag per capped column.
* **Target**: every *capped target column* ``t`` with cap ``b`` is learned as ``min(t, b)``.
  ``predict_set`` maps the box back to the true state: an upper face at or above ``b`` is
  *opened* to ``sentinel`` (1000 m, the project's "no lead" distance), so the set then says "at
  least the lower face, possibly out of view". Since ``min(t, b) in [lo, hi]`` implies
  ``t in [lo, hi']`` (``hi' = sentinel`` when ``hi >= b``) for every ``t <= sentinel``, coverage
  of the true state is at least the coverage of the capped one: the split-conformal guarantee,
  computed on the capped target, holds for the true state (a lead farther than the sentinel
  counts as no lead). The face is finite on purpose: ``+inf`` would turn into NaN distances in
  the risk function and infinite widths in every report. Samples stay in capped units (a sample
  at ``b`` means "far").

:meth:`ContractTransform.auto` is what the estimators use when no transform is given: it caps the
observation column named ``y_d_F`` (or ``d_F``) at the sensor range with a seen flag, and the
state column ``d_F`` at the same range; with neither column present it is the identity. **It goes
by these names only**: a gap logged under another name (``gap``, ``front_distance``) gets no
capping and no seen flag. Name the columns yourself with :meth:`ContractTransform.no_lead`
(``percorr fit-ppc --no-lead Y:X``); the estimators warn when an observation or state column they
do not cap looks like it holds a "not seen" code (:meth:`ContractTransform.unhandled_sentinels`:
a share of the values sits exactly at the column's maximum, far above all the others).
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from percorr.errors import ConfigError
from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE, FloatArray

__all__ = ["DISTANCE_CAP", "ContractTransform"]

DISTANCE_CAP: Final = SENSOR_RANGE  # [m] h reports leads up to this gap, farther is "not seen"
_Y_DISTANCE_NAMES: Final = ("y_d_F", "d_F")  # observation columns holding the lead distance
_X_DISTANCE_NAMES: Final = ("d_F",)  # state column holding the true gap


def _pairs(value: object, what: str) -> tuple[tuple[str, float], ...]:
    items = value.items() if isinstance(value, Mapping) else value
    out = []
    for item in items:  # type: ignore[attr-defined]
        name, cap = item
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{what}: column names must be non-empty strings, got {name!r}")
        cap = float(cap)
        if not np.isfinite(cap):
            raise ConfigError(f"{what}: cap of {name!r} must be finite, got {cap}")
        out.append((name, cap))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{what}: a column is listed twice: {names}")
    return tuple(out)


@dataclass(frozen=True)
class ContractTransform:
    """Feature map of y and target map of x (see the module docstring).

    Attributes:
        input_caps: ``((y column, cap), ...)``; each listed column is capped and gets a seen flag.
        target_caps: ``((x column, cap), ...)``; each listed state column is learned capped, and
            predicted upper faces at or above the cap open to ``sentinel``.
        sentinel: the "not seen" value of the capped input columns (``NO_LEAD_DISTANCE``); a
            value counts as seen when below half of it. Must exceed twice every input cap and
            every target cap. Also the value an opened upper face takes.
    """

    input_caps: tuple[tuple[str, float], ...] = ()
    target_caps: tuple[tuple[str, float], ...] = ()
    sentinel: float = NO_LEAD_DISTANCE  # [unit of the capped columns]

    def __post_init__(self) -> None:
        object.__setattr__(self, "input_caps", _pairs(self.input_caps, "input_caps"))
        object.__setattr__(self, "target_caps", _pairs(self.target_caps, "target_caps"))
        s = float(self.sentinel)
        object.__setattr__(self, "sentinel", s)
        for name, cap in self.input_caps:
            if not cap < 0.5 * s:
                raise ConfigError(
                    f"input cap of {name!r} ({cap}) must be below half the sentinel ({s})"
                )
        for name, cap in self.target_caps:
            if not cap < s:
                raise ConfigError(
                    f"target cap of {name!r} ({cap}) must be below the sentinel ({s})"
                )

    # -- construction ----------------------------------------------------------------------
    @staticmethod
    def identity() -> ContractTransform:
        """No capping, no flags: features = y, target = x."""
        return ContractTransform()

    @staticmethod
    def no_lead(
        y_column: str | None,
        x_column: str | None,
        cap: float = DISTANCE_CAP,
        sentinel: float = NO_LEAD_DISTANCE,
    ) -> ContractTransform:
        """The "no lead" handling for gap columns of any name: the observation column
        ``y_column`` reports ``sentinel`` when nothing is seen (capped at ``cap``, plus a seen
        flag), the state column ``x_column`` is learned capped at ``cap`` (either may be
        ``None``). ``auto`` is ``no_lead("y_d_F", "d_F", 100, 1000)`` for percorr's names."""
        return ContractTransform(
            input_caps=() if y_column is None else ((y_column, cap),),
            target_caps=() if x_column is None else ((x_column, cap),),
            sentinel=sentinel,
        )

    @staticmethod
    def auto(
        y_names: Sequence[str], x_names: Sequence[str], cap: float = DISTANCE_CAP
    ) -> ContractTransform:
        """The ACC default for these column names (identity when no distance column is there).

        Only the names ``y_d_F``/``d_F`` (observation) and ``d_F`` (state) are recognised; for
        other names use :meth:`no_lead`.
        """
        ycols = [c for c in _Y_DISTANCE_NAMES if c in y_names][:1]
        xcols = [c for c in _X_DISTANCE_NAMES if c in x_names]
        return ContractTransform(
            input_caps=tuple((c, cap) for c in ycols),
            target_caps=tuple((c, cap) for c in xcols),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what the contract file and the card store)."""
        return {
            "input_caps": [[n, c] for n, c in self.input_caps],
            "target_caps": [[n, c] for n, c in self.target_caps],
            "sentinel": self.sentinel,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> ContractTransform:
        """Inverse of :meth:`to_dict`; raises :class:`ConfigError` on a malformed value."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a transform must be a JSON object, got {type(d).__name__}")
        unknown = set(d) - {"input_caps", "target_caps", "sentinel"}
        if unknown:
            raise ConfigError(f"unknown transform field(s) {sorted(unknown)}")
        try:
            return ContractTransform(
                input_caps=tuple(tuple(p) for p in d.get("input_caps", ())),  # type: ignore[misc]
                target_caps=tuple(tuple(p) for p in d.get("target_caps", ())),  # type: ignore[misc]
                sentinel=float(d.get("sentinel", NO_LEAD_DISTANCE)),
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"malformed transform {dict(d)!r} ({exc})") from exc

    # -- checks ----------------------------------------------------------------------------
    def check(self, y_names: Sequence[str], x_names: Sequence[str]) -> None:
        """Raise :class:`ConfigError` if a capped column is not among the given names."""
        for role, caps, names in (
            ("observation", self.input_caps, y_names),
            ("state", self.target_caps, x_names),
        ):
            missing = [n for n, _ in caps if n not in names]
            if missing:
                raise ConfigError(
                    f"transform caps {role} column(s) {missing} that are not in {list(names)}"
                )

    def unhandled_sentinels(
        self,
        Y: FloatArray,
        y_names: Sequence[str],
        X: FloatArray | None = None,
        x_names: Sequence[str] = (),
    ) -> list[str]:
        """Columns this transform leaves alone that look like they carry a "not seen" code.

        A column is flagged when at least 1 % of its values (and at least 5) equal its maximum
        exactly and that maximum lies above all other values, which take at least three
        distinct values, by at least a quarter of their range: a sentinel such as 1000 m among
        gaps of 0-100 m. A heuristic for a warning, not a rule: the column may mean something
        else.
        """
        out = []
        capped = {n for n, _ in self.input_caps} | {n for n, _ in self.target_caps}
        blocks = [(np.asarray(Y, dtype=np.float64), list(y_names))]
        if X is not None:
            blocks.append((np.asarray(X, dtype=np.float64), list(x_names)))
        for arr, names in blocks:
            for j, name in enumerate(names):
                if name in capped or arr.shape[0] < 20:
                    continue
                col = arr[:, j]
                top = float(col.max())
                at_top = col == top
                k = int(at_top.sum())
                if k < max(5, 0.01 * col.size) or k == col.size:
                    continue
                rest = col[~at_top]
                span = float(rest.max() - rest.min())
                if span <= 0.0 or np.unique(rest).size < 3:
                    continue  # a flag or a few levels, not a measurement with a code
                if top - float(rest.max()) >= 0.25 * span:
                    out.append(name)
        return out

    def warn_unhandled(
        self,
        Y: FloatArray,
        y_names: Sequence[str],
        X: FloatArray | None = None,
        x_names: Sequence[str] = (),
    ) -> None:
        """A :class:`UserWarning` naming the columns :meth:`unhandled_sentinels` flags."""
        cols = self.unhandled_sentinels(Y, y_names, X, x_names)
        if cols:
            warnings.warn(
                f"column(s) {cols} hold many values exactly at their maximum, far above the "
                "rest (a 'not seen' code?), and the contract's transform does not cap them; if "
                "they encode 'no lead', pass transform=ContractTransform.no_lead(<y column>, "
                "<state column>, cap=<sensor range>, sentinel=<the code>) (percorr fit-ppc "
                "--no-lead Y:X)",
                UserWarning,
                stacklevel=3,
            )

    # -- input side ------------------------------------------------------------------------
    def feature_names(self, y_names: Sequence[str]) -> tuple[str, ...]:
        """Names of the feature columns: the y names, then ``<c>_seen`` per capped column."""
        return (*y_names, *(f"{n}_seen" for n, _ in self.input_caps))

    def features(self, Y: FloatArray, y_names: Sequence[str]) -> FloatArray:
        """``(n, dy)`` raw observations -> ``(n, dy + len(input_caps))`` features."""
        Y = np.asarray(Y, dtype=np.float64)
        if not self.input_caps:
            return Y
        F = np.empty((Y.shape[0], Y.shape[1] + len(self.input_caps)))
        F[:, : Y.shape[1]] = Y
        names = list(y_names)
        for k, (name, cap) in enumerate(self.input_caps):
            j = names.index(name)
            F[:, j] = np.minimum(Y[:, j], cap)
            F[:, Y.shape[1] + k] = (Y[:, j] < 0.5 * self.sentinel).astype(np.float64)
        return F

    # -- target side -----------------------------------------------------------------------
    def target_caps_vector(self, x_names: Sequence[str]) -> FloatArray:
        """``(dx,)`` cap per state column (``+inf`` for uncapped columns)."""
        return _caps_vector(self.target_caps, tuple(x_names)).copy()

    def target(self, X: FloatArray, x_names: Sequence[str]) -> FloatArray:
        """``(n, dx)`` true states -> the capped learning target (same shape)."""
        X = np.asarray(X, dtype=np.float64)
        if not self.target_caps:
            return X
        return np.asarray(np.minimum(X, self.target_caps_vector(x_names)))

    def open_upper(self, upper: FloatArray, x_names: Sequence[str]) -> FloatArray:
        """``(B, dx)`` upper faces in target units -> true-state units (``sentinel`` from the cap).

        Faces already above the sentinel are left as they are.
        """
        if not self.target_caps:
            return upper
        caps = _caps_vector(self.target_caps, tuple(x_names))
        return np.asarray(np.where(upper >= caps, np.maximum(upper, self.sentinel), upper))


@functools.lru_cache(maxsize=64)
def _caps_vector(
    target_caps: tuple[tuple[str, float], ...], x_names: tuple[str, ...]
) -> FloatArray:
    """``(dx,)`` cap per state column, read-only (shared by every call with these columns)."""
    caps = dict(target_caps)
    out = np.array([caps.get(n, np.inf) for n in x_names], dtype=np.float64)
    out.flags.writeable = False
    return out
