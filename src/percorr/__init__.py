"""percorr: runtime correction of learning-based perception with preimage perception contracts.

The package by purpose (imports flow one way, from the top of this list to the bottom):

* ``cli``: the ``percorr`` command;
* ``bench``: the ``percorr bench`` groups;
* ``search``, ``studies``: falsification, severity maps and sweeps on Ray; the Definition 2 audit,
  Theorem 1 systems and estimator comparisons;
* ``experiment``: the paper's experiment in percorr's own world;
* ``wrappers``, ``envs``: Gymnasium wrappers around the runtime, and the Gymnasium environment;
* ``perception``, ``control``: learned perception h and the perfect observer h*; C1-C3;
* ``runtime``, ``sim``: what a user deploys between perception and controller (numpy only); the
  world that plays CARLA's part;
* ``contracts``: preimage perception contracts fitted on arrays;
* ``util``, then ``types``, ``rng``, ``errors``: helpers, conventions and constants.

Old module paths (``percorr.experiments.*``) still import, with a deprecation warning.
"""

from percorr import _moved

__version__ = "0.1.0"

__all__ = ["__version__"]

_moved.install()
