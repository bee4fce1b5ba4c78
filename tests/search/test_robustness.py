"""Robustness: the smallest margin to the unsafe set, <= 0 exactly for unsafe runs."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.control import make_batch_controller
from percorr.experiment.evaluate import evaluate
from percorr.experiment.runner import EpisodeLog, PerfectObs
from percorr.search.robustness import episode_robustness
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.types import D_F, D_L, V_E, V_F


def _log(x: np.ndarray, running: np.ndarray) -> EpisodeLog:
    t, b = running.shape
    return EpisodeLog(
        dt=0.05,
        x=x,
        y=np.zeros((t, b, 3)),
        u=np.zeros((t, b, 3)),
        ego_pose=np.zeros((t + 1, b, 3)),
        lead_pose=np.zeros((t + 1, b, 3)),
        running=running,
        outcome=np.ones(b, dtype=np.int64),
        end_time=np.full(b, t * 0.05),
    )


def test_margins_over_the_running_states_only() -> None:
    x = np.zeros((4, 2, 7))
    x[:, :, V_E] = x[:, :, V_F] = 15.0
    x[:, 1, V_F] = 5.0  # scene 1 closes in on a slow lead
    x[:, 0, D_L] = [0.0, 0.5, 1.0, 1.2]
    x[:, 0, D_F] = [40.0, 30.0, 20.0, 25.0]
    x[:, 1, D_L] = [0.1, 0.2, 1.9, 1.9]  # ended after its first step: later states do not count
    x[:, 1, D_F] = [9.0, 6.0, 3.0, 3.0]
    running = np.array([[True, True], [True, False], [True, False]])
    r0, r1 = episode_robustness(_log(x, running))
    assert r0.lateral == pytest.approx(1.75 - 1.2) and r0.gap == pytest.approx(20.0 - 4.79)
    assert r0.robustness == pytest.approx(0.55) and r0.time == pytest.approx(0.15)
    assert r1.lateral == pytest.approx(1.75 - 0.2) and r1.gap == pytest.approx(6.0 - 4.79)
    assert r1.robustness == pytest.approx(1.21) and r1.time == pytest.approx(0.05)
    assert r0.start_in_R and not r1.start_in_R  # 9 m behind a lead 10 m/s slower is not


def test_robustness_is_negative_exactly_for_unsafe_runs() -> None:
    stop = LeadProfile(cruise_speed=14.0, events=(LeadEvent(1.0, 0.0, 9.5, 30.0),))
    scenarios = [
        Scenario("safe", track="T1", timeout=6.0),
        Scenario("departs", track="T3", ego_offset=1.4, ego_heading=0.3, timeout=6.0),
        Scenario("collides", track="T3", gap=9.0, ego_speed=25.0, lead=stop, timeout=6.0),
    ]
    rows, log = evaluate(
        scenarios, PerfectObs(), lambda scs: make_batch_controller([s.controller for s in scs])
    )
    rob = episode_robustness(log)
    assert [r.violation for r in rows] == ["timeout", "lane_departure", "collision"]
    assert rob[0].robustness > 1.0 and rob[0].start_in_R
    assert rob[1].robustness == rob[1].lateral <= 0.0 < rob[1].gap
    assert rob[2].robustness == rob[2].gap <= 0.0
    assert not rob[1].start_in_R and not rob[2].start_in_R
    assert rob[1].robustness == pytest.approx(1.75 - rows[1].max_abs_d_L)
    assert rob[2].robustness == pytest.approx(rows[2].min_gap - 4.79)
