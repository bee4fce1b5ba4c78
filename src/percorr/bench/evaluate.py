"""Wall time of whole evaluations, and the check that a scene runs the same alone as in a batch.

* ``evaluate_54_s_learned``, ``evaluate_54_s_corrected``: seconds for the 54 grid scenarios with
  h and with h corrected (the default contract and the paper's C_J), one seed, one batch, as
  ``percorr evaluate`` runs them (ended scenes leave the batch).
* ``independence_54_corrected_identical`` (group ``independence``): 1 when each of the 54
  corrected scenarios, run alone in a batch of one, gives the same ``results.csv`` row to the
  bit as in the 54-batch; ``independence_54_corrected_differing`` counts those that do not.
"""

from __future__ import annotations

import dataclasses
import time

from percorr.experiment.evaluate import evaluate_batch
from percorr.experiment.grid import scenario_grid
from percorr.experiment.observers import make_observer


def _seconds(observer: str) -> float:
    obs = make_observer(observer)
    t0 = time.perf_counter()
    evaluate_batch(scenario_grid(), obs, progress=False)
    return time.perf_counter() - t0


def run(quick: bool) -> dict[str, float]:
    """The ``evaluate_54_s_*`` keys (``quick``: the learned run only)."""
    out = {"evaluate_54_s_learned": round(_seconds("learned"), 2)}
    if not quick:
        out["evaluate_54_s_corrected"] = round(_seconds("corrected"), 2)
    return out


def run_independence(quick: bool) -> dict[str, float]:
    """The ``independence_54_corrected_*`` keys (``quick``: 6 scenarios, 200 steps)."""
    scenarios = scenario_grid()
    if quick:
        scenarios = [dataclasses.replace(s, timeout=10.0) for s in scenarios[::9]]
    batch = evaluate_batch(scenarios, make_observer("corrected"), progress=False)
    differing = 0
    for sc, row in zip(scenarios, batch, strict=True):
        (alone,) = evaluate_batch([sc], make_observer("corrected"), progress=False)
        differing += int(repr(dataclasses.astuple(alone)) != repr(dataclasses.astuple(row)))
    return {
        "independence_54_corrected_identical": float(differing == 0),
        "independence_54_corrected_differing": float(differing),
    }
