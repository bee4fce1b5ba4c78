"""Definition 2, audited: does "riskier" carry the control over to the less risky state?

Theorem 1 assumes a *risk function*: for two safe states with ``J(x1) >= J(x2)``, a control that
keeps ``x1`` in ``R`` keeps ``x2`` in ``R``. :func:`audit_risk` samples pairs of states in ``R``,
takes the controller's action for the state the corrector would pick, steps **both** states
with it through the world, and counts how often the other state (the true one, in Theorem 1's
proof) leaves ``R`` while the picked one stays. Per controller and per choice:

* ``paper``: the paper's ``J`` (:meth:`RiskFunction.paper`) picks the riskier state;
* ``value``: the scalar ``J`` read off ``R`` (:class:`~percorr.runtime.value.ValueRisk`);
* ``channelwise``: the picked state takes the lateral columns of the laterally riskier one and
  the gap of the longitudinally riskier one; the audit asks whether *each* state of the pair
  stays in ``R`` under the action taken for that mix;
* ``robust``: the robust corrector itself (:class:`~percorr.runtime.robust.RobustCorrector`)
  on the set spanned by the pair (the box over ``theta, d_L, d_F`` with the two states as
  opposite corners), with h's observation, the controller's memory and the chassis of the first
  state; both states are stepped with the control it chooses. A pair on which it takes its safe
  action is ``flagged`` and, as its guarantee does not cover it, counts as a failed premise;
  a violation is an unflagged pair of which a state leaves ``R`` (possible through the
  corrector's documented approximations: the lattice, and the second state's own chassis).

A pair shares the speeds, station, track, lead acceleration and PID integral (what a predicted
set shares with the true state: the set spans ``theta, d_L, d_F``); ``pairs="global"`` draws the
two states independently in ``R``, ``pairs="set"`` draws the second within ``halfwidth`` of the
first (a set-sized neighbourhood), ``pairs="edge"`` does the same with the first state within
5 cm of ``R``'s boundary (lateral for half the pairs, gap for the other half): most of ``R`` is
so deep inside that one step cannot leave it whatever the action, so the uniform kinds measure
mostly the interior, and the edge is where Theorem 1's step is decided.

The premise of Definition 2 is that the action keeps the picked state in ``R``; rows where it
does not (Assumption 1 failing on a sampled state, rare) are reported as ``premise_failed`` and
left out of the rate. For ``robust`` the premise is that the corrector found a control for the
set (the pair is not flagged). Rates carry 95 % Clopper-Pearson intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from percorr.contracts import clopper_pearson
from percorr.contracts.sets import SampleSet
from percorr.control import make_controller, select_memory
from percorr.errors import ConfigError
from percorr.experiment.invariant_set import WorldStepper, consistent_start, sample_in_set
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.invariant import GridInvariantSet
from percorr.runtime.motion import ChassisTracker
from percorr.runtime.risk import RiskFunction
from percorr.runtime.robust import RobustConfig, RobustCorrector
from percorr.runtime.value import ValueRisk
from percorr.sim.track import resolve_track
from percorr.sim.vehicle import Chassis
from percorr.types import (
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_E,
    V_F,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = [
    "AUDIT_CHOICES",
    "AUDIT_COLUMNS",
    "AuditRow",
    "audit_pairs",
    "audit_risk",
    "audit_table",
    "robust_controls",
    "step_with",
]

AUDIT_CHOICES = ("paper", "value", "channelwise", "robust")
AUDIT_COLUMNS = (
    "pairs",
    "controller",
    "choice",
    "n",
    "premise",
    "violations",
    "rate",
    "ci_low",
    "ci_high",
    "lateral_exits",
    "gap_exits",
    "premise_failed",
    "flagged",
)
Pairs = Literal["global", "set", "edge"]


@dataclass(frozen=True)
class AuditRow:
    """One (pairs, controller, choice) cell of the audit."""

    pairs: str
    controller: str
    choice: str
    n: int  # pairs drawn
    premise: int  # pairs whose picked state stayed in R under its action (robust: not flagged)
    violations: int  # ... of which the other state (a member: channelwise, robust) left R
    rate: float  # violations / premise
    ci_low: float
    ci_high: float
    lateral_exits: int  # violations through R_lat
    gap_exits: int  # violations through R_long
    premise_failed: int  # n - premise: pairs not counted above
    flagged: int  # robust: pairs on which the robust corrector took its safe action

    def as_dict(self) -> dict[str, Any]:
        return {c: getattr(self, c) for c in AUDIT_COLUMNS}


def step_with(
    x: FloatArray,
    controls: FloatArray,
    controller: str,
    track: str,
    lead_accel: FloatArray,
    integral: FloatArray,
    stepper: WorldStepper,
    v_f_max: float,
) -> FloatArray:
    """One world step of states ``x (N, 7)`` under given controls ``(N, 3)``.

    Each row's chassis and memory are completed by :func:`consistent_start` from the row itself
    (as :func:`~percorr.experiment.invariant_set.one_step` does); only the controls differ. The
    lead moves as in ``one_step``.
    """
    n = x.shape[0]
    world = stepper.world(track, n)
    size = world.batch
    trk = world.tracks[0]
    out = np.empty_like(x)
    dt = stepper.dt
    for lo in range(0, n, size):
        hi = min(n, lo + size)
        rows = np.arange(lo, hi)
        pad = np.concatenate([rows, np.full(size - rows.size, lo, dtype=np.int64)])
        xs = x[pad]
        start = consistent_start(xs, controller, trk, integral[pad], stepper.vehicle, dt)
        world.reset(0)
        world.ego = start.ego
        world.lead_s = xs[:, P_E] + xs[:, D_F]
        world.lead_v = xs[:, V_F].copy()
        world.step(controls[pad])
        xn = world.x
        v0 = xs[:, V_F]
        v1 = np.minimum(np.maximum(v0 + lead_accel[pad] * dt, 0.0), np.maximum(v_f_max, v0))
        lead_s = xs[:, P_E] + xs[:, D_F] + 0.5 * (v0 + v1) * dt
        xn[:, P_F] = lead_s
        xn[:, V_F] = v1
        xn[:, D_F] = lead_s - xn[:, P_E]
        out[lo:hi] = xn[: hi - lo]
    return out


def _controls(
    x: FloatArray, controller: str, track: str, integral: FloatArray, stepper: WorldStepper
) -> FloatArray:
    """``g(h*(x))`` ``(N, 3)`` with each row's consistent memory."""
    ctrl = make_controller(controller)
    trk = stepper.world(track, 1).tracks[0]
    start = consistent_start(x, controller, trk, integral, stepper.vehicle, stepper.dt)
    u, _ = ctrl.act(perfect_observer(x), np.maximum(x[:, 2], 0.0), start.memory, stepper.dt)
    return u


def robust_controls(
    x1: FloatArray,
    x2: FloatArray,
    controller: str,
    track: str,
    integral: FloatArray,
    stepper: WorldStepper,
    invariant_set: GridInvariantSet,
    config: RobustConfig = RobustConfig(),
) -> tuple[FloatArray, BoolArray]:
    """The robust corrector's controls ``(N, 3)`` for pairs ``x1, x2 (N, 7)`` and its flag
    ``(N,)`` (the safe action taken).

    The set is the box spanned by the pair over ``theta, d_L, d_F``; h's observation is
    ``h*(x1)``, the lead-speed estimate ``v_F`` of ``x1``, and the controller (with the memory
    :func:`consistent_start` gives ``x1``) is asked about every candidate, as
    :class:`~percorr.experiment.loops.RobustController` asks it; the corrector's chassis tracker
    holds ``x1``'s chassis.
    """
    n = x1.shape[0]
    cols = [THETA, D_L, D_F]
    a, b = x1[:, cols], x2[:, cols]
    pset = SampleSet(
        np.stack([a, b], axis=1),
        np.minimum(a, b),
        np.maximum(a, b),
        ("theta", "d_L", "d_F"),
        np.ones(3),
        0.0,
        True,
    )
    trk = stepper.world(track, 1).tracks[0]
    start = consistent_start(x1, controller, trk, integral, stepper.vehicle, stepper.dt)
    tracker = ChassisTracker(Chassis(stepper.vehicle, stepper.dt))
    tracker.state = start.ego.copy()
    tracker.state[:, :3] = 0.0
    corrector = RobustCorrector(invariant_set, tracker, config)
    v_e = np.maximum(x1[:, V_E], 0.0)
    v_f = x1[:, V_F]
    cands = corrector.candidates(pset, perfect_observer(x1), v_e, v_f)
    k = corrector.n_candidates
    obs = cands.observations
    rows: IntArray = np.tile(np.arange(n), k)
    u_all, _ = make_controller(controller).act(
        obs.reshape(k * n, 3), np.tile(v_e, k), select_memory(start.memory, rows), stepper.dt
    )
    choice = corrector.decide(cands, obs, u_all.reshape(k, n, 3), v_e, v_f)
    return choice.controls, choice.safe_action


def _pairs(
    inv: GridInvariantSet,
    n: int,
    rng: np.random.Generator,
    kind: Pairs,
    halfwidth: Sequence[float],
) -> tuple[FloatArray, FloatArray]:
    """``(n, 7)`` pairs in ``R`` sharing everything but ``theta, d_L, d_F``."""
    if kind == "edge":  # first state within 5 cm of R's edge: half lateral, half gap
        half = n // 2
        x1 = np.concatenate(
            [
                sample_in_set(inv, half, rng, near="lateral"),
                sample_in_set(inv, n - half, rng, near="gap"),
            ]
        )
    else:
        x1 = sample_in_set(inv, n, rng)
    cols = np.array([THETA, D_L, D_F], dtype=np.int64)
    if kind == "global":
        other = sample_in_set(inv, n, rng)
        x2 = x1.copy()
        x2[:, cols] = other[:, cols]
        keep = inv.contains(x2)
        while not keep.all():  # redraw the few whose gap is too small for x1's speeds
            bad = np.flatnonzero(~keep)
            other = sample_in_set(inv, bad.size, rng)
            x2[np.ix_(bad, cols)] = other[:, cols]
            keep = inv.contains(x2)
    else:
        w = np.asarray(halfwidth, dtype=np.float64)
        x2 = x1.copy()
        todo = np.arange(n)
        for _ in range(10_000):
            x2[np.ix_(todo, cols)] = x1[np.ix_(todo, cols)] + rng.uniform(-w, w, (todo.size, 3))
            todo = todo[~inv.contains(x2[todo])]
            if not todo.size:
                break
        else:  # pragma: no cover - needs a degenerate R
            raise ConfigError("could not draw set-sized pairs inside R")
    x2[:, P_F] = x2[:, P_E] + x2[:, D_F]
    return x1, x2


def audit_risk(
    invariant_set: GridInvariantSet,
    pairs: int = 20_000,
    seed: int = 0,
    kinds: Sequence[Pairs] = ("global", "set", "edge"),
    halfwidth: Sequence[float] = (0.1, 0.75, 10.0),
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    tracks: Sequence[str] = ("T1", "T2", "T3"),
    choices: Sequence[str] = AUDIT_CHOICES,
) -> list[AuditRow]:
    """The audit (module docstring): one :class:`AuditRow` per pairs kind, controller, choice.

    ``halfwidth`` ``(theta [rad], d_L [m], d_F [m])`` bounds the second state of a ``set`` pair
    around the first: about half the mean set widths the stand-in contract predicts in the test
    weathers W1-W5 with a lead in view (0.19 rad, 1.5 m; d_F about 20 m).
    """
    _check_choices(choices)
    if pairs < 1:
        raise ConfigError(f"pairs must be positive, got {pairs}")
    rng = make_rng(seed)
    i_max = make_controller(controllers[0]).params.pid.integral_limit
    stepper = WorldStepper()
    rows: list[AuditRow] = []
    for kind in kinds:
        x1, x2 = _pairs(invariant_set, pairs, rng, kind, halfwidth)
        track_idx = rng.integers(0, len(tracks), size=pairs)
        lengths = np.array([resolve_track(t).length for t in tracks])
        x1[:, P_E] = rng.uniform(0.0, 1.0, size=pairs) * lengths[track_idx]
        x2[:, P_E] = x1[:, P_E]
        for x in (x1, x2):
            x[:, P_F] = x[:, P_E] + x[:, D_F]
        acc = rng.uniform(-8.0, 3.5, size=pairs)
        integral = rng.uniform(-i_max, i_max, size=pairs)
        rows += audit_pairs(
            invariant_set,
            x1,
            x2,
            track_idx,
            acc,
            integral,
            kind,
            controllers,
            tracks,
            choices,
            stepper=stepper,
        )
    return rows


def _check_choices(choices: Sequence[str]) -> None:
    unknown = [c for c in choices if c not in AUDIT_CHOICES]
    if unknown:
        raise ConfigError(f"unknown audit choice(s) {unknown}; known: {', '.join(AUDIT_CHOICES)}")


def audit_pairs(
    invariant_set: GridInvariantSet,
    x1: FloatArray,
    x2: FloatArray,
    track_idx: IntArray,
    lead_accel: FloatArray,
    integral: FloatArray,
    kind: str = "given",
    controllers: Sequence[str] = ("C1", "C2", "C3"),
    tracks: Sequence[str] = ("T1", "T2", "T3"),
    choices: Sequence[str] = AUDIT_CHOICES,
    robust: RobustConfig = RobustConfig(),
    stepper: WorldStepper | None = None,
) -> list[AuditRow]:
    """The audit of given pairs ``x1, x2 (N, 7)`` in ``R`` (sharing all but ``theta, d_L,
    d_F``), on the tracks ``tracks[track_idx]`` ``(N,)``, with lead accelerations [m/s^2] and
    PID integrals [m] ``(N,)``: one :class:`AuditRow` per controller and choice, labelled
    ``kind``."""
    _check_choices(choices)
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    n = x1.shape[0]
    if x2.shape != x1.shape or x1.ndim != 2 or x1.shape[1] != STATE_DIM or n < 1:
        raise ConfigError(f"pairs must be two (N, {STATE_DIM}) arrays, got {x1.shape}, {x2.shape}")
    track_idx = np.asarray(track_idx, dtype=np.int64)
    acc = np.broadcast_to(np.asarray(lead_accel, dtype=np.float64), (n,))
    integral = np.broadcast_to(np.asarray(integral, dtype=np.float64), (n,))
    paper, value = RiskFunction.paper(), ValueRisk(invariant_set)
    stepper = stepper if stepper is not None else WorldStepper()
    v_f_max = float(invariant_set.v_f_axis[-1])
    mix = x1.copy()
    lat1 = value.lateral(x1) >= value.lateral(x2)
    long1 = value.longitudinal(x1) >= value.longitudinal(x2)
    mix[:, [THETA, D_L]] = np.where(lat1[:, None], x1[:, [THETA, D_L]], x2[:, [THETA, D_L]])
    mix[:, D_F] = np.where(long1, x1[:, D_F], x2[:, D_F])
    mix[:, P_F] = mix[:, P_E] + mix[:, D_F]
    states = {"x1": x1, "x2": x2, "mix": mix}
    plan = [("x1", "x1"), ("x2", "x1"), ("x1", "x2"), ("x2", "x2")]
    plan += [("x1", "mix"), ("x2", "mix"), ("mix", "mix")]
    if "robust" in choices:
        plan += [("x1", "robust"), ("x2", "robust")]
    rows: list[AuditRow] = []
    for c in controllers:
        u: dict[str, FloatArray] = {name: np.empty((n, 3)) for name in (*states, "robust")}
        flagged = np.zeros(n, dtype=bool)
        for ti, t in enumerate(tracks):
            r = np.flatnonzero(track_idx == ti)
            if not r.size:
                continue
            for name, x in states.items():
                u[name][r] = _controls(x[r], c, t, integral[r], stepper)
            if "robust" in choices:
                u["robust"][r], flagged[r] = robust_controls(
                    x1[r], x2[r], c, t, integral[r], stepper, invariant_set, robust
                )
        nxt: dict[tuple[str, str], FloatArray] = {}
        for sname, ctl in plan:
            out = np.empty((n, STATE_DIM))
            for ti, t in enumerate(tracks):
                r = np.flatnonzero(track_idx == ti)
                if r.size:
                    out[r] = step_with(
                        states[sname][r], u[ctl][r], c, t, acc[r], integral[r], stepper, v_f_max
                    )
            nxt[sname, ctl] = out
        margins = {k: invariant_set.margins(v) for k, v in nxt.items()}
        inside = {k: (m[0] >= 0.0) & (m[1] >= 0.0) for k, m in margins.items()}
        for choice in choices:
            rows.append(_cell(kind, c, choice, x1, x2, paper, value, inside, margins, n, flagged))
    return rows


def _cell(
    kind: str,
    controller: str,
    choice: str,
    x1: FloatArray,
    x2: FloatArray,
    paper: RiskFunction,
    value: ValueRisk,
    inside: dict[tuple[str, str], np.ndarray],
    margins: dict[tuple[str, str], tuple[FloatArray, FloatArray]],
    n: int,
    robust_flagged: BoolArray,
) -> AuditRow:
    """Count one cell from the stepped pairs (see the module docstring)."""
    flagged = 0
    if choice in ("paper", "value"):
        j = paper if choice == "paper" else value
        pick1 = j(x1) >= j(x2)
        premise = np.where(pick1, inside["x1", "x1"], inside["x2", "x2"])
        other_in = np.where(pick1, inside["x2", "x1"], inside["x1", "x2"])
        lat = np.where(pick1, margins["x2", "x1"][0], margins["x1", "x2"][0])
        gap = np.where(pick1, margins["x2", "x1"][1], margins["x1", "x2"][1])
        bad = premise & ~other_in
    elif choice == "channelwise":
        premise = inside["mix", "mix"]
        in1, in2 = inside["x1", "mix"], inside["x2", "mix"]
        bad = premise & ~(in1 & in2)
        lat = np.minimum(margins["x1", "mix"][0], margins["x2", "mix"][0])
        gap = np.minimum(margins["x1", "mix"][1], margins["x2", "mix"][1])
    else:  # robust: its own control for the pair's set; a flagged pair is outside its premise
        flagged = int(robust_flagged.sum())
        premise = ~robust_flagged
        bad = premise & ~(inside["x1", "robust"] & inside["x2", "robust"])
        lat = np.minimum(margins["x1", "robust"][0], margins["x2", "robust"][0])
        gap = np.minimum(margins["x1", "robust"][1], margins["x2", "robust"][1])
    k, m = int(bad.sum()), int(premise.sum())
    lo, hi = clopper_pearson(k, m) if m else (float("nan"), float("nan"))
    return AuditRow(
        pairs=kind,
        controller=controller,
        choice=choice,
        n=n,
        premise=m,
        violations=k,
        rate=k / m if m else float("nan"),
        ci_low=lo,
        ci_high=hi,
        lateral_exits=int((bad & (lat < 0.0)).sum()),
        gap_exits=int((bad & (gap < 0.0)).sum()),
        premise_failed=int(n - m),
        flagged=flagged,
    )


def audit_table(rows: Sequence[AuditRow]) -> str:
    """A markdown table of the audit."""
    head = "| pairs | controller | choice | premise | violations | rate [95% CI] | lateral | gap |"
    head += " premise failed | flagged |"
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        rate = "-" if r.premise == 0 else f"{r.rate:.4f} [{r.ci_low:.4f}, {r.ci_high:.4f}]"
        lines.append(
            f"| {r.pairs} | {r.controller} | {r.choice} | {r.premise} | {r.violations} | {rate} "
            f"| {r.lateral_exits} | {r.gap_exits} | {r.premise_failed} | {r.flagged} |"
        )
    return "\n".join(lines) + "\n"
