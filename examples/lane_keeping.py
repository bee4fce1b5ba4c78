"""percorr's runtime on a system that is not percorr's world: a small lane keeper in Gymnasium.

Everything about the system is defined here, with numpy and Gymnasium only, as a user with their
own simulator and perception would: the car, its noisy perception, its controller and its
invariant set. percorr contributes the contract (fitted on pairs logged from this system), the
corrector and the Gymnasium wrapper.

* **System** (``LaneKeepingEnv``): a car at constant speed ``v`` on a straight lane, state
  ``x = (d, psi)``: lateral offset [m, left positive] and heading relative to the lane [rad];
  the action is a curvature command ``c`` [1/m], ``|c| <= c_max``; ``d' = d + v dt sin(psi)``,
  ``psi' = psi + v dt c``. The episode ends with a lane departure (``|d| >= 1.8 m``) or after
  ``horizon`` seconds.
* **Perception** (``observe``): ``y = x + bias + noise``, with a per-episode visibility in
  [0, 1] (0 clear, 1 dense fog): noise grows with it, a slowly drifting offset bias, and bursts
  of large jumps. The true state is in ``info["x"]`` for evaluation only.
* **Controller** (``controller``): ``c = -(k_d d + k_psi psi)``, clipped; safe in every
  episode with the true state.
* **Invariant set** (``EllipseInvariantSet``): the level set ``z' P z <= 1`` of the closed
  loop's Lyapunov matrix, scaled so that it lies inside the lane; checked by sampling.
* **Contract**: percorr's CQR estimator fitted on pairs ``(y, x)`` logged while the controller
  drives on the true state with excitation, split by episode, calibrated at 0.9.
* **Corrector**: percorr's ``RuntimeCorrector`` over this system's 2-column state, with a risk
  read off the set: ``J(x) = z' P z`` (the riskiest plausible state is the one nearest the
  edge of ``R``), behind ``CorrectionWrapper``.

Run it: ``python examples/lane_keeping.py`` prints safe episodes with h alone and corrected
over a few seeds (``--episodes``, ``--seeds``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from percorr.contracts import CQRConfig, CQREstimator, PairDataset, conformance
from percorr.runtime import CorrectionPipeline, RuntimeCorrector
from percorr.wrappers import CorrectionWrapper

HALF_LANE = 1.8  # [m] |d| at which the car leaves the lane


# ----------------------------------------------------------------------------- the system
@dataclass(frozen=True)
class LaneParams:
    v: float = 15.0  # [m/s]
    dt: float = 0.1  # [s]
    c_max: float = 0.02  # [1/m]
    k_d: float = 0.0045  # [1/m^2] controller gains (closed-loop poles near 0.9)
    k_psi: float = 0.045  # [1/m]
    horizon: float = 30.0  # [s]


def controller(y: np.ndarray, p: LaneParams) -> np.ndarray:
    """``c (N,)`` [1/m] from observations ``y (N, 2)``."""
    c = -(p.k_d * y[:, 0] + p.k_psi * y[:, 1])
    return np.clip(c, -p.c_max, p.c_max)


def step(x: np.ndarray, c: np.ndarray, p: LaneParams) -> np.ndarray:
    """``(N, 2) -> (N, 2)``: one step of the car."""
    d, psi = x[:, 0], x[:, 1]
    return np.stack([d + p.v * p.dt * np.sin(psi), psi + p.v * p.dt * c], axis=1)


class Perception:
    """Noisy perception with a per-episode visibility (module docstring)."""

    def __init__(self, visibility: float, rng: np.random.Generator) -> None:
        self.visibility = float(visibility)
        self.rng = rng
        self.bias = 0.0
        self.burst = 0

    def observe(self, x: np.ndarray) -> np.ndarray:
        """``y (2,)`` for the true state ``x (2,)``."""
        vis, rng = self.visibility, self.rng
        # a slowly drifting offset bias (about 0.7 m standard deviation in dense fog)
        self.bias = 0.98 * self.bias + rng.normal(0.0, 0.14 * vis)
        if self.burst == 0 and rng.random() < 0.03 * vis:
            self.burst = int(rng.integers(5, 20))
        jump = 0.0
        if self.burst > 0:
            self.burst -= 1
            jump = rng.normal(0.0, 1.5)
        noise = rng.normal(0.0, [0.05 + 0.5 * vis, 0.005 + 0.06 * vis])
        return x + noise + np.array([self.bias + jump, 0.0])


class LaneKeepingEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """The lane keeper as a Gymnasium environment; observation ``{"y": (2,)}``, action ``(1,)``
    curvature [1/m]; ``info["x"]`` holds the true state (for evaluation, not for the agent)."""

    def __init__(self, params: LaneParams = LaneParams(), visibility: float | None = None):
        self.p = params
        self.fixed_visibility = visibility
        self.observation_space = spaces.Dict(
            {"y": spaces.Box(-20.0, 20.0, shape=(2,), dtype=np.float64)}
        )
        self.action_space = spaces.Box(-params.c_max, params.c_max, shape=(1,), dtype=np.float64)
        self.x = np.zeros(2)
        self.t = 0
        self.perception = Perception(0.0, np.random.default_rng(0))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        vis = self.fixed_visibility
        vis = float(rng.uniform(0.0, 1.0)) if vis is None else vis
        self.perception = Perception(vis, rng)
        self.x = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.03, 0.03)])
        self.t = 0
        return self._obs(), {"x": self.x.copy(), "visibility": vis}

    def _obs(self) -> dict[str, np.ndarray]:
        y = np.clip(self.perception.observe(self.x), -20.0, 20.0)
        return {"y": y}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        c = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -self.p.c_max, self.p.c_max)
        self.x = step(self.x[None], c, self.p)[0]
        self.t += 1
        departed = abs(self.x[0]) >= HALF_LANE
        truncated = self.t * self.p.dt >= self.p.horizon and not departed
        reward = -100.0 if departed else 1.0
        info = {"x": self.x.copy(), "visibility": self.perception.visibility}
        return self._obs(), reward, bool(departed), bool(truncated), info


# ----------------------------------------------------------------------------- R and J
def lyapunov(p: LaneParams) -> np.ndarray:
    """``P`` with ``A' P A - P = -I`` for the closed loop linearised at 0, scaled so that the
    ellipse ``z' P z <= 1`` reaches ``|d| = 1.4 m`` at most."""
    a = np.array([[1.0, p.v * p.dt], [-p.v * p.dt * p.k_d, 1.0 - p.v * p.dt * p.k_psi]])
    # solve the discrete Lyapunov equation by the series sum_k (A')^k A^k
    P = np.zeros((2, 2))
    term = np.eye(2)
    for _ in range(5000):
        P += term
        term = a.T @ term @ a
    d_max = math.sqrt(np.linalg.inv(P)[0, 0])  # largest |d| on z' P z <= 1
    return P * (d_max / 1.4) ** 2


class EllipseInvariantSet:
    """``R = {x : x' P x <= 1}`` over ``(d, psi)`` (the user's own set type; percorr needs only
    ``contains``)."""

    def __init__(self, P: np.ndarray) -> None:
        self.P = P

    def level(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.einsum("...i,ij,...j->...", x, self.P, x)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.level(x) <= 1.0)


class EllipseRisk:
    """``J(x) = x' P x``: how close a state is to leaving ``R`` (a risk read off ``R``)."""

    def __init__(self, rset: EllipseInvariantSet) -> None:
        self.rset = rset
        self.dim = 2

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.rset.level(x)


def check_invariance(rset: EllipseInvariantSet, p: LaneParams, n: int, seed: int) -> float:
    """Share of ``n`` states drawn in ``R`` (near its edge too) whose next state under the
    controller on the true state stays in ``R``."""
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(np.linalg.inv(rset.P))
    u = rng.normal(size=(n, 2))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = np.sqrt(rng.uniform(0.0, 1.0, n))
    r[: n // 2] = 1.0 - 1e-9  # half on the edge, where leaving is possible
    x = (u * r[:, None]) @ L.T
    nxt = step(x, controller(x, p), p)
    return float(rset.contains(nxt).mean())


# ----------------------------------------------------------------------------- data, contract
def log_pairs(
    episodes: int, seed: int, p: LaneParams = LaneParams(), every: int = 3
) -> PairDataset:
    """Pairs ``(y, x)`` logged every ``every`` steps while the controller drives on the true
    state plus a random excitation, at every visibility; the episode id is kept in ``e`` for an
    episode-wise split."""
    env = LaneKeepingEnv(p)
    ys, xs, eps = [], [], []
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        obs, info = env.reset(seed=int(rng.integers(1 << 31)))
        for t in range(int(p.horizon / p.dt)):
            if t % every == 0:
                ys.append(obs["y"])
                xs.append(info["x"])
                eps.append(e)
            c = controller(info["x"][None], p) + rng.normal(0.0, 0.003)
            obs, _, terminated, truncated, info = env.step(c)
            if terminated or truncated:
                break
    return PairDataset(
        np.asarray(ys),
        np.asarray(xs),
        np.asarray(eps, dtype=np.float64)[:, None],
        y_names=("y_d", "y_psi"),
        x_names=("d", "psi"),
        e_names=("episode",),
    )


def fit_contract(data: PairDataset, seed: int) -> tuple[CQREstimator, dict[str, float]]:
    """CQR fitted on 70 % of the episodes, calibrated at 0.9 on 15 %, measured on 15 %."""
    episodes = np.unique(data.E[:, 0])
    rng = np.random.default_rng(seed)
    order = rng.permutation(episodes)
    n = len(order)
    cut = {"train": order[: int(0.7 * n)], "cal": order[int(0.7 * n) : int(0.85 * n)]}
    cut["test"] = order[int(0.85 * n) :]
    part = {k: np.isin(data.E[:, 0], v) for k, v in cut.items()}
    est = CQREstimator(CQRConfig(hidden=(32, 32), epochs=40, batch_size=64, n_samples=64))
    est.fit(
        data.Y[part["train"]],
        data.X[part["train"]],
        rng=np.random.default_rng(seed + 1),
        y_names=data.y_names,
        x_names=data.x_names,
    )
    est.conformalize(data.Y[part["cal"]], data.X[part["cal"]], confidence_level=0.9)
    rep = conformance(est.predict_set(data.Y[part["test"]]), data.X[part["test"]])
    return est, {"coverage": rep.coverage, "ci_low": rep.ci_low, "ci_high": rep.ci_high}


def corrected_env(contract: CQREstimator, p: LaneParams = LaneParams()) -> CorrectionWrapper:
    """The lane keeper with percorr's runtime between its perception and the agent."""
    rset = EllipseInvariantSet(lyapunov(p))
    corrector = RuntimeCorrector(
        contract,
        rset,
        EllipseRisk(rset),  # type: ignore[arg-type]
        state_names=("d", "psi"),
        candidates="samples",
        observe=lambda x: x,
    )
    return CorrectionWrapper(LaneKeepingEnv(p), CorrectionPipeline(corrector), speed_key=None)


def run_episodes(
    env: gym.Env[dict[str, np.ndarray], np.ndarray], episodes: int, seed: int, p: LaneParams
) -> np.ndarray:
    """``(episodes,) bool``: the episodes the controller finished without leaving the lane."""
    safe = np.zeros(episodes, dtype=bool)
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
        while True:
            c = controller(np.asarray(obs["y"]).reshape(1, 2), p)
            obs, _, terminated, truncated, _ = env.step(c)
            if terminated or truncated:
                safe[e] = not terminated
                break
    return safe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs-episodes", type=int, default=120)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    p = LaneParams()
    rset = EllipseInvariantSet(lyapunov(p))
    print(f"R: one step from R stays in R for {check_invariance(rset, p, 20000, 0):.4f} of states")
    contract, cov = fit_contract(log_pairs(args.pairs_episodes, 0, p), 0)
    print(
        f"contract: held-out coverage {cov['coverage']:.3f} [{cov['ci_low']:.3f}, "
        f"{cov['ci_high']:.3f}] (episodes not used to fit or calibrate)"
    )
    for s in range(args.seeds):
        raw = run_episodes(LaneKeepingEnv(p), args.episodes, 100 + s, p)
        cor = run_episodes(corrected_env(contract, p), args.episodes, 100 + s, p)
        print(
            f"seed {s}: safe with h {raw.sum()}/{args.episodes}, corrected {cor.sum()}/"
            f"{args.episodes} (recovered {int((~raw & cor).sum())}, broke "
            f"{int((raw & ~cor).sum())})"
        )


if __name__ == "__main__":
    main()
