"""Benchmark groups for ``percorr bench``. Each group returns flat ``{key: number}`` results.

Groups are looked up lazily so that ``percorr bench --only sim`` imports nothing else.
"""

from __future__ import annotations

import importlib
import os
import platform
from collections.abc import Callable


def _lazy(module: str, function: str = "run") -> Callable[[bool], dict[str, float]]:
    def run(quick: bool) -> dict[str, float]:
        mod = importlib.import_module(module)
        result: dict[str, float] = getattr(mod, function)(quick)
        return result

    return run


GROUPS: dict[str, Callable[[bool], dict[str, float]]] = {
    "sim": _lazy("percorr.bench.sim"),
    "render": _lazy("percorr.bench.render"),
    "perception": _lazy("percorr.bench.perception"),
    "contracts": _lazy("percorr.bench.contracts"),
    "collect": _lazy("percorr.bench.collect"),
    "correction": _lazy("percorr.bench.correction"),
    "numerics": _lazy("percorr.bench.numerics"),
    "evaluate": _lazy("percorr.bench.evaluate"),
    "independence": _lazy("percorr.bench.evaluate", "run_independence"),
}


def machine_info() -> dict[str, object]:
    """Where the numbers were measured."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version()}
