"""The monitor's bookkeeping around the steps: its flags before and right after a reset,
scenes leaving the batch before the first step, the input-domain fallback (through
:class:`MonitoredContract`, with and without :meth:`ConsistencyMonitor.begin_step`), and the
fallback policy's gap on array-like observations."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.contracts.domain import InputDomain
from percorr.errors import ConfigError
from percorr.runtime.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
    MonitoredContract,
)
from percorr.runtime.motion import ChassisTracker
from percorr.sim.vehicle import Chassis

NAMES = ("theta", "d_L", "d_F")
FLAGS = ("fired", "fired_lateral", "fired_gap", "fallback", "outside")


class _Fixed:
    """A contract that always predicts one box, which the propagated one always meets (only
    the input domain can put a scene in the fallback mode)."""

    x_names: tuple[str, ...] = NAMES
    y_names: tuple[str, ...] = ("y",)

    def predict_set(self, Y, *, calibrated=True):
        b = len(Y)
        lo = np.tile([-0.05, -0.3, 37.0], (b, 1))
        hi = np.tile([0.05, 0.3, 43.0], (b, 1))
        return SampleSet(np.repeat(((lo + hi) / 2)[:, None], 2, 1), lo, hi, NAMES, np.ones(3), 0.0)


def _domain() -> InputDomain:
    return InputDomain(("y",), np.array([0.0]), np.array([1.0]))


def _assert_flags(mon: ConsistencyMonitor, batch: int) -> None:
    for name in FLAGS:
        flag = getattr(mon, name)
        assert flag.dtype == np.bool_ and flag.shape == (batch,), name
        assert not flag.any(), name


def test_a_fresh_monitor_has_no_scenes_and_can_drop_none() -> None:
    """A monitor before its first scene reports ``(0,)`` boolean flags, and ``select`` with no
    rows leaves it usable. Fails if a placeholder of ``__init__`` becomes None (select reads
    every array), a flag gets one row or a float dtype (``fired`` ORs two of them)."""
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()), domain=_domain())
    _assert_flags(mon, 0)
    mon.select(np.zeros(0, dtype=np.int64))
    _assert_flags(mon, 0)
    used = MonitoredContract(_Fixed(), mon)
    mon.begin_step(np.array([10.0]))
    used.predict_set(np.array([[0.5]]))
    _assert_flags(mon, 1)


def test_reset_then_select_before_the_first_step() -> None:
    """After ``reset(B)`` the flags are ``B`` all-False booleans; scenes may leave the batch
    before the first set arrives, and the remaining ones then step normally. Fails if a reset
    flag gets a float dtype, or the sets kept between filter and end_step start as None."""
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    mon.reset(3)
    _assert_flags(mon, 3)
    mon.select(np.array([2, 0]))
    _assert_flags(mon, 2)
    used = MonitoredContract(_Fixed(), mon)
    for _ in range(3):
        mon.begin_step(np.array([10.0, 10.0]))
        out = used.predict_set(np.array([[0.5], [0.5]]))
        assert out.lower.shape == (2, 3)
        _assert_flags(mon, 2)
        mon.end_step(np.zeros((2, 3)))


def test_end_step_without_this_steps_set_is_refused() -> None:
    """``end_step`` propagates the set that ``filter`` kept this step: without one (a reset to
    another batch, or a step whose set was never passed through the monitor) it says what to
    call, instead of a numpy broadcasting error or a silent propagation of last step's sets."""
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    used = MonitoredContract(_Fixed(), mon)
    mon.reset(1)
    mon.begin_step(np.array([10.0]))
    used.predict_set(np.array([[0.5]]))
    mon.end_step(np.zeros((1, 3)))
    with pytest.raises(ConfigError, match=r"^end_step without a set this step: pass"):
        mon.end_step(np.zeros((1, 3)))  # the same step's set twice
    mon.reset(2)
    mon.begin_step(np.array([10.0, 10.0]))
    with pytest.raises(ConfigError, match=r"^end_step without a set this step"):
        mon.end_step(np.zeros((2, 3)))


@pytest.mark.parametrize(("hold", "after"), [(0.25, 4), (0.1, 1)])
def test_outside_the_domain_falls_back_for_hold_after(hold: float, after: int) -> None:
    """Scene 0 leaves the domain for two steps (the sets keep agreeing): it is in the fallback
    mode on those steps and for ``hold / dt - 1`` steps after (the step it is back inside counts
    as the first of ``hold``); scene 1 stays inside and never falls back, from the first step
    on. Fails if the domain is dropped, the outside flags or the count of steps inside are
    computed wrongly (reset to 1, decremented, counted by 2, started at 0), the domain's
    fallback is ANDed or compared with ``<=``, or MonitoredContract checks no observation."""
    dt = ChassisTracker(Chassis()).dt
    assert round(hold / dt) == after + 1
    mon = ConsistencyMonitor(MonitorConfig(hold=hold), ChassisTracker(Chassis()), domain=_domain())
    used = MonitoredContract(_Fixed(), mon)
    ys = [0.5, 0.5, 2.0, -1.0] + [0.5] * 7
    outside, fallback = [], []
    for y in ys:
        mon.begin_step(np.array([10.0, 10.0]))
        used.predict_set(np.array([[y], [0.5]]))
        assert not mon.fired.any()
        assert not mon.outside[1] and not mon.fallback[1]
        outside.append(bool(mon.outside[0]))
        fallback.append(bool(mon.fallback[0]))
        mon.end_step(np.zeros((2, 3)))
    assert outside == [False, False, True, True] + [False] * 7
    assert fallback == [False, False, True, True] + [True] * after + [False] * (7 - after)


def test_the_domain_check_may_start_a_new_batch() -> None:
    """Used as a plain contract (no ``begin_step``), the monitored contract's domain check is
    the first call of a step: it starts the batch itself, so the scene found outside stays
    marked and in the fallback mode; so when the batch changes size. Fails if that reset is
    skipped or given the wrong size, or if the count of steps inside starts with one row."""
    mon = ConsistencyMonitor(MonitorConfig(hold=0.1), ChassisTracker(Chassis()), domain=_domain())
    used = MonitoredContract(_Fixed(), mon)
    used.predict_set(np.array([[3.0]]))
    assert mon.outside.tolist() == [True] and mon.fallback.tolist() == [True]
    used.predict_set(np.array([[0.5]]))
    assert mon.outside.tolist() == [False] and mon.fallback.tolist() == [True]
    used.predict_set(np.array([[0.5]]))
    assert mon.fallback.tolist() == [False]
    used.predict_set(np.array([[0.5], [-2.0], [0.5]]))
    assert mon.outside.tolist() == [False, True, False]
    assert mon.fallback.tolist() == [False, True, False]


def test_the_wider_gap_is_exact_on_integer_observations() -> None:
    """Observations given as integers (a list) come back as floats moved by exactly
    ``gap_time * v_E``, not truncated to the integers' type. Fails if the copy keeps the
    input's dtype."""
    policy = FallbackPolicy(MonitorConfig(gap_time=1.0))
    y: Any = [[0, 0, 50], [0, 0, 50], [0, 0, 1000]]
    out = policy.observation(y, np.array([15.5, 15.5, 15.5]), np.array([True, False, True]))
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out[:, 2], [34.5, 50.0, 1000.0])
