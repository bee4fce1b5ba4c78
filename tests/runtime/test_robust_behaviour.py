"""Exact behaviour of the robust corrector where test_robust.py and test_runtime_exact.py leave
it open: its own reading of R_lat at the very edges of the grid's tolerance, R's boundary
counted inside (lattice states, steering images and the worst gap exactly on it), the nominal
observation of the ``centre`` and ``paper_lateral`` modes when h's gap lies outside the set's
box, and the choice reported as an observation when the paper's observation comes as integers.
"""

from __future__ import annotations

import numpy as np

from percorr.contracts import SampleSet
from percorr.runtime.invariant import GridInvariantSet, load_invariant_set
from percorr.runtime.motion import ChassisTracker
from percorr.runtime.robust import RobustConfig, RobustCorrector, _lateral_value, lateral_table
from percorr.sim.vehicle import Chassis
from percorr.types import NO_LEAD_DISTANCE, STEER

NAMES = ("theta", "d_L", "d_F")


def _set(lo: np.ndarray, hi: np.ndarray) -> SampleSet:
    s = np.repeat(0.5 * (lo + hi)[:, None, :], 2, axis=1)
    return SampleSet(s, lo, hi, NAMES, np.ones(3), 0.0, True)


def _corrector(inv: GridInvariantSet, v_e: np.ndarray, config: RobustConfig) -> RobustCorrector:
    tracker = ChassisTracker(Chassis())
    tracker.reset(v_e)
    return RobustCorrector(inv, tracker, config)


def test_robust_reads_r_lat_like_r_on_the_tolerance_edges_of_the_grid() -> None:
    """On a 3 x 3 table with unit steps (so the probes' cell coordinates are exact) and a
    steep middle node (1e9), points exactly ``1e-9`` cells outside the grid are on it, and read
    the edge's value (0), as :meth:`GridInvariantSet.lateral` reads them; ``2e-9`` cells outside
    they are off it (``inf``).

    Kills: each of the four grid-edge comparisons made strict, and the cell fractions' clip
    to ``[0, 1]`` loosened (lower bound dropped, upper bound dropped or 2: the steep node then
    leaks ``1e9 * 1e-9`` into the edge's value)."""
    axis = np.array([0.0, 1.0, 2.0])
    steep = np.array([0.0, 1e9, 0.0])
    inv = GridInvariantSet(
        axis, axis, steep[:, None] + steep[None, :], 1.0, axis, axis, np.zeros((3, 3)), 0.0, 5.0
    )
    edge = 1e-9
    d = np.array([-edge, 2.0 + edge, 0.0, 0.0, -edge, 2.0 + edge, -2 * edge, 0.0])
    t = np.array([0.0, 0.0, -edge, 2.0 + edge, 2.0 + edge, -edge, 0.0, 2.0 + 2 * edge])
    ours = _lateral_value(lateral_table(inv), d, t)
    np.testing.assert_array_equal(ours, [0.0] * 6 + [np.inf] * 2)
    np.testing.assert_array_equal(ours, inv.lateral(d, t))


def test_states_exactly_on_r_boundary_count_as_inside() -> None:
    """R is closed. With an R whose lateral table is 0 with ``d_lim = 0`` (every lattice state
    and every one-step image has margin exactly 0) and a required gap of 0 beyond ``W = 5``
    (the box's lower gap 5 m is exactly on R_long's edge), a car at rest behind a lead at rest:
    the lattice is inside R_lat, every steering command keeps it there, the nominal pedals
    keep the worst gap in R_long, so the nominal command is applied and nothing is flagged.

    Kills: ``V_lat <= d_lim`` made strict for the lattice, the steering's ``margin >= 0``
    made strict (no command feasible: the flagged max-min one), and the pedals' ``gap >= need``
    made strict (full brake, flagged)."""
    d = np.linspace(-2.0, 2.0, 5)
    t = np.linspace(-0.5, 0.5, 5)
    speeds = np.array([0.0, 40.0])
    inv = GridInvariantSet(d, t, np.zeros((5, 5)), 0.0, speeds, speeds, np.zeros((2, 2)), 0.0, 5.0)
    v = np.zeros(2)
    corr = _corrector(inv, v, RobustConfig(lattice=2))
    lo = np.array([[-0.1, -0.5, 5.0], [0.0, 0.2, 5.0]])
    hi = np.array([[0.1, 0.5, 20.0], [0.2, 0.9, 30.0]])
    y = 0.5 * (lo + hi)
    cands = corr.candidates(_set(lo, hi), y, v, v)
    assert cands.in_lat.all()
    np.testing.assert_array_equal(cands.worst_gap, [5.0, 5.0])
    assert cands.gap_ok.all()
    u = np.zeros((corr.n_candidates, 2, 3))
    u[:4, :, STEER] = np.array([0.1, -0.1, 0.2, -0.2])[:, None]
    u[corr.nominal_index, :, STEER] = 0.05
    choice = corr.decide(cands, cands.observations, u, v, v)
    assert not choice.safe_lateral.any() and not choice.safe_gap.any()
    np.testing.assert_array_equal(choice.controls, np.tile([0.0, 0.0, 0.05], (2, 1)))


def test_centre_and_paper_lateral_nominals_clip_h_gap_into_the_box() -> None:
    """``nominal="centre"``: when the box reaches the "not seen" code (upper ``d_F`` exactly
    ``NO_LEAD_DISTANCE``) the nominal gap is h's own reading, clipped into the box (45 m
    inside it stays 45 m; 30 m below its lower 40 m becomes 40 m). ``nominal="paper_lateral"``:
    h's gap above the box (35 m over 30 m) is clipped to the box's upper gap.

    Kills: the "not seen" test dropped (``np.where(None, ...)``: the centre, 520 m, reported
    as "not seen") or made strict (``> NO_LEAD_DISTANCE``), the centre's lower clip dropped,
    and ``paper_lateral``'s upper clip of h's gap dropped."""
    inv = load_invariant_set()
    v = np.full(2, 10.0)
    lo = np.array([[-0.02, -0.2, 40.0], [-0.02, -0.2, 40.0]])
    hi = np.array([[0.02, 0.2, NO_LEAD_DISTANCE], [0.02, 0.2, NO_LEAD_DISTANCE]])
    y = np.array([[0.0, 0.1, 45.0], [0.0, 0.1, 30.0]])
    centre = _corrector(inv, v, RobustConfig(nominal="centre"))
    np.testing.assert_allclose(
        centre.candidates(_set(lo, hi), y, v, v).nominal,
        [[0.0, 0.0, 45.0], [0.0, 0.0, 40.0]],
        rtol=0,
        atol=1e-15,
    )
    lo = np.array([[-0.02, -0.2, 20.0]] * 2)
    hi = np.array([[0.02, 0.2, 30.0]] * 2)
    y = np.array([[0.0, 0.1, 35.0], [0.0, 0.1, 25.0]])
    paper = np.array([[0.01, -0.1, 22.0], [-0.01, 0.15, 28.0]])
    lateral = _corrector(inv, v, RobustConfig(nominal="paper_lateral"))
    np.testing.assert_array_equal(
        lateral.candidates(_set(lo, hi), y, v, v, nominal=paper).nominal,
        [[0.01, -0.1, 30.0], [-0.01, 0.15, 25.0]],
    )


def test_a_paper_observation_given_as_integers_still_reports_the_lattice_state() -> None:
    """``nominal="paper"`` with the paper's observation as a list of integers (inside the
    set): every candidate gets the same command, so the first lattice state's is taken, and
    ``y_hat`` reports that lattice state, ``(theta, d_L) = (-0.04, 0.2)``, not its integer
    truncation. Kills the paper's observation read without ``dtype=float64``."""
    inv = load_invariant_set()
    v = np.array([15.0])
    corr = _corrector(inv, v, RobustConfig(lattice=2, nominal="paper"))
    lo, hi = np.array([[-0.04, 0.2, 40.0]]), np.array([[0.04, 1.0, 60.0]])
    cands = corr.candidates(_set(lo, hi), 0.5 * (lo + hi), v, v, nominal=[[0, 1, 50]])  # type: ignore[arg-type]
    np.testing.assert_array_equal(cands.nominal, [[0.0, 1.0, 50.0]])
    u = np.tile([0.1, 0.0, 0.02], (corr.n_candidates, 1, 1))
    choice = corr.decide(cands, cands.observations, u, v, v)
    np.testing.assert_array_equal(choice.y_hat, [[-0.04, 0.2, 50.0]])
