"""Write a conformance report (rows from :func:`percorr.contracts.conformance_rows`) as CSV + MD.

``<stem>.csv``: one line per (data set, dimension), every field of
:class:`~percorr.contracts.report.ConformanceRow`. ``<stem>.md``: one line per data set: joint
coverage with its interval, each column's coverage with its interval, and each column's mean set
width (and, for a column with opened sets, the bounded mean width and the share opened).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

from percorr.contracts import PairDataset
from percorr.contracts.report import ConformanceRow, conformance_rows
from percorr.errors import ConfigError
from percorr.runtime.corrector import Contract

__all__ = ["conformance_report", "markdown_table", "write_conformance_report"]


def _ci(r: ConformanceRow) -> str:
    return f"{r.coverage:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}]"


def _cluster(r: ConformanceRow) -> str:
    if r.groups is None or r.cluster_low is None or r.cluster_high is None:
        return "-"
    return f"[{r.cluster_low:.3f}, {r.cluster_high:.3f}] ({r.groups} episodes)"


def _width(r: ConformanceRow) -> str:
    if r.mean_width is None:
        return "-"
    if not r.open_share:
        return f"{r.mean_width:.3g}"
    b = "-" if r.mean_width_bounded is None else f"{r.mean_width_bounded:.3g}"
    return f"{b} ({100 * r.open_share:.0f} % open)"


def markdown_table(rows: Sequence[ConformanceRow]) -> str:
    """The wide Markdown table: one line per data set, in the order of ``rows``."""
    if not rows:
        raise ConfigError("no rows to write")
    dims = list(dict.fromkeys(r.dimension for r in rows if r.dimension != "all"))
    by: dict[str, dict[str, ConformanceRow]] = {}
    for r in rows:
        by.setdefault(r.dataset, {})[r.dimension] = r
    level = rows[0].ci_level
    clustered = any(r.groups is not None for r in rows)
    head = ["data", "n", f"coverage [{100 * level:.0f} % CI]"]
    head += ["cluster bootstrap over episodes"] if clustered else []
    head += [f"{d} coverage" for d in dims] + [f"{d} width" for d in dims]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, rs in by.items():
        a = rs["all"]
        cells = [name, str(a.n), _ci(a)] + ([_cluster(a)] if clustered else [])
        cells += [_ci(rs[d]) for d in dims] + [_width(rs[d]) for d in dims]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_conformance_report(
    rows: Sequence[ConformanceRow], out_stem: Path | str, title: str, notes: str = ""
) -> tuple[Path, Path]:
    """Write ``<stem>.csv`` and ``<stem>.md``; returns both paths."""
    if not rows:
        raise ConfigError("no rows to write")
    stem = Path(out_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = stem.with_suffix(".csv"), stem.with_suffix(".md")
    dicts = [r.as_dict() for r in rows]
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for d in dicts for k in d)))
        w.writeheader()
        w.writerows(dicts)
    text = [f"## {title}", "", markdown_table(rows)]
    if notes:
        text += ["", notes]
    md_path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return csv_path, md_path


def conformance_report(
    contract: Contract,
    datasets: Mapping[str, PairDataset],
    out_stem: Path | str,
    *,
    title: str = "Conformance of the contract",
    notes: str = "",
    calibrated: bool = True,
    cluster: bool = False,
) -> list[ConformanceRow]:
    """:func:`conformance_rows` + :func:`write_conformance_report` in one call; returns the rows."""
    rows = conformance_rows(contract, datasets, calibrated=calibrated, cluster=cluster)
    write_conformance_report(rows, out_stem, title, notes)
    return rows
