"""The one-step guarantees of the robust corrector and of the shipped R, as properties.

Each test names, in its docstring, the mutants of the code that it fails on; the mutation score
of the modules that carry these guarantees is in benchmarks/mutation.md.

* robust: on sets near R's lateral edge and near its gap edge, every lattice state of the set
  that lies in R_lat, with the set's worst gap, is stepped with the control the corrector chose,
  the lead braking at R's bound and the lane curving at +-kappa_max: first with the runtime's
  own model (chassis displacement and :func:`lane_step`), then through the world itself (the
  car placed on the arcs of T1 and T2). On every step that is not flagged, every image is in R.
* the shipped R: states sampled on its lateral edge, on its gap edge and at the extreme speeds
  of its speed box stay in R (grown by the documented 0.02 m) after one world step under every
  controller, track and the extreme lead braking.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from percorr.contracts import SampleSet
from percorr.control import make_batch_controller, make_controller
from percorr.errors import ConfigError
from percorr.experiment.invariant_set import WorldStepper, consistent_start, sample_in_set
from percorr.experiment.loops import RobustController, RobustStep
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.motion import ChassisTracker, MotionBounds, lane_step
from percorr.runtime.robust import RobustChoice, RobustConfig, RobustCorrector
from percorr.sim.track import builtin_track
from percorr.sim.vehicle import Chassis
from percorr.types import (
    BRAKE,
    D_F,
    D_L,
    NO_LEAD_DISTANCE,
    P_E,
    P_F,
    SENSOR_RANGE,
    STATE_DIM,
    STEER,
    THETA,
    THROTTLE,
    V_E,
    V_F,
    FloatArray,
)

R = load_invariant_set()
BOUNDS = MotionBounds()
COLS = [THETA, D_L, D_F]
NAMES = ("theta", "d_L", "d_F")
W = R.vehicle_length
ARC_STATION = 220.0  # [m] inside the 150 m-radius arcs of T1 (left) and T2 (right)
_STEPPER = WorldStepper()  # its worlds are built once for the module
T3 = builtin_track("T3")


# ---------------------------------------------------------------------------------------------
# the robust corrector
# ---------------------------------------------------------------------------------------------
class _Step:
    """One robust step on B sets: the sets, the speeds, the chassis and the choice."""

    def __init__(self, seed: int, n: int, lattice: int = 5, jolt: float = 0.0) -> None:
        rng = make_rng(seed)
        half = n // 2
        x = np.concatenate(
            [
                sample_in_set(R, half, rng, near="lateral", shell=0.03),
                sample_in_set(R, n - half, rng, near="gap", shell=0.3),
            ]
        )
        # a tenth of the rows at the speed box's corners, on the gap edge
        k = n // 10
        corner = rng.integers(0, 4, size=k)
        x[:k, V_E] = np.where(corner % 2 == 0, 23.9, 0.3)
        x[:k, V_F] = np.where(corner < 2, 0.0, 29.9)
        x[:k, D_F] = W + R.required_gap(x[:k, V_E], x[:k, V_F]) + rng.uniform(0.0, 0.3, k)
        # sets a few lattice cells wide: narrow at the lateral edge (wider ones cannot be kept
        # whole and are flagged), up to 6 m of gap
        width = rng.uniform([0.0, 0.0, 0.0], [0.05, 0.4, 6.0], size=(n, 3))
        width[:half, :2] *= rng.uniform(0.0, 0.4, size=(half, 1))
        share = rng.uniform(0.0, 1.0, size=(n, 3))  # where x sits inside its box
        lo = x[:, COLS] - share * width
        hi = lo + width
        y = lo + rng.uniform(0.0, 1.0, size=(n, 3)) * width  # h's reading, inside the set
        y[:, 2] = np.where(y[:, 2] > SENSOR_RANGE, NO_LEAD_DISTANCE, y[:, 2])
        self.v_e, self.v_f = x[:, V_E], x[:, V_F]
        names = [("C1", "C2", "C3")[i % 3] for i in range(n)]
        # the chassis of a car whose controller has been steering for x: the steady turn of the
        # command at x (as R's computation completes a state), with a PID integral anywhere
        self.tracker = ChassisTracker(Chassis())
        self.tracker.state = np.zeros((n, 6))
        x[:, P_E] = 50.0  # on T3's straight
        i_max = make_controller("C1").params.pid.integral_limit
        for c in ("C1", "C2", "C3"):
            rows = np.flatnonzero(np.array(names) == c)
            start = consistent_start(x[rows], c, T3, rng.uniform(-i_max, i_max, rows.size))
            self.tracker.state[rows, 3:] = start.ego[:, 3:]
        # ... off by up to `jolt` [rad/s] of yaw rate (a car whose last command was another)
        self.tracker.state[:, 5] += rng.uniform(-jolt, jolt, size=n)
        self.config = RobustConfig(lattice=lattice)
        self.corrector = RobustCorrector(R, self.tracker, self.config)
        self.ctrl = RobustController(make_batch_controller(names), self.corrector, RobustStep())
        samples = np.repeat(0.5 * (lo + hi)[:, None, :], 3, axis=1)
        self.pset = SampleSet(samples, lo, hi, NAMES, np.ones(3), 0.0, True)
        self.y = y
        seen = y[:, 2] < SENSOR_RANGE
        # a controller that has tracked the lead for a while: its estimate is the lead's speed
        self.memory = dataclasses.replace(
            self.ctrl.init_memory(n, 20.0),
            lead_speed=np.where(seen, self.v_f, self.v_e),
            lead_age=np.where(seen, 5, 0),
            steps=np.full(n, 5),
            prev_d_f=np.where(seen, y[:, 2] - (self.v_f - self.v_e) * self.tracker.dt, 0.0),
            prev_speed=self.v_e,
        )

    def run(self) -> tuple[FloatArray, RobustChoice]:
        shared = self.ctrl.shared
        shared.candidates = self.corrector.candidates(self.pset, self.y, self.v_e, self.v_f)
        shared.lead_speed = self.v_f
        u, _ = self.ctrl.act(self.y, self.v_e, self.memory, self.tracker.dt)
        assert shared.choice is not None
        return u, shared.choice

    def nominal(self) -> FloatArray:
        """The controller's command on the nominal observation (what it would apply alone)."""
        cands = self.ctrl.shared.candidates
        assert cands is not None
        u, _ = self.ctrl.base.act(cands.nominal, self.v_e, self.memory, self.tracker.dt)
        return u


def _model_margins(step: _Step, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(B, G)`` lateral margins of the lattice states' images (worst over +-kappa_max) and
    ``(B,)`` gap margin of the worst-gap state's image, by the runtime's own one-step model with
    the lead braking at ``BOUNDS.lead_brake``; R's own interpolation reads them."""
    cands = step.ctrl.shared.candidates
    assert cands is not None
    dt = step.tracker.dt
    dx, dy, dpsi = step.tracker.displacement(u)
    worst = np.full(cands.theta.shape, np.inf)
    for kappa in (-BOUNDS.kappa_max, BOUNDS.kappa_max):
        th1, d1 = lane_step(cands.theta, cands.d_l, dx[:, None], dy[:, None], dpsi[:, None], kappa)
        lat = R.lateral_level - R.lateral(d1.ravel(), th1.ravel()).reshape(th1.shape)
        worst = np.minimum(worst, lat)
    nxt = step.tracker.model.step(step.tracker.state, u)
    v1 = np.hypot(nxt[:, 3], nxt[:, 4])
    v_f1 = np.maximum(step.v_f - BOUNDS.lead_brake * dt, 0.0)
    advance = (np.abs(dx) + np.abs(dy)) * BOUNDS.station_factor
    gap1 = cands.worst_gap + 0.5 * (step.v_f + v_f1) * dt - advance
    gap = gap1 - W - R.required_gap(v1, v_f1)
    return worst, gap


def _world_margins(step: _Step, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """As :func:`_model_margins`, through the world: every lattice state, at the worst gap, is
    placed on T1's left arc and on T2's right arc with the tracker's chassis and stepped once
    with its row's control; the lead brakes at ``BOUNDS.lead_brake``. Returns the worst lateral
    ``(B, G)`` and gap ``(B, G)`` margins over the two arcs."""
    cands = step.ctrl.shared.candidates
    assert cands is not None
    b, g = cands.theta.shape
    dt = step.tracker.dt
    stepper = _STEPPER
    assert stepper.dt == dt
    lat_w = np.full((b, g), np.inf)
    gap_w = np.full((b, g), np.inf)
    theta, d_l = cands.theta.ravel(), cands.d_l.ravel()
    rows = np.repeat(np.arange(b), g)
    gap0 = cands.worst_gap[rows]
    v_f0 = step.v_f[rows]
    for name in ("T1", "T2"):
        track = builtin_track(name)
        assert abs(float(track.curvature_at(np.array([ARC_STATION]))[0])) == pytest.approx(
            BOUNDS.kappa_max
        )
        world = stepper.world(name, rows.size)
        size = world.batch
        out = np.empty((rows.size, STATE_DIM))
        for lo in range(0, rows.size, size):
            hi = min(rows.size, lo + size)
            idx = np.arange(lo, hi)
            pad = np.concatenate([idx, np.full(size - idx.size, lo, dtype=np.int64)])
            s = np.full(size, ARC_STATION)
            ego = np.empty((size, 6))
            ego[:, 0], ego[:, 1] = track.to_world(s, d_l[pad])
            ego[:, 2] = track.heading_at(s) + theta[pad]
            ego[:, 3:] = step.tracker.state[rows[pad], 3:]
            world.reset(0)
            world.ego = ego
            world.lead_s = s + gap0[pad]
            world.lead_v = v_f0[pad].copy()
            world.step(u[rows[pad]])
            xn = world.x
            v1 = np.maximum(v_f0[pad] - BOUNDS.lead_brake * dt, 0.0)
            lead_s = s + gap0[pad] + 0.5 * (v_f0[pad] + v1) * dt
            xn[:, V_F] = v1
            xn[:, P_F] = lead_s
            xn[:, D_F] = lead_s - xn[:, P_E]
            out[lo:hi] = xn[: hi - lo]
        lat, gap = R.margins(out)
        lat_w = np.minimum(lat_w, lat.reshape(b, g))
        gap_w = np.minimum(gap_w, gap.reshape(b, g))
    return lat_w, gap_w


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_robust_choice_keeps_every_checked_candidate_in_r(seed: int) -> None:
    """One step of the robust corrector near R's edges: the chosen control keeps every lattice
    state of the set that is in R_lat, and the set's worst gap, in R for both extreme lane
    curvatures and the lead braking at R's bound (exactly, by the runtime's model; within
    ``MotionBounds.slack`` through the world), unless the step is flagged.

    Kills: ``v_f1 = v_f`` in ``RobustCorrector._gap_feasible`` (the lead's braking ignored in
    the worst-gap step) and the lateral check at zero curvature only in ``_lateral_margins``
    (``for kappa in (0.0,)`` or ``(-kap, -kap)``, ``(kap, kap)``); also any mutant of the
    feasibility comparisons (``>=`` to ``>``/``<``), of the pedal preference or of the
    steering pick that lets an infeasible command through.
    """
    step = _Step(seed, 300, jolt=0.8)
    u, choice = step.run()
    cands = step.ctrl.shared.candidates
    assert cands is not None
    lat_ok = ~choice.safe_lateral
    # the guarantee's premise is a step with no flag; a row flagged only laterally still gets
    # pedals checked for the worst gap, but with the nominal steering, not the max-min one
    unflagged = ~choice.safe_action
    lat, gap = _model_margins(step, u)
    checked = cands.in_lat & lat_ok[:, None]
    assert checked.sum() > 0.7 * checked.size
    assert np.all(lat[checked] >= 0.0), float(lat[checked].min())
    assert np.all(gap[unflagged] >= 0.0), float(gap[unflagged].min())

    lat_w, gap_w = _world_margins(step, u)
    slack = BOUNDS.slack
    assert np.all(lat_w[checked] >= -slack), float(lat_w[checked].min())
    long_checked = cands.in_lat & unflagged[:, None]
    assert np.all(gap_w[long_checked] >= -slack), float(gap_w[long_checked].min())

    # ... and it was decided where it matters: most rows are not flagged, some are (the nominal
    # and every lattice command fail), and on some the nominal pedals were overruled
    assert 0.0 < choice.safe_lateral.mean() < 0.1 and 0.0 < choice.safe_gap.mean() < 0.25
    u_nom = step.nominal()
    assert np.sum(unflagged & (u[:, BRAKE] > u_nom[:, BRAKE])) >= 5
    assert np.all(u[choice.safe_gap, BRAKE] == 1.0) and np.all(u[choice.safe_gap, THROTTLE] == 0)


def test_robust_flags_exactly_the_rows_that_no_candidate_command_saves() -> None:
    """A flagged row is one where no candidate command is feasible: on the rows flagged
    laterally, the nominal command and every lattice command leave R_lat for some lattice state
    at some curvature (by the runtime's model), and on the rows flagged for the gap, full brake
    does not keep the worst gap (or the worst gap is not in the set).

    Kills: a flag raised too eagerly (``any_feasible`` negated, ``margin >= 0`` to ``> 0``
    where a margin is exactly 0 is unlikely, so mainly the negations) and the safe pedals
    replaced by anything but full brake.
    """
    step = _Step(21, 300, lattice=3, jolt=1.2)
    u, choice = step.run()
    cands = step.ctrl.shared.candidates
    assert cands is not None
    assert choice.safe_lateral.any() or choice.safe_gap.any()
    # full brake on the rows flagged for the gap
    brake = np.zeros_like(u)
    brake[:, BRAKE] = 1.0
    brake[:, STEER] = step.nominal()[:, STEER]  # the pedals are checked with the nominal steer
    _, gap_brake = _model_margins(step, brake)
    flagged_gap = choice.safe_gap
    assert np.all((gap_brake[flagged_gap] < 0.0) | ~cands.gap_ok[flagged_gap])
    # the flagged lateral rows: the chosen (max-min) command leaves R_lat for some lattice state
    lat, _ = _model_margins(step, u)
    worst = np.where(cands.in_lat, lat, np.inf).min(axis=1)
    assert np.all(worst[choice.safe_lateral] < 0.0)
    assert np.all(worst[~choice.safe_lateral] >= 0.0)


_finite = {"allow_nan": False, "allow_infinity": False}


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    centre=st.tuples(
        st.floats(-0.3, 0.3, **_finite),
        st.floats(-1.6, 1.6, **_finite),
        st.floats(5, 150, **_finite),
    ),
    width=st.tuples(
        st.floats(0.0, 0.2, **_finite),
        st.floats(0.0, 1.5, **_finite),
        st.floats(-1.0, 40, **_finite),
    ),
    y=st.tuples(
        st.floats(-0.5, 0.5, **_finite), st.floats(-2, 2, **_finite), st.floats(0, 1000, **_finite)
    ),
    v_e=st.floats(0.0, 24.0, **_finite),
    v_f=st.floats(0.0, 30.0, **_finite),
    lattice=st.integers(2, 6),
)
def test_robust_candidates_are_the_lattice_the_nominal_and_the_worst_gap(
    centre, width, y, v_e, v_f, lattice
) -> None:
    """The candidates of a step: the ``lattice x lattice`` grid over the box's lateral face
    (its corners included), those in R_lat flagged by R's own reading, the nominal observation
    (h's projected onto the box, encoded as h* reports it) and the worst gap (the box's smallest
    gap inside R_long, found only if it lies in the box, which must not be empty).

    Kills: mutants of ``RobustCorrector.candidates`` and ``_lateral_value`` (the lattice, its
    order, the R_lat test, the worst gap, ``gap_ok``, the range encoding, the empty box)."""
    lo = np.array([centre]) - 0.5 * np.abs(np.array([width]))
    hi = lo + np.array([width])  # a negative d_F width: an empty box
    tracker = ChassisTracker(Chassis())
    tracker.reset(np.array([v_e]))
    corr = RobustCorrector(R, tracker, RobustConfig(lattice=lattice))
    pset = SampleSet(np.repeat(lo[:, None], 2, axis=1), lo, hi, NAMES, np.ones(3), 0.0, True)
    yy = np.array([y])
    c = corr.candidates(pset, yy, np.array([v_e]), np.array([v_f]))
    g = lattice * lattice
    empty = bool(np.any(lo > hi))
    top = lo[0] if empty else hi[0]  # an empty box collapses onto its lower corner
    assert c.observations.shape == (g + 2, 1, 3) == (corr.n_candidates, 1, 3)
    assert corr.nominal_index == g
    th, dl = c.theta[0], c.d_l[0]
    assert th.shape == dl.shape == (g,)
    t = np.linspace(0.0, 1.0, lattice)
    np.testing.assert_allclose(np.unique(th), np.unique(lo[0, 0] + t * (top[0] - lo[0, 0])))
    np.testing.assert_allclose(np.unique(dl), np.unique(lo[0, 1] + t * (top[1] - lo[0, 1])))
    assert len({(a, b) for a, b in zip(th, dl, strict=True)}) == len(set(th)) * len(set(dl))
    np.testing.assert_array_equal(c.in_lat[0], R.lateral(dl, th) <= R.lateral_level)
    need = W + R.required_gap(np.array([v_e]), np.array([v_f]))[0]
    worst = max(lo[0, 2], need)
    assert c.worst_gap[0] == pytest.approx(worst)
    assert bool(c.gap_ok[0]) == (worst <= top[2] and not empty)
    nominal = np.clip(yy[0], lo[0], top)
    if nominal[2] > SENSOR_RANGE:
        nominal[2] = NO_LEAD_DISTANCE
    np.testing.assert_allclose(c.nominal[0], nominal)
    obs = c.observations[:, 0]
    np.testing.assert_allclose(obs[:g, 0], th)
    np.testing.assert_allclose(obs[:g, 1], dl)
    np.testing.assert_allclose(obs[: g + 1, 2], nominal[2])
    np.testing.assert_allclose(obs[g], nominal)
    last = nominal.copy()
    if c.gap_ok[0]:
        last[2] = worst if worst <= SENSOR_RANGE else NO_LEAD_DISTANCE
    np.testing.assert_allclose(obs[g + 1], last)


# ---------------------------------------------------------------------------------------------
# the shipped R
# ---------------------------------------------------------------------------------------------
def _edge_states(n: int, seed: int) -> FloatArray:
    """``(n, 7)`` states of R on its edges: a third within 2 cm of the lateral edge, a third
    within 5 cm of the gap edge, a third at the corners of the speed box (``v_E`` 0 or 24,
    ``v_F`` 0 or 30 m/s) within 5 cm of the gap edge."""
    rng = make_rng(seed)
    k = n // 3
    lat = sample_in_set(R, k, rng, near="lateral", shell=0.02)
    gap = sample_in_set(R, k, rng, near="gap", shell=0.05)
    ext = sample_in_set(R, n - 2 * k, rng, near="lateral", shell=0.5)
    corner = rng.integers(0, 4, size=ext.shape[0])
    ext[:, V_E] = np.where(corner % 2 == 0, R.v_e_axis[-1], 0.0)
    ext[:, V_F] = np.where(corner < 2, 0.0, R.v_f_axis[-1])
    ext[:, D_F] = W + R.required_gap(ext[:, V_E], ext[:, V_F]) + rng.uniform(0, 0.05, len(ext))
    x = np.concatenate([lat, gap, ext])
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    return x


def test_shipped_r_is_one_step_invariant_on_its_edges() -> None:
    """States on the edges of the shipped R (lateral, gap and the speed box's corners) stay in
    R grown by the checks' documented 0.02 m after one world step, for C1-C3 on T1-T3 (random
    stations), the lead braking at 8 m/s^2 and the PID integral at either clamp.

    Kills: any mutant of ``GridInvariantSet`` (``margins``, ``required_gap``, ``lateral``,
    ``contains``) or of the checks' sampler (``sample_in_set``: the shell, the gap redraw) that
    moves R's boundary or the sampled states off it by more than the slack; and a shipped R
    that is no longer invariant.
    """
    x = _edge_states(1500, seed=2024)
    lat0, gap0 = R.margins(x)
    assert np.all((lat0 >= 0.0) & (gap0 >= 0.0))  # all start in R
    assert np.mean(lat0 <= 0.02) > 0.3 and np.mean(gap0 <= 0.05) > 0.6  # ... on its edges
    rng = make_rng(7)
    stepper = _STEPPER
    i_max = make_controller("C1").params.pid.integral_limit
    tracks = ("T1", "T2", "T3")
    track_idx = rng.integers(0, 3, size=x.shape[0])
    x[:, P_E] = rng.uniform(0.0, 440.0, size=x.shape[0])
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    integral = np.where(rng.random(x.shape[0]) < 0.5, i_max, -i_max)
    worst_lat, worst_gap = np.inf, np.inf
    for c in ("C1", "C2", "C3"):
        for ti, t in enumerate(tracks):
            rows = np.flatnonzero(track_idx == ti)
            xn = stepper.step(
                x[rows], c, t, lead_accel=-8.0, integral=integral[rows], v_f_max=R.v_f_axis[-1]
            )
            lat, gap = R.margins(xn)
            worst_lat = min(worst_lat, float(lat.min()))
            worst_gap = min(worst_gap, float(gap.min()))
            assert np.all(R.contains(xn, slack=0.02)), (c, t, float(lat.min()), float(gap.min()))
    # the edge is really tested: some next states come within a few cm of leaving
    assert worst_gap < 0.05 and worst_lat < 0.05


# ---------------------------------------------------------------------------------------------
# the robust choice on hand-built answers of the controller
# ---------------------------------------------------------------------------------------------
def _decide_case() -> tuple[RobustCorrector, object, FloatArray, FloatArray, FloatArray]:
    """Three scenes at 20 m/s behind a 15 m/s lead, lattice 2 (K = 6 candidates):

    0. a centred box whose smallest gap is 1 m above R's edge: the nominal full throttle
       leaves R_long there, the controller's 0.3 brake on the worst gap keeps it;
    1. a box near the left edge (``d_L`` 1.6-1.65 m) far behind the lead: the nominal steer
       -0.3 leaves R_lat, of the lattice's steers -1, -0.1, 0.1, 0.3 the feasible one closest to
       it is -0.1;
    2. the same lateral box whose gaps all lie below R's edge, every steer -1: nothing is
       feasible, both flags.
    """
    v = np.array([20.0, 20.0, 20.0]), np.array([15.0, 15.0, 15.0])
    need = W + R.required_gap(*v)
    tracker = ChassisTracker(Chassis())
    tracker.reset(v[0])
    corr = RobustCorrector(R, tracker, RobustConfig(lattice=2))
    lo = np.array([[-0.01, -0.1, need[0] + 1.0], [-0.01, 1.6, need[1] + 5], [-0.01, 1.6, 10.0]])
    hi = np.array([[0.01, 0.1, need[0] + 20], [0.01, 1.65, need[1] + 30], [0.01, 1.65, 11.0]])
    assert hi[2, 2] < need[2]
    pset = SampleSet(np.repeat(lo[:, None], 2, axis=1), lo, hi, NAMES, np.ones(3), 0.0, True)
    cands = corr.candidates(pset, 0.5 * (lo + hi), *v)
    u = np.zeros((6, 3, 3))
    u[:, 0] = [1.0, 0.0, 0.2]
    u[:4, 0, STEER] = [0.2, 0.1, -0.2, 0.3]
    u[4, 0, STEER] = 0.05
    u[5, 0] = [0.0, 0.3, 0.0]
    u[:, 1] = [0.2, 0.0, 0.0]
    u[:4, 1, STEER] = [-1.0, -0.1, 0.1, 0.3]
    u[4, 1, STEER] = -0.3
    u[:, 2] = [0.0, 0.0, -1.0]
    return corr, cands, u, *v


def test_robust_decide_prefers_nominal_then_worst_gap_pedals_and_the_nearest_feasible_steer():
    """The pick on known answers: the worst gap's pedals where the nominal ones fail (and its
    gap in ``y_hat``), the nominal steer where it is feasible, else the feasible lattice steer
    nearest to it (and that lattice state in ``y_hat``), full brake and a max-min steer when
    nothing is feasible.

    Kills: the worst-gap pedals read from another row (``u_all[k - 2]``, the nominal's again:
    a mutant the one-step property cannot see, as full brake then keeps R), the pedal order or
    the fallback index changed, ``argmin`` of the distance to ``argmax``, the distance not
    taken to the nominal steer, the flags negated, ``y_hat`` taken from the wrong candidate.
    """
    corr, cands, u, v_e, v_f = _decide_case()
    k, b = corr.n_candidates, 3
    # the premises of the three scenes, by the corrector's own one-step checks
    pedals = np.stack([u[4, :, :2], u[5, :, :2], np.tile([0.0, 1.0], (b, 1))], axis=1)
    ped_ok = corr._gap_feasible(pedals, u[4, :, STEER], cands.worst_gap, v_f, 0.05)
    np.testing.assert_array_equal(ped_ok[:2], [[False, True, True], [True, True, True]])
    np.testing.assert_array_equal(cands.gap_ok, [True, True, False])
    steers = np.concatenate([u[:4, :, STEER].T, u[4, :, STEER, None]], axis=1)
    chosen = np.array([[0.0, 0.3], [0.2, 0.0], [0.0, 1.0]])
    margin = corr._lateral_margins(steers, chosen, cands.theta, cands.d_l, cands.in_lat)
    np.testing.assert_array_equal(margin[0] >= 0, [True] * 5)
    np.testing.assert_array_equal(margin[1] >= 0, [False, True, True, True, False])
    assert np.all(margin[2] < 0)

    choice = corr.decide(cands, cands.observations, u, v_e, v_f)
    np.testing.assert_array_equal(
        choice.controls, [[0.0, 0.3, 0.05], [0.2, 0.0, -0.1], [0.0, 1.0, -1.0]]
    )
    np.testing.assert_array_equal(choice.safe_lateral, [False, False, True])
    np.testing.assert_array_equal(choice.safe_gap, [False, False, True])
    np.testing.assert_array_equal(choice.safe_action, [False, False, True])
    y_nom = cands.nominal
    np.testing.assert_array_equal(choice.y_hat[0], [*y_nom[0, :2], cands.worst_gap[0]])
    np.testing.assert_array_equal(
        choice.y_hat[1], [cands.theta[1, 1], cands.d_l[1, 1], y_nom[1, 2]]
    )
    assert tuple(choice.y_hat[1, :2]) == (-0.01, 1.65)  # the lattice's second state
    np.testing.assert_array_equal(choice.y_hat[2, 2], y_nom[2, 2])
    assert choice.y_hat.shape == (b, 3) and k == 6


@pytest.mark.parametrize("which", ["controls", "observations"])
def test_robust_decide_refuses_answers_of_the_wrong_shape(which: str) -> None:
    """Kills: the shape check's ``or`` made ``and`` (either array alone is checked) and the
    message's text or shapes changed."""
    corr, cands, u, v_e, v_f = _decide_case()
    obs = cands.observations
    if which == "controls":
        u = u[:5]
    else:
        obs = obs[:, :, :2]
    with pytest.raises(ConfigError) as info:
        corr.decide(cands, obs, u, v_e, v_f)
    got = (5, 3, 3) if which == "controls" else (6, 3, 3)
    seen = (6, 3, 3) if which == "controls" else (6, 3, 2)
    assert str(info.value) == f"controls and observations must be (6, B, 3), got {got} and {seen}"
