"""Computing ``R``: the lateral value table and the required gap table, as one grid set.

:func:`compute_invariant_set` runs both parts (deterministic, no random numbers) and returns an
:class:`InvariantResult`: the :class:`~percorr.runtime.invariant.GridInvariantSet`, its
configuration, the traced gap table ``(v_e_nodes, v_f_nodes)`` [m] before the one-step closure
and the statistics of the computation.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

from percorr.control import make_controller
from percorr.errors import ConfigError
from percorr.experiment.invariant_set.config import InvariantConfig, Progress
from percorr.experiment.invariant_set.lateral_value import _lateral_value
from percorr.experiment.invariant_set.required_gap import _required_gap
from percorr.experiment.invariant_set.stepper import WorldStepper
from percorr.runtime.invariant import GridInvariantSet
from percorr.sim.vehicle import MODEL3, VehicleParams
from percorr.sim.world import DT
from percorr.types import FloatArray
from percorr.util.files import to_jsonable


@dataclass(frozen=True)
class InvariantResult:
    """:func:`compute_invariant_set` output: the set and how it was obtained."""

    invariant_set: GridInvariantSet
    config: InvariantConfig
    traced_gap: FloatArray  # (ne, nf) [m] required gap from the traces, before the closure
    stats: dict[str, Any] = field(default_factory=dict)


def compute_invariant_set(
    config: InvariantConfig | None = None,
    progress: Progress | None = None,
    vehicle: VehicleParams = MODEL3,
) -> InvariantResult:
    """Compute ``R`` (deterministic: no random numbers are drawn)."""
    cfg = config or InvariantConfig()
    params = {c: make_controller(c).params for c in cfg.controllers}
    if len({repr(p) for p in params.values()}) != 1:
        raise ConfigError("the longitudinal traces assume C1-C3 share ControllerParams")
    t0 = time.perf_counter()
    stepper = WorldStepper(vehicle, DT)
    lateral, lat_stats = _lateral_value(cfg, stepper, progress)
    t1 = time.perf_counter()
    table, traced, lon_stats = _required_gap(cfg, stepper, progress)
    t2 = time.perf_counter()
    ax = cfg.axes()
    stats = {**lat_stats, **lon_stats, "seconds_lateral": t1 - t0, "seconds_longitudinal": t2 - t1}
    meta = {
        "config": to_jsonable(asdict(cfg)),
        "stats": to_jsonable(stats),
        "columns": ["v_E", "v_F", "theta", "d_L", "d_F"],
    }
    rset = GridInvariantSet(
        ax["d"],
        ax["theta"],
        lateral,
        cfg.d_limit,
        ax["v_e"],
        ax["v_f"],
        table,
        0.0,
        vehicle.length,
        meta,
    )
    return InvariantResult(rset, cfg, traced, stats)
