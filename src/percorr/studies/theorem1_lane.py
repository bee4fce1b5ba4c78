"""The lane-keeping Theorem 1 check (:mod:`percorr.studies.toy_lane`) as a table.

:func:`lane_check` runs every corrector choice on the same initial states, adversaries and
contract samples, for each error bound; :func:`write_lane_check` writes
``benchmarks/ppc_theorem1_lane.{md,csv}``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from percorr.contracts import clopper_pearson
from percorr.rng import make_rng
from percorr.studies.toy_lane import (
    ADVERSARY_KINDS,
    CHOICES,
    LaneAdversaries,
    LaneSystem,
    lane_policy,
    simulate_lane,
)

__all__ = ["LANE_COLUMNS", "lane_check", "write_lane_check"]

LANE_COLUMNS = (
    "error",
    "choice",
    "runs",
    "left_R_pct",
    "ci_low_pct",
    "ci_high_pct",
    "left_R_lat_pct",
    "left_R_long_pct",
    "lane_departure_pct",
    "collision_pct",
    "flagged_steps",
    *(f"left_R_pct_{k}" for k in ADVERSARY_KINDS),
)
_LABELS = {
    "none": "h alone",
    "paper": "paper J (N=100 + box point)",
    "value": "value (N=100 samples)",
    "value_dense": "value (samples + extreme points)",
    "channelwise": "channelwise (extreme points)",
    "robust": "robust",
}


def lane_check(
    runs: int = 1050,
    steps: int = 300,
    seed: int = 2024,
    errors: Sequence[tuple[float, float, float]] = ((0.05, 0.4, 3.5), (0.01, 0.1, 1.0)),
    choices: Sequence[str] = CHOICES,
    samples: int = 100,
) -> list[dict[str, Any]]:
    """One row per (error bound, choice): how many runs left R, through which factor, and per
    adversary family. The same initial states, adversaries and sample bank serve every choice
    of an error bound."""
    rows: list[dict[str, Any]] = []
    for err in errors:
        system = LaneSystem(error=tuple(float(e) for e in err))  # type: ignore[arg-type]
        rng = make_rng(seed)
        x0 = system.initial_states(runs, rng)
        adv = LaneAdversaries.random(runs, steps, rng)
        contract = system.exact_contract(samples, rng)
        for choice in choices:
            res = simulate_lane(system, x0, adv, steps, lane_policy(system, choice, contract))
            k = int(res.left_r.sum())
            lo, hi = clopper_pearson(k, runs)
            row: dict[str, Any] = {
                "error": "/".join(f"{e:g}" for e in err),
                "choice": _LABELS[choice],
                "runs": runs,
                "left_R_pct": 100.0 * k / runs,
                "ci_low_pct": 100.0 * lo,
                "ci_high_pct": 100.0 * hi,
                "left_R_lat_pct": 100.0 * float(res.left_lat.mean()),
                "left_R_long_pct": 100.0 * float(res.left_gap.mean()),
                "lane_departure_pct": 100.0 * float(res.departed.mean()),
                "collision_pct": 100.0 * float(res.collided.mean()),
                "flagged_steps": int(res.flagged_steps.sum()),
            }
            for i, kind in enumerate(ADVERSARY_KINDS):
                mask = adv.kind == i
                row[f"left_R_pct_{kind}"] = 100.0 * float(res.left_r[mask].mean())
            rows.append(row)
    return rows


def write_lane_check(
    rows: Sequence[dict[str, Any]], stem: Path, runs: int, steps: int
) -> tuple[Path, Path]:
    """``stem.md`` (table and a note on the set-up) and ``stem.csv``; returns both paths."""
    from percorr.experiment.corrector_runs import write_csv
    from percorr.experiment.tables import markdown

    stem = Path(stem)
    path_csv = write_csv(rows, LANE_COLUMNS, stem.with_suffix(".csv"))

    def fmt(v: Any) -> str:
        return f"{v:.1f}" if isinstance(v, float) else str(v)

    head = [
        "error (θ/d_L/d_F)",
        "corrector",
        "runs",
        "left R %",
        "95% CI",
        "left R_lat %",
        "left R_long %",
        "lane dep. %",
        "collision %",
        "flagged steps",
    ]
    body = [
        [
            r["error"],
            r["choice"],
            str(r["runs"]),
            fmt(r["left_R_pct"]),
            f"[{r['ci_low_pct']:.1f}, {r['ci_high_pct']:.1f}]",
            fmt(r["left_R_lat_pct"]),
            fmt(r["left_R_long_pct"]),
            fmt(r["lane_departure_pct"]),
            fmt(r["collision_pct"]),
            str(r["flagged_steps"]),
        ]
        for r in rows
    ]
    kinds = [f"left R % ({k})" for k in ADVERSARY_KINDS]
    per_kind = [
        [r["error"], r["choice"], *(fmt(r[f"left_R_pct_{k}"]) for k in ADVERSARY_KINDS)]
        for r in rows
    ]
    system = LaneSystem()
    note = (
        f"{runs} runs x {steps} steps of 0.1 s, adversary kinds cycling over the runs "
        f"({', '.join(ADVERSARY_KINDS)}); exact box contract |e| <= error on (theta, d_L, d_F); "
        f"R = ellipse (|d_L| <= {system.d_limit} m) x {{d_F >= {system.d_safe} m}}, invariant "
        "under h* (Lyapunov). Written by `percorr theorem1-lane`.\n"
    )
    md = stem.with_suffix(".md")
    md.write_text(
        "## Theorem 1 on lane keeping with car following: the choice of x_hat or of the control\n\n"
        + markdown(head, body)
        + "\n"
        + markdown(["error", "corrector", *kinds], per_kind)
        + "\n"
        + note,
        encoding="utf-8",
    )
    return md, path_csv
