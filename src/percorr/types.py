"""Shared value conventions: state and observation layouts, units and sign conventions.

Sign conventions (ISO 8855, as in most vehicle-dynamics texts):

* World frame: x east, y north, yaw counter-clockwise from +x [rad].
* Lane frame: station ``s`` along the lane centre [m]; lateral offset ``d`` positive to the
  *left* of the centre [m]; relative heading ``theta = yaw - lane_heading`` positive when the car
  points left of the lane direction [rad], wrapped to (-pi, pi].
* Controls follow CARLA: throttle in [0, 1], brake in [0, 1], steer in [-1, 1] where **negative
  steer turns left** and the road-wheel angle is ``-steer * max_steer``.

Ground-truth state ``x`` (the paper's seven variables), one row per scene, ``(B, 7) float64``:

====  =======  ===========================================================  ======
col   name     meaning                                                      unit
====  =======  ===========================================================  ======
0     p_E      ego station along the lane centre                            m
1     p_F      lead station along the lane centre                           m
2     v_E      ego speed                                                    m/s
3     v_F      lead speed                                                   m/s
4     theta    ego heading relative to the lane                             rad
5     d_L      ego lateral offset from the lane centre (left positive)      m
6     d_F      lead minus ego station, centre to centre along the lane      m
====  =======  ===========================================================  ======

Observation ``y = (theta, d_L, d_F)``, ``(B, 3) float64``. When no lead is seen, ``d_F`` is
``NO_LEAD_DISTANCE`` (a finite sentinel far beyond sensor range, so no NaN reaches a controller),
see :func:`lead_seen`.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
UInt8Array = NDArray[np.uint8]

STATE_NAMES: Final = ("p_E", "p_F", "v_E", "v_F", "theta", "d_L", "d_F")
OBS_NAMES: Final = ("theta", "d_L", "d_F")
CONTROL_NAMES: Final = ("throttle", "brake", "steer")

# State column indices.
P_E: Final = 0
P_F: Final = 1
V_E: Final = 2
V_F: Final = 3
THETA: Final = 4
D_L: Final = 5
D_F: Final = 6
STATE_DIM: Final = 7

# Observation column indices.
Y_THETA: Final = 0
Y_D_L: Final = 1
Y_D_F: Final = 2
OBS_DIM: Final = 3
# Observation columns named so hold what h computed about its frame (h's confidence, which
# percorr collect logs beside y), not the observation itself.
CONFIDENCE_PREFIX: Final = "c_"

# Control column indices.
THROTTLE: Final = 0
BRAKE: Final = 1
STEER: Final = 2

LANE_WIDTH: Final = 3.5  # [m]
SENSOR_RANGE: Final = 100.0  # [m] beyond this centre-to-centre gap a lead is "not seen"
NO_LEAD_DISTANCE: Final = 1000.0  # [m] d_F encoding of "no lead seen"
VEHICLE_LENGTH: Final = 4.79  # [m] W: Tesla-Model-3-like length, bumper to bumper (approximate)
MAX_CURVATURE: Final = 1.0 / 150.0  # [1/m] largest |lane curvature| of T1-T3, R's assumption
# [%, %, deg, deg] normalisation of the weather fields in distances between weathers
WEATHER_SCALE: Final = {
    "fog_density": 100.0,
    "precipitation": 100.0,
    "sun_altitude_angle": 90.0,
    "sun_azimuth_angle": 180.0,
}
DT: Final = 0.05  # [s] the world's time step (20 Hz, CARLA's usual fixed delta)


def wrap_to_pi(angle: NDArray[np.floating] | float) -> FloatArray:
    """Wrap angles to (-pi, pi]. Shape preserved, radians in and out."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return np.asarray(wrapped, dtype=np.float64)


def lead_seen(y: FloatArray) -> BoolArray:
    """``(B,) bool``: whether each observation ``(B, 3)`` reports a lead vehicle."""
    return np.asarray(y[..., Y_D_F] < 0.5 * NO_LEAD_DISTANCE)


_H_STAR_COLUMNS: Final = np.array([THETA, D_L, D_F])  # what h* keeps of the state, in order


def observation_from_state(x: FloatArray, sensor_range: float = SENSOR_RANGE) -> FloatArray:
    """The perfect observer's projection ``h*(x)``: ``(B, 7) -> (B, 3)``.

    Drops the stations and speeds, keeps ``(theta, d_L, d_F)``, and encodes a lead farther than
    ``sensor_range`` (centre to centre) as ``NO_LEAD_DISTANCE``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = x[..., _H_STAR_COLUMNS]  # a new array (advanced indexing copies)
    far = x[..., D_F] > sensor_range
    y[..., Y_D_F] = np.where(far, NO_LEAD_DISTANCE, y[..., Y_D_F])
    return y
