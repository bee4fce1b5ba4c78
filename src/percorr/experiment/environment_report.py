"""How well the environment is inferred from h's observations, per test weather, and how often
the inferred environment is flagged outside the contract's E'.

Data (never used to fit: the estimator is fitted on D alone, see ``percorr fit-env``):

* **D held-out**: the windows of D's episodes held out of the estimator's fit (every contract
  weather keeps at least one episode out); also the leave-one-weather-out cross-validation of the
  fit itself (``D LOWO``, from the estimator's ``cv``);
* **collected**: per test weather W1-W6, pairs collected exactly as D (``percorr collect``'s
  procedure, seed 1, T1-T3), with the collection run long enough that pairs are D's 0.3 s apart
  (``oversample = spacing / dt``); cached as ``test_data/test_<W>.parquet``;
* **closed loop**: the 54 grid scenarios' saved traces (``traces.npz`` of an ``evaluate`` run;
  h's observations every 0.05 s, windows of 20 observations 6 steps apart ending every 6th step,
  as :class:`~percorr.contracts.environment.EnvironmentMonitor` forms them).

Methods: ``window`` (the dedicated estimator) and, for every BNN contract with environment
outputs, ``e-head <contract>`` (the contract's own e-prediction averaged over the window).

:func:`write_environment_report` writes ``environment.csv`` (one row per source x method x
weather, :data:`ENV_REPORT_COLUMNS`) and :func:`plot_environment` draws ``environment.png`` from
it; :func:`environment_report_table` gives the report page's table.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from percorr.contracts.dataset import load_dataset
from percorr.contracts.environment import (
    ENV_FIELDS,
    EnvironmentEstimate,
    EnvironmentEstimator,
    EnvironmentRegion,
    Windows,
    contract_env_estimate,
    dataset_windows,
    read_episode_columns,
)
from percorr.errors import ConfigError
from percorr.types import FloatArray

__all__ = [
    "ENV_REPORT_COLUMNS",
    "EnvRow",
    "collect_test_windows",
    "environment_report_items",
    "environment_report_table",
    "environment_rows",
    "heldout_windows",
    "plot_environment",
    "trace_windows",
    "write_environment_report",
    "write_rows_csv",
]

_SHORT = ("fog", "rain", "alt")  # column suffixes for ENV_FIELDS
ENV_REPORT_COLUMNS = (
    "source",
    "method",
    "weather",
    "windows",
    *(f"true_{s}" for s in _SHORT),
    *(f"mean_{s}" for s in _SHORT),
    *(f"mae_{s}" for s in _SHORT),
    "box_coverage",
    *(f"width_{s}" for s in _SHORT),
    "outside_rate",
    "point_outside_rate",
    "true_outside",
    "true_nearest",
)


@dataclass(frozen=True)
class EnvRow:
    """One row of ``environment.csv`` (fields %, %, deg; rates are shares of windows)."""

    source: str  # D held-out, D LOWO, collected, closed loop
    method: str  # window, e-head <contract>
    weather: str  # a test weather, or "CW01-CW20" for D
    windows: int
    true: tuple[float, float, float]  # NaN for rows over several weathers
    mean: tuple[float, float, float]  # mean inferred value
    mae: tuple[float, float, float]
    box_coverage: float  # share of windows whose box holds the true environment
    width: tuple[float, float, float]  # mean box width
    outside_rate: float  # share flagged outside E' (the whole box outside)
    point_outside_rate: float  # share whose point estimate lies outside E'
    true_outside: float  # share of windows whose true environment lies outside E'
    true_nearest: float  # mean distance of the true environment to the nearest CW

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "source": self.source,
            "method": self.method,
            "weather": self.weather,
            "windows": self.windows,
        }
        for key in ("true", "mean", "mae", "width"):
            for s, v in zip(_SHORT, getattr(self, key), strict=True):
                d[f"{key}_{s}"] = v
        for key in (
            "box_coverage",
            "outside_rate",
            "point_outside_rate",
            "true_outside",
            "true_nearest",
        ):
            d[key] = getattr(self, key)
        return d


def _row(
    source: str,
    method: str,
    weather: str,
    est: EnvironmentEstimate,
    E: FloatArray,
    region: EnvironmentRegion,
) -> EnvRow:
    one = bool(np.all(E == E[0]))
    nan3 = (math.nan, math.nan, math.nan)
    inside = np.all((est.lower <= E) & (E <= est.upper), axis=1)
    return EnvRow(
        source=source,
        method=method,
        weather=weather,
        windows=int(E.shape[0]),
        true=tuple(float(v) for v in E[0]) if one else nan3,  # type: ignore[arg-type]
        mean=tuple(float(v) for v in est.mean.mean(axis=0)),  # type: ignore[arg-type]
        mae=tuple(float(v) for v in np.abs(est.mean - E).mean(axis=0)),  # type: ignore[arg-type]
        box_coverage=float(inside.mean()),
        width=tuple(float(v) for v in (est.upper - est.lower).mean(axis=0)),  # type: ignore[arg-type]
        outside_rate=float(est.outside.mean()),
        point_outside_rate=float((est.hull_distance > 1e-9).mean()),
        true_outside=float((~region.contains(E)).mean()),
        true_nearest=float(region.nearest(E).mean()),
    )


# -- windows --------------------------------------------------------------------------------------
def heldout_windows(data: Path, est: EnvironmentEstimator) -> Windows:
    """The windows of D's episodes that ``est`` held out (``est.info['heldout_episodes']``)."""
    held = est.info.get("heldout_episodes")
    if not held:
        raise ConfigError("the estimator records no held-out episodes of D")
    ds = load_dataset(data)
    episode, time = read_episode_columns(data)
    win = dataset_windows(ds, episode, time, window=est.window, spacing=est.spacing)
    return win.take(np.isin(win.episode, np.asarray(held, dtype=np.int64)))


def collect_test_windows(
    weather: str,
    est: EnvironmentEstimator,
    cache: Path,
    pairs: int = 1000,
    seed: int = 1,
    progress: bool = True,
) -> Windows:
    """Windows of pairs collected in ``weather`` as D was (cached in ``cache``)."""
    from percorr.experiment.collect import CollectConfig, collect_run, write_collection
    from percorr.sim.world import DT

    path = cache / f"test_{weather}.parquet"
    if not path.is_file():
        config = CollectConfig(oversample=est.spacing / DT)
        run = collect_run(pairs, [weather], seed=seed, progress=progress, config=config)
        cache.mkdir(parents=True, exist_ok=True)
        write_collection(run, path)
    ds = load_dataset(path)
    episode, time = read_episode_columns(path)
    return dataset_windows(ds, episode, time, window=est.window, spacing=est.spacing)


def trace_windows(trace_path: Path, est: EnvironmentEstimator, every: int = 6) -> Windows:
    """Windows of h's observations from a saved grid trace, grouped by test weather.

    Uses the ``y_h`` record of a corrected run when present (h's own output), else ``y``
    (a learned run, where the controller gets h's output). Windows are formed as the online
    monitor forms them and end every ``every`` steps while the scene runs.
    """
    from percorr.experiment.grid import select_scenarios
    from percorr.experiment.traces import load_trace
    from percorr.sim.weather import resolve_weather
    from percorr.sim.world import DT

    tr = load_trace(trace_path)
    y_all = tr.extras.get("y_h", tr.y)
    stride = round(est.spacing / DT)
    span = (est.window - 1) * stride
    names = [n for n in tr.names if n.count("-") == 2]
    scenarios = {s.name: s for s in select_scenarios(names)}
    Ys, Es, gs, eps, ts = [], [], [], [], []
    weathers: dict[str, int] = {}
    for name, sc in scenarios.items():
        i = tr.index(name)
        n = tr.steps(name)
        w = resolve_weather(sc.weather)
        g = weathers.setdefault(w.name, len(weathers))
        env = np.array([getattr(w, f) for f in ENV_FIELDS])
        for end in range(span, n, every):
            idx = end - stride * np.arange(est.window - 1, -1, -1)
            Ys.append(y_all[idx, i])
            Es.append(env)
            gs.append(g)
            eps.append(i)
            ts.append((end - span) * tr.dt)
    if not Ys:
        raise ConfigError(f"{trace_path}: no grid scenario ran long enough for one window")
    return Windows(
        np.stack(Ys),
        np.stack(Es),
        np.asarray(gs, dtype=np.int64),
        np.asarray(eps, dtype=np.int64),
        np.asarray(ts, dtype=np.float64),
    )


def _weather_names(win: Windows) -> dict[int, str]:
    """Group id -> test weather name (by the fields), else ``env<k>``."""
    from percorr.sim.weather import TEST_WEATHERS, get_weather

    known = {
        tuple(round(getattr(get_weather(w), f), 6) for f in ENV_FIELDS): w for w in TEST_WEATHERS
    }
    out = {}
    for k in np.unique(win.groups):
        e = win.E[win.groups == k][0]
        out[int(k)] = known.get(tuple(round(float(v), 6) for v in e), f"env{int(k)}")
    return out


# -- the report -----------------------------------------------------------------------------------
def _methods(est: EnvironmentEstimator, contracts: Mapping[str, Any]) -> list[tuple[str, Any]]:
    region = est.region
    assert region is not None
    out: list[tuple[str, Any]] = [("window", est.predict)]
    for name, c in contracts.items():

        def head(Y: FloatArray, c: Any = c) -> EnvironmentEstimate:
            return contract_env_estimate(c, Y, region)

        out.append((f"e-head {name}", head))
    return out


def environment_rows(
    est: EnvironmentEstimator,
    sources: Sequence[tuple[str, Windows]],
    contracts: Mapping[str, Any] | None = None,
) -> Iterator[EnvRow]:
    """Rows per source and method: one over all windows of a D source, else one per weather."""
    region = est.region
    assert region is not None
    methods = _methods(est, contracts or {})
    if est.cv:
        nan3 = (math.nan, math.nan, math.nan)
        cv = est.cv
        yield EnvRow(
            source="D LOWO",
            method="window",
            weather="CW01-CW20",
            windows=int(cv["windows"]),
            true=nan3,
            mean=nan3,
            mae=tuple(float(cv["mae"][f]) for f in ENV_FIELDS),  # type: ignore[arg-type]
            box_coverage=float(cv["box_coverage"]),
            width=tuple(float(cv["width"][f]) for f in ENV_FIELDS),  # type: ignore[arg-type]
            outside_rate=math.nan,
            point_outside_rate=math.nan,
            true_outside=0.0,
            true_nearest=0.0,
        )
    for source, win in sources:
        groups: list[tuple[str, np.ndarray]]
        if source.startswith("D"):
            groups = [("CW01-CW20", np.ones(len(win), dtype=bool))]
        else:
            names = _weather_names(win)
            groups = [(names[k], win.groups == k) for k in sorted(names, key=names.__getitem__)]
        for label, predict in methods:
            pred = predict(win.Y)
            for weather, m in groups:
                sub = EnvironmentEstimate(
                    pred.mean[m],
                    pred.lower[m],
                    pred.upper[m],
                    pred.outside[m],
                    pred.hull_distance[m],
                    pred.nearest[m],
                    pred.valid[m],
                )
                yield _row(source, label, weather, sub, win.E[m], region)


def _fmt(v: Any) -> Any:
    return f"{v:.4f}" if isinstance(v, float) else v


def write_rows_csv(rows: Sequence[EnvRow], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(ENV_REPORT_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(v) for k, v in r.as_dict().items()})
    return path


def read_rows_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise ConfigError(f"environment report not found: {path}")
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def write_environment_report(
    out: Path,
    *,
    data: Path | None,
    estimator: EnvironmentEstimator | None = None,
    traces: Sequence[Path] = (),
    test_weathers: Sequence[str] = ("W1", "W2", "W3", "W4", "W5", "W6"),
    contracts: Mapping[str, Any] | None = None,
    pairs: int = 1000,
    progress: bool = True,
) -> tuple[list[EnvRow], Path, Path]:
    """Write ``environment.csv`` and ``environment.png`` under ``out``; returns rows and paths.

    ``data``: D, for the held-out rows (``None``: none; the cross-validation row comes from the
    estimator). ``estimator``: default the shipped one; it must have been fitted on ``data``
    (its held-out episodes are looked up there). ``traces``: grid trace files for the
    closed-loop rows. ``test_weathers``: weathers to collect pairs in (``()``: none).
    ``contracts``: name -> BNN contract with environment outputs, for the ``e-head`` rows.
    Without collection this takes seconds (it reads saved traces only).
    """
    from percorr.contracts.environment import load_environment_estimator

    est = estimator if estimator is not None else load_environment_estimator()
    sources: list[tuple[str, Windows]] = []
    if data is not None:
        sources.append(("D held-out", heldout_windows(data, est)))
    if test_weathers:
        parts = [
            collect_test_windows(w, est, out / "test_data", pairs=pairs, progress=progress)
            for w in test_weathers
        ]
        sources.append(("collected", _concat(parts)))
    for t in traces:
        sources.append(("closed loop", trace_windows(t, est)))
    rows = list(environment_rows(est, sources, contracts))
    csv_path = write_rows_csv(rows, out / "environment.csv")
    fig = plot_environment(csv_path, out / "environment.png")
    return rows, csv_path, fig


def _concat(parts: Sequence[Windows]) -> Windows:
    """Windows of several files, with their environment groups kept apart."""
    offset = 0
    gs = []
    for p in parts:
        gs.append(p.groups + offset)
        offset += int(p.groups.max()) + 1
    return Windows(
        np.concatenate([p.Y for p in parts]),
        np.concatenate([p.E for p in parts]),
        np.concatenate(gs),
        np.concatenate([p.episode for p in parts]),
        np.concatenate([p.start for p in parts]),
    )


# -- figure and report table ----------------------------------------------------------------------
def plot_environment(csv_path: Path, out: Path) -> Path:
    """Inferred against true fog, rain and sun altitude per test weather (from the CSV)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_rows_csv(csv_path)
    per = [r for r in rows if r["source"] in ("collected", "closed loop")]
    weathers = sorted({r["weather"] for r in per})
    sources = [s for s in ("collected", "closed loop") if any(r["source"] == s for r in per)]
    methods = list(dict.fromkeys(r["method"] for r in per))
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 4.0))
    labels = ("fog_density [%]", "precipitation [%]", "sun_altitude_angle [deg]")
    width = 0.8 / max(len(sources) * len(methods), 1)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple"]
    for j, (ax, s) in enumerate(zip(axes, _SHORT, strict=True)):
        for wi, w in enumerate(weathers):
            truth = [float(r[f"true_{s}"]) for r in per if r["weather"] == w]
            if truth:
                ax.plot([wi - 0.45, wi + 0.45], [truth[0]] * 2, color="tab:red", lw=2.0)
            k = 0
            for src in sources:
                for mi, m in enumerate(methods):
                    sel = [r for r in per if r["weather"] == w and r["source"] == src]
                    sel = [r for r in sel if r["method"] == m]
                    if not sel:
                        k += 1
                        continue
                    r = sel[0]
                    x = wi - 0.4 + width * (k + 0.5)
                    mean = float(r[f"mean_{s}"])
                    err = float(r[f"mae_{s}"])
                    marker = "o" if src == "collected" else "s"
                    ax.errorbar(
                        x,
                        mean,
                        yerr=err,
                        fmt=marker,
                        color=colours[mi % len(colours)],
                        ms=5,
                        capsize=2,
                        label=f"{m}, {src}" if wi == 0 else None,
                    )
                    k += 1
        ax.set_xticks(range(len(weathers)), weathers)
        ax.set_ylabel(labels[j])
        ax.grid(alpha=0.3)
    axes[0].plot([], [], color="tab:red", lw=2.0, label="true")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(
        "Environment inferred from windows of h's observations: mean ± MAE per test weather"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def environment_report_items(folder: Path) -> tuple[list[Any], list[Any]]:
    """The report page's table and figure for ``folder/environment.csv`` (empty if missing):
    ``(tables, figures)`` of :class:`~percorr.experiment.report.ReportTable` /
    :class:`~percorr.experiment.report.ReportFigure`."""
    from percorr.experiment.report import ReportFigure

    csv_path = folder / "environment.csv"
    if not csv_path.is_file():
        return [], []
    figures = []
    if (folder / "environment.png").is_file():
        figures.append(
            ReportFigure(
                folder / "environment.png",
                "Environment inferred from 6 s windows of h's observations against the true "
                "weather, per test weather (mean ± mean absolute error).",
            )
        )
    return [environment_report_table(csv_path)], figures


def environment_report_table(csv_path: Path) -> Any:
    """The report page's table (a :class:`~percorr.experiment.report.ReportTable`)."""
    from percorr.experiment.report import ReportTable

    rows = read_rows_csv(csv_path)

    def f(v: str, digits: int = 1) -> str:
        x = float(v)
        return "–" if math.isnan(x) else f"{x:.{digits}f}"

    header = [
        "data",
        "method",
        "weather",
        "windows",
        "MAE fog [%]",
        "MAE rain [%]",
        "MAE sun alt [deg]",
        "box coverage",
        "flagged outside E'",
        "estimate outside E'",
        "truly outside E'",
    ]
    body = [
        [
            r["source"],
            r["method"],
            r["weather"],
            r["windows"],
            f(r["mae_fog"]),
            f(r["mae_rain"]),
            f(r["mae_alt"]),
            f(r["box_coverage"], 3),
            f(r["outside_rate"], 3),
            f(r["point_outside_rate"], 3),
            f(r["true_outside"], 2),
        ]
        for r in rows
    ]
    text = (
        "Fog density, precipitation and sun altitude inferred from 6 s windows of h's "
        "observations (estimator fitted on D only). 'flagged outside E'': the whole 90 % "
        "interval box lies outside the convex hull of CW01-CW20; 'estimate outside': the point "
        "estimate does; 'truly outside': the true weather does."
    )
    return ReportTable("Environment inference", header, body, text)
