"""Scenarios, weathers and tracks written back to the TOML forms that percorr reads.

The inverse of :func:`percorr.sim.scenario.load_scenarios_toml`,
:func:`percorr.sim.weather.load_weather_toml` and :func:`percorr.sim.track.load_track_toml`:
what these functions write reads back to equal objects. Floats are written with ``repr``, the
shortest text that parses back to the same bits, so a written scenario replays exactly.

Example::

    >>> from percorr.experiment.grid import grid_scenario
    >>> text = scenarios_toml([grid_scenario("T1", "W3", "C2")])
    >>> text.splitlines()[0]
    '[[scenario]]'
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from percorr.errors import ConfigError
from percorr.sim.lead import LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import Track
from percorr.sim.weather import WEATHER_FIELDS, Weather
from percorr.util.files import write_text_atomic

__all__ = [
    "lead_to_dict",
    "scenario_to_dict",
    "scenarios_toml",
    "toml_value",
    "track_toml",
    "weather_toml",
    "write_text_atomic",
]


def toml_value(value: object) -> str:
    """One TOML value: a string, bool, int, float (exact ``repr``), list or inline table."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"cannot write {value!r} ({type(value).__name__}) to TOML")


def lead_to_dict(lead: LeadProfile) -> dict[str, Any]:
    """The ``[scenario.lead]`` table of a profile (events as inline tables)."""
    return {
        "cruise_speed": float(lead.cruise_speed),
        "accel": float(lead.accel),
        "events": [
            {
                "start_time": float(e.start_time),
                "target_speed": float(e.target_speed),
                "decel": float(e.decel),
                "hold": float(e.hold),
            }
            for e in lead.events
        ],
    }


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Every field of a scenario as plain values (``None`` fields left out), lead included."""
    out: dict[str, Any] = {}
    for f in fields(Scenario):
        value = getattr(sc, f.name)
        if value is None:
            continue
        if f.name == "lead":
            out["lead"] = lead_to_dict(value)
        elif isinstance(value, float | int) and not isinstance(value, bool):
            out[f.name] = float(value) if f.name != "seed" else int(value)
        else:
            out[f.name] = value
    return out


def scenarios_toml(
    scenarios: Sequence[Scenario],
    relative_to: Path | None = None,
    comments: Sequence[str] = (),
    notes: Mapping[str, str] | None = None,
) -> str:
    """``[[scenario]]`` tables for :func:`~percorr.sim.scenario.load_scenarios_toml`.

    ``relative_to``: the folder the file will live in; track and weather paths below it are
    written relative to it (the loader resolves them against the file's folder), so the folder
    can be moved as a whole. ``comments`` open the file; ``notes[name]`` is written as a comment
    above that scenario's table.
    """
    lines = [f"# {c}" if c else "#" for c in comments]
    if lines:
        lines.append("")
    for sc in scenarios:
        d = scenario_to_dict(sc)
        if relative_to is not None:
            for key in ("track", "weather"):
                d[key] = _relative(d[key], relative_to)
        lead = d.pop("lead")
        if notes and sc.name in notes:
            lines.append(f"# {notes[sc.name]}")
        lines.append("[[scenario]]")
        lines.extend(f"{k} = {toml_value(v)}" for k, v in d.items())
        lines.append("[scenario.lead]")
        lines.extend(f"{k} = {toml_value(v)}" for k, v in lead.items())
        lines.append("")
    return "\n".join(lines)


def _relative(value: str, folder: Path) -> str:
    if not value.strip().lower().endswith(".toml"):
        return value
    path = Path(value)
    try:
        return path.resolve().relative_to(folder.resolve()).as_posix()
    except ValueError:
        return value


def weather_toml(weather: Weather, comment: str = "") -> str:
    """A weather file for :func:`~percorr.sim.weather.load_weather_toml` (all fourteen fields)."""
    lines = [f"# {comment}"] if comment else []
    lines.append(f"name = {toml_value(weather.name)}")
    lines.extend(f"{k} = {toml_value(float(getattr(weather, k)))}" for k in WEATHER_FIELDS)
    return "\n".join(lines) + "\n"


def track_toml(track: Track, comment: str = "") -> str:
    """A track file for :func:`~percorr.sim.track.load_track_toml`."""
    lines = [f"# {comment}"] if comment else []
    lines.append(f"name = {toml_value(track.name)}")
    lines.append(f"lane_width = {toml_value(float(track.lane_width))}")
    lines.append(f"start = {toml_value([float(track.x0), float(track.y0), float(track.yaw0)])}")
    for seg in track.segments:
        lines.append("")
        lines.append("[[segments]]")
        lines.append(f"kind = {toml_value(seg.kind)}")
        lines.append(f"length = {toml_value(float(seg.length))}")
        if seg.kind == "arc":
            lines.append(f"curvature = {toml_value(float(seg.curvature_start))}")
        elif seg.kind == "clothoid":
            lines.append(f"curvature_start = {toml_value(float(seg.curvature_start))}")
            lines.append(f"curvature_end = {toml_value(float(seg.curvature_end))}")
    return "\n".join(lines) + "\n"
