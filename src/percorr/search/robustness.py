"""How far each run stayed from the unsafe set: a continuous robustness for search.

The unsafe set of the case study is a lane departure, ``|d_L| >= L/2``, or a collision,
``d_F <= W`` (see :mod:`percorr.types`). A run's robustness is its smallest margin to it over the
whole episode, initial state included::

    rho = min over t of min(L/2 - |d_L(t)|, d_F(t) - W)        [m]

It is the quantitative (STL) robustness of "always safe" with both predicates in metres, so
``rho <= 0`` exactly when the run became unsafe (the world stops a scene at its first unsafe
state, whose margin is then the most negative one), and a search that lowers ``rho`` climbs
towards a failure. The two parts are kept too: ``lateral`` (the closest approach to a lane
boundary) and ``gap`` (the smallest bumper gap).

``start_in_R`` says whether the initial state lay in the invariant set ``R``: a failure from a
start outside ``R`` is no counterexample to the corrected loop's guarantee.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from percorr.experiment.runner import EpisodeLog
from percorr.runtime.invariant import load_invariant_set
from percorr.sim.vehicle import MODEL3
from percorr.types import D_F, D_L, LANE_WIDTH

__all__ = ["Robustness", "episode_robustness"]


@dataclass(frozen=True)
class Robustness:
    """One run's margins to the unsafe set [m] (see the module docstring)."""

    robustness: float  # [m] min over time of min(lateral, gap); <= 0 iff the run was unsafe
    lateral: float  # [m] min over time of L/2 - |d_L|
    gap: float  # [m] min over time of d_F - W (bumper gap)
    time: float  # [s] when the robustness was reached
    start_in_R: bool  # the initial state lay in the invariant set R


def episode_robustness(
    log: EpisodeLog,
    vehicle_length: float = MODEL3.length,
    lane_width: float = LANE_WIDTH,
) -> list[Robustness]:
    """Per scene of a batched run, its :class:`Robustness`, over the states it was running.

    ``log.x (T + 1, B, 7)``: the state before every step and after the last; a scene's states
    count from the initial one up to the step on which its episode ended.
    """
    n_scenes = log.outcome.size
    alive = np.concatenate([np.ones((1, n_scenes), dtype=bool), log.running], axis=0)
    lateral = 0.5 * lane_width - np.abs(log.x[:, :, D_L])  # (T + 1, B)
    gap = log.x[:, :, D_F] - vehicle_length
    margin = np.minimum(lateral, gap)
    in_r = load_invariant_set().contains(log.x[0])
    out = []
    for i in range(n_scenes):
        steps = np.flatnonzero(alive[:, i])
        m = margin[steps, i]
        k = int(np.argmin(m))
        out.append(
            Robustness(
                robustness=float(m[k]),
                lateral=float(lateral[steps, i].min()),
                gap=float(gap[steps, i].min()),
                time=float(steps[k] * log.dt),
                start_in_R=bool(in_r[i]),
            )
        )
    return out
