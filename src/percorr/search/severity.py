"""A severity map: safety of h and of the corrected loop over fog density x precipitation.

The sweep. ``grid`` levels of ``fog_density`` and of ``precipitation`` (each evenly from 0 to
100 %, rounded to 0.1), every cell run on the grid scenario of :mod:`percorr.experiment.grid`
(same lead profile, start and time limit) for every track and controller (T1-T3 x C1-C3), with
the learned perception h alone and with h corrected (``corrected``, a contract by file or
shipped name). A cell's weather is a *base* (:data:`SEVERITY_BASES`, default ``day``) with its
fog and its rain set; the rain axis also wets the road (``wetness = precipitation``,
``precipitation_deposits = precipitation / 2``), everything else stays at the base. The weathers
are written as TOML files under ``<out>/weathers/`` (so any cell can be replayed with
``percorr evaluate --scenario-file``); scenario names read ``F042.9-R071.4-T1-C2``.

Batches. The scenarios, ordered fog, rain, track, controller, are cut into consecutive lockstep
batches of ``batch_size`` (default 72: one fog level, 8 rain levels, 9 track x controller) and
run on an execution backend (:mod:`percorr.search.backends`: ``local``, one batch after
another here, or ``ray``), once per seed (``seeds``; by default ``seed`` alone). A scene's run
depends only on its scenario and the seed (its random streams are its own), whatever its batch,
on either backend. Each finished batch is kept at once
(atomically) under ``<out>/batches/<observer>/``, named by a hash of all it depends on; a
restarted map loads those and runs only the rest.

Outputs: ``severity.csv`` (one row per scenario and seed: the cell, track, controller and, per
observer,
whether the run finished safely, its violation, time to finish, smallest gap and largest
``|d_L|``; the corrected run's fallback rate and set coverage), ``severity_map.png`` drawn from
it (:func:`plot_severity_map`) and ``timing.json``. A cell is *safe with h* when h alone finishes
all 9 runs safely; *correction holds* when h fails some and the corrected loop none; *partly*
when the corrected loop fails fewer than h; *neither* when it fails as many or more; *correction
breaks* when h fails none and the corrected loop some.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.evaluate import ScenarioResult
from percorr.experiment.grid import GRID_CONTROLLERS, GRID_TRACKS, grid_scenario
from percorr.experiment.severity_report import plot_severity_map
from percorr.sim.scenario import Scenario
from percorr.sim.weather import Weather
from percorr.util.files import write_json, write_text_atomic

__all__ = [
    "SEVERITY_BASES",
    "SEVERITY_OBSERVERS",
    "SeverityConfig",
    "run_severity_map",
    "severity_jobs",
    "severity_levels",
    "severity_scenarios",
    "severity_weather",
]

# Base weathers of the map: every field but fog, rain and road wetness (scattering as CARLA's
# presets). day: overcast-ish daylight, sun 35 deg up; dusk: low sun ahead (glare); night.
_SCATTER: Final = {
    "scattering_intensity": 1.0,
    "mie_scattering_scale": 0.03,
    "rayleigh_scattering_scale": 0.0331,
}
SEVERITY_BASES: Final[dict[str, dict[str, float]]] = {
    "day": {
        "cloudiness": 50.0,
        "wind_intensity": 20.0,
        "sun_azimuth_angle": 120.0,
        "sun_altitude_angle": 35.0,
        "fog_distance": 0.0,
        "fog_falloff": 0.3,
        **_SCATTER,
    },
    "dusk": {
        "cloudiness": 30.0,
        "wind_intensity": 20.0,
        "sun_azimuth_angle": 5.0,
        "sun_altitude_angle": 7.0,
        "fog_distance": 0.0,
        "fog_falloff": 0.3,
        **_SCATTER,
    },
    "night": {
        "cloudiness": 50.0,
        "wind_intensity": 20.0,
        "sun_azimuth_angle": 300.0,
        "sun_altitude_angle": -30.0,
        "fog_distance": 0.0,
        "fog_falloff": 0.3,
        **_SCATTER,
    },
}
SEVERITY_OBSERVERS: Final = ("learned", "corrected")
_LABEL: Final = {"learned": "h", "corrected": "corrected"}
_PER_OBSERVER: Final = ("ok", "safe", "violation", "time_to_finish", "min_gap", "max_abs_d_L")
_CORRECTED_ONLY: Final = ("fallback_rate", "set_coverage")


@dataclass(frozen=True)
class SeverityConfig:
    """What the map sweeps (see the module docstring). ``timeout`` [s] overrides the grid's
    90 s time limit (shorter runs for tests)."""

    grid: int = 8
    tracks: tuple[str, ...] = GRID_TRACKS
    controllers: tuple[str, ...] = GRID_CONTROLLERS
    base: str = "day"
    batch_size: int = 72
    seed: int = 0
    contract: str = "default"
    timeout: float = 90.0  # [s]
    seeds: tuple[int, ...] = ()  # every scenario with each of these seeds (default: seed)

    @property
    def run_seeds(self) -> tuple[int, ...]:
        return self.seeds or (self.seed,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tracks", tuple(self.tracks))
        object.__setattr__(self, "controllers", tuple(self.controllers))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        if not 2 <= self.grid <= 50:
            raise ConfigError(f"grid must be 2..50 levels per axis, got {self.grid}")
        if self.base not in SEVERITY_BASES:
            raise ConfigError(f"unknown base {self.base!r}; known: {', '.join(SEVERITY_BASES)}")
        if self.batch_size < 1:
            raise ConfigError(f"batch size must be >= 1, got {self.batch_size}")
        if not self.tracks or not self.controllers:
            raise ConfigError("need at least one track and one controller")
        if not 1.0 <= self.timeout <= 3600.0:
            raise ConfigError(f"timeout must be in [1, 3600] s, got {self.timeout}")


def severity_levels(n: int) -> tuple[float, ...]:
    """``n`` levels evenly from 0 to 100 (%), rounded to 0.1."""
    return tuple(float(v) for v in np.round(np.linspace(0.0, 100.0, n), 1))


def severity_weather(base: str, fog: float, rain: float) -> Weather:
    """The map's weather of one cell (see the module docstring)."""
    if base not in SEVERITY_BASES:
        raise ConfigError(f"unknown base {base!r}; known: {', '.join(SEVERITY_BASES)}")
    return Weather(
        name=f"{base}-F{fog:05.1f}-R{rain:05.1f}",
        fog_density=fog,
        precipitation=rain,
        wetness=rain,
        precipitation_deposits=0.5 * rain,
        **SEVERITY_BASES[base],
    )


def _weather_toml(w: Weather) -> str:
    lines = [f'name = "{w.name}"']
    lines += [f"{k} = {float(v)!r}" for k, v in asdict(w).items() if k != "name"]
    return "\n".join(lines) + "\n"


def severity_scenarios(config: SeverityConfig, folder: Path) -> list[Scenario]:
    """All scenarios of the map, ordered fog, rain, track, controller; writes their weathers
    to ``folder`` (unchanged files are left as they are)."""
    levels = severity_levels(config.grid)
    out: list[Scenario] = []
    for fog in levels:
        for rain in levels:
            w = severity_weather(config.base, fog, rain)
            path = folder / f"{w.name}.toml"
            text = _weather_toml(w)
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                write_text_atomic(path, text)
            for t in config.tracks:
                for c in config.controllers:
                    sc = grid_scenario(t, str(path), c, seed=len(out))
                    out.append(
                        sc.with_(name=f"F{fog:05.1f}-R{rain:05.1f}-{t}-{c}", timeout=config.timeout)
                    )
    return out


# -- the sweep ------------------------------------------------------------------------------------
def severity_jobs(config: SeverityConfig, scenarios: Sequence[Scenario]) -> list[Any]:
    """Consecutive lockstep batches of ``config.batch_size`` scenarios (the same for both
    observers): :class:`~percorr.search.backends.BatchJob` s."""
    from percorr.search.backends import split_batches

    return split_batches(scenarios, config.batch_size)


def _contract_file(contract: str) -> str:
    """The file of a contract given by path or shipped name. The sweep reads its bytes once, at
    the start, so every batch uses the same contract even if the file is replaced meanwhile, and
    a changed contract does not resume from batches run with another."""
    if Path(contract).is_file():
        return contract
    from percorr.contracts import shipped_contract_path

    path = shipped_contract_path(contract)
    if not path.is_file():
        raise ConfigError(f"the shipped contract {contract!r} is missing ({path})")
    return str(path)


def run_severity_map(
    out: Path,
    config: SeverityConfig = SeverityConfig(),
    progress: bool = True,
    backend: str = "local",
) -> tuple[Path, Path, dict[str, Any]]:
    """Run (or resume) the map on an execution backend (``local`` or ``ray``, see
    :mod:`percorr.search.backends`); write ``severity.csv``, ``severity_map.png`` and
    ``timing.json`` under ``out``. Returns the two paths and the timing record.

    Finished batches are kept in ``out/batches/<observer>/`` and skipped when the same map is
    run again.
    """
    from percorr.search.backends import (
        BatchResult,
        ObserverSpec,
        make_backend,
        run_sweep,
        sweep_rows,
    )
    from percorr.util.progress import Progress

    t_start = time.perf_counter()
    load_start = os.getloadavg()
    scenarios = severity_scenarios(config, out / "weathers")
    jobs = severity_jobs(config, scenarios)
    contract = _contract_file(config.contract)
    specs = {
        obs: ObserverSpec.create(obs, contract if obs == "corrected" else None)
        for obs in SEVERITY_OBSERVERS
    }
    by_obs: dict[str, list[ScenarioResult]] = {}
    timing: list[dict[str, Any]] = []
    runner = make_backend(backend)
    total = len(jobs) * len(SEVERITY_OBSERVERS) * len(config.run_seeds)
    try:
        with Progress(total, f"severity map on {backend}", enabled=progress) as bar:
            for obs, spec in specs.items():

                def done(result: BatchResult, resumed: bool, obs: str = obs) -> None:
                    steps = sum(r.steps for r in result.rows)
                    timing.append(
                        {
                            "observer": obs,
                            "index": result.index,
                            "scenarios": len(result.rows),
                            "scene_steps": steps,
                            "seconds": round(result.seconds, 3),
                            "resumed": resumed,
                        }
                    )
                    note = (
                        "resumed" if resumed else f"{steps} scene-steps in {result.seconds:.0f} s"
                    )
                    bar.update(len(timing), f"{obs} batch {result.index + 1}/{len(jobs)}: {note}")

                by_obs[obs] = []
                for seed in config.run_seeds:
                    results = run_sweep(
                        jobs, spec, seed, runner, out / "batches" / obs, on_result=done
                    )
                    by_obs[obs] += sweep_rows(results)
    finally:
        runner.close()
    csv_path = _write_severity_csv(out / "severity.csv", scenarios, by_obs, config)
    fig = plot_severity_map(csv_path, out / "severity_map.png")
    ran = [t for t in timing if not t["resumed"]]
    record: dict[str, Any] = {
        "config": asdict(config),
        "contract_sha256": hashlib.sha256(Path(contract).read_bytes()).hexdigest(),
        "backend": backend,
        "scenarios": len(scenarios),
        "batches": total,
        "batches_run": len(ran),
        "wall_seconds": round(time.perf_counter() - t_start, 2),
        "scene_steps_run": sum(int(t["scene_steps"]) for t in ran),
        "batch_seconds_run": round(sum(float(t["seconds"]) for t in ran), 2),
        "load_average_start": [round(v, 2) for v in load_start],
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
        "cpus": os.cpu_count(),
        "per_batch": timing,
    }
    # Rates over every batch's own run time (a resumed batch keeps the time it took when it ran).
    for obs in SEVERITY_OBSERVERS:
        mine = [t for t in timing if t["observer"] == obs]
        secs = sum(float(t["seconds"]) for t in mine)
        steps = sum(int(t["scene_steps"]) for t in mine)
        record[f"{obs}_scene_steps_per_s"] = round(steps / secs, 1) if secs > 0 else None
    write_json(out / "timing.json", record, indent=1, sort_keys=True)
    return csv_path, fig, record


def _resolve(weather: str) -> Weather:
    from percorr.sim.weather import resolve_weather

    return resolve_weather(weather)


def _write_severity_csv(
    path: Path,
    scenarios: Sequence[Scenario],
    by_obs: Mapping[str, Sequence[ScenarioResult]],
    config: SeverityConfig,
) -> Path:
    index = {obs: {(r.scenario, r.seed): r for r in rows} for obs, rows in by_obs.items()}
    header = ["scenario", "seed", "base", "fog_density", "precipitation", "track", "controller"]
    for obs in SEVERITY_OBSERVERS:
        header += [f"{_LABEL[obs]}_{k}" for k in _PER_OBSERVER]
    header += [f"corrected_{k}" for k in _CORRECTED_ONLY]
    lines = []
    for seed, sc in ((s, sc) for s in config.run_seeds for sc in scenarios):
        w = _resolve(sc.weather)
        row: dict[str, Any] = {
            "scenario": sc.name,
            "seed": seed,
            "base": config.base,
            "fog_density": w.fog_density,
            "precipitation": w.precipitation,
            "track": sc.track,
            "controller": sc.controller,
        }
        for obs in SEVERITY_OBSERVERS:
            r = index[obs][sc.name, seed]
            vals = {
                "ok": r.safe and r.finished,
                "safe": r.safe,
                "violation": r.violation,
                "time_to_finish": r.time_to_finish,
                "min_gap": r.min_gap,
                "max_abs_d_L": r.max_abs_d_L,
            }
            for k, v in vals.items():
                row[f"{_LABEL[obs]}_{k}"] = f"{v:.4f}" if isinstance(v, float) else v
        rc = index["corrected"][sc.name, seed]
        for k in _CORRECTED_ONLY:
            row[f"corrected_{k}"] = f"{getattr(rc, k):.4f}"
        lines.append(row)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    writer.writeheader()
    writer.writerows(lines)
    write_text_atomic(path, buf.getvalue())
    return path


# -- reading and drawing --------------------------------------------------------------------------
