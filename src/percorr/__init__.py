"""percorr: runtime correction of learning-based perception with preimage perception contracts.

The package is layered; imports flow one way::

    types, rng  ->  sim  ->  perception, control  ->  contracts (array-only)  ->  experiments, cli

``contracts`` depends on no simulator code, so a contract can be fitted on data logged anywhere.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
