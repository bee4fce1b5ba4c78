"""The search loop: rounds of ask, simulate as lockstep batches, tell; then the outputs.

:func:`falsify` asks every sampler for a batch of candidates per round, runs each sampler's
batch through an execution backend (checkpointed, so a run resumes), tells the samplers their
robustness [m], marks distinct failures, writes the outputs and replays the failures;
:class:`FalsifyRun` is what it returns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from percorr.rng import child_seed
from percorr.search.backends import Backend, BatchJob, BatchResult, ObserverSpec, run_sweep
from percorr.search.falsify.config import FalsifyConfig
from percorr.search.falsify.distinct import _mark_distinct
from percorr.search.falsify.outputs import (
    SamplerSummary,
    _write_evaluations,
    compare_to_random,
    comparison_markdown,
    plot_failures,
    summarise,
)
from percorr.search.falsify.replay import replay_failures
from percorr.search.falsify.samplers import make_sampler
from percorr.search.falsify.space import SearchSpace
from percorr.sim.scenario import Scenario
from percorr.types import FloatArray
from percorr.util.files import write_json, write_text_atomic


@dataclass
class FalsifyRun:
    """What :func:`falsify` produced (the files are in ``out``)."""

    out: Path
    records: list[dict[str, Any]]
    summaries: list[SamplerSummary]
    comparison: dict[str, Any]
    replay: dict[str, Any]


def _record(
    sampler: str,
    order: int,
    round_: int,
    sc: Scenario,
    params: Mapping[str, float | str],
    u: FloatArray,
    result: BatchResult,
    j: int,
    space: SearchSpace,
) -> dict[str, Any]:
    row, m = result.rows[j], result.margins[j]
    rec: dict[str, Any] = {
        "sampler": sampler,
        "simulation": order,
        "round": round_,
        "scenario": sc.name,
        "failure": not row.safe,
        "violation": row.violation,
        "robustness": m.robustness,
        "margin_lateral": m.lateral,
        "margin_gap": m.gap,
        "robustness_time": m.time,
        "end_time": row.end_time,
        "start_in_R": m.start_in_R,
    }
    for key in sorted(params):
        rec[key] = params[key]
    for d, x in zip(space.dims, u, strict=True):
        rec[f"u.{d.name}"] = float(x)
    return rec


def falsify(
    space: SearchSpace,
    config: FalsifyConfig,
    observer: ObserverSpec,
    backend: Backend,
    out: Path,
    on_batch: Callable[[int, int, bool], None] | None = None,
) -> FalsifyRun:
    """Search ``space`` with every sampler of ``config``; write the outputs under ``out``.

    ``on_batch(done, total, resumed)`` is called after every batch (progress display).
    """
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "space.toml", space.text or f'name = "{space.name}"\n')
    folder = out / "scenarios"
    samplers = [
        make_sampler(kind, space.dimension, child_seed(config.seed, k), space.sampler_params)
        for k, kind in enumerate(config.samplers)
    ]
    k_samplers = len(samplers)
    rounds = math.ceil(config.budget / config.batch)
    records: list[dict[str, Any]] = []
    scenarios: dict[str, Scenario] = {}
    done = 0
    for r in range(rounds):
        n = min(config.batch, config.budget - r * config.batch)
        jobs, asked = [], []
        for k, s in enumerate(samplers):
            u = s.ask(n)
            cands = []
            for j in range(n):
                order = r * config.batch + j + 1
                name = f"{s.name}-{order:04d}"
                sc, params = space.scenario(u[j], name, k * 1_000_000 + order, folder)
                cands.append((sc, params, order))
                scenarios[name] = sc
            asked.append((s, u, cands))
            jobs.append(BatchJob.of(r * k_samplers + k, [c[0] for c in cands]))

        def progress(result: BatchResult, resumed: bool) -> None:
            nonlocal done
            done += 1
            if on_batch is not None:
                on_batch(done, rounds * k_samplers, resumed)

        results = run_sweep(
            jobs, observer, config.seed, backend, out / "batches", on_result=progress
        )
        for (s, u, cands), res in zip(asked, results, strict=True):
            s.tell(np.array([m.robustness for m in res.margins]))
            for j, (sc, params, order) in enumerate(cands):
                records.append(_record(s.name, order, r, sc, params, u[j], res, j, space))
    _mark_distinct(records, space, config.delta)
    summaries = summarise(records, config.samplers)
    comparison = compare_to_random(summaries, config)
    _write_evaluations(records, out)
    failures = [scenarios[rec["scenario"]] for rec in records if rec["failure"]]
    notes = {
        rec["scenario"]: (
            f"{rec['sampler']} simulation {rec['simulation']}: {rec['violation']}, "
            f"robustness {rec['robustness']!r} m in the search batch"
            + (", distinct" if rec["distinct"] else "")
        )
        for rec in records
        if rec["failure"]
    }
    found_rho = {rec["scenario"]: rec["robustness"] for rec in records if rec["failure"]}
    replay = replay_failures(failures, observer, config.seed, out, notes, found_rho)
    summary = {
        "space": space.name,
        "observer": observer.identity(),
        "config": {
            "samplers": list(config.samplers),
            "budget": config.budget,
            "batch": config.batch,
            "seed": config.seed,
            "delta": config.delta,
        },
        "samplers": [s.__dict__ for s in summaries],
        "comparison": comparison,
        "replay": replay,
    }
    write_json(out / "summary.json", summary, indent=2)
    write_text_atomic(out / "comparison.md", comparison_markdown(summaries, comparison, config))
    plot_failures(out / "evaluations.parquet", out / "failures_vs_simulations.png")
    return FalsifyRun(out, records, summaries, comparison, replay)
