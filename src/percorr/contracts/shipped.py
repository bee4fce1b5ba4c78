"""The names of the contracts shipped with the package (torch-free, so that labels and command
lines can be checked without loading one).

``default`` is the contract chosen by the rule in ``benchmarks/selection_rule.md`` (a CQR over
``y`` and h's ten confidence columns, calibrated over episodes), also known by the name it was
chosen under, ``confidence``. ``bnn``, the BNN over ``y`` alone that was the default before it,
keeps a name of its own so that its numbers stay reproducible.
"""

from __future__ import annotations

from pathlib import Path

from percorr.errors import ConfigError

__all__ = [
    "SHIPPED_ALIASES",
    "SHIPPED_CONTRACTS",
    "SHIPPED_FILES",
    "is_default_contract",
    "shipped_name",
]

# percorr/data/contracts/<name>.pt and .json: the default (the CQR above, 20,000 pairs), and the
# default-preset and paper-preset BNNs over y alone, fitted on D
SHIPPED_FILES = ("default", "bnn", "paper_bnn")
# other names of a shipped file
SHIPPED_ALIASES = {"confidence": "default"}
# the names a shipped contract is asked for by
SHIPPED_CONTRACTS = (*SHIPPED_FILES, *SHIPPED_ALIASES)


def shipped_name(name: str) -> str:
    """The file name (stem) of the shipped contract asked for as ``name`` (``confidence`` is
    ``default``; every other shipped name is its own).

    Raises:
        ConfigError: ``name`` is not one of :data:`SHIPPED_CONTRACTS`.
    """
    if name not in SHIPPED_CONTRACTS:
        raise ConfigError(
            f"unknown shipped contract {name!r}; known: {', '.join(SHIPPED_CONTRACTS)} "
            "(or pass the path of a contract file)"
        )
    return SHIPPED_ALIASES.get(name, name)


def is_default_contract(spec: str | Path | None) -> bool:
    """True for ``None`` and the names of the shipped default (not for a file path)."""
    return spec is None or (str(spec) in SHIPPED_CONTRACTS and shipped_name(str(spec)) == "default")
