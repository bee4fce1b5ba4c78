"""Batched evaluation of scenarios with one observer: CSV rows and a paper-style table."""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from percorr.experiments.runner import EpisodeLog, Observer, run_closed_loop
from percorr.sim.scenario import Scenario
from percorr.sim.world import FINISHED, OUTCOMES, World
from percorr.types import D_F, D_L, lead_seen

__all__ = [
    "RESULT_COLUMNS",
    "ScenarioResult",
    "evaluate",
    "evaluate_batch",
    "read_results_csv",
    "results_from_log",
    "safety_table",
    "write_results_csv",
]

RESULT_COLUMNS = (
    "scenario",
    "track",
    "weather",
    "controller",
    "observer",
    "safe",
    "finished",
    "violation",
    "time_to_finish",
    "min_gap",
    "max_abs_d_L",
    "end_time",
    "no_lead_rate",
    "steps",
)


@dataclass(frozen=True)
class ScenarioResult:
    """One row of ``results.csv``. Times [s], distances [m] (gap centre to centre)."""

    scenario: str
    track: str
    weather: str
    controller: str
    observer: str
    safe: bool  # no collision and no lane departure
    finished: bool  # crossed the finish line safely
    violation: str  # none, collision, lane_departure or timeout
    time_to_finish: float  # NaN unless finished
    min_gap: float  # smallest d_F over the run
    max_abs_d_L: float  # largest |d_L| over the run
    end_time: float  # when the episode ended
    no_lead_rate: float  # share of steps whose observation reported no lead
    steps: int


def results_from_log(
    scenarios: Sequence[Scenario], log: EpisodeLog, observer: str
) -> list[ScenarioResult]:
    """Per-scenario metrics from a batched run."""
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
                safe=violation not in ("collision", "lane_departure"),
                finished=finished,
                violation=violation,
                time_to_finish=float(log.end_time[i]) if finished else float("nan"),
                min_gap=float(x[:, D_F].min()),
                max_abs_d_L=float(np.abs(x[:, D_L]).max()),
                end_time=float(log.end_time[i]),
                no_lead_rate=float(1.0 - seen.mean()) if seen.size else 0.0,
                steps=steps,
            )
        )
    return rows


def evaluate(
    scenarios: Sequence[Scenario],
    observer: Observer,
    make_controller: Callable[[Sequence[Scenario]], object],
    seed: int = 0,
    on_step: Callable[[int, int], None] | None = None,
) -> tuple[list[ScenarioResult], EpisodeLog]:
    """Run all ``scenarios`` as one batch with ``observer``; returns rows and the raw log."""
    world = World(scenarios)
    controller = make_controller(scenarios)
    log = run_closed_loop(world, controller, observer, seed=seed, on_step=on_step)  # type: ignore[arg-type]
    return results_from_log(scenarios, log, observer.name), log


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


def safety_table(rows: Sequence[ScenarioResult]) -> str:
    """A text table like the paper's: weather x controller rows, one column per track.

    A cell is ``ok`` (finished safely), ``COL`` (collision), ``LANE`` (lane departure) or
    ``TIME`` (timeout without violation).
    """
    code = {"none": "ok", "collision": "COL", "lane_departure": "LANE", "timeout": "TIME"}
    tracks = sorted({r.track for r in rows}, key=lambda t: [r.track for r in rows].index(t))
    weathers = sorted({r.weather for r in rows}, key=lambda w: [r.weather for r in rows].index(w))
    ctrls = sorted({r.controller for r in rows})
    by = {(r.track, r.weather, r.controller): r for r in rows}
    lines = ["weather ctrl  " + "".join(f"{t:>8s}" for t in tracks)]
    for w in weathers:
        for c in ctrls:
            cells = []
            for t in tracks:
                r = by.get((t, w, c))
                cells.append(f"{code[r.violation] if r else '-':>8s}")
            lines.append(f"{w:7s} {c:5s}" + "".join(cells))
    n_safe = sum(r.safe and r.finished for r in rows)
    lines.append(f"safe and finished: {n_safe}/{len(rows)}")
    return "\n".join(lines)


def evaluate_batch(
    scenarios: Sequence[Scenario], observer: Observer, seed: int = 0, progress: bool = True
) -> list[ScenarioResult]:
    """:func:`evaluate` with the scenarios' own controllers (C1-C3) and a progress bar."""
    from percorr.control import make_batch_controller
    from percorr.experiments.progress import Progress

    total = int(max(s.timeout for s in scenarios) / 0.05)
    label = f"evaluate [{observer.name}] {len(scenarios)} scenarios"
    with Progress(total, label, enabled=progress) as bar:
        rows, _ = evaluate(
            scenarios,
            observer,
            lambda scs: make_batch_controller([s.controller for s in scs]),
            seed=seed,
            on_step=lambda i, n: bar.update(i, f"{n} running"),
        )
    return rows
