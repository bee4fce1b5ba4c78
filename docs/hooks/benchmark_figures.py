"""mkdocs hook: serve the figures under benchmarks/ at benchmarks/ in the site.

The pages show them with links like ``![...](benchmarks/severity_map_day.png)``; the figures
stay where the benchmark runs write them (nothing under benchmarks/ is copied by hand).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

_ROOT = Path(__file__).resolve().parents[2]
_FIGURES = _ROOT / "benchmarks"


def on_files(files: Files, config: Any) -> Files:
    for png in sorted(_FIGURES.rglob("*.png")):
        uri = png.relative_to(_ROOT).as_posix()
        files.append(
            File(uri, src_dir=str(_ROOT), dest_dir=config["site_dir"], use_directory_urls=False)
        )
    return files
