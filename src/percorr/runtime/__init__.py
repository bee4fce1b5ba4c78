"""What runs between a perception module and a controller: the part of percorr a user deploys.

numpy only (no simulator, no perception, no torch, no matplotlib); the car's motion model and
its controller reach it through small protocols (:class:`ChassisModel`, the controller calls of
:class:`RobustCorrector`) that the user, or percorr's own world, supplies.

* the risk ``J`` and ``C_J``: :class:`RiskFunction`, :class:`RuntimeCorrector` (the paper's),
  :class:`ValueCorrector` (``value`` and ``channelwise``, a risk read off ``R``);
* :class:`RobustCorrector`: a control that keeps every candidate of the set in ``R``;
* :class:`ConsistencyMonitor` and :class:`FallbackPolicy`: the sets checked against the car's
  own motion, and what the controller is told when they disagree;
* :class:`LaneFilter`: a Kalman filter over h's lane outputs;
* :class:`EnvironmentMonitor`: the weather inferred online from h's outputs, with the out-of-E'
  flag;
* invariant sets (:class:`BoxInvariantSet`, :class:`GridInvariantSet` and its file format);
* :class:`CorrectionPipeline`: contract, monitor and corrector driven step by step;
* :class:`SystemSpec`: a system's state layout and constants (lane width, vehicle length, sensor
  range, "no lead" code); :data:`ACC` is percorr's own, the default wherever one is assumed.
"""

from percorr.runtime.corrector import Correction, RuntimeCorrector, correct
from percorr.runtime.environment import EnvironmentMonitor
from percorr.runtime.invariant import (
    BoxInvariantSet,
    GridInvariantSet,
    InvariantSet,
    check_invariant_set,
    load_invariant_set,
    save_invariant_set,
)
from percorr.runtime.lane_filter import LaneFilter, LaneFilterConfig
from percorr.runtime.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
    MonitoredContract,
)
from percorr.runtime.motion import ChassisModel, ChassisTracker, MotionBounds, propagate_box
from percorr.runtime.pipeline import AccContext, CorrectionPipeline, PipelineStep
from percorr.runtime.risk import PAPER_RISK_WEIGHTS, RiskFunction
from percorr.runtime.robust import RobustCandidates, RobustChoice, RobustConfig, RobustCorrector
from percorr.runtime.system import ACC, SYSTEM_PRESETS, SystemSpec
from percorr.runtime.value import ValueCorrector, ValueRisk

__all__ = [
    "ACC",
    "PAPER_RISK_WEIGHTS",
    "SYSTEM_PRESETS",
    "AccContext",
    "BoxInvariantSet",
    "ChassisModel",
    "ChassisTracker",
    "ConsistencyMonitor",
    "Correction",
    "CorrectionPipeline",
    "EnvironmentMonitor",
    "FallbackPolicy",
    "GridInvariantSet",
    "InvariantSet",
    "LaneFilter",
    "LaneFilterConfig",
    "MonitorConfig",
    "MonitoredContract",
    "MotionBounds",
    "PipelineStep",
    "RiskFunction",
    "RobustCandidates",
    "RobustChoice",
    "RobustConfig",
    "RobustCorrector",
    "RuntimeCorrector",
    "SystemSpec",
    "ValueCorrector",
    "ValueRisk",
    "check_invariant_set",
    "correct",
    "load_invariant_set",
    "propagate_box",
    "save_invariant_set",
]
