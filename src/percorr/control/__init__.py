"""Controllers of the case study: lateral laws, speed PID, RSS and their combinations C1-C3.

``C1`` = pure pursuit, ``C2`` = Stanley, ``C3`` = a kinematic (geometric) law, each with the same
PID speed control and RSS safe-distance braking. Controllers see only the observation
``y = (theta, d_L, d_F)`` and the ego speed. numpy only.
"""

from percorr.control.controllers import (
    CONTROLLERS,
    BatchController,
    Controller,
    ControllerMemory,
    ControllerParams,
    LaneKeepingController,
    make_batch_controller,
    make_controller,
    select_memory,
)
from percorr.control.lateral import (
    CurvatureEstimatorParams,
    KinematicParams,
    LateralLaw,
    PurePursuitParams,
    StanleyParams,
    add_curvature,
    estimate_lane_curvature,
    kinematic_steering,
    lookahead_distance,
    pure_pursuit,
    stanley,
    steer_from_delta,
)
from percorr.control.longitudinal import (
    LeadEstimate,
    LeadEstimatorParams,
    PIDParams,
    PIDStep,
    RSSParams,
    estimate_lead_speed,
    pedals_from_acceleration,
    pid_step,
    rss_braking,
    rss_max_speed,
    rss_min_gap,
)

__all__ = [
    "CONTROLLERS",
    "BatchController",
    "Controller",
    "ControllerMemory",
    "ControllerParams",
    "CurvatureEstimatorParams",
    "KinematicParams",
    "LaneKeepingController",
    "LateralLaw",
    "LeadEstimate",
    "LeadEstimatorParams",
    "PIDParams",
    "PIDStep",
    "PurePursuitParams",
    "RSSParams",
    "StanleyParams",
    "add_curvature",
    "estimate_lane_curvature",
    "estimate_lead_speed",
    "kinematic_steering",
    "lookahead_distance",
    "make_batch_controller",
    "make_controller",
    "pedals_from_acceleration",
    "pid_step",
    "pure_pursuit",
    "rss_braking",
    "rss_max_speed",
    "rss_min_gap",
    "select_memory",
    "stanley",
    "steer_from_delta",
]
