"""The severity map as saved results: reading ``severity.csv``, its cells and their classes,
the figure and the report page's items (drawn from the saved file, never rerun)."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from percorr.errors import ConfigError

__all__ = [
    "CELL_CLASSES",
    "Cell",
    "cell_table",
    "plot_severity_map",
    "read_severity_csv",
    "severity_report_items",
    "severity_summary",
]

CELL_CLASSES: Final = (
    "safe with h",
    "correction holds",
    "partly",
    "neither",
    "correction breaks",
)


def read_severity_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise ConfigError(f"severity map results not found: {path}")
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@dataclass(frozen=True)
class Cell:
    """One fog x rain cell: runs, and how many did not finish safely with h and corrected."""

    fog: float
    rain: float
    runs: int
    h_fail: int
    corrected_fail: int

    @property
    def kind(self) -> str:
        """One of :data:`CELL_CLASSES`."""
        if self.h_fail == 0:
            return "safe with h" if self.corrected_fail == 0 else "correction breaks"
        if self.corrected_fail == 0:
            return "correction holds"
        return "partly" if self.corrected_fail < self.h_fail else "neither"


def cell_table(rows: Sequence[Mapping[str, str]]) -> list[Cell]:
    """The cells of a ``severity.csv``, ordered fog then rain."""
    cells: dict[tuple[float, float], list[Mapping[str, str]]] = {}
    for r in rows:
        cells.setdefault((float(r["fog_density"]), float(r["precipitation"])), []).append(r)
    return [
        Cell(
            fog,
            rain,
            len(rs),
            sum(r["h_ok"] != "True" for r in rs),
            sum(r["corrected_ok"] != "True" for r in rs),
        )
        for (fog, rain), rs in sorted(cells.items())
    ]


_KIND_COLOUR: Final = {
    "safe with h": (0.82, 0.90, 0.82),
    "correction holds": (0.30, 0.69, 0.31),
    "partly": (0.99, 0.75, 0.25),
    "neither": (0.84, 0.19, 0.15),
    "correction breaks": (0.55, 0.35, 0.70),
}


def plot_severity_map(csv_path: Path, out: Path) -> Path:
    """Three heat maps over fog x rain from ``severity.csv``: runs that h fails, runs the
    corrected loop fails, and the cell's class; test weathers and E' (CW01-CW20) marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch
    from scipy.spatial import ConvexHull

    from percorr.sim.weather import CONTRACT_WEATHERS, TEST_WEATHERS, get_weather

    rows = read_severity_csv(csv_path)
    cells = cell_table(rows)
    fogs = sorted({c.fog for c in cells})
    rains = sorted({c.rain for c in cells})
    runs = max(c.runs for c in cells)
    base = rows[0]["base"]
    h = np.full((len(rains), len(fogs)), np.nan)
    k = np.full_like(h, np.nan)
    kind = np.zeros(h.shape, dtype=np.int64)
    for c in cells:
        i, j = rains.index(c.rain), fogs.index(c.fog)
        h[i, j], k[i, j] = c.h_fail, c.corrected_fail
        kind[i, j] = CELL_CLASSES.index(c.kind)
    fig, axes = plt.subplots(1, 3, figsize=(15.5, 5.0))
    extent = (-0.5, len(fogs) - 0.5, -0.5, len(rains) - 0.5)
    for ax, data, title in (
        (axes[0], h, "h alone"),
        (axes[1], k, "h corrected"),
    ):
        im = ax.imshow(data, origin="lower", cmap="Reds", vmin=0, vmax=runs, extent=extent)
        for i in range(len(rains)):
            for j in range(len(fogs)):
                v = int(data[i, j])
                colour = "white" if v > runs / 2 else "black"
                ax.text(j, i, f"{v}", ha="center", va="center", fontsize=8, color=colour)
        ax.set_title(f"{title}: runs not finished safely (of {runs})", fontsize=10)
        fig.colorbar(im, ax=ax, fraction=0.046)
    cmap = ListedColormap([_KIND_COLOUR[c] for c in CELL_CLASSES])
    axes[2].imshow(
        kind, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(CELL_CLASSES) - 0.5, extent=extent
    )
    for c in cells:
        i, j = rains.index(c.rain), fogs.index(c.fog)
        axes[2].text(j, i, f"{c.h_fail}→{c.corrected_fail}", ha="center", va="center", fontsize=7)
    axes[2].set_title("where h breaks and whether correction holds (h→corrected)", fontsize=10)
    axes[2].legend(
        handles=[Patch(color=_KIND_COLOUR[c], label=c) for c in CELL_CLASSES],
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
    )

    def to_axes(fog: float, rain: float) -> tuple[float, float]:
        return (
            float(np.interp(fog, fogs, np.arange(len(fogs)))),
            float(np.interp(rain, rains, np.arange(len(rains)))),
        )

    cw = np.array(
        [
            to_axes(get_weather(w).fog_density, get_weather(w).precipitation)
            for w in CONTRACT_WEATHERS
        ]
    )
    hull = ConvexHull(cw)
    poly = np.vstack([cw[hull.vertices], cw[hull.vertices[:1]]])
    for ax in axes:
        ax.plot(poly[:, 0], poly[:, 1], "--", color="tab:blue", lw=1.0)
        ax.plot(cw[:, 0], cw[:, 1], ".", color="tab:blue", ms=3)
        for w in TEST_WEATHERS:
            x, y = to_axes(get_weather(w).fog_density, get_weather(w).precipitation)
            ax.plot([x], [y], "k^", ms=5)
            ax.annotate(w, (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7)
        ax.set_xticks(range(len(fogs)), [f"{v:g}" for v in fogs], fontsize=7)
        ax.set_yticks(range(len(rains)), [f"{v:g}" for v in rains], fontsize=7)
        ax.set_xlabel("fog_density [%]")
        ax.set_ylabel("precipitation [%]")
    fig.suptitle(
        f"Severity map, base '{base}', {runs} runs per cell (tracks x controllers); "
        "blue: CW01-CW20 and their hull (E' in fog x rain), triangles: W1-W6 (own light)",
        fontsize=10,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def severity_summary(rows: Sequence[Mapping[str, str]]) -> dict[str, Any]:
    """Counts over the map: runs, failures with h and corrected, recovered, regressions, and
    cells per class."""
    h_fail = [r["h_ok"] != "True" for r in rows]
    c_fail = [r["corrected_ok"] != "True" for r in rows]
    cells = cell_table(rows)
    return {
        "runs": len(rows),
        "h_fail": sum(h_fail),
        "corrected_fail": sum(c_fail),
        "recovered": sum(a and not b for a, b in zip(h_fail, c_fail, strict=True)),
        "regressions": sum(b and not a for a, b in zip(h_fail, c_fail, strict=True)),
        "cells": len(cells),
        "cells_by_class": {k: sum(c.kind == k for c in cells) for k in CELL_CLASSES},
    }


def severity_report_items(folder: Path) -> tuple[list[Any], list[Any]]:
    """The report page's table and figure for a map in ``folder`` (empty if it has none):
    ``(tables, figures)`` of :class:`~percorr.experiment.report.ReportTable` /
    :class:`~percorr.experiment.report.ReportFigure`."""
    from percorr.experiment.report import ReportFigure, ReportTable

    csv_path = folder / "severity.csv"
    if not csv_path.is_file():
        return [], []
    rows = read_severity_csv(csv_path)
    s = severity_summary(rows)
    body = [
        ["runs", str(s["runs"])],
        ["not finished safely with h", str(s["h_fail"])],
        ["not finished safely corrected", str(s["corrected_fail"])],
        ["recovered by correction", f"{s['recovered']} / {s['h_fail']}"],
        ["regressions (h safe, corrected not)", str(s["regressions"])],
        *([f"cells: {k}", str(v)] for k, v in s["cells_by_class"].items()),
    ]
    text = (
        f"Fog density x precipitation over a '{rows[0]['base']}' base weather, every cell run "
        "on T1-T3 x C1-C3 with the grid's lead profile (percorr severity-map)."
    )
    table = ReportTable("Severity map", ["quantity", "value"], body, text)
    fig_path = folder / "severity_map.png"
    figures = []
    if fig_path.is_file():
        figures.append(
            ReportFigure(
                fig_path,
                "Severity map: runs not finished safely with h alone and corrected per fog x rain "
                "cell, and each cell's class (h→corrected failures).",
            )
        )
    return [table], figures
