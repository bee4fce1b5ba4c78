"""The invariant set ``R`` of the ACC closed loop under the perfect observer ``h*``.

``R`` is computed by simulation-based reachability on grids, stored as plain arrays, and checked
by stepping the world. It is one set for the three controllers C1-C3 (the worst case over them
is taken at every step).

Shape of R, and the columns it reads
------------------------------------
``R = R_lat x R_long``; ``p_E`` and ``p_F`` are free. :meth:`GridInvariantSet.contains` reads
the columns ``v_E, v_F, theta, d_L, d_F`` of ``(N, 7)`` states and nothing else:

* ``R_lat = {(d_L, theta): V_lat(d_L, theta) <= d_lim}``. ``V_lat`` is the worst future value
  of ``max(|d_L|, |theta| d_lim / theta_lim)``, so from a state of ``R_lat`` the offset stays
  within ``d_lim = 1.70 m`` (< L/2) and the heading within ``theta_lim = 0.4 rad`` whatever the
  speed, curvature, pedals and controller do. ``V_lat`` is a ``(d_L, theta)`` table read
  bilinearly.
* ``R_long = {0 <= v_E <= 24, 0 <= v_F <= 30 m/s, d_F - W >= g(v_E, v_F)}``. The required bumper
  gap ``g`` is a ``(v_E, v_F)`` table read bilinearly; from a state of ``R_long`` the bumper gap
  stays ``>= min_gap = 0.5 m`` for any lead braking at up to 8 m/s^2.

The one-step map F
------------------
A row of ``x`` does not fix everything its next state depends on. ``F`` completes it the same way
every time (:func:`consistent_start`):

* chassis: the steady turn of the road-wheel angle ``delta`` the controller commands at ``x``
  (kinematic single-track values: side-slip ``atan(l_r tan(delta) / l)``, yaw rate
  ``v cos(beta) tan(delta) / l``), as if the car had been steering that way;
* controller memory consistent with the state: curvature estimate = the lane's curvature at
  ``p_E``, with the previous heading and steering chosen so that the estimator's next value is
  that curvature again; lead-speed estimate = ``v_F`` (a lead tracked for several steps, the
  previous ``d_F`` one step of relative motion back); previous speed = ``v_E``;
* bounded disturbances: the PID integral in ``[-I_max, I_max]`` (the controller's own clamp),
  the lead's acceleration in ``[-8, 3.5] m/s^2`` (RSS's ``a_brake_max`` and ``a_accel``) with its
  speed in ``[0, v_F_max]``, the lane curvature in ``[-1/150, 1/150] 1/m`` (T1-T3) and, for the
  lateral part, any ego speed in ``[0.5, 24] m/s`` and full brake or full throttle.

Lateral part: robust dynamic programming
----------------------------------------
Every node of the ``(d_L, theta)`` grid is stepped once through the world for every sampled
disturbance (controller x curvature x speed x pedal extreme): its sampled one-step reach set.
``V_lat`` is the least fixed point of ``V(n) = max(phi(n), max_w V(F_w(n)))`` with ``V`` read
bilinearly between nodes (a semi-Lagrangian Hamilton-Jacobi / viability-kernel iteration;
images off the grid count as unsafe). At the nodes ``{V <= d_lim}`` is invariant by construction
(to the iteration's tolerance); between nodes the bilinear reading is what the checks measure.
The interpolation's numerical diffusion can only raise ``V``: ``R_lat`` errs on the small side.

Longitudinal part: DryVR-style traces, closed under one step
------------------------------------------------------------
For each ``(v_E, v_F)`` node, traces of ``F`` (memory completed at every step) are simulated
from a ladder of start gaps under the extreme disturbance: the lead brakes at 8 m/s^2 to a stop,
the PID integral sits at ``+I_max`` (most throttle, least brake) and the ego's station advances
1.2 % faster than its travel (the largest effect of ``|d_L| <= L/2`` on a 150 m radius). A trace
counts if its gap stays ``>= min_gap`` and it ends with the lead at rest and an ego that full
braking stops ``min_gap`` short of it. ``g`` is the smallest start gap above which every ladder
gap counts, refined by bisection (12.5 mm). The other disturbances are covered by monotonicity:
a faster lead, more gap, a slower ego and a smaller integral each leave the ego better off (the
checks draw them at random). A trace from a node passes between nodes, where the bilinear table
can lie above it (the boundary has a kink near ``v_E = v_F``); the table is therefore closed
under one step: each node is raised until its one-step image under the extreme disturbance lies
in the interpolated set, keeping ``g`` non-decreasing in ``v_E`` and non-increasing in ``v_F``.

Why not the union of a DryVR reach tube
---------------------------------------
A reach tube's boxes over-approximate the states reached by traces from an initial set; a point
of a box that no trace visits has no guarantee, and in ``(d_L, theta)`` no axis-aligned box (nor
union of them) is invariant: ``d_L`` grows by ``v sin(theta) dt`` on a box's outer ``d_L`` face
wherever ``theta`` points outward. The level sets used here have no such faces.

What the checks show, and what they do not
------------------------------------------
:func:`check_one_step` samples fresh states uniformly in ``R`` (gap up to 100 m), draws the
track, station, lead acceleration and PID integral at random, steps the world once per
controller and reports the share of next states in ``R`` and in ``R`` grown by ``slack = 0.02 m``
(of lateral value and of gap: the documented tolerance); ``near=`` samples the edge of ``R`` and
``extreme=True`` applies the extreme disturbance, as stress tests. :func:`check_closed_loop`
runs the real closed loop (memory and chassis evolving, not completed) from states in ``R``;
:func:`check_scenarios` runs the 54 grid scenarios. The guarantee is statistical, in DryVR's
sense: it covers the sampled disturbances and the interpolation between samples. Leads braking
harder than 8 m/s^2, set speeds other than the controllers' 20 m/s and other tracks than the
150 m radius family are outside what ``R`` was computed for.
"""

from __future__ import annotations

from percorr.experiment.invariant_set.build import build_invariant_set
from percorr.experiment.invariant_set.checks import (
    InvarianceReport,
    check_closed_loop,
    check_one_step,
    check_scenarios,
    sample_in_set,
)
from percorr.experiment.invariant_set.compute import InvariantResult, compute_invariant_set
from percorr.experiment.invariant_set.config import InvariantConfig
from percorr.experiment.invariant_set.config import Progress as Progress  # type alias
from percorr.experiment.invariant_set.plots import boundary_traces, plot_invariant_set
from percorr.experiment.invariant_set.required_gap import f_traces
from percorr.experiment.invariant_set.stepper import Pedals as Pedals  # type alias
from percorr.experiment.invariant_set.stepper import (
    StartState,
    WorldStepper,
    consistent_start,
    one_step,
)
from percorr.runtime.invariant import (
    DEFAULT_INVARIANT_PATH,
    FORMAT_VERSION,
    GridInvariantSet,
    load_invariant_set,
    save_invariant_set,
)

__all__ = [
    "DEFAULT_INVARIANT_PATH",
    "FORMAT_VERSION",
    "GridInvariantSet",
    "InvarianceReport",
    "InvariantConfig",
    "InvariantResult",
    "StartState",
    "WorldStepper",
    "boundary_traces",
    "build_invariant_set",
    "check_closed_loop",
    "check_one_step",
    "check_scenarios",
    "compute_invariant_set",
    "consistent_start",
    "f_traces",
    "load_invariant_set",
    "one_step",
    "plot_invariant_set",
    "sample_in_set",
    "save_invariant_set",
]
