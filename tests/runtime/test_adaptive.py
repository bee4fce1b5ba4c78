"""The adaptive inflation: wider sets after the monitor fires, relaxing slowly, never narrower
than the contract's own."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.adaptive import AdaptiveConfig, AdaptiveContract

NAMES = ("theta", "d_L", "d_F")
SCALE = np.array([0.1, 0.5, 10.0])


class _Box:
    x_names = NAMES
    y_names = ("y_theta", "y_d_L", "y_d_F")

    def predict_set(self, Y, *, calibrated=True):
        b = len(Y)
        lo, hi = np.tile([-0.1, -1.0, 20.0], (b, 1)), np.tile([0.1, 1.0, 1000.0], (b, 1))
        return SampleSet(np.repeat(((lo + hi) / 2)[:, None], 2, 1), lo, hi, NAMES, SCALE, 0.0)


class _Monitor:
    fired = np.zeros(0, dtype=bool)


def test_a_firing_widens_by_gamma_and_quiet_steps_relax_by_gamma_target() -> None:
    """Kills: the update's sign flipped, or the firing flags of the wrong scene used."""
    mon = _Monitor()
    ada = AdaptiveContract(_Box(), AdaptiveConfig(gamma=0.5, target=0.1, lam_max=1.0), mon)
    y = np.zeros((2, 3))
    mon.fired = np.array([False, False])
    first = ada.predict_set(y)
    np.testing.assert_array_equal(first.lower, _Box().predict_set(y).lower)  # nothing yet
    mon.fired = np.array([True, False])
    s = ada.predict_set(y)
    np.testing.assert_allclose(ada.lam, [0.45, 0.0])
    np.testing.assert_allclose(s.lower[0], np.array([-0.1, -1.0, 20.0]) - 0.45 * SCALE)
    np.testing.assert_allclose(s.upper[0], np.array([0.1, 1.0, 1000.0]) + 0.45 * SCALE)
    np.testing.assert_array_equal(s.lower[1], [-0.1, -1.0, 20.0])
    mon.fired = np.array([False, False])
    ada.predict_set(y)
    np.testing.assert_allclose(ada.lam, [0.40, 0.0])
    for _ in range(20):
        ada.predict_set(y)
    np.testing.assert_array_equal(ada.lam, [0.0, 0.0])  # back to the contract's own sets
    mon.fired = np.array([True, True])
    for _ in range(5):
        ada.predict_set(y)
    np.testing.assert_array_equal(ada.lam, [1.0, 1.0])  # capped at lam_max
    ada.select(np.array([1]))
    assert ada.lam.shape == (1,)


def test_static_when_gamma_is_zero_and_bad_settings_refused() -> None:
    mon = _Monitor()
    ada = AdaptiveContract(_Box(), AdaptiveConfig(gamma=0.0), mon)
    mon.fired = np.array([True])
    for _ in range(3):
        s = ada.predict_set(np.zeros((1, 3)))
    np.testing.assert_array_equal(s.lower, _Box().predict_set(np.zeros((1, 3))).lower)
    assert ada.y_names == _Box.y_names and ada.x_names == NAMES
    for bad in ({"gamma": -1.0}, {"target": 0.0}, {"lam_max": -0.5}):
        with pytest.raises(ConfigError, match="AdaptiveConfig"):
            AdaptiveConfig(**bad)
