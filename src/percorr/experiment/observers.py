"""Observer factory by name: ``perfect`` (h*), ``learned`` (h), ``filtered`` (h + the lane
filter, no contract) and ``corrected`` (h + C_J; through the lane filter when the contract was
fitted on filtered outputs).

:func:`make_loop` adds the controllers that go with the observer, and for ``corrected`` the
choice of corrector and of the conformance monitor (:mod:`percorr.experiment.loops`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from percorr.control import BatchController, make_batch_controller
from percorr.errors import ConfigError
from percorr.experiment.runner import Observer, PerfectObs
from percorr.sim.scenario import Scenario

__all__ = [
    "CORRECTOR_CHOICES",
    "DEFAULT_CONTRACT",
    "OBSERVERS",
    "ClosedLoop",
    "check_corrector",
    "load_contract_spec",
    "make_loop",
    "make_observer",
    "scenario_controllers",
]

OBSERVERS = ("perfect", "learned", "filtered", "corrected")
DEFAULT_CONTRACT = "default"  # the contract shipped with the package
# The correctors of the corrected observer (as percorr.experiment.loops.CORRECTORS, which this
# module does not import up front: it loads torch-free observers without the corrected loop).
CORRECTOR_CHOICES = ("paper", "value", "channelwise", "robust")


def load_contract_spec(spec: str | Path) -> object:
    """A contract from a file path (``*.pt``) or the name of a shipped one (``default``)."""
    from percorr.contracts import load_contract, load_default_contract

    path = Path(spec)
    if path.suffix == ".pt" or path.exists():
        return load_contract(path)
    return load_default_contract(str(spec))


def make_observer(name: str, contract: str | Path | None = None) -> Observer:
    """Build an observer for the closed loop.

    ``learned``, ``filtered`` and ``corrected`` load the shipped perception weights; ``filtered``
    passes h's outputs through the lane filter (an ablation: no contract); ``corrected`` also loads
    ``contract`` (a file or a shipped name, default :data:`DEFAULT_CONTRACT`) and the shipped
    invariant set R, and corrects with the paper's risk function ``J``.
    """
    if contract is not None and name != "corrected":
        raise ConfigError("a contract applies only to the corrected observer")
    if name == "perfect":
        return PerfectObs()
    if name not in ("learned", "filtered", "corrected"):
        raise ConfigError(f"unknown observer {name!r}; known: {', '.join(OBSERVERS)}")
    from percorr.perception import LearnedObserver, load_perception

    h = LearnedObserver(load_perception())
    if name == "learned":
        return h
    if name == "filtered":
        from percorr.experiment.perceived import FilteredObserver

        return FilteredObserver(h)
    from percorr.experiment.corrected import CorrectedObserver
    from percorr.experiment.perceived import perception_for
    from percorr.runtime.corrector import RuntimeCorrector
    from percorr.runtime.invariant import load_invariant_set
    from percorr.runtime.risk import RiskFunction

    ppc = load_contract_spec(contract if contract is not None else DEFAULT_CONTRACT)
    corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())  # type: ignore[arg-type]
    return CorrectedObserver(perception_for(h, getattr(ppc, "y_names", ())), corrector)


def scenario_controllers(scenarios: Sequence[Scenario]) -> BatchController:
    """The scenarios' own controllers (C1-C3 by row), as the plain observers use them."""
    return make_batch_controller([s.controller for s in scenarios])


@dataclass(frozen=True)
class ClosedLoop:
    """An observer, the controller factory that goes with it, and its label (the ``observer``
    column of ``results.csv``)."""

    observer: Observer
    make_controller: Callable[[Sequence[Scenario]], Any]
    label: str


def check_corrector(name: str, corrector: str = "paper", monitor: bool = False) -> None:
    """Raise :class:`ConfigError` for an unknown corrector, or a corrector or monitor chosen for
    an observer other than ``corrected``."""
    if corrector not in CORRECTOR_CHOICES:
        raise ConfigError(f"unknown corrector {corrector!r}; known: {', '.join(CORRECTOR_CHOICES)}")
    if (corrector != "paper" or monitor) and name != "corrected":
        raise ConfigError("a corrector or the monitor applies only to the corrected observer")


def make_loop(
    name: str,
    contract: str | Path | None = None,
    corrector: str = "paper",
    monitor: bool = False,
    contract_name: str | None = None,
) -> ClosedLoop:
    """The observer ``name`` with its controllers.

    With the defaults (``corrector="paper"``, no monitor) this is ``make_observer(name,
    contract)`` with the scenarios' own controllers, labelled ``name``. Any other choice needs
    ``name="corrected"`` and builds :func:`percorr.experiment.loops.make_corrected_loop` (the
    same loop as ``percorr evaluate-correctors``), labelled by
    :func:`percorr.experiment.corrector_runs.corrector_label`, e.g. ``corrected-value-monitor``;
    ``contract_name`` is the contract as the label names it (default: ``contract``; a worker
    that received a contract file's bytes passes the original path).
    """
    check_corrector(name, corrector, monitor)
    if corrector == "paper" and not monitor:
        return ClosedLoop(make_observer(name, contract), scenario_controllers, name)
    from percorr.experiment.corrector_runs import corrector_label
    from percorr.experiment.loops import make_corrected_loop

    spec = str(contract) if contract is not None else DEFAULT_CONTRACT
    loop = make_corrected_loop(corrector, load_contract_spec(spec), monitor=monitor)  # type: ignore[arg-type]
    label = corrector_label(corrector, monitor, contract_name or spec)
    loop.observer.name = label
    return ClosedLoop(loop.observer, loop.make_controller, label)
