"""``results/report.html``: one self-contained page with the tables, summary and figures.

The page is rendered with Jinja2 from the package template ``data/templates/report.html.j2``;
still images are embedded as data URIs; animations (GIFs, several MB) are linked relative to
the page, so keep the page in its results folder. It is built
from files already written (tables, summary, figures), so it can be rebuilt without rerunning.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2

import percorr

__all__ = ["ReportFigure", "ReportTable", "render_report", "summary_rows"]

_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}


@dataclass(frozen=True)
class ReportTable:
    title: str
    header: Sequence[str]
    body: Sequence[Sequence[str]]
    text: str = ""


@dataclass(frozen=True)
class ReportFigure:
    path: Path
    caption: str
    src: str = field(default="", compare=False)


def _data_uri(path: Path) -> str:
    mime = _MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _source(path: Path, folder: Path) -> str:
    """Still images are embedded; animations (large) are linked relative to the page."""
    if path.suffix.lower() == ".gif":
        try:
            return path.resolve().relative_to(folder.resolve()).as_posix()
        except ValueError:
            return path.resolve().as_uri()
    return _data_uri(path)


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.{digits}f}"
    return str(v)


def _conformance(s: Mapping[str, Any]) -> str:
    c = s.get("conformance", {}).get("test_weathers")
    if not c:
        return "–"
    if "ci_low" not in c:
        return f"{c['coverage']:.3f}"
    return f"{c['coverage']:.3f} [{c['ci_low']:.3f}, {c['ci_high']:.3f}]"


def _held_out(s: Mapping[str, Any]) -> str:
    c = s.get("conformance", {}).get("held_out_D")
    if not c:
        return "–"
    return f"{c['coverage']:.3f} [{c['ci_low']:.3f}, {c['ci_high']:.3f}]"


def summary_rows(runs: Mapping[str, Mapping[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and rows comparing the headline numbers of several summaries with the paper's.

    ``runs`` maps a column label (e.g. a contract name) to a
    :func:`~percorr.experiment.tables.summary` dict; the paper's numbers are those stored in it.
    """
    paper = next(iter(runs.values()))["paper"]
    spec: list[tuple[str, Any, str]] = [
        ("scenarios", lambda s: s["scenarios"], str(paper["scenarios"])),
        ("unsafe with h", lambda s: s["unsafe_with_h"], str(paper["unsafe_with_h"])),
        (
            "recovered by correction",
            lambda s: f"{s['recovered']} / {s['unsafe_with_h']}",
            f"{paper['recovered']} / {paper['unsafe_with_h']}",
        ),
        (
            "regressions (safe with h, unsafe corrected)",
            lambda s: s["regressions"],
            str(paper["regressions"]),
        ),
        (
            "mean time increase over the recovered [%]",
            lambda s: _fmt(s["mean_time_increase_pct"]),
            _fmt(paper["mean_time_increase_pct"]),
        ),
        ("coverage on held-out pairs of D [95% CI]", _held_out, "–"),
        (
            "conformance on the test weathers [95% CI]",
            _conformance,
            f"{paper['conformance_test_weathers']:.3f}",
        ),
        (
            "closed-loop coverage (steps of the corrected runs with the true state in the set)",
            lambda s: _fmt(s["mean_set_coverage_corrected"], 3),
            "–",
        ),
        (
            "steps with no candidate inside R (fallback)",
            lambda s: _fmt(s["mean_fallback_rate_corrected"], 3),
            "–",
        ),
    ]
    rows = [[label] + [str(get(s)) for s in runs.values()] + [ref] for label, get, ref in spec]
    return [*runs, "paper"], rows


def render_report(
    out: str | Path,
    *,
    summaries: Mapping[str, Mapping[str, Any]],
    tables: Sequence[ReportTable],
    figures: Sequence[ReportFigure],
    files: Sequence[str] = (),
    seed: int = 0,
    intro: str = "",
    world_note: str = "",
) -> Path:
    """Render the report page to ``out`` (figures that do not exist are skipped)."""
    text = resources.files("percorr").joinpath("data/templates/report.html.j2").read_text("utf-8")
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    template = env.from_string(text)
    cols, rows = summary_rows(summaries)
    path = Path(out)
    figs = [
        {"src": _source(Path(f.path), path.parent), "caption": f.caption}
        for f in figures
        if Path(f.path).is_file()
    ]
    html = template.render(
        intro=intro,
        world_note=world_note,
        summary_cols=cols,
        summary_rows=rows,
        tables=tables,
        figures=figs,
        files=list(files),
        version=percorr.__version__,
        seed=seed,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
