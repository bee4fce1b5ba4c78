"""What a falsification run reports: per-sampler summaries, the table against random, files.

:class:`SamplerSummary` and :func:`summarise` count failures, distinct failures and simulations
to the first failure per sampler; :func:`compare_to_random` and :func:`comparison_markdown` give
the ratios against uniform random sampling; ``evaluations.parquet``/``.csv`` hold one row per
candidate and :func:`plot_failures` draws failures against simulations spent.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from percorr.search.falsify.config import FalsifyConfig
from percorr.util.files import write_text_atomic


@dataclass(frozen=True)
class SamplerSummary:
    """One sampler's results (simulations count from 1)."""

    sampler: str
    simulations: int
    failures: int
    distinct_failures: int
    first_failure: int | None  # simulations spent up to and including the first failure
    best_robustness: float  # [m]
    failures_start_in_R: int  # failures whose start lay in R


def summarise(
    records: Sequence[Mapping[str, Any]], samplers: Sequence[str]
) -> list[SamplerSummary]:
    """Per sampler (in the given order), counts from the evaluation records."""
    out = []
    for kind in samplers:
        recs = sorted((r for r in records if r["sampler"] == kind), key=lambda r: r["simulation"])
        fails = [r for r in recs if r["failure"]]
        out.append(
            SamplerSummary(
                sampler=kind,
                simulations=len(recs),
                failures=len(fails),
                distinct_failures=sum(bool(r["distinct"]) for r in recs),
                first_failure=int(fails[0]["simulation"]) if fails else None,
                best_robustness=min((float(r["robustness"]) for r in recs), default=math.nan),
                failures_start_in_R=sum(bool(r["start_in_R"]) for r in fails),
            )
        )
    return out


def compare_to_random(summaries: Sequence[SamplerSummary], config: FalsifyConfig) -> dict[str, Any]:
    """Ratios of every sampler against ``random`` (first failure, distinct failures).

    ``first_failure_ratio = random's simulations to its first failure / the sampler's``; when
    random found none in the budget, it is a lower bound with random's count taken as
    ``budget + 1`` (``first_failure_ratio_is_lower_bound``). ``distinct_ratio = the sampler's
    distinct failures / random's`` (``inf`` when random found none and the sampler some).
    """
    base = next((s for s in summaries if s.sampler == "random"), None)
    out: dict[str, Any] = {"baseline": "random" if base else None, "per_sampler": {}}
    if base is None:
        return out
    best_first: tuple[float, str] | None = None
    best_distinct: tuple[float, str] | None = None
    for s in summaries:
        if s.sampler == "random":
            continue
        entry: dict[str, Any] = {}
        if s.first_failure is not None:
            ref = base.first_failure if base.first_failure is not None else config.budget + 1
            entry["first_failure_ratio"] = ref / s.first_failure
            entry["first_failure_ratio_is_lower_bound"] = base.first_failure is None
        else:
            entry["first_failure_ratio"] = None
            entry["first_failure_ratio_is_lower_bound"] = False
        if base.distinct_failures > 0:
            entry["distinct_ratio"] = s.distinct_failures / base.distinct_failures
        else:
            entry["distinct_ratio"] = math.inf if s.distinct_failures > 0 else None
        out["per_sampler"][s.sampler] = entry
        fr, dr = entry["first_failure_ratio"], entry["distinct_ratio"]
        if fr is not None and (best_first is None or fr > best_first[0]):
            best_first = (fr, s.sampler)
        if dr is not None and (best_distinct is None or dr > best_distinct[0]):
            best_distinct = (dr, s.sampler)
    out["best_first_failure"] = (
        {"sampler": best_first[1], "ratio": best_first[0]} if best_first else None
    )
    out["best_distinct"] = (
        {"sampler": best_distinct[1], "ratio": best_distinct[0]} if best_distinct else None
    )
    out["target_first_failure_10x"] = bool(best_first and best_first[0] >= 10.0)
    out["target_distinct_10x"] = bool(best_distinct and best_distinct[0] >= 10.0)
    return out


def _fmt_ratio(x: float | None, lower: bool = False) -> str:
    if x is None:
        return "–"
    if math.isinf(x):
        return "∞"
    return f"{'≥ ' if lower else ''}{x:.2f}×"


def comparison_markdown(
    summaries: Sequence[SamplerSummary], comparison: Mapping[str, Any], config: FalsifyConfig
) -> str:
    """The per-sampler table of a run, with the ratios against random."""
    per = comparison.get("per_sampler", {})
    lines = [
        f"Budget {config.budget} simulations per sampler, batches of {config.batch}, seed "
        f"{config.seed}; distinct = RMS distance >= {config.delta} in the unit cube.",
        "",
        "| sampler | simulations | failures | distinct failures | simulations to first failure "
        "| best robustness [m] | first-failure ratio vs random | distinct ratio vs random |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        e = per.get(s.sampler, {})
        first = str(s.first_failure) if s.first_failure is not None else f"none in {s.simulations}"
        if s.sampler == "random":
            r_first = r_distinct = "1 (baseline)"
        else:
            lower = bool(e.get("first_failure_ratio_is_lower_bound", False))
            r_first = _fmt_ratio(e.get("first_failure_ratio"), lower)
            r_distinct = _fmt_ratio(e.get("distinct_ratio"))
        lines.append(
            f"| {s.sampler} | {s.simulations} | {s.failures} | {s.distinct_failures} | {first} "
            f"| {s.best_robustness:.3f} | {r_first} | {r_distinct} |"
        )
    return "\n".join(lines) + "\n"


def _write_evaluations(records: Sequence[Mapping[str, Any]], out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not records:
        return
    columns = list(records[0])
    for rec in records:
        for key in rec:
            if key not in columns:
                columns.append(key)
    data = {c: [rec.get(c) for rec in records] for c in columns}
    table = pa.table(data)
    tmp = out / ".evaluations.parquet.tmp"
    pq.write_table(table, tmp)
    tmp.replace(out / "evaluations.parquet")
    lines: list[str] = []

    class _Sink:
        def write(self, s: str) -> int:
            lines.append(s)
            return len(s)

    w = csv.writer(_Sink(), lineterminator="\n")
    w.writerow(columns)
    for rec in records:
        w.writerow([repr(v) if isinstance(v, float) else v for v in (rec.get(c) for c in columns)])
    write_text_atomic(out / "evaluations.csv", "".join(lines))


def plot_failures(evaluations: Path, png: Path) -> Path:
    """Distinct failures (solid) and all failures (dashed) against simulations spent, per
    sampler, drawn from the saved ``evaluations.parquet``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    table = pq.read_table(evaluations, columns=["sampler", "simulation", "failure", "distinct"])
    data = table.to_pydict()
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    order = list(dict.fromkeys(data["sampler"]))
    for i, kind in enumerate(order):
        idx = [j for j, s in enumerate(data["sampler"]) if s == kind]
        idx.sort(key=lambda j: data["simulation"][j])
        sims = np.array([data["simulation"][j] for j in idx])
        fails = np.cumsum([bool(data["failure"][j]) for j in idx])
        dist = np.cumsum([bool(data["distinct"][j]) for j in idx])
        color = f"C{i}"
        ax.step(sims, dist, where="post", color=color, lw=2.0, label=f"{kind}: distinct")
        ax.step(sims, fails, where="post", color=color, lw=1.0, ls="--", label=f"{kind}: all")
        if fails[-1] > 0:
            k = int(np.argmax(fails > 0))
            ax.plot(sims[k], 1, "o", color=color, ms=5)
    ax.set_xlabel("simulations spent (per sampler)")
    ax.set_ylabel("failures found")
    ax.set_title("Failures of the closed loop found per sampler (dot: first failure)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return png
