"""Exact values of :class:`~percorr.contracts.sets.SampleSet`, the set type every contract returns
and the corrector reads: membership on the boundary, the samples kept after shrinking, widths,
volume and size, on hand-built boxes whose answers are written out here.
"""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.errors import ConfigError

NAMES = ("theta", "d_L", "d_F")


def _box(quantile: float = 0.0) -> SampleSet:
    """Two sets over three columns: a box ``[0, 1] x [-2, 2] x [10, 14]`` and one whose ``d_F``
    column is empty (``lower > upper``); two samples each, the second outside its box."""
    lower = np.array([[0.0, -2.0, 10.0], [1.0, 0.0, 5.0]])
    upper = np.array([[1.0, 2.0, 14.0], [3.0, 0.5, 4.0]])
    samples = np.array(
        [
            [[0.5, 0.0, 12.0], [1.5, 0.0, 12.0]],
            [[2.0, 0.25, 4.5], [2.0, 0.25, 4.5]],
        ]
    )
    return SampleSet(samples, lower, upper, NAMES, np.array([0.5, 2.0, 4.0]), quantile, True)


def test_contains_counts_the_boundary_inside_and_nothing_beyond() -> None:
    """Kills: ``>=``/``<=`` made strict (the corners), ``&`` to ``|``, ``all`` to ``any``, the
    ``(B, M, D)`` branch reading the unbroadcast corners."""
    s = _box()
    corners = np.array([[0.0, -2.0, 10.0], [3.0, 0.5, 4.0]])
    np.testing.assert_array_equal(s.contains(corners), [True, False])  # the second is empty
    np.testing.assert_array_equal(s.contains(s.upper), [True, False])
    eps = 1e-12
    probe = np.array(
        [
            [
                [1.0, 2.0, 14.0],
                [1.0 + eps, 0.0, 12.0],
                [0.5, -2.0 - eps, 12.0],
                [0.5, 0.0, 14 + eps],
            ],
            [[1.0, 0.0, 4.5], [3.0, 0.5, 4.5], [2.0, 0.25, 5.0], [2.0, 0.25, 4.0]],
        ]
    )
    np.testing.assert_array_equal(
        s.contains(probe), [[True, False, False, False], [False, False, False, False]]
    )
    one_col_out = np.array([[[0.5, 3.0, 12.0]], [[2.0, 0.25, 4.5]]])
    np.testing.assert_array_equal(s.contains(one_col_out), [[False], [False]])
    assert s.contains(probe).shape == (2, 4) and s.contains(corners).dtype == bool


@pytest.mark.parametrize("quantile", [0.0, 0.3, -0.1])
def test_sample_inside_keeps_every_sample_unless_the_box_shrank(quantile: float) -> None:
    """Kills: ``quantile >= 0`` to ``> 0`` or ``< 0`` (a raw hull, ``q = 0``, keeps all), the
    membership of the samples replaced by all-true."""
    s = _box(quantile)
    inside = s.sample_inside()
    assert inside.shape == (2, 2) and inside.dtype == bool
    if quantile >= 0.0:
        assert inside.all()
    else:
        np.testing.assert_array_equal(inside, [[True, False], [False, False]])


def test_widths_volume_and_size_are_the_box_s_own() -> None:
    """Kills: the empty column not clipped to 0 (``maximum`` dropped, ``0.0`` to ``1.0``),
    ``upper - lower`` reversed, ``prod``/``mean``/``log``/``exp`` changed, the scale not divided
    or multiplied, the floor ``1e-300`` raised so that it shows."""
    s = _box()
    np.testing.assert_array_equal(s.widths(), [[1.0, 4.0, 4.0], [2.0, 0.5, 0.0]])
    np.testing.assert_array_equal(s.volume(), [16.0, 0.0])
    # in scale units the first box is 2 x 2 x 1: geometric mean 4 ** (1/3)
    size = s.size()
    assert size[0] == pytest.approx(4.0 ** (1.0 / 3.0), rel=1e-12)
    # an empty column is floored at 1e-300 scale units: (4 * 0.25 * 1e-300) ** (1/3)
    assert size[1] == pytest.approx((4.0 * 0.25 * 1e-300) ** (1.0 / 3.0), rel=1e-9)
    assert 0.0 < size[1] < 1e-99


def test_len_and_sample_count() -> None:
    """Kills: ``__len__`` and ``n_samples`` reading the wrong axis."""
    s = _box()
    samples = np.zeros((2, 5, 3))
    wide = SampleSet(samples, s.lower, s.upper, NAMES, s.scale)
    assert len(wide) == 2 and wide.n_samples == 5
    assert (wide.quantile, wide.calibrated) == (0.0, False)  # the defaults: a raw hull


@pytest.mark.parametrize(
    ("lower", "upper", "names", "scale", "needle"),
    [
        ((2, 2), (2, 3), NAMES, (3,), "box corners must have shape (2, 3), got (2, 2) and (2, 3)"),
        ((2, 3), (3, 3), NAMES, (3,), "box corners must have shape (2, 3), got (2, 3) and (3, 3)"),
        ((2, 3), (2, 3), NAMES[:2], (3,), "need 3 names and a (3,) scale"),
        ((2, 3), (2, 3), NAMES, (2,), "need 3 names and a (3,) scale"),
    ],
)
def test_shapes_are_checked_on_construction(lower, upper, names, scale, needle: str) -> None:
    """Kills: either shape test dropped (``or`` to ``and``), the message's shapes wrong."""
    with pytest.raises(ConfigError) as info:
        SampleSet(np.zeros((2, 4, 3)), np.zeros(lower), np.zeros(upper), names, np.ones(scale))
    assert str(info.value) == needle
