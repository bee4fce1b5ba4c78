"""Replay of the failures found: ``failures.toml`` run as ``percorr evaluate`` runs it.

:func:`replay_failures` writes the failures as one scenario file, replays it as one batch with
the same observer and seed, and drops scenarios that pass until every remaining one fails; it
writes ``replay/results.csv`` (what ``percorr evaluate`` prints) and ``replay/robustness.csv``.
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
    max_rounds: int = 6,
) -> dict[str, Any]:
    """Write ``failures.toml`` and replay it as ``percorr evaluate`` would (the file's scenarios
    as one batch, same observer and seed), dropping scenarios that pass until every remaining
    one fails.

    Writes ``replay/results.csv`` (exactly what ``percorr evaluate`` writes for the file) and
    ``replay/robustness.csv``; replay batches are checkpointed under ``replay/batches``.
    Returns counts and the replay command.
    """
    from percorr.experiment.evaluate import write_results_csv
    from percorr.search.backends import LocalBackend, split_batches, sweep_rows
    from percorr.sim.scenario import load_scenarios_toml

    path = out / "failures.toml"
    command = _replay_command(observer, path, seed)
    info: dict[str, Any] = {"found": len(failures), "command": command}
    current = list(failures)
    rounds = 0
    while current and rounds < max_rounds:
        rounds += 1
        comments = [
            "Failures found by percorr falsify; every scenario below fails when the file is run",
            "as one batch with the same observer and seed:",
            f"  {command}",
        ]
        write_text_atomic(path, scenarios_toml(current, out, comments, notes))
        loaded = load_scenarios_toml(path)
        (result,) = run_sweep(
            split_batches(loaded), observer, seed, LocalBackend(), out / "replay" / "batches"
        )
        rows = sweep_rows([result])
        failing = [not r.safe for r in rows]
        if all(failing):
            write_results_csv(rows, out / "replay" / "results.csv")
            lines = ["scenario,violation,robustness"]
            lines += [
                f"{r.scenario},{r.violation},{m.robustness!r}"
                for r, m in zip(rows, result.margins, strict=True)
            ]
            write_text_atomic(out / "replay" / "robustness.csv", "\n".join(lines) + "\n")
            info.update(confirmed=len(current), rounds=rounds, file=str(path))
            return info
        current = [sc for sc, f in zip(current, failing, strict=True) if f]
    if path.exists():
        path.unlink()  # no file whose scenarios all fail: none that replays as it claims
    info.update(confirmed=0, rounds=rounds, file=None)
    return info


def _replay_command(observer: ObserverSpec, path: Path, seed: int) -> str:
    parts = ["percorr evaluate", f"--observer {observer.name}"]
    if observer.contract is not None:
        parts.append(f"--contract {observer.contract}")
    parts += [f"--scenario-file {path}", f"--seed {seed}"]
    return " ".join(parts)
