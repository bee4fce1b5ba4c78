"""Benchmark group ``correction``: the corrected loop's cost for a batch of the 54 grid scenes.

Everything here runs on one thread, torch's and BLAS's (:func:`one_thread`).
``correction_latency_b54_p99_ms`` (and ``_p50``): one correction of 54 observations with the
paper's ``C_J`` (``predict_set`` of the shipped default contract on y and h's confidence columns,
``C_J``, ``h*``); ``correction_latency_b54_p99_ms_<choice>`` the same for ``value``,
``channelwise`` and ``robust`` (for ``robust``: the set, the controller on every candidate and
the one-step checks); ``correction_latency_b54_p99_ms_bnn`` (and ``_p50``) the paper's ``C_J``
with the shipped ``bnn`` contract (y alone, N = 100 samples; the default before) instead.
``closed_loop_steps_per_s_b54_corrected_paper``: scene-steps per second of world + renderer + h
+ correction + C1-C3 with the paper's corrector (the ``perception`` group's
``closed_loop_steps_per_s_b54_corrected`` is the same loop timed beside h alone),
``..._corrected_<choice>`` with :data:`~percorr.experiment.corrector_runs.BEST_CORRECTOR` (behind
the monitor when ``BEST_MONITOR``); measured in the same run so their ratio means something.
The observations are h's on the grid scenes' first frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import cast

import numpy as np

from percorr.bench.sim import median_rate
from percorr.contracts import load_default_contract
from percorr.control import make_batch_controller
from percorr.experiment.corrector_runs import BEST_CORRECTOR, BEST_MONITOR
from percorr.experiment.grid import scenario_grid
from percorr.experiment.loops import RobustController, RobustStep, make_corrected_loop
from percorr.experiment.perceived import contract_input
from percorr.experiment.runner import run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.runtime.corrector import Contract, RuntimeCorrector
from percorr.runtime.invariant import GridInvariantSet, load_invariant_set
from percorr.runtime.motion import ChassisTracker
from percorr.runtime.robust import RobustCorrector
from percorr.runtime.value import ValueCorrector
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World
from percorr.types import STATE_DIM, V_E, V_F, FloatArray
from percorr.util.threads import one_thread


def _percentiles(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """p50 and p99 [ms] of ``fn`` after 5 warm-up calls."""
    for _ in range(5):
        fn()
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[k] = time.perf_counter() - t0
    return float(np.percentile(times, 50) * 1e3), float(np.percentile(times, 99) * 1e3)


@dataclass(frozen=True)
class _FirstFrames:
    """The 54 grid scenes at their first frame, as h sees them."""

    scenarios: list[Scenario]
    world: World
    h: LearnedObserver
    y: FloatArray  # (54, 3) h's observations
    y_in: FloatArray  # what the contract reads: y, and h's confidence columns if it reads them
    ctx: FloatArray  # (54, 7) context: v_E and v_F at the ego's speed, the rest 0


def _first_frames(contract: Contract) -> _FirstFrames:
    scenarios = scenario_grid()
    world = World(scenarios)
    world.reset(0)
    h = LearnedObserver(load_perception(camera=world.camera))
    h.reset(world.batch)
    y, _ = h.observe(world, False)
    ctx = np.zeros((world.batch, STATE_DIM))
    ctx[:, V_E], ctx[:, V_F] = world.ego_speed, world.ego_speed
    names = tuple(getattr(contract, "y_names", ()))
    return _FirstFrames(scenarios, world, h, y, contract_input(h, y, names), ctx)


def _paper_percentiles(
    contract: Contract, frames: _FirstFrames, inv: GridInvariantSet, repeats: int
) -> tuple[float, float]:
    """p50 and p99 [ms] of the paper's ``C_J`` on ``frames`` (call on one thread)."""
    paper = RuntimeCorrector(contract, inv)
    return _percentiles(lambda: paper.correct(frames.y_in, frames.ctx), repeats)


def measure(contract: Contract, quick: bool) -> dict[str, float]:
    """The group's figures for ``contract`` (see the module docstring)."""
    frames = _first_frames(contract)
    scenarios, world, h, y, y_in, ctx = (
        frames.scenarios,
        frames.world,
        frames.h,
        frames.y,
        frames.y_in,
        frames.ctx,
    )
    v_e = world.ego_speed
    inv = load_invariant_set()
    repeats = 50 if quick else 1000
    out: dict[str, float] = {}
    with one_thread():
        p50, p99 = _paper_percentiles(contract, frames, inv, repeats)
        out["correction_latency_b54_p50_ms"] = round(p50, 3)
        out["correction_latency_b54_p99_ms"] = round(p99, 3)
        for vc in (ValueCorrector(contract, inv, "value"), ValueCorrector(contract, inv)):
            _, p99 = _percentiles(partial(vc.correct, y_in, ctx), repeats)
            out[f"correction_latency_b54_p99_ms_{vc.choice}"] = round(p99, 3)
        tracker = ChassisTracker(Chassis())
        tracker.reset(v_e)
        base = make_batch_controller([s.controller for s in scenarios])
        shared = RobustStep()
        corrector = RobustCorrector(inv, tracker)
        robust = RobustController(base, corrector, shared)
        memory = base.init_memory(world.batch, world.set_speed)

        def robust_step() -> None:
            shared.candidates = corrector.candidates(contract.predict_set(y_in), y, v_e, v_e)
            shared.lead_speed = v_e
            robust.act(y, v_e, memory, world.dt)

        _, p99 = _percentiles(robust_step, max(repeats // 5, 20))
        out["correction_latency_b54_p99_ms_robust"] = round(p99, 3)
        n_steps = 10 if quick else 60
        best = BEST_CORRECTOR + ("_monitor" if BEST_MONITOR else "")
        for choice, monitor, key in (
            ("paper", False, "closed_loop_steps_per_s_b54_corrected_paper"),
            (BEST_CORRECTOR, BEST_MONITOR, f"closed_loop_steps_per_s_b54_corrected_{best}"),
        ):
            loop = make_corrected_loop(
                choice, contract, perception=h, invariant_set=inv, monitor=monitor
            )
            ctrl = loop.make_controller(scenarios)

            def closed(loop_obs: object = loop.observer, ctrl: object = ctrl) -> None:
                run_closed_loop(world, ctrl, loop_obs, max_steps=n_steps)  # type: ignore[arg-type]

            rate = median_rate(closed, n_steps * world.batch, 2 if quick else 3)
            out[key] = round(rate, 1)
    return out


def paper_latency(contract: Contract, quick: bool) -> dict[str, float]:
    """p50 and p99 [ms] of the paper's ``C_J`` on the 54 grid scenes' first frames with
    ``contract`` (the first two figures of :func:`measure`, alone)."""
    frames = _first_frames(contract)
    with one_thread():
        p50, p99 = _paper_percentiles(contract, frames, load_invariant_set(), 50 if quick else 1000)
    return {"p50": round(p50, 3), "p99": round(p99, 3)}


def run(quick: bool) -> dict[str, float]:
    """``measure`` with the shipped default contract, and the paper corrector's latency with
    the shipped ``bnn`` contract beside it (``correction_latency_b54_p50_ms_bnn``,
    ``..._p99_ms_bnn``: the BNN over y alone with N = 100)."""
    out = measure(cast(Contract, load_default_contract("default")), quick)
    bnn = paper_latency(cast(Contract, load_default_contract("bnn")), quick)
    out["correction_latency_b54_p50_ms_bnn"] = bnn["p50"]
    out["correction_latency_b54_p99_ms_bnn"] = bnn["p99"]
    return out
