"""The highway-env case study's summary and results page, from the episodes and records that
``highway_study.py`` produced (nothing here runs the environment).

:func:`summarise` turns the episodes into rates over seeds with Student-t intervals, pooled counts,
closed-loop coverage (Clopper-Pearson and a cluster bootstrap over episodes) and McNemar's paired
test of each method against raw perception; :func:`markdown` writes the generated part of
``benchmarks/highway.md``.
"""

from __future__ import annotations

import csv
import math
import os
import platform
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from percorr.contracts import clopper_pearson, cluster_bootstrap
from percorr.experiment.over_seeds import mcnemar, mean_interval


def summarise(episodes: Sequence[Any], seeds: int) -> dict[str, Any]:
    """Per method: rates over seeds with Student-t intervals, pooled counts, closed-loop
    coverage with a cluster bootstrap over episodes; McNemar of each corrector against raw."""

    out: dict[str, Any] = {"methods": {}, "paired": {}}
    by = {
        m: [e for e in episodes if e.method == m] for m in dict.fromkeys(e.method for e in episodes)
    }
    for m, eps in by.items():
        row: dict[str, Any] = {"episodes": len(eps)}
        for key in ("safe", "departed", "collided"):
            per_seed = [
                np.mean([getattr(e, key) for e in eps if e.seed == s]) for s in range(seeds)
            ]
            row[key] = mean_interval(per_seed)
            row[f"{key}_count"] = int(sum(getattr(e, key) for e in eps))
        row["distance"] = mean_interval(
            [np.mean([e.distance for e in eps if e.seed == s]) for s in range(seeds)]
        )
        steps = np.array([e.steps for e in eps])
        cov = np.array([e.covered for e in eps])
        if len(eps) >= 2:
            covered = np.concatenate(
                [
                    np.r_[np.ones(c, bool), np.zeros(n - c, bool)]
                    for c, n in zip(cov, steps, strict=True)
                ]
            )
            groups = np.concatenate([np.full(n, i) for i, n in enumerate(steps)])
            lo, hi = clopper_pearson(int(cov.sum()), int(steps.sum()))
            c_lo, c_hi = cluster_bootstrap(covered, groups)
            row["coverage"] = {
                "coverage": float(cov.sum() / steps.sum()),
                "ci95": [lo, hi],
                "ci95_cluster_bootstrap": [c_lo, c_hi],
                "pairs": int(steps.sum()),
            }
        row["fallback_share"] = float(sum(e.fallback for e in eps) / max(steps.sum(), 1))
        row["monitor_fired_share"] = float(sum(e.fired for e in eps) / max(steps.sum(), 1))
        row["monitor_fallback_share"] = float(
            sum(e.monitor_fallback for e in eps) / max(steps.sum(), 1)
        )
        row["cut_ins"] = int(sum(e.cut_ins for e in eps))
        row["collided_after_cut_in"] = int(sum(e.collided_after_cut_in for e in eps))
        row["seconds_per_episode"] = float(np.mean([e.seconds for e in eps]))
        out["methods"][m] = row
    key = {(e.method, e.seed, e.episode): e.safe for e in episodes}
    pairs = sorted({(e.seed, e.episode) for e in episodes})
    for m in by:
        if m in ("raw",):
            continue
        a = [key[(m, s, i)] for s, i in pairs]
        b = [key[("raw", s, i)] for s, i in pairs]
        test = mcnemar(a, b)
        test["regressions"] = int(sum(bool(y) and not x for x, y in zip(a, b, strict=True)))
        per_seed_worse = [
            sum(key[(m, s, i)] for i in range(len(pairs) // seeds))
            < sum(key[("raw", s, i)] for i in range(len(pairs) // seeds))
            for s in range(seeds)
        ]
        test["seeds_less_safe_than_raw"] = int(sum(per_seed_worse))
        out["paired"][m] = test
    return out


def _ci(m: dict[str, float], digits: int = 3, scale: float = 1.0) -> str:
    if m["n"] < 2 or math.isnan(m["low"]):
        return f"{scale * m['mean']:.{digits}f}"
    return (
        f"{scale * m['mean']:.{digits}f} [{scale * m['low']:.{digits}f}, "
        f"{scale * m['high']:.{digits}f}]"
    )


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    return (
        f"{cpu}, {platform.system()} {platform.release()}, Python {platform.python_version()}, "
        f"numpy {version('numpy')}, torch {version('torch')}, highway-env "
        f"{version('highway-env')}, {len(os.sched_getaffinity(0))} cores; one process"
    )


def write_episodes(path: Path, episodes: Sequence[Any]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        rows = [asdict(e) for e in episodes]
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def markdown(
    summary: dict[str, Any],
    rounds: list[dict[str, Any]],
    detail: list[dict[str, Any]],
    diag: dict[str, Any],
    invariance: dict[str, float],
    cfg: Any,
    timings: dict[str, float],
    command: str,
) -> str:
    """The generated part of the results page."""
    x_names = list(diag["split_groups"]["per_column"])
    correctors = list(dict.fromkeys(d["corrector"] for d in detail))
    L: list[str] = []
    L += [
        "## Setup",
        "",
        f"- Command: `{command}`",
        f"- Machine: {machine()}",
        "- Wall times [s]: " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()),
        f"- Episodes: {cfg.duration:.0f} s each, {cfg.vehicles} other cars, 3 lanes; "
        f"data {cfg.data_episodes} episodes; {cfg.rounds} on-policy rounds of "
        f"{cfg.round_episodes} episodes per corrector; evaluation {cfg.episodes} episodes x "
        f"{cfg.seeds} seeds per method (the same episode seeds for every method).",
        f"- R, one step from sampled states of R under the controller on the true state: "
        f"lateral {invariance['lateral']:.4f} of {invariance['lateral_states']:.0f} states "
        f"stay in R_lat, longitudinal {invariance['longitudinal']:.4f} stay in R_long.",
        "",
        "## Calibration on the initial data (held-out test part, 15 % of the episodes)",
        "",
        "| split / scaling | pairs (episodes) | coverage [Clopper-Pearson] | cluster "
        "bootstrap over episodes | theta / d_L / d_F coverage | theta / d_L / d_F width "
        "(bounded) |",
        "|---|---|---|---|---|---|",
    ]
    for label, key in (
        ("row-wise split, shared inflation", "split_rows"),
        ("episode-wise split, shared inflation", "split_groups"),
        ("episode-wise split, per-column inflation", "per_column_scaling"),
    ):
        r = diag[key]
        n = r.get("n", diag["split_groups"]["n"])
        eps = r.get("test_episodes", diag["split_groups"]["test_episodes"])
        L.append(
            f"| {label} | {n} ({eps}) | {r['coverage']:.3f} [{r['ci95'][0]:.3f}, "
            f"{r['ci95'][1]:.3f}] | [{r['ci95_cluster_bootstrap'][0]:.3f}, "
            f"{r['ci95_cluster_bootstrap'][1]:.3f}] | "
            + " / ".join(f"{r['per_column'][c]:.3f}" for c in x_names)
            + " | "
            + " / ".join(f"{r['mean_width_bounded'][c]:.3g}" for c in x_names)
            + " |"
        )
    L += [
        "",
        "The row-wise split shares episodes between training, calibration and test; the "
        "episode-wise one does not (it is what `fit-ppc` now does when D has an episode column). "
        "Widths in rad / m / m; the gap's over the sets not opened to 'possibly out of view'.",
        "",
        "## On-policy rounds: coverage on the pairs of the loop the contract drove",
        "",
        "| round | contract | pairs (episodes) of the deployed loop | closed-loop coverage "
        "[Clopper-Pearson] | cluster bootstrap | theta / d_L / d_F | held-out coverage of "
        "that contract (its own test episodes) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rounds:
        c = r["closed_loop"]
        h = r["heldout"] or {}
        held = f"{h['coverage']:.3f} [{h['ci95'][0]:.3f}, {h['ci95'][1]:.3f}]" if h else "-"
        boot = c["ci95_cluster_bootstrap"]
        L.append(
            f"| {r['round']} | fitted in round {r['round'] - 1} | {c['n']} ({r['episodes']}) | "
            f"{c['coverage']:.3f} [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}] | "
            + (f"[{boot[0]:.3f}, {boot[1]:.3f}]" if boot else "-")
            + " | "
            + " / ".join(f"{c['per_column'][k]:.3f}" for k in x_names)
            + f" | {held} |"
        )
    L += [
        "",
        "Round r deploys the contract fitted after round r - 1 (round 0: the initial data "
        "only), each corrector for the same number of episodes, and measures it on those "
        "pairs before they enter the next fit. The last row is the final contract, used in "
        "the evaluation below.",
        "",
        "Per corrector (closed-loop coverage of the contract on that corrector's episodes):",
        "",
        "| round | " + " | ".join(correctors) + " |",
        "|---|" + "---|" * len(correctors),
    ]
    for r in sorted({d["round"] for d in detail}):
        cells = []
        for name in correctors:
            d = next(x for x in detail if x["round"] == r and x["corrector"] == name)
            cells.append(f"{d['coverage']:.3f} (safe {d['safe']})")
        L.append(f"| {r} | " + " | ".join(cells) + " |")
    L += [
        "",
        "## Closed loop: the final contract, every method on the same episodes",
        "",
        "| method | safe | lane departures | collisions | distance [m] | closed-loop coverage "
        "[Clopper-Pearson] | cluster bootstrap | no candidate in R | monitor fired / in fallback "
        "| collisions within 2 s of a cut-in | s / episode |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, row in summary["methods"].items():
        cov = row.get("coverage")
        cov_txt = (
            f"{cov['coverage']:.3f} [{cov['ci95'][0]:.3f}, {cov['ci95'][1]:.3f}]" if cov else "-"
        )
        boot = (
            f"[{cov['ci95_cluster_bootstrap'][0]:.3f}, {cov['ci95_cluster_bootstrap'][1]:.3f}]"
            if cov
            else "-"
        )
        L.append(
            f"| {m} | {_ci(row['safe'])} ({row['safe_count']}/{row['episodes']}) | "
            f"{_ci(row['departed'])} ({row['departed_count']}) | "
            f"{_ci(row['collided'])} ({row['collided_count']}) | {_ci(row['distance'], 0)} | "
            f"{cov_txt} | {boot} | {row['fallback_share']:.3f} | "
            f"{row['monitor_fired_share']:.3f} / {row['monitor_fallback_share']:.3f} | "
            f"{row['collided_after_cut_in']} of {row['collided_count']} | "
            f"{row['seconds_per_episode']:.2f} |"
        )
    L += [
        "",
        "Rates: mean over the seeds of each seed's share of episodes, with a 95 % Student-t "
        "interval over the seeds; counts over all episodes in brackets. Coverage: the true "
        "state inside the contract's set for h's observation, over every step of the method's "
        "own loop (for perfect and raw: the contract evaluated on their loops, not used). "
        "No candidate in R, monitor fired, in fallback: shares of all steps. A cut-in: the "
        "true gap shrank by more than 5 m in one step to less than 40 m (another car entered "
        "the lane close ahead); a collision within 2 s of one followed a new lead's arrival rather "
        "than the gap to one lead.",
        "",
        "## Paired tests against raw perception (McNemar, exact, over episodes x seeds)",
        "",
        "| method | pairs | safe only with the method | safe only with raw | p-value | "
        "regressions | seeds with fewer safe episodes than raw |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, t in summary["paired"].items():
        L.append(
            f"| {m} | {t['pairs']} | {t['a_only']} | {t['b_only']} | {t['p_value']:.3g} | "
            f"{t['regressions']} | {t['seeds_less_safe_than_raw']} |"
        )
    return "\n".join(L) + "\n"
