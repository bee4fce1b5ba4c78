"""Falsification: search a space of scenarios for runs of the closed loop that become unsafe.

A **search space** (a TOML file, :func:`load_search_space`; an example ships as
``percorr/data/falsify/example.toml``) names, for the weather, the lead's behaviour, the start,
the track and the controller, which fields are fixed and which are searched, each over a range
``[low, high]`` or a list of choices. A candidate is a point ``u`` of the unit cube
``[0, 1]^d``, one coordinate per searched field (a choice field takes the ``floor(u k)``-th of
its ``k`` choices); :meth:`SearchSpace.scenario` turns it into a :class:`~percorr.sim.scenario.
Scenario` whose weather (and generated track) are written as TOML files.

**Objective.** Every run is scored by its robustness ``rho`` (:mod:`percorr.search.
robustness`): the smallest margin to the unsafe set over the episode, in metres, ``<= 0``
exactly when the run was unsafe. Samplers minimise ``rho``.

**Samplers** share one small interface (:class:`Sampler`: ``ask(n)`` points, ``tell(rho)``):

* ``random``: uniform sampling of the cube (the baseline, numpy, no extra package);
* ``ce``, ``sa``, ``mab``, ``bo``: VerifAI's cross-entropy, simulated-annealing, multi-armed
  bandit and Bayesian-optimisation samplers (:class:`VerifaiSampler`;
  ``pip install -e ".[falsify]"``, and ``".[falsify-bo]"`` for ``bo``, which needs GPyOpt).

Each round asks every sampler for ``batch`` candidates, runs each sampler's candidates as one
lockstep batch (through an execution backend, :mod:`percorr.search.backends`, so rounds
resume and can run on Ray) and tells every sampler its robustness values; the samplers learn
between rounds, not within one. All samplers get the same budget in the same run.

**Distinct failures.** Two failures are the same failure when their candidates lie close
together: a failure counts as *distinct* when its root-mean-square distance to every earlier
distinct failure of the same sampler, over the coordinates of the unit cube, is at least
``delta`` (default 0.1, a tenth of every range on average). A choice coordinate is taken at its
choice's centre (so two candidates with the same choice differ by 0 there), and the coordinates
of a generated track count only for candidates on a generated track (0.5 otherwise).

**Replay.** Every failure found is written to ``failures.toml`` (``[[scenario]]`` tables, their
weather and track files beside it) and replayed at once exactly as
``percorr evaluate --scenario-file failures.toml`` replays it: the file's scenarios as one batch
with the same observer and seed. A scene's noise depends on its batch-mates (see
:mod:`percorr.search.backends`), so a failure found inside a search batch may pass in the
replay batch; such scenarios are dropped and the replay repeated until every scenario of the
file fails. What ``percorr evaluate`` then prints is, bit for bit, what ``replay/results.csv``
holds.

Output folder::

    space.toml                 the search space that was used
    scenarios/                 weather (and track) files of every candidate
    batches/                   one checkpoint per finished batch (a restart resumes from them)
    evaluations.parquet, .csv  every evaluated candidate: sampler, order, robustness, outcome,
                               parameters, unit-cube coordinates, failure and distinct flags
    failures.toml              the failures, replayable with percorr evaluate
    replay/results.csv         the replay's results (what percorr evaluate writes)
    summary.json, comparison.md  per sampler: failures, distinct failures, simulations to the
                               first failure, and the ratios against uniform random sampling
    failures_vs_simulations.png
"""

from __future__ import annotations

from percorr.search.falsify.config import FalsifyConfig
from percorr.search.falsify.distinct import DEFAULT_DELTA, distinct_flags
from percorr.search.falsify.loop import FalsifyRun, falsify
from percorr.search.falsify.outputs import SamplerSummary, plot_failures, summarise
from percorr.search.falsify.outputs import compare_to_random as compare_to_random
from percorr.search.falsify.outputs import comparison_markdown as comparison_markdown
from percorr.search.falsify.replay import replay_failures as replay_failures
from percorr.search.falsify.samplers import DEFAULT_SAMPLER_PARAMS as DEFAULT_SAMPLER_PARAMS
from percorr.search.falsify.samplers import (
    SAMPLERS,
    Sampler,
    UniformSampler,
    VerifaiSampler,
    make_sampler,
)
from percorr.search.falsify.samplers import VERIFAI_SAMPLERS as VERIFAI_SAMPLERS
from percorr.search.falsify.space import (
    EXAMPLE_SPACE,
    Dim,
    GeneratedTracks,
    SearchSpace,
    example_space_path,
    load_search_space,
)
from percorr.search.falsify.space import search_space_from_dict as search_space_from_dict
from percorr.types import MAX_CURVATURE

__all__ = [
    "DEFAULT_DELTA",
    "EXAMPLE_SPACE",
    "MAX_CURVATURE",
    "SAMPLERS",
    "Dim",
    "FalsifyConfig",
    "FalsifyRun",
    "GeneratedTracks",
    "Sampler",
    "SamplerSummary",
    "SearchSpace",
    "UniformSampler",
    "VerifaiSampler",
    "distinct_flags",
    "example_space_path",
    "falsify",
    "load_search_space",
    "make_sampler",
    "plot_failures",
    "summarise",
]
