"""Statistical checks of ``R``: one-step invariance, edge stress tests, closed loop, grid.

:func:`sample_in_set` draws states ``(n, 7)`` uniformly in ``R`` (or on its edge);
:func:`check_one_step` steps them once per controller under random disturbances and reports
an :class:`InvarianceReport` (share of next states in ``R``, with a 95 % interval);
:func:`check_closed_loop` runs the closed loop from states in ``R``; :func:`check_scenarios`
runs the 54 grid scenarios under ``h*``. Margins are in metres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from scipy.stats import binomtest

from percorr.control import ControllerMemory, make_batch_controller, make_controller
from percorr.errors import ConfigError
from percorr.experiment.grid import scenario_grid
from percorr.experiment.invariant_set.config import Progress
from percorr.experiment.invariant_set.stepper import WorldStepper, consistent_start
from percorr.experiment.runner import PerfectObs, run_closed_loop
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.invariant import GridInvariantSet
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import resolve_track
from percorr.sim.vehicle import MODEL3
from percorr.sim.world import COLLISION, DT, LANE_DEPARTURE, OUTCOMES, World
from percorr.types import D_F, P_E, P_F, STATE_DIM, V_E, V_F, FloatArray, IntArray


@dataclass(frozen=True)
class InvarianceReport:
    """Share of next states inside ``R`` for one controller."""

    controller: str
    samples: int
    inside: int  # next states in R
    inside_slack: int  # next states in R grown by `slack`
    slack: float  # [m]
    worst_lateral: float  # [m] smallest lateral margin of a next state (< 0: left R_lat)
    worst_gap: float  # [m] smallest gap margin of a next state
    share_ci: tuple[float, float]  # 95 % Clopper-Pearson interval of inside / samples

    @property
    def share(self) -> float:
        return self.inside / self.samples if self.samples else float("nan")

    @property
    def share_slack(self) -> float:
        return self.inside_slack / self.samples if self.samples else float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["share"], d["share_slack"] = self.share, self.share_slack
        d["share_ci"] = list(self.share_ci)
        return d


def sample_in_set(
    invariant_set: GridInvariantSet,
    n: int,
    rng: np.random.Generator,
    gap_max: float = 100.0,
    near: Literal["lateral", "gap"] | None = None,
    shell: float = 0.05,
) -> FloatArray:
    """``(n, 7)`` states uniform in ``R`` with bumper gap <= ``gap_max`` [m] (rejection sampling).

    ``near="lateral"`` keeps only states whose lateral margin is below ``shell`` [m];
    ``near="gap"`` then redraws the gap uniformly within ``shell`` of the required gap (states on
    the edge of ``R``, for stress tests). ``p_E`` is 0 and ``p_F = d_F``.
    """
    if n < 1:
        raise ConfigError(f"need at least one sample, got {n}")
    lo, hi = invariant_set.bounding_box()
    lo[D_F] = invariant_set.vehicle_length
    hi[D_F] = invariant_set.vehicle_length + gap_max
    cols = list(GridInvariantSet.columns)
    if not np.all(np.isfinite(lo[cols]) & np.isfinite(hi[cols])):
        raise ConfigError(
            "could not sample the invariant set: no (d_L, theta) node is inside R_lat "
            "(is it empty?)"
        )
    out: list[FloatArray] = []
    have = 0
    for _ in range(10_000):
        x = np.zeros((max(4 * (n - have), 4096), STATE_DIM))
        x[:, cols] = rng.uniform(lo[cols], hi[cols], size=(x.shape[0], len(cols)))
        x[:, P_F] = x[:, D_F]
        lat, gap = invariant_set.margins(x)
        keep = (lat >= 0.0) & (gap >= 0.0)
        if near == "lateral":
            keep &= lat <= shell
        out.append(x[keep])
        have += int(keep.sum())
        if have >= n:
            break
    else:  # pragma: no cover - needs an almost empty set
        raise ConfigError("could not sample the invariant set (is it empty?)")
    x = np.concatenate(out)[:n]
    if near == "gap":
        need = invariant_set.required_gap(x[:, V_E], x[:, V_F])
        x[:, D_F] = invariant_set.vehicle_length + need + rng.uniform(0.0, shell, size=n)
        x[:, P_F] = x[:, D_F]
    return x


def check_one_step(
    invariant_set: GridInvariantSet,
    n: int = 10_000,
    seed: int = 0,
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    slack: float = 0.02,
    lead_brake: float = 8.0,
    lead_accel: float = 3.5,
    tracks: Sequence[str] = ("T1", "T2", "T3"),
    near: Literal["lateral", "gap"] | None = None,
    extreme: bool = False,
    progress: Progress | None = None,
) -> tuple[dict[str, InvarianceReport], dict[str, FloatArray]]:
    """One-step invariance of ``R`` per controller on ``n`` fresh samples.

    Samples are uniform in ``R`` (or on its edge, see ``near`` in :func:`sample_in_set`). Each
    gets a random track among ``tracks``, a station uniform along it, a lead acceleration
    uniform in ``[-lead_brake, lead_accel]`` and a PID integral uniform in ``[-I_max, I_max]``
    (``extreme=True``: the lead brakes at ``lead_brake`` and the integral is ``+I_max`` for
    every row); the same draws serve every controller. Returns the reports and the arrays
    (``x``, ``track`` index, ``next_<C>`` per controller).
    """
    rng = make_rng(seed)
    x = sample_in_set(invariant_set, n, rng, near=near)
    track_idx = rng.integers(0, len(tracks), size=n)
    lengths = np.array([resolve_track(t).length for t in tracks])
    x[:, P_E] = rng.uniform(0.0, 1.0, size=n) * lengths[track_idx]
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    i_max = make_controller(controllers[0]).params.pid.integral_limit
    acc = rng.uniform(-lead_brake, lead_accel, size=n)
    integral = rng.uniform(-i_max, i_max, size=n)
    if extreme:
        acc = np.full(n, -lead_brake)
        integral = np.full(n, i_max)
    v_f_max = float(invariant_set.v_f_axis[-1])
    reports: dict[str, InvarianceReport] = {}
    arrays: dict[str, FloatArray] = {"x": x, "track": track_idx.astype(np.float64)}
    stepper = WorldStepper(MODEL3, DT)
    for ci, c in enumerate(controllers):
        xn = np.empty_like(x)
        for ti, t in enumerate(tracks):
            rows = np.flatnonzero(track_idx == ti)
            if rows.size:
                xn[rows] = stepper.step(
                    x[rows], c, t, lead_accel=acc[rows], integral=integral[rows], v_f_max=v_f_max
                )
        reports[c] = _report(invariant_set, c, xn, slack)
        arrays[f"next_{c}"] = xn
        if progress is not None:
            progress("one-step check", ci + 1, len(controllers))
    return reports, arrays


def _report(
    invariant_set: GridInvariantSet, controller: str, xn: FloatArray, slack: float
) -> InvarianceReport:
    lat, gap = invariant_set.margins(xn)
    n = xn.shape[0]
    inside = int(np.sum((lat >= 0.0) & (gap >= 0.0)))
    inside_slack = int(np.sum((lat >= -slack) & (gap >= -slack)))
    ci_lo, ci_hi = binomtest(inside, n).proportion_ci(confidence_level=0.95)
    return InvarianceReport(
        controller=controller,
        samples=n,
        inside=inside,
        inside_slack=inside_slack,
        slack=slack,
        worst_lateral=float(lat.min()),
        worst_gap=float(gap.min()),
        share_ci=(float(ci_lo), float(ci_hi)),
    )


def check_closed_loop(
    invariant_set: GridInvariantSet,
    n: int = 300,
    seconds: float = 10.0,
    seed: int = 0,
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    lead_brake: float = 8.0,
) -> tuple[dict[str, Any], dict[str, FloatArray]]:
    """Closed-loop runs from states in ``R`` with memory and chassis evolving freely.

    ``n`` states are drawn uniformly in ``R`` (gap <= 60 m) and completed once by
    :func:`consistent_start` (random PID integral); each row gets a random track, a start
    station in ``[0, 150]`` m and a lead that brakes once, at a random time in ``[0, 3]`` s and
    a random rate in ``[1, lead_brake]`` m/s^2, to a random speed, holds 3 s and resumes. The
    same rows run ``seconds`` under each controller. Reports per controller the share of runs
    that never leave ``R`` and the share of visited states in ``R``; returns the traces
    ``x_<C> (T+1, n, 7)`` and ``alive_<C>``, the states each run visited: its start and every
    state one of its steps reached, the one that ended it (a collision, a lane departure) too,
    as in :func:`check_scenarios`, so a run that ends outside ``R`` has left it.
    """
    rng = make_rng(seed)
    x0 = sample_in_set(invariant_set, n, rng, gap_max=60.0)
    tracks = ("T1", "T2", "T3")
    track_idx = rng.integers(0, len(tracks), size=n)
    x0[:, P_E] = rng.uniform(0.0, 150.0, size=n)
    x0[:, P_F] = x0[:, P_E] + x0[:, D_F]
    i_max = make_controller(controllers[0]).params.pid.integral_limit
    integral = rng.uniform(-i_max, i_max, size=n)
    t_brake = rng.uniform(0.0, 3.0, size=n)
    decel = rng.uniform(1.0, lead_brake, size=n)
    target = rng.uniform(0.0, 1.0, size=n) * x0[:, V_F]
    cruise = np.minimum(x0[:, V_F], invariant_set.v_f_axis[-1])
    scenarios = [
        Scenario(
            name=f"r{i}",
            track=tracks[track_idx[i]],
            lead=LeadProfile(
                cruise_speed=float(cruise[i]),
                events=(LeadEvent(float(t_brake[i]), float(target[i]), float(decel[i]), 3.0),),
            ),
        )
        for i in range(n)
    ]
    steps = round(seconds / DT)
    summary: dict[str, Any] = {}
    arrays: dict[str, FloatArray] = {"x0": x0}
    for c in controllers:
        world = World(scenarios)
        world.reset(seed)
        ctrl = make_controller(c)
        ego = np.empty((n, 6))
        memory_parts = []
        for ti in range(len(tracks)):
            rows = np.flatnonzero(track_idx == ti)
            if rows.size == 0:
                continue
            start = consistent_start(x0[rows], c, world.tracks[rows[0]], integral[rows])
            ego[rows] = start.ego
            memory_parts.append((rows, start.memory))
        world.ego = ego
        world.lead_s = x0[:, P_E] + x0[:, D_F]
        world.lead_v = x0[:, V_F].copy()
        memory = _merge_memory(memory_parts, n)
        xs = [x0.copy()]
        alive = [np.ones(n, dtype=bool)]
        for _ in range(steps):
            x = xs[-1]
            u, memory = ctrl.act(perfect_observer(x), np.maximum(x[:, V_E], 0.0), memory, DT)
            running = ~world.done
            world.step(u)
            xs.append(world.x)
            alive.append(running)  # the state a step reaches counts, the final one too
        traj = np.stack(xs)
        live = np.stack(alive)
        inside = invariant_set.contains(traj)
        never_left = np.all(inside | ~live, axis=0)
        summary[c] = {
            "runs": n,
            "runs_never_left": int(never_left.sum()),
            "share_runs": float(never_left.mean()),
            "states": int(live.sum()),
            "states_inside": int((inside & live).sum()),
            "share_states": float((inside & live).sum() / live.sum()),
            "unsafe_runs": int(np.sum(np.isin(world.outcome, (COLLISION, LANE_DEPARTURE)))),
        }
        arrays[f"x_{c}"] = traj
        arrays[f"alive_{c}"] = live.astype(np.float64)
    return summary, arrays


def _merge_memory(parts: Sequence[tuple[IntArray, ControllerMemory]], n: int) -> ControllerMemory:
    fields_: dict[str, np.ndarray] = {}
    for name in ControllerMemory.__dataclass_fields__:
        dtype = np.int64 if name in ("lead_age", "steps") else np.float64
        arr = np.zeros(n, dtype=dtype)
        for rows, mem in parts:
            arr[rows] = getattr(mem, name)
        fields_[name] = arr
    return ControllerMemory(**fields_)


def check_scenarios(
    invariant_set: GridInvariantSet, seed: int = 0
) -> tuple[dict[str, Any], dict[str, FloatArray]]:
    """Run the 54 grid scenarios under ``h*`` and count visited states inside ``R``.

    Returns a summary (per controller: states, inside, worst margins, outcomes) and the traces
    ``x (T+1, 54, 7)`` with the ``running`` mask ``(T+1, 54)``.
    """
    scenarios = scenario_grid()
    world = World(scenarios)
    log = run_closed_loop(
        world, make_batch_controller([s.controller for s in scenarios]), PerfectObs(), seed=seed
    )
    alive = np.concatenate([np.ones((1, len(scenarios)), dtype=bool), log.running], axis=0)
    summary: dict[str, Any] = {}
    for c in sorted({s.controller for s in scenarios}):
        cols = [i for i, s in enumerate(scenarios) if s.controller == c]
        xs = log.x[:, cols][alive[:, cols]]
        lat, gap = invariant_set.margins(xs)
        summary[c] = {
            "states": int(xs.shape[0]),
            "inside": int(np.sum((lat >= 0) & (gap >= 0))),
            "worst_lateral": float(lat.min()),
            "worst_gap": float(gap.min()),
            "outcomes": sorted({OUTCOMES[int(log.outcome[i])] for i in cols}),
        }
    return summary, {"x": log.x, "alive": alive.astype(np.float64)}
