"""Observer factory by name: ``perfect`` (h*), ``learned`` (h), ``filtered`` (h + the lane
filter, no contract) and ``corrected`` (h + C_J; through the lane filter when the contract was
fitted on filtered outputs)."""

from __future__ import annotations

from pathlib import Path

from percorr.errors import ConfigError
from percorr.experiment.runner import Observer, PerfectObs

__all__ = ["DEFAULT_CONTRACT", "OBSERVERS", "load_contract_spec", "make_observer"]

OBSERVERS = ("perfect", "learned", "filtered", "corrected")
DEFAULT_CONTRACT = "default"  # the contract shipped with the package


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
