"""Errors that the command line reports as one clear line (exit code 2), never a traceback."""

from __future__ import annotations


class PercorrError(Exception):
    """Base class of user-facing errors: bad names, malformed files, out-of-range parameters."""


class ConfigError(PercorrError, ValueError):
    """A configuration value, preset name or file does not make sense."""


class NotFittedError(PercorrError, RuntimeError):
    """A lifecycle step was called out of order (e.g. ``predict_set`` before ``fit``)."""
