"""Per-step traces of a batched run, saved beside ``results.csv`` so figures can be redrawn.

A trace file (``traces.npz``, compressed) holds, for ``B`` scenes and ``T`` steps:

* ``names (B,)`` scenario names, ``dt`` [s];
* ``x (T + 1, B, 7)`` true states, ``y (T, B, 3)`` observations fed to the controller,
  ``u (T, B, 3)`` controls, ``running (T, B)``;
* any observer records (``extra_<key>``, e.g. the corrected observer's ``y_h``, ``set_lower``).

Arrays are stored as float32 (bool for ``running``): figures need no more, and it keeps a
54-scene trace at a few MB.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.runner import EpisodeLog
from percorr.types import BoolArray, FloatArray

__all__ = ["Trace", "load_trace", "save_trace"]


@dataclass(frozen=True)
class Trace:
    """A loaded trace file; see the module docstring for the arrays."""

    names: tuple[str, ...]
    dt: float
    x: FloatArray
    y: FloatArray
    u: FloatArray
    running: BoolArray
    extras: dict[str, FloatArray] = field(default_factory=dict)

    def index(self, scenario: str) -> int:
        """Column of ``scenario`` in the batch."""
        if scenario not in self.names:
            raise ConfigError(f"scenario {scenario!r} is not in this trace")
        return self.names.index(scenario)

    def steps(self, scenario: str) -> int:
        """Number of steps the scene ran."""
        return int(self.running[:, self.index(scenario)].sum())

    def time(self, scenario: str) -> FloatArray:
        """``(n,)`` [s] the time of each step the scene ran."""
        return np.arange(self.steps(scenario), dtype=np.float64) * self.dt


def save_trace(log: EpisodeLog, names: Sequence[str], path: str | Path) -> Path:
    """Write ``log`` (scene names in batch order) to ``path`` (``.npz``)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {
        "names": np.asarray(list(names)),
        "dt": np.asarray(log.dt),
        "x": log.x.astype(np.float32),
        "y": log.y.astype(np.float32),
        "u": log.u.astype(np.float32),
        "running": log.running.astype(bool),
    }
    for key, value in log.extras.items():
        arrays[f"extra_{key}"] = np.asarray(value, dtype=np.float32)
    np.savez_compressed(out, **arrays)  # type: ignore[arg-type]
    return out


def load_trace(path: str | Path) -> Trace:
    """Read a file written by :func:`save_trace`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"trace file not found: {p}")
    with np.load(p, allow_pickle=False) as z:
        extras = {
            k[len("extra_") :]: z[k].astype(np.float64) for k in z.files if k.startswith("extra_")
        }
        return Trace(
            names=tuple(str(n) for n in z["names"]),
            dt=float(z["dt"]),
            x=z["x"].astype(np.float64),
            y=z["y"].astype(np.float64),
            u=z["u"].astype(np.float64),
            running=z["running"].astype(bool),
            extras=extras,
        )
