"""The audit's own draws: the three kinds of pair and the seeding of ``audit_risk``."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.studies.audit import AUDIT_CHOICES, audit_risk
from percorr.studies.audit import _pairs as _pair_draw
from percorr.types import D_F, D_L, P_E, P_F, STATE_DIM, THETA

SHIPPED = load_invariant_set()


@pytest.mark.parametrize("kind", ["global", "set", "edge"])
def test_each_pair_kind_draws_what_it_says(kind: str) -> None:
    """The three kinds of pair: both states in R sharing all but ``theta, d_L, d_F``; ``set``
    pairs within the half-widths of each other, ``edge`` pairs whose first state is within 5 cm
    of R's lateral edge (first half) or gap edge (second half), ``global`` pairs drawn apart.

    Kills: mutants of ``_pairs`` (the shared columns, the half-width, the redraw until in R,
    ``p_F = p_E + d_F``, the two halves of ``edge``)."""
    w = np.array([0.1, 0.75, 10.0])
    x1, x2 = _pair_draw(SHIPPED, 200, make_rng(3), kind, w)
    assert x1.shape == x2.shape == (200, STATE_DIM)
    assert np.all(SHIPPED.contains(x1)) and np.all(SHIPPED.contains(x2))
    shared = [c for c in range(STATE_DIM) if c not in (THETA, D_L, D_F, P_F)]
    np.testing.assert_array_equal(x1[:, shared], x2[:, shared])
    np.testing.assert_array_equal(x2[:, P_F], x2[:, P_E] + x2[:, D_F])
    diff = np.abs(x2[:, [THETA, D_L, D_F]] - x1[:, [THETA, D_L, D_F]])
    assert np.all(diff > 0.0)
    if kind == "global":
        assert np.any(diff > w)  # not confined to a set-sized box
    else:
        assert np.all(diff <= w)
    if kind == "edge":
        lat, gap = SHIPPED.margins(x1)
        assert np.all(lat[:100] <= 0.05) and np.all(gap[100:] <= 0.05 + 1e-12)


def test_audit_risk_is_seeded_and_labels_its_rows() -> None:
    """The same seed repeats every row; another seed draws other pairs (its counts differ);
    one row per kind, controller and choice, in that order.

    Kills: the seed not used, the kinds or choices not looped, ``pairs < 1`` not refused."""
    kw = {"pairs": 60, "kinds": ("set", "edge"), "controllers": ("C2",), "tracks": ("T2",)}
    a = audit_risk(SHIPPED, seed=1, **kw)
    assert [(r.pairs, r.controller, r.choice) for r in a] == [
        (k, "C2", c) for k in ("set", "edge") for c in AUDIT_CHOICES
    ]
    assert [r.as_dict() for r in a] == [r.as_dict() for r in audit_risk(SHIPPED, seed=1, **kw)]
    b = audit_risk(SHIPPED, seed=2, **kw)
    assert [r.as_dict() for r in a] != [r.as_dict() for r in b]
    with pytest.raises(ConfigError, match="pairs must be positive, got 0"):
        audit_risk(SHIPPED, pairs=0)
    with pytest.raises(ConfigError, match="unknown audit choice"):
        audit_risk(SHIPPED, pairs=5, choices=("paper", "oracle"))
