"""The ``percorr`` command line (typer). Each area registers its commands from its own module."""

from __future__ import annotations

import sys

from percorr.cli import audit as _audit  # noqa: F401  (registers commands)
from percorr.cli import bench as _bench  # noqa: F401
from percorr.cli import collect as _collect  # noqa: F401
from percorr.cli import contracts as _contracts  # noqa: F401
from percorr.cli import environment as _environment  # noqa: F401
from percorr.cli import evaluate as _evaluate  # noqa: F401
from percorr.cli import falsify as _falsify  # noqa: F401
from percorr.cli import invariant as _invariant  # noqa: F401
from percorr.cli import perception as _perception  # noqa: F401
from percorr.cli import reproduce as _reproduce  # noqa: F401
from percorr.cli import severity as _severity  # noqa: F401
from percorr.cli import sim as _sim  # noqa: F401
from percorr.cli._app import app, run_app

__all__ = ["app", "main"]


def main() -> None:
    """Console-script entry point."""
    sys.exit(run_app())
