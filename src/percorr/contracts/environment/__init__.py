"""Environment inference: the weather's main fields from a window of h's observations.

What is inferred: ``fog_density`` [%], ``precipitation`` [%] and ``sun_altitude_angle`` [deg]
(:data:`ENV_FIELDS`), each with an interval, from the last ``window`` observations
``y = (theta, d_L, d_F)`` of the learned perception h, spaced ``spacing`` seconds apart (D's pair
spacing, 0.3 s). Nothing else is used: no image, no true state.

Why a dedicated estimator rather than the BNN contract's e-outputs. The paper's BNN regresses
``(x, e)`` from one ``y``; a single observation says almost nothing about the weather (a lane
offset of 0.3 m is as likely in clear air as in fog). What the weather changes is *how h
behaves over time*: in dense fog its lane estimate jumps from frame to frame, its detections
flicker, its heading estimate gets noisy. :func:`window_features` measures that on a window, and
a ridge regression maps the features to the three fields. The BNN's e-head can still be read
(:func:`contract_env_samples`, :func:`contract_env_estimate`) and is reported beside it.

Features (:data:`FEATURE_NAMES`, per window of ``K`` observations): the share of "no lead"
readings and of seen/unseen flips; for ``theta`` and ``d_L`` the log of the median, mean and
90th percentile of the absolute second difference (a smooth true motion cancels, h's jitter does
not) and the share of large jumps; the mean ``|theta|`` and ``|d_L|``; for the seen ``d_F`` (capped
at the sensor range) the log median second difference, the share of seen triples, the largest and
the mean distance.

Model and uncertainty (:class:`EnvironmentEstimator`). The fields are normalised by
:data:`ENV_SCALE` (those of :func:`percorr.sim.weather.weather_distance`). The point estimate is
a ridge regression on standardised features. Its errors are measured by **leaving one
environment out** (all windows of one weather): a new weather is the case that matters, and the
windows of one weather are strongly correlated. For each field ``j`` the split-conformal quantile
``q_j`` of the left-out absolute errors at level ``1 - (1 - confidence_level) / 3`` gives the
interval ``ê_j ± q_j`` (clipped to the field's range); by the union bound the box of the three
holds the true ``(fog, rain, sun)`` with probability at least ``confidence_level`` for a new
environment exchangeable with the training ones (marginally over windows). A width that varies
with the features (a regression of the log error) was tried and gave wider boxes at the same
coverage on D, so the widths are constant.

E' and the out-of-E' flag (:class:`EnvironmentRegion`). E' is the **convex hull of the training
environments** in the normalised coordinates ``(fog/100, rain/100, alt/90)``: for D, the hull of
CW01-CW20, the region on which the contract is claimed. A window is flagged *outside E'* when its
whole box lies outside the hull (no environment consistent with the estimate at
``confidence_level`` is in E'; tested exactly by separating axes). For an environment inside E',
the flag is therefore false with probability at least ``confidence_level``. Reported beside it:
``hull_distance``, the signed distance of the point estimate to the hull's facet planes
(negative inside; outside it is a lower bound of the Euclidean distance), and ``nearest``, the
distance to the nearest training environment (``weather_distance`` without its azimuth term).

Online: :class:`EnvironmentMonitor` keeps a ring buffer of the last observations of B scenes and
returns an estimate every step once the window is full (NaN before).

Example::

    >>> est = EnvironmentEstimator().fit(windows, env, groups)   # doctest: +SKIP
    >>> out = est.predict(windows[:5])                          # doctest: +SKIP
    >>> out.mean.shape, out.outside.shape                        # doctest: +SKIP
    ((5, 3), (5,))
"""

from __future__ import annotations

import importlib
import warnings
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from percorr.contracts.environment.data import (
        Windows,
        dataset_windows,
        fit_on_dataset,
        read_episode_columns,
    )
    from percorr.contracts.environment.estimate import EnvironmentEstimate
    from percorr.contracts.environment.estimator import (
        EnvironmentConfig,
        EnvironmentEstimator,
        file_sha256,
        load_environment_estimator,
        shipped_environment_path,
    )
    from percorr.contracts.environment.features import (
        ENV_FIELDS,
        ENV_LIMITS,
        ENV_SCALE,
        ENVIRONMENT_FORMAT,
        FEATURE_NAMES,
        window_features,
    )
    from percorr.contracts.environment.head import contract_env_estimate, contract_env_samples
    from percorr.contracts.environment.region import EnvironmentRegion

_HOME: dict[str, str] = {
    **dict.fromkeys(
        ("Windows", "dataset_windows", "fit_on_dataset", "read_episode_columns"), "data"
    ),
    "EnvironmentEstimate": "estimate",
    **dict.fromkeys(
        (
            "EnvironmentConfig",
            "EnvironmentEstimator",
            "file_sha256",
            "load_environment_estimator",
            "shipped_environment_path",
        ),
        "estimator",
    ),
    **dict.fromkeys(
        (
            "ENV_FIELDS",
            "ENV_LIMITS",
            "ENV_SCALE",
            "ENVIRONMENT_FORMAT",
            "FEATURE_NAMES",
            "window_features",
        ),
        "features",
    ),
    **dict.fromkeys(("contract_env_estimate", "contract_env_samples"), "head"),
    "EnvironmentRegion": "region",
}

__all__ = [
    "ENVIRONMENT_FORMAT",
    "ENV_FIELDS",
    "ENV_LIMITS",
    "ENV_SCALE",
    "FEATURE_NAMES",
    "EnvironmentConfig",
    "EnvironmentEstimate",
    "EnvironmentEstimator",
    "EnvironmentRegion",
    "Windows",
    "contract_env_estimate",
    "contract_env_samples",
    "dataset_windows",
    "file_sha256",
    "fit_on_dataset",
    "load_environment_estimator",
    "read_episode_columns",
    "shipped_environment_path",
    "window_features",
]


def __getattr__(name: str) -> Any:
    if name == "EnvironmentMonitor":  # the online part moved to the runtime
        warnings.warn(
            "percorr.contracts.environment.EnvironmentMonitor moved to "
            "percorr.runtime.environment.EnvironmentMonitor; import it from there",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module("percorr.runtime.environment").EnvironmentMonitor
    if name in _HOME:
        module = importlib.import_module(f"percorr.contracts.environment.{_HOME[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'percorr.contracts.environment' has no attribute {name!r}")
