"""Replay of the failures found: ``failures.toml`` run as ``percorr evaluate`` runs it.

:func:`replay_failures` writes the failures as one scenario file, replays it as one batch with
the same observer and seed, and checks that every failure fails again with the very robustness
the search measured (a scene's run depends only on its scenario and the seed, not on its
batch); it writes ``replay/results.csv`` (what ``percorr evaluate`` prints) and
``replay/robustness.csv``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from percorr.experiment.scenario_files import scenarios_toml
from percorr.search.backends import ObserverSpec, run_sweep
from percorr.sim.scenario import Scenario
from percorr.util.files import write_text_atomic


def replay_failures(
    failures: Sequence[Scenario],
    observer: ObserverSpec,
    seed: int,
    out: Path,
    notes: Mapping[str, str] | None = None,
    robustness: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Write ``failures.toml`` and replay it as ``percorr evaluate`` would (the file's scenarios
    as one batch, same observer and seed).

    Writes ``replay/results.csv`` (exactly what ``percorr evaluate`` writes for the file) and
    ``replay/robustness.csv``; the replay batch is checkpointed under ``replay/batches``.
    Returns counts (``found``, ``confirmed``: failures that fail again; ``exact``: those whose
    robustness is the search's to the bit, when ``robustness`` by scenario name is given) and
    the replay command.
    """
    from percorr.experiment.evaluate import write_results_csv
    from percorr.search.backends import LocalBackend, split_batches, sweep_rows
    from percorr.sim.scenario import load_scenarios_toml

    path = out / "failures.toml"
    command = _replay_command(observer, path, seed)
    info: dict[str, Any] = {"found": len(failures), "command": command}
    if not failures:
        path.unlink(missing_ok=True)
        info.update(confirmed=0, exact=0, file=None)
        return info
    comments = [
        "Failures found by percorr falsify; each scenario below fails, alone or in any batch,",
        "with the same observer and seed:",
        f"  {command}",
    ]
    write_text_atomic(path, scenarios_toml(failures, out, comments, notes))
    loaded = load_scenarios_toml(path)
    (result,) = run_sweep(
        split_batches(loaded), observer, seed, LocalBackend(), out / "replay" / "batches"
    )
    rows = sweep_rows([result])
    write_results_csv(rows, out / "replay" / "results.csv")
    lines = ["scenario,violation,robustness"]
    lines += [
        f"{r.scenario},{r.violation},{m.robustness!r}"
        for r, m in zip(rows, result.margins, strict=True)
    ]
    write_text_atomic(out / "replay" / "robustness.csv", "\n".join(lines) + "\n")
    confirmed = sum(not r.safe for r in rows)
    info.update(confirmed=confirmed, file=str(path))
    if robustness is not None:
        info["exact"] = sum(
            robustness.get(r.scenario) == m.robustness
            for r, m in zip(rows, result.margins, strict=True)
        )
    return info


def _replay_command(observer: ObserverSpec, path: Path, seed: int) -> str:
    parts = ["percorr evaluate", f"--observer {observer.name}"]
    if observer.contract is not None:
        parts.append(f"--contract {observer.contract}")
    if getattr(observer, "corrector", "paper") != "paper":
        parts.append(f"--corrector {observer.corrector}")
    if getattr(observer, "monitor", False):
        parts.append("--monitor")
    parts += [f"--scenario-file {path}", f"--seed {seed}"]
    return " ".join(parts)
