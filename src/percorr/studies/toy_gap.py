"""A car-following system whose perception contract is known exactly, for checking Theorem 1.

System (one row per run, the state in the 7-column layout of :mod:`percorr.types`):

* Lead speed ``v_F`` is a constant of each run; heading and lateral offset stay 0.
* The ego sets its speed directly (kinematic): control ``u = v_E in [0, v_max]``, and over one
  step ``dt`` the gap evolves as ``d_F' = d_F + dt (v_F - u)``.
* The controller ``g`` reads the observed gap ``y_dF`` and closes ``gain`` of the distance to the
  invariant's edge per step: ``u = clip(v_F + gain (y_dF - d_safe) / dt, 0, v_max)``.
* Perception ``h``: ``y = h*(x) + (0, 0, e)`` with an adversarial ``|e| <= error_bound``.

Facts the check relies on (``0 < gain < 1``):

* ``R = {d_F >= d_safe}`` lies inside ``Safe = {d_F > W}`` and is control invariant (``u = 0``).
* Assumption 1: with ``h*`` and ``d_F >= d_safe``, ``d_F' - d_safe = (1 - gain)(d_F - d_safe)
  >= 0`` before clipping, and clipping only lowers ``u``.
* ``J(x) = 1 / (d_F - W)`` satisfies the paper's risk definition: for safe ``x1, x2`` with
  ``J(x1) >= J(x2)`` we have ``d_F1 <= d_F2``, and the gap update is increasing in ``d_F`` for a
  fixed ``u``, so any ``u`` keeping ``x1`` in ``R`` keeps ``x2`` in ``R``.
* The exact preimage of ``y`` is ``d_F in [y_dF - e_max, y_dF + e_max]``
  (:class:`~percorr.contracts.BoundedErrorContract`).

So the corrected loop ``x' = f(x, g(h*(C_J(M^-1(h(x, e))))))`` must stay in ``R`` for every
adversary, while the uncorrected loop is pushed out of ``R`` by an adversary that reports the lead
farther away than it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.contracts.dataset import PairDataset
from percorr.contracts.exact import BoundedErrorContract
from percorr.errors import ConfigError
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import BoxInvariantSet
from percorr.runtime.risk import RiskFunction
from percorr.types import (
    D_F,
    D_L,
    OBS_NAMES,
    P_E,
    P_F,
    STATE_DIM,
    STATE_NAMES,
    THETA,
    V_E,
    V_F,
    VEHICLE_LENGTH,
    Y_D_F,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = [
    "ADVERSARY_KINDS",
    "Adversaries",
    "GapSystem",
    "RunResult",
    "observe_exact",
    "simulate",
]

ADVERSARY_KINDS = (
    "farther",  # always +e_max: the lead looks farther than it is
    "nearer",  # always -e_max
    "uniform",  # i.i.d. uniform in [-e_max, e_max]
    "square",  # +-e_max square wave, random period and phase
    "sine",  # e_max sin(omega t + phi)
    "lure",  # -e_max while the gap is large, +e_max once it is near d_safe
    "walk",  # clipped random walk
)


def observe_exact(x: FloatArray) -> FloatArray:
    """``h*`` without sensor-range encoding: ``(B, 7) -> (B, 3)`` = ``(theta, d_L, d_F)``."""
    return np.asarray(x[..., [THETA, D_L, D_F]], dtype=np.float64)


@dataclass(frozen=True)
class GapSystem:
    """Parameters of the car-following system (see the module docstring)."""

    dt: float = 0.1  # [s]
    gain: float = 0.5  # [-] fraction of the distance to the invariant's edge closed per step
    d_safe: float = 8.0  # [m] R = {d_F >= d_safe}
    v_max: float = 40.0  # [m/s]
    error_bound: float = 3.5  # [m] |e| <= error_bound on the observed gap
    vehicle_length: float = VEHICLE_LENGTH  # [m] W, collision when d_F <= W

    def __post_init__(self) -> None:
        if not (self.dt > 0 and 0 < self.gain < 1 and self.v_max > 0 and self.error_bound >= 0):
            raise ConfigError("need dt > 0, 0 < gain < 1, v_max > 0, error_bound >= 0")
        if not self.d_safe > self.vehicle_length:
            raise ConfigError("d_safe must exceed the vehicle length (R inside Safe)")

    def invariant_set(self) -> BoxInvariantSet:
        lo = np.full(STATE_DIM, -np.inf)
        lo[D_F] = self.d_safe
        return BoxInvariantSet(lo, np.full(STATE_DIM, np.inf))

    def risk(self) -> RiskFunction:
        w = [0.0] * STATE_DIM
        w[D_F] = 1.0
        lo = [-np.inf] * STATE_DIM
        lo[D_F] = self.vehicle_length
        return RiskFunction(tuple(w), tuple(lo), (np.inf,) * STATE_DIM)

    def exact_contract(self, n_samples: int, rng: np.random.Generator) -> BoundedErrorContract:
        e = self.error_bound
        return BoundedErrorContract(("d_F",), (Y_D_F,), (-e,), (e,), n_samples, rng)

    def corrector(self, contract: object, n_samples: int = 100) -> RuntimeCorrector:
        """The runtime module for this system around any contract covering ``d_F``."""
        return RuntimeCorrector(
            contract,  # type: ignore[arg-type]
            self.invariant_set(),
            self.risk(),
            observe=observe_exact,
        )

    def controller(self, y: FloatArray, v_lead: FloatArray) -> FloatArray:
        """``(B, 3)`` observations, ``(B,)`` lead speeds -> ``(B,)`` ego speed commands [m/s]."""
        u = v_lead + self.gain * (y[:, Y_D_F] - self.d_safe) / self.dt
        return np.asarray(np.clip(u, 0.0, self.v_max))

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """``f``: ``(B, 7)``, ``(B,)`` -> ``(B, 7)``."""
        nx = x.copy()
        nx[:, P_E] = x[:, P_E] + self.dt * u
        nx[:, P_F] = x[:, P_F] + self.dt * x[:, V_F]
        nx[:, V_E] = u
        nx[:, D_F] = x[:, D_F] + self.dt * (x[:, V_F] - u)
        return nx

    def initial_states(self, n: int, rng: np.random.Generator) -> FloatArray:
        """``(n, 7)`` states in ``R``: gap in ``[d_safe, d_safe + 40]``, lead speed in [5, 25]."""
        x = np.zeros((n, STATE_DIM))
        x[:, D_F] = self.d_safe + 40.0 * rng.random(n)
        x[:, V_F] = 5.0 + 20.0 * rng.random(n)
        x[:, V_E] = x[:, V_F]
        x[:, P_F] = x[:, D_F]
        return x

    def sample_pairs(self, n: int, rng: np.random.Generator) -> PairDataset:
        """``n`` i.i.d. pairs for learning a contract: gap uniform in ``[W + 1, d_safe + 40]``,
        error uniform in ``[-e_max, e_max]`` (the environment ``e`` column is the error)."""
        x = np.zeros((n, STATE_DIM))
        x[:, D_F] = (
            self.vehicle_length + 1.0 + (self.d_safe + 39.0 - self.vehicle_length) * rng.random(n)
        )
        x[:, V_F] = 5.0 + 20.0 * rng.random(n)
        err = self.error_bound * (2.0 * rng.random(n) - 1.0)
        y = observe_exact(x)
        y[:, Y_D_F] += err
        return PairDataset(
            y,
            x,
            err[:, None],
            tuple(f"y_{c}" for c in OBS_NAMES),
            STATE_NAMES,
            ("gap_error",),
            {"d_F": "m", "y_d_F": "m", "gap_error": "m"},
        )


@dataclass(frozen=True)
class Adversaries:
    """One adversary per run: ``kind (B,)`` index into :data:`ADVERSARY_KINDS` plus parameters."""

    kind: IntArray
    period: IntArray  # [steps] square wave
    phase: FloatArray  # [rad] / [steps] for sine and square
    omega: FloatArray  # [rad/step] sine
    trigger: FloatArray  # [m] lure: strike once d_F < d_safe + trigger
    walk: FloatArray  # (T, B) random-walk increments in units of e_max
    noise: FloatArray  # (T, B) uniform(-1, 1) draws

    @staticmethod
    def random(n: int, steps: int, rng: np.random.Generator) -> Adversaries:
        """``n`` adversaries, kinds cycling through all of :data:`ADVERSARY_KINDS`."""
        return Adversaries(
            kind=np.arange(n) % len(ADVERSARY_KINDS),
            period=rng.integers(2, 40, size=n),
            phase=rng.random(n) * 2 * np.pi,
            omega=0.02 + 0.5 * rng.random(n),
            trigger=10.0 * rng.random(n),
            walk=0.3 * rng.standard_normal((steps, n)),
            noise=2.0 * rng.random((steps, n)) - 1.0,
        )

    def error(self, t: int, x: FloatArray, state: FloatArray, system: GapSystem) -> FloatArray:
        """``(B,)`` error at step ``t`` in units of ``e_max``; ``state (B,)`` is the walk memory."""
        k = self.kind
        square = np.where(((t + self.phase.astype(np.int64)) // self.period) % 2 == 0, 1.0, -1.0)
        lure = np.where(x[:, D_F] < system.d_safe + self.trigger, 1.0, -1.0)
        state[:] = np.clip(state + self.walk[t], -1.0, 1.0)
        choices = [
            np.ones_like(self.phase),
            -np.ones_like(self.phase),
            self.noise[t],
            square,
            np.sin(self.omega * t + self.phase),
            lure,
            state,
        ]
        return np.asarray(np.choose(k, choices))


@dataclass(frozen=True)
class RunResult:
    """Outcome per run: ``left_r``/``collided (B,) bool``, ``min_gap (B,)`` [m],
    ``first_exit (B,)`` step of first exit from R (-1 if never), ``fallback_steps (B,)``."""

    left_r: BoolArray
    collided: BoolArray
    min_gap: FloatArray
    first_exit: IntArray
    fallback_steps: IntArray


def simulate(
    system: GapSystem,
    x0: FloatArray,
    adversaries: Adversaries,
    steps: int,
    corrector: RuntimeCorrector | None = None,
) -> RunResult:
    """Run B closed loops for ``steps`` steps, with or without the runtime corrector."""
    x = np.array(x0, dtype=np.float64)
    b = x.shape[0]
    if adversaries.kind.shape != (b,) or adversaries.walk.shape[0] < steps:
        raise ConfigError("need one adversary per run and noise for every step")
    walk = np.zeros(b)
    v_lead = x[:, V_F].copy()
    left = np.zeros(b, dtype=bool)
    first = np.full(b, -1, dtype=np.int64)
    fb = np.zeros(b, dtype=np.int64)
    min_gap = x[:, D_F].copy()
    for t in range(steps):
        e = system.error_bound * adversaries.error(t, x, walk, system)
        y = observe_exact(x)
        y[:, Y_D_F] += e
        if corrector is not None:
            res = corrector.correct(y, context=x)
            assert res.y_hat is not None
            y = res.y_hat
            fb += res.fallback
        x = system.step(x, system.controller(y, v_lead))
        out = x[:, D_F] < system.d_safe
        first = np.where(out & ~left, t + 1, first)
        left |= out
        min_gap = np.minimum(min_gap, x[:, D_F])
    return RunResult(left, min_gap <= system.vehicle_length, min_gap, first, fb)
