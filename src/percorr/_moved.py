"""Old module paths, kept importable after the package was split by purpose.

``percorr.experiments.*`` (and a few modules of ``percorr.contracts`` and ``percorr.env``)
moved to :mod:`percorr.experiment`, :mod:`percorr.runtime`, :mod:`percorr.studies`,
:mod:`percorr.search`, :mod:`percorr.bench`, :mod:`percorr.util` and :mod:`percorr.envs`.
Importing an old path gives a module that finds every name in the new modules, with a
:class:`DeprecationWarning` naming them. Nothing in percorr itself imports an old path.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType
from typing import Any, Final

__all__ = ["MOVED", "install"]

MOVED: Final[dict[str, tuple[str, ...]]] = {
    "percorr.env": ("percorr.envs.acc",),
    "percorr.contracts.corrector": ("percorr.runtime.corrector", "percorr.contracts.sets"),
    "percorr.contracts.risk": ("percorr.runtime.risk", "percorr.types"),
    "percorr.contracts.risk_value": ("percorr.runtime.value",),
    "percorr.contracts.invariant": ("percorr.runtime.invariant",),
    "percorr.contracts.grid_invariant": ("percorr.runtime.invariant",),
    "percorr.contracts.toy": ("percorr.studies.toy_gap",),
    "percorr.contracts.toy_lane": ("percorr.studies.toy_lane",),
    "percorr.contracts.synthetic": ("percorr.studies.synthetic",),
    "percorr.experiments": ("percorr.experiment",),
    "percorr.experiments.audit": ("percorr.studies.audit",),
    "percorr.experiments.backends": ("percorr.search.backends",),
    "percorr.experiments.bench": ("percorr.bench",),
    "percorr.experiments.bench_collect": ("percorr.bench.collect",),
    "percorr.experiments.bench_contracts": ("percorr.bench.contracts",),
    "percorr.experiments.bench_correction": ("percorr.bench.correction",),
    "percorr.experiments.bench_perception": ("percorr.bench.perception",),
    "percorr.experiments.bench_render": ("percorr.bench.render",),
    "percorr.experiments.bench_sim": ("percorr.bench.sim",),
    "percorr.experiments.bnn_diagnosis": ("percorr.studies.bnn_diagnosis",),
    "percorr.experiments.collect": ("percorr.experiment.collect",),
    "percorr.experiments.conformance_report": ("percorr.experiment.conformance_report",),
    "percorr.experiments.corrected": ("percorr.experiment.corrected",),
    "percorr.experiments.correctors": (
        "percorr.experiment.corrector_runs",
        "percorr.experiment.loops",
    ),
    "percorr.experiments.environment": ("percorr.experiment.environment_report",),
    "percorr.experiments.episode": ("percorr.experiment.episode",),
    "percorr.experiments.evaluate": ("percorr.experiment.evaluate",),
    "percorr.experiments.experiment": ("percorr.experiment.stages",),
    "percorr.experiments.falsify": ("percorr.search.falsify",),
    "percorr.experiments.figures": ("percorr.experiment.figures",),
    "percorr.experiments.grid": ("percorr.experiment.grid",),
    "percorr.experiments.invariant": ("percorr.experiment.invariant_set",),
    "percorr.experiments.lane_filter": (
        "percorr.runtime.lane_filter",
        "percorr.experiment.perceived",
    ),
    "percorr.experiments.monitor": ("percorr.runtime.monitor",),
    "percorr.experiments.motion": ("percorr.runtime.motion",),
    "percorr.experiments.observers": ("percorr.experiment.observers",),
    "percorr.experiments.paper_figures": ("percorr.experiment.paper_figures",),
    "percorr.experiments.perception_report": ("percorr.experiment.perception_report",),
    "percorr.experiments.ppc_acc": ("percorr.studies.ppc_acc",),
    "percorr.experiments.ppc_compare": ("percorr.studies.ppc_compare",),
    "percorr.experiments.progress": ("percorr.util.progress",),
    "percorr.experiments.report": ("percorr.experiment.report",),
    "percorr.experiments.reproduce": ("percorr.experiment.reproduce",),
    "percorr.experiments.robust": ("percorr.runtime.robust", "percorr.experiment.loops"),
    "percorr.experiments.robustness": ("percorr.search.robustness",),
    "percorr.experiments.runner": ("percorr.experiment.runner",),
    "percorr.experiments.scenario_files": ("percorr.experiment.scenario_files",),
    "percorr.experiments.severity": ("percorr.search.severity",),
    "percorr.experiments.tables": ("percorr.experiment.tables",),
    "percorr.experiments.theorem1_lane": ("percorr.studies.theorem1_lane",),
    "percorr.experiments.threads": ("percorr.util.threads",),
    "percorr.experiments.traces": ("percorr.experiment.traces",),
}


def _delegate(name: str, homes: Sequence[ModuleType]) -> Any:
    for mod in homes:
        if hasattr(mod, name):
            return getattr(mod, name)
    raise AttributeError(f"{name!r} is in none of {', '.join(m.__name__ for m in homes)}")


class _OldPaths(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old paths of :data:`MOVED` (first on ``sys.meta_path``, nothing else)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        package = any(k.startswith(fullname + ".") for k in MOVED)
        return importlib.util.spec_from_loader(fullname, self, is_package=package)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        targets = MOVED[module.__name__]
        warnings.warn(
            f"{module.__name__} moved to {' and '.join(targets)}; import from there",
            DeprecationWarning,
            stacklevel=2,
        )
        homes = [importlib.import_module(t) for t in targets]
        module.__getattr__ = lambda name: _delegate(name, homes)  # type: ignore[method-assign]
        module.__doc__ = f"Moved to {' and '.join(targets)}."


def install() -> None:
    """Put the finder of the old paths first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _OldPaths) for f in sys.meta_path):
        sys.meta_path.insert(0, _OldPaths())
