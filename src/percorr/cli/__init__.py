"""The ``percorr`` command line (typer). Each area registers its commands from its own module.

The modules are imported in the order of ``percorr --help``: typer lists the help panels in the
order of their first command, and the commands of a panel in the order they were registered.
"""

from __future__ import annotations

import sys

# isort: off
# Run and reproduce: reproduce, render, episode, evaluate
from percorr.cli import reproduce as _reproduce  # noqa: F401  (registers commands)
from percorr.cli import sim as _sim  # noqa: F401
from percorr.cli import evaluate as _evaluate  # noqa: F401

# Data and contracts: train-perception, perception-report, collect, fit-ppc, conformance,
# conformance-report, compare-ppc, onpolicy, fit-env, env-report
from percorr.cli import perception as _perception  # noqa: F401
from percorr.cli import collect as _collect  # noqa: F401
from percorr.cli import contracts as _contracts  # noqa: F401
from percorr.cli import conformance as _conformance  # noqa: F401
from percorr.cli import onpolicy as _onpolicy  # noqa: F401
from percorr.cli import environment as _environment  # noqa: F401

# Correctors and guarantees: invariant-set, audit-risk, theorem1-lane, evaluate-correctors
from percorr.cli import invariant as _invariant  # noqa: F401
from percorr.cli import audit as _audit  # noqa: F401

# Search and scale: falsify, severity-map
from percorr.cli import falsify as _falsify  # noqa: F401
from percorr.cli import severity as _severity  # noqa: F401

# Utilities: bench
from percorr.cli import bench as _bench  # noqa: F401

# isort: on
from percorr.cli._app import app, run_app

__all__ = ["app", "main"]


def main() -> None:
    """Console-script entry point."""
    sys.exit(run_app())
