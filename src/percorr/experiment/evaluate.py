"""Batched evaluation of scenarios with one observer: CSV rows and a paper-style table."""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.runner import EpisodeLog, Observer, run_closed_loop
from percorr.sim.scenario import Scenario
from percorr.sim.world import FINISHED, OUTCOMES, World
from percorr.types import (
    D_F,
    D_L,
    SENSOR_RANGE,
    THETA,
    Y_D_F,
    Y_D_L,
    Y_THETA,
    lead_seen,
)

__all__ = [
    "RESULT_COLUMNS",
    "SET_COLUMNS",
    "ScenarioResult",
    "evaluate",
    "evaluate_batch",
    "evaluate_batch_log",
    "read_results",
    "read_results_csv",
    "results_from_log",
    "safety_table",
    "set_diagnostics",
    "write_results_csv",
]

RESULT_COLUMNS = (
    "scenario",
    "track",
    "weather",
    "controller",
    "observer",
    "seed",
    "safe",
    "finished",
    "violation",
    "time_to_finish",
    "min_gap",
    "max_abs_d_L",
    "end_time",
    "no_lead_rate",
    "steps",
    "fallback_rate",
    "set_width_theta",
    "set_width_d_L",
    "set_width_d_F",
    "correction_theta",
    "correction_d_L",
    "correction_d_F",
    "set_coverage",
    "first_set_miss",
    "set_miss_last_1s",
)
# Columns that only an observer with a predicted set (the corrected one) fills; NaN otherwise.
SET_COLUMNS = RESULT_COLUMNS[RESULT_COLUMNS.index("fallback_rate") :]


@dataclass(frozen=True)
class ScenarioResult:
    """One row of ``results.csv``. Times [s], distances [m] (gap centre to centre)."""

    scenario: str
    track: str
    weather: str
    controller: str
    observer: str
    seed: int  # the run's seed (the scene's random streams come from it and its content)
    safe: bool  # no collision and no lane departure
    finished: bool  # crossed the finish line safely
    violation: str  # none, collision, lane_departure or timeout
    time_to_finish: float  # NaN unless finished
    min_gap: float  # smallest d_F over the run
    max_abs_d_L: float  # largest |d_L| over the run
    end_time: float  # when the episode ended
    no_lead_rate: float  # share of steps whose observation reported no lead
    steps: int
    # Corrected observers only (NaN for the others), over the steps the scene was running:
    fallback_rate: float = float("nan")  # share of steps where no candidate lay inside R
    set_width_theta: float = float("nan")  # [rad] mean width of the predicted set
    set_width_d_L: float = float("nan")  # [m]
    set_width_d_F: float = float("nan")  # [m]
    correction_theta: float = float("nan")  # [rad] mean |y_hat - y|: how much C_J intervened
    correction_d_L: float = float("nan")  # [m]
    correction_d_F: float = float("nan")  # [m] (both d_F capped at the sensor range)
    set_coverage: float = float("nan")  # share of steps whose true state lay inside the set
    first_set_miss: float = float("nan")  # [s] first step whose true state lay outside the set
    set_miss_last_1s: float = float("nan")  # share of the last 1 s of steps outside the set


def set_diagnostics(log: EpisodeLog, i: int) -> dict[str, float]:
    """The :data:`SET_COLUMNS` of scene ``i`` from a corrected run's records (empty if none).

    Computed by the evaluation from the log, after the run: the true state is compared with the
    set predicted at the same step; the observer never sees it.
    """
    ex = log.extras
    if "set_lower" not in ex:
        return {}
    run = log.running[:, i]
    if not run.any():
        return {}
    x = log.x[:-1][run, i]  # state at which each step's image was taken
    lo, hi = ex["set_lower"][run, i], ex["set_upper"][run, i]
    inside = np.all((x >= lo) & (x <= hi), axis=1)
    width = np.where(np.isfinite(hi - lo), np.maximum(hi - lo, 0.0), np.nan)
    y_h = ex["y_h"][run, i].copy()
    y_hat = ex["y_hat"][run, i].copy()
    for y in (y_h, y_hat):
        y[:, Y_D_F] = np.minimum(y[:, Y_D_F], SENSOR_RANGE)
    change = np.abs(y_hat - y_h).mean(axis=0)
    miss = np.flatnonzero(~inside)
    return {
        "fallback_rate": float(ex["fallback"][run, i].mean()),
        "set_width_theta": float(np.nanmean(width[:, THETA])),
        "set_width_d_L": float(np.nanmean(width[:, D_L])),
        "set_width_d_F": float(np.nanmean(width[:, D_F])),
        "correction_theta": float(change[Y_THETA]),
        "correction_d_L": float(change[Y_D_L]),
        "correction_d_F": float(change[Y_D_F]),
        "set_coverage": float(inside.mean()),
        "first_set_miss": float(miss[0] * log.dt) if miss.size else float("nan"),
        "set_miss_last_1s": float(1.0 - inside[-max(round(1.0 / log.dt), 1) :].mean()),
    }


def results_from_log(
    scenarios: Sequence[Scenario],
    log: EpisodeLog,
    observer: str,
    seeds: Sequence[int] | int = 0,
) -> list[ScenarioResult]:
    """Per-scene metrics from a batched run (with :func:`set_diagnostics` where they apply);
    ``seeds``: the run's seed, or each scene's."""
    per_scene = [int(seeds)] * len(scenarios) if isinstance(seeds, int) else list(seeds)
    rows = []
    alive = np.concatenate([np.ones((1, log.outcome.size), dtype=bool), log.running], axis=0)
    for i, sc in enumerate(scenarios):
        mask = alive[:, i]
        x = log.x[mask, i]
        outcome = OUTCOMES[int(log.outcome[i])]
        finished = int(log.outcome[i]) == FINISHED
        violation = "none" if finished else outcome
        steps = int(log.running[:, i].sum())
        seen = lead_seen(log.y[log.running[:, i], i]) if steps else np.ones(0, dtype=bool)
        rows.append(
            ScenarioResult(
                scenario=sc.name,
                track=sc.track,
                weather=sc.weather,
                controller=sc.controller,
                observer=observer,
                seed=per_scene[i],
                safe=violation not in ("collision", "lane_departure"),
                finished=finished,
                violation=violation,
                time_to_finish=float(log.end_time[i]) if finished else float("nan"),
                min_gap=float(x[:, D_F].min()),
                max_abs_d_L=float(np.abs(x[:, D_L]).max()),
                end_time=float(log.end_time[i]),
                no_lead_rate=float(1.0 - seen.mean()) if seen.size else 0.0,
                steps=steps,
                **set_diagnostics(log, i),
            )
        )
    return rows


def evaluate(
    scenarios: Sequence[Scenario],
    observer: Observer,
    make_controller: Callable[[Sequence[Scenario]], object],
    seed: int = 0,
    on_step: Callable[[int, int], None] | None = None,
    world: World | None = None,
    seeds: Sequence[int] | None = None,
) -> tuple[list[ScenarioResult], EpisodeLog]:
    """Run all ``scenarios`` as one batch with ``observer``; returns rows and the raw log.

    ``seeds``: run every scenario with each of these seeds, all in one batch (the rows and the
    log's scenes seed by seed, each in the scenarios' order); by default once with ``seed``. A
    scene's run does not depend on its batch, so this is the same as one run per seed.
    """
    run_seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
    batch = [sc for _ in run_seeds for sc in scenarios]
    per_scene = [s for s in run_seeds for _ in scenarios]
    if world is None:
        world = World(batch)
    elif len(world.scenarios) != len(batch):
        raise ConfigError(f"the world has {len(world.scenarios)} scenes, the run {len(batch)}")
    controller = make_controller(batch)
    log = run_closed_loop(world, controller, observer, seed=per_scene, on_step=on_step)  # type: ignore[arg-type]
    return results_from_log(batch, log, observer.name, per_scene), log


def write_results_csv(rows: Sequence[ScenarioResult], path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(RESULT_COLUMNS))
        w.writeheader()
        for r in rows:
            d = asdict(r)
            d = {k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in d.items()}
            w.writerow(d)
    return out


def read_results_csv(path: str | Path) -> list[dict[str, str]]:
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def read_results(path: str | Path) -> list[ScenarioResult]:
    """``results.csv`` back as :class:`ScenarioResult` rows (columns missing from older files
    take their defaults; a file without a ``seed`` column holds seed 0)."""
    types = {f.name: f.type for f in fields(ScenarioResult)}
    out = []
    for raw in read_results_csv(path):
        kw: dict[str, object] = {}
        for key, text in raw.items():
            kind = types.get(key)
            if kind is None:
                continue
            if kind in ("bool", bool):
                kw[key] = text == "True"
            elif kind in ("int", int):
                kw[key] = int(text)
            elif kind in ("float", float):
                kw[key] = float(text)
            else:
                kw[key] = text
        kw.setdefault("seed", 0)
        out.append(ScenarioResult(**kw))  # type: ignore[arg-type]
    return out


_OUTCOME_CODE = {"none": "ok", "collision": "COL", "lane_departure": "LANE", "timeout": "TIME"}


def _track_label(text: str) -> str:
    """A track's own ``name`` (read from its TOML file), or the text itself for a built-in."""
    from percorr.errors import ConfigError
    from percorr.sim.track import resolve_track

    if not text.strip().lower().endswith(".toml"):
        return text
    try:
        return resolve_track(text).name
    except ConfigError:  # the file is gone or broken since the run: fall back to its stem
        return Path(text).stem


def _weather_label(text: str) -> str:
    """A weather's own ``name`` (a preset's, or the one in its TOML file)."""
    from percorr.errors import ConfigError
    from percorr.sim.weather import resolve_weather

    try:
        return resolve_weather(text).name
    except ConfigError:
        return Path(text).stem if text.strip().lower().endswith(".toml") else text


def _labels(values: Sequence[str], label: Callable[[str], str]) -> dict[str, str]:
    """Display label per distinct value; values whose labels collide keep their own text."""
    out = {v: label(v) for v in dict.fromkeys(values)}
    taken = list(out.values())
    return {v: (lab if taken.count(lab) == 1 else v) for v, lab in out.items()}


def _text_table(header: Sequence[str], body: Sequence[Sequence[str]], left: int) -> list[str]:
    """Columns as wide as their widest entry; the first ``left`` columns left-aligned."""
    widths = [max(len(row[j]) for row in (header, *body)) for j in range(len(header))]

    def fmt(row: Sequence[str]) -> str:
        cells = [
            f"{cell:<{w}s}" if j < left else f"{cell:>{w}s}"
            for j, (cell, w) in enumerate(zip(row, widths, strict=True))
        ]
        return "  ".join(cells).rstrip()

    return [fmt(header), *(fmt(row) for row in body)]


def safety_table(rows: Sequence[ScenarioResult]) -> str:
    """A text table of outcomes; the last line counts the scenarios that finished safely.

    An outcome is ``ok`` (finished safely), ``COL`` (collision), ``LANE`` (lane departure) or
    ``TIME`` (timeout without violation). When the scenarios form a full track x weather x
    controller product with exactly one scenario per cell (the 54-scenario grid, or any
    sub-product of it), the table is the paper's: one row per weather and controller, one column
    per track. Otherwise (a subset, or several scenarios sharing a cell, say two lead behaviours)
    it has one row per scenario, in the given order: scenario, track, weather, controller,
    outcome, so no scenario is hidden behind another. Tracks and weathers are shown by their own
    ``name`` (the one inside a TOML file, not the file's name); columns fit the longest entry.
    Rows of several seeds: the table of the first seed, and a line per seed.
    """
    seeds = list(dict.fromkeys(r.seed for r in rows))
    if len(seeds) > 1:
        first = safety_table([r for r in rows if r.seed == seeds[0]]).splitlines()
        counts = [sum(r.safe and r.finished for r in rows if r.seed == s) for s in seeds]
        n = len(rows) // len(seeds)
        lines = [f"seed {seeds[0]}:", *first]
        lines += [
            f"seed {s}: safe and finished {k}/{n}" for s, k in zip(seeds, counts, strict=True)
        ]
        lines.append(f"mean over {len(seeds)} seeds: {sum(counts) / len(seeds):.1f}/{n}")
        return "\n".join(lines)
    tracks = _labels([r.track for r in rows], _track_label)
    weathers = _labels([r.weather for r in rows], _weather_label)
    ctrls = sorted({r.controller for r in rows})
    by = {(r.track, r.weather, r.controller): r for r in rows}
    full = len(by) == len(rows) == len(tracks) * len(weathers) * len(ctrls)
    if full:
        header = ["weather", "ctrl", *tracks.values()]
        body = [
            [weathers[w], c, *(_OUTCOME_CODE[by[t, w, c].violation] for t in tracks)]
            for w in weathers
            for c in ctrls
        ]
        lines = _text_table(header, body, left=2)
    else:
        header = ["scenario", "track", "weather", "ctrl", "outcome"]
        body = [
            [
                r.scenario,
                tracks[r.track],
                weathers[r.weather],
                r.controller,
                _OUTCOME_CODE[r.violation],
            ]
            for r in rows
        ]
        lines = _text_table(header, body, left=5)
    n_safe = sum(r.safe and r.finished for r in rows)
    lines.append(f"safe and finished: {n_safe}/{len(rows)}")
    return "\n".join(lines)


def evaluate_batch_log(
    scenarios: Sequence[Scenario],
    observer: Observer,
    seed: int = 0,
    progress: bool = True,
    world: World | None = None,
    make_controller: Callable[[Sequence[Scenario]], object] | None = None,
    seeds: Sequence[int] | None = None,
) -> tuple[list[ScenarioResult], EpisodeLog]:
    """:func:`evaluate` with the scenarios' own controllers (C1-C3) and a progress bar
    (``seeds`` as there).

    ``world``: a world built from ``scenarios`` to run in (to inspect it afterwards); by default
    a new one. ``make_controller``: the controllers that belong to ``observer`` if it is not a
    plain one (a corrected loop's, see :func:`percorr.experiment.observers.make_loop`); by
    default the scenarios' own."""
    from percorr.control import make_batch_controller
    from percorr.util.progress import Progress

    total = int(max(s.timeout for s in scenarios) / 0.05)
    n_seeds = 1 if seeds is None else len(seeds)
    label = f"evaluate [{observer.name}] {len(scenarios)} scenarios" + (
        f" x {n_seeds} seeds" if n_seeds > 1 else ""
    )
    with Progress(total, label, enabled=progress) as bar:
        return evaluate(
            scenarios,
            observer,
            make_controller
            if make_controller is not None
            else lambda scs: make_batch_controller([s.controller for s in scs]),
            seed=seed,
            on_step=lambda i, n: bar.update(i, f"{n} running"),
            world=world,
            seeds=seeds,
        )


def evaluate_batch(
    scenarios: Sequence[Scenario],
    observer: Observer,
    seed: int = 0,
    progress: bool = True,
    make_controller: Callable[[Sequence[Scenario]], object] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[ScenarioResult]:
    """:func:`evaluate_batch_log` without the log."""
    return evaluate_batch_log(
        scenarios,
        observer,
        seed=seed,
        progress=progress,
        make_controller=make_controller,
        seeds=seeds,
    )[0]
