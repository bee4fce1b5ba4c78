"""Windows of h's observations cut from a data set of ``percorr collect``, and fitting the
estimator on D the documented way."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from percorr.contracts.dataset import PairDataset
from percorr.contracts.environment.estimator import EnvironmentConfig, EnvironmentEstimator
from percorr.contracts.environment.features import ENV_FIELDS
from percorr.errors import ConfigError
from percorr.types import BoolArray, FloatArray, IntArray

__all__ = ["Windows", "dataset_windows", "fit_on_dataset", "read_episode_columns"]


@dataclass(frozen=True)
class Windows:
    """Windows cut from a data set, one row per window.

    Attributes:
        Y: ``(n, K, 3)`` observations; E: ``(n, 3)`` the true :data:`ENV_FIELDS` (first pair of
        the window); groups: ``(n,)`` environment id (distinct weather rows of the data set);
        episode: ``(n,)`` episode id; start: ``(n,)`` [s] time of the window's first pair.
    """

    Y: FloatArray
    E: FloatArray
    groups: IntArray
    episode: IntArray
    start: FloatArray

    def __len__(self) -> int:
        return int(self.Y.shape[0])

    def take(self, mask: BoolArray | IntArray) -> Windows:
        """The rows selected by a boolean mask or an index array."""
        return Windows(
            self.Y[mask], self.E[mask], self.groups[mask], self.episode[mask], self.start[mask]
        )


def read_episode_columns(path: str | Path) -> tuple[IntArray, FloatArray]:
    """The ``episode`` and ``time`` [s] columns of a ``percorr collect`` file (row-aligned with
    :func:`~percorr.contracts.load_dataset`)."""
    import pyarrow.parquet as pq

    p = Path(path)
    names = pq.read_schema(str(p)).names
    missing = [c for c in ("episode", "time") if c not in names]
    if missing:
        raise ConfigError(
            f"{p}: columns {missing} are needed to cut windows (files of percorr collect have them)"
        )
    table = pq.read_table(str(p), columns=["episode", "time"])
    return (
        table.column("episode").to_numpy().astype(np.int64),
        table.column("time").to_numpy().astype(np.float64),
    )


def dataset_windows(
    ds: PairDataset,
    episode: IntArray,
    time: FloatArray,
    *,
    window: int,
    spacing: float,
    step: int = 1,
    tolerance: float = 0.06,
) -> Windows:
    """Every window of ``window`` consecutive pairs of one episode, ``step`` pairs apart.

    Pairs must follow each other by ``spacing`` seconds (within ``tolerance``); a sequence is cut
    at any other gap. Environment groups are the distinct rows of ``ds``'s e columns other than
    ``track_id``. Raises :class:`ConfigError` if a field of :data:`ENV_FIELDS` is missing or no
    window fits.
    """
    missing = [c for c in ENV_FIELDS if c not in ds.e_names]
    if missing:
        raise ConfigError(f"the data set lacks environment column(s) {missing}")
    y_cols = [ds.y_names.index(c) for c in ("y_theta", "y_d_L", "y_d_F") if c in ds.y_names]
    if len(y_cols) != 3:
        y_cols = [0, 1, 2]
    Yall = ds.Y[:, y_cols]
    Eall = ds.E[:, [ds.e_names.index(c) for c in ENV_FIELDS]]
    wcols = [j for j, c in enumerate(ds.e_names) if c != "track_id"]
    _, gid = np.unique(np.round(ds.E[:, wcols], 6), axis=0, return_inverse=True)
    episode = np.asarray(episode, dtype=np.int64)
    time = np.asarray(time, dtype=np.float64)
    if episode.shape != (len(ds),) or time.shape != (len(ds),):
        raise ConfigError("episode and time must have one entry per pair")
    out: dict[str, list[Any]] = {k: [] for k in ("Y", "E", "g", "ep", "t")}
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        idx = idx[np.argsort(time[idx], kind="stable")]
        gaps = np.abs(np.diff(time[idx]) - spacing) > tolerance
        for run in np.split(idx, np.flatnonzero(gaps) + 1):
            for s in range(0, run.size - window + 1, step):
                sel = run[s : s + window]
                out["Y"].append(Yall[sel])
                out["E"].append(Eall[sel[0]])
                out["g"].append(gid[sel[0]])
                out["ep"].append(e)
                out["t"].append(time[sel[0]])
    if not out["Y"]:
        raise ConfigError(
            f"no window of {window} pairs {spacing} s apart fits in the data set "
            "(episodes too short, or a different pair spacing)"
        )
    return Windows(
        np.stack(out["Y"]),
        np.stack(out["E"]),
        np.asarray(out["g"], dtype=np.int64),
        np.asarray(out["ep"], dtype=np.int64),
        np.asarray(out["t"], dtype=np.float64),
    )


def fit_on_dataset(
    ds: PairDataset,
    episode: IntArray,
    time: FloatArray,
    *,
    config: EnvironmentConfig | None = None,
    holdout: float = 0.2,
    seed: int = 0,
    step: int = 1,
) -> tuple[EnvironmentEstimator, Windows, Windows]:
    """Fit on D the documented way; returns ``(estimator, train windows, held-out windows)``.

    Episodes are split per environment: in each environment, ``round(holdout * m)`` of its ``m``
    episodes (at least one when ``m >= 2``), drawn with ``make_rng(seed)``, are held out. The
    estimator is fitted on the windows of the other episodes.
    """
    from percorr.rng import make_rng

    cfg = config if config is not None else EnvironmentConfig()
    if not 0.0 <= holdout < 1.0:
        raise ConfigError(f"holdout must be in [0, 1), got {holdout}")
    gaps = [np.diff(np.sort(time[episode == e])) for e in np.unique(episode)]
    median_gap = float(np.median(np.concatenate(gaps))) if gaps else float("nan")
    if not abs(median_gap - cfg.spacing) <= 0.06:
        raise ConfigError(
            f"the data set's pairs are {median_gap:.3g} s apart, the estimator expects "
            f"{cfg.spacing} s (EnvironmentConfig.spacing)"
        )
    win = dataset_windows(ds, episode, time, window=cfg.window, spacing=cfg.spacing, step=step)
    rng = make_rng(seed)
    held: list[int] = []
    for k in np.unique(win.groups):
        eps = np.unique(win.episode[win.groups == k])
        m = eps.size
        h = min(max(round(holdout * m), 1 if m >= 2 and holdout > 0 else 0), m - 1)
        held.extend(int(e) for e in rng.permutation(eps)[:h])
    out = np.isin(win.episode, np.asarray(held, dtype=np.int64))
    train, test = win.take(~out), win.take(out)
    est = EnvironmentEstimator(cfg).fit(train.Y, train.E, train.groups)
    est.info = {
        "train_windows": len(train),
        "heldout_windows": len(test),
        "heldout_episodes": sorted(held),
        "holdout": holdout,
        "seed": seed,
    }
    return est, train, test
