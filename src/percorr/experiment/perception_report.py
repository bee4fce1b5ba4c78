"""Per-weather accuracy of the learned perception ``h``: a CSV, per-frame records and figures.

For each weather, ``n`` static situations are drawn as for training (:mod:`percorr.perception.data`,
other seeds) but rendered in that weather, and ``h`` is run on the images. Metrics:

* ``recall_<a>_<b>``: share of geometrically visible leads with true centre-to-centre distance
  in ``[a, b)`` m that were detected, a detection counting when its box overlaps the true box
  with IoU >= 0.3 (``recall_le50``: all of 0-50 m);
* ``fp_rate``: share of frames with no visible lead in which ``h`` reported one (finite d_F);
* ``dF_mae``: mean |d_F error| [m] over the detected leads within the sensor range;
* ``dL_mae`` [m], ``theta_mae_deg`` [deg]: mean errors over the frames with a lane estimate,
  ``lane_lost``: share of frames with none.

Files: ``perception_accuracy.csv`` (one row per weather), ``frames.npz`` (per-frame records,
from which every figure is drawn), ``accuracy_<weather>.png`` per weather and
``accuracy_summary.png``.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from percorr.perception.data import DataConfig, iter_frames
from percorr.perception.detector import box_iou
from percorr.perception.learned import LearnedPerception
from percorr.rng import child_seed
from percorr.sim.weather import resolve_weather
from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE, FloatArray

__all__ = [
    "BANDS",
    "REPORT_COLUMNS",
    "accuracy_rows",
    "collect_records",
    "plot_report",
    "write_report",
]

BANDS: tuple[tuple[float, float], ...] = (
    (0.0, 20.0),
    (20.0, 35.0),
    (35.0, 50.0),
    (50.0, 75.0),
    (75.0, 100.0),
)
_MATCH_IOU = 0.3
REPORT_COLUMNS: tuple[str, ...] = (
    "weather",
    "frames",
    *(f"recall_{int(a)}_{int(b)}" for a, b in BANDS),
    "recall_le50",
    "fp_rate",
    "dF_mae",
    "dL_mae",
    "theta_mae_deg",
    "lane_lost",
)


@dataclass(frozen=True)
class _Records:
    """Per-frame records of one evaluation, ``N`` frames (arrays batch first)."""

    weather: np.ndarray  # (N,) str
    y_true: FloatArray  # (N, 3)
    y_hat: FloatArray  # (N, 3)
    visible: np.ndarray  # (N,) bool lead geometrically visible
    detected: np.ndarray  # (N,) bool a lead was detected
    matched: np.ndarray  # (N,) bool detection overlaps the true box
    conf: FloatArray  # (N,)
    lane_valid: np.ndarray  # (N,) bool


def collect_records(
    perception: LearnedPerception,
    weathers: Sequence[str],
    n: int,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Run ``h`` on ``n`` frames per weather; per-frame records as a dict of arrays."""
    parts: list[_Records] = []
    base = DataConfig()
    for wi, w in enumerate(weathers):
        label = resolve_weather(w).name  # a preset's name, or the name inside a TOML file
        cfg = DataConfig(
            weathers=(w,),
            gap_max=100.0,
            allow_test_weathers=True,
            tracks=base.tracks,
            chunk=54,
        )
        done = 0
        for frame, y_true, _ in iter_frames(cfg, n, child_seed(seed, 7, wi), perception.camera):
            out = perception.perceive(frame.rgb, frame.depth)
            det = out.detections
            iou = np.zeros(len(y_true))
            for i in np.flatnonzero(det.found & frame.lead_visible):
                iou[i] = box_iou(det.box[i : i + 1], frame.lead_box[i : i + 1].astype(np.float64))[
                    0, 0
                ]
            parts.append(
                _Records(
                    weather=np.array([label] * len(y_true)),
                    y_true=y_true,
                    y_hat=out.y,
                    visible=frame.lead_visible.copy(),
                    detected=det.found.copy(),
                    matched=det.found & frame.lead_visible & (iou >= _MATCH_IOU),
                    conf=det.conf.copy(),
                    lane_valid=out.lanes.valid.copy(),
                )
            )
            done += len(y_true)
            if progress is not None:
                progress(label, done, n)
    keys = ("weather", "y_true", "y_hat", "visible", "detected", "matched", "conf", "lane_valid")
    return {k: np.concatenate([getattr(p, k) for p in parts]) for k in keys}


def _mean(x: FloatArray) -> float:
    return float(np.mean(x)) if x.size else float("nan")


def accuracy_rows(records: dict[str, np.ndarray]) -> list[dict[str, float | str]]:
    """One metrics row per weather (columns :data:`REPORT_COLUMNS`), in order of appearance."""
    rows: list[dict[str, float | str]] = []
    names = list(dict.fromkeys(records["weather"].tolist()))
    for w in names:
        m = records["weather"] == w
        yt, yh = records["y_true"][m], records["y_hat"][m]
        vis, matched = records["visible"][m], records["matched"][m]
        seen = yh[:, 2] < 0.5 * NO_LEAD_DISTANCE
        row: dict[str, float | str] = {"weather": w, "frames": float(m.sum())}
        for a, b in BANDS:
            band = vis & (yt[:, 2] >= a) & (yt[:, 2] < b)
            row[f"recall_{int(a)}_{int(b)}"] = _mean(matched[band].astype(float))
        near = vis & (yt[:, 2] < 50.0)
        row["recall_le50"] = _mean(matched[near].astype(float))
        row["fp_rate"] = _mean(seen[~vis].astype(float))
        ranged = matched & seen & (yt[:, 2] <= SENSOR_RANGE)
        row["dF_mae"] = _mean(np.abs(yh[ranged, 2] - yt[ranged, 2]))
        lv = records["lane_valid"][m]
        row["dL_mae"] = _mean(np.abs(yh[lv, 1] - yt[lv, 1]))
        row["theta_mae_deg"] = _mean(np.degrees(np.abs(yh[lv, 0] - yt[lv, 0])))
        row["lane_lost"] = _mean((~lv).astype(float))
        rows.append(row)
    return rows


def _write_csv(rows: Sequence[dict[str, float | str]], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(REPORT_COLUMNS))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def plot_report(records: dict[str, np.ndarray], out: Path) -> list[Path]:
    """Draw ``accuracy_<weather>.png`` per weather and ``accuracy_summary.png`` from records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = accuracy_rows(records)
    paths: list[Path] = []
    band_labels = [f"{int(a)}-{int(b)}" for a, b in BANDS]
    for row in rows:
        w = str(row["weather"])
        m = records["weather"] == w
        yt, yh, lv = records["y_true"][m], records["y_hat"][m], records["lane_valid"][m]
        fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
        rec = [float(row[f"recall_{int(a)}_{int(b)}"]) for a, b in BANDS]
        ax[0].bar(band_labels, np.nan_to_num(rec), color="tab:blue")
        ax[0].axhline(0.95, color="k", lw=0.8, ls="--")
        ax[0].set_ylim(0, 1.05)
        ax[0].set_xlabel("true d_F band [m]")
        ax[0].set_ylabel("detection recall")
        ax[0].set_title(
            f"{w}: recall<=50 m {float(row['recall_le50']):.3f}, FP {float(row['fp_rate']):.3f}"
        )
        ax[1].hist(yh[lv, 1] - yt[lv, 1], bins=np.linspace(-0.6, 0.6, 49), color="tab:green")
        ax[1].set_xlabel("d_L error [m]")
        ax[1].set_title(f"d_L MAE {float(row['dL_mae']):.3f} m, lost {float(row['lane_lost']):.3f}")
        ax[2].hist(
            np.degrees(yh[lv, 0] - yt[lv, 0]), bins=np.linspace(-4, 4, 49), color="tab:orange"
        )
        ax[2].set_xlabel("theta error [deg]")
        ax[2].set_title(
            f"theta MAE {float(row['theta_mae_deg']):.2f} deg, d_F MAE {float(row['dF_mae']):.2f} m"
        )
        fig.tight_layout()
        p = out / f"accuracy_{_safe(w)}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.6))
    names = [str(r["weather"]) for r in rows]
    xs = np.arange(len(names))
    ax[0].bar(xs, [float(r["recall_le50"]) for r in rows], color="tab:blue")
    ax[0].axhline(0.95, color="k", lw=0.8, ls="--")
    ax[0].set_ylabel("recall within 50 m")
    ax[1].bar(xs, [float(r["dL_mae"]) for r in rows], color="tab:green")
    ax[1].axhline(0.15, color="k", lw=0.8, ls="--")
    ax[1].set_ylabel("d_L MAE [m]")
    ax[2].bar(xs, [float(r["theta_mae_deg"]) for r in rows], color="tab:orange")
    ax[2].axhline(1.5, color="k", lw=0.8, ls="--")
    ax[2].set_ylabel("theta MAE [deg]")
    for a in ax:
        a.set_xticks(xs, names, rotation=90, fontsize=7)
    fig.tight_layout()
    p = out / "accuracy_summary.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def write_report(
    perception: LearnedPerception,
    weathers: Sequence[str],
    out: str | Path,
    n: int = 512,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[list[dict[str, float | str]], list[Path]]:
    """Evaluate, then write the CSV, the per-frame records and the figures into ``out``."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    records = collect_records(perception, weathers, n, seed, progress)
    np.savez_compressed(folder / "frames.npz", **records)  # type: ignore[arg-type]
    rows = accuracy_rows(records)
    csv_path = folder / "perception_accuracy.csv"
    _write_csv(rows, csv_path)
    figures = plot_report(records, folder)
    return rows, [csv_path, folder / "frames.npz", *figures]
