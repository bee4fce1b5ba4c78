"""``percorr --help`` and every command's help: grouped by workflow, plain text, no markup."""

from __future__ import annotations

import pytest
import typer

from percorr.cli import app
from percorr.cli._app import PANELS, plain_help, run_app

COMMANDS = list(typer.main.get_command(app).commands)  # type: ignore[attr-defined]
MARKUP = ("``", "`", ":class:", ":func:", ":mod:", ":data:", ":meth:")


def _help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert run_app([*argv, "--help"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("columns", ["80", "120"])
def test_root_help_groups_every_command_by_workflow(
    columns: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("COLUMNS", columns)
    text = _help([], capsys)
    starts = [text.index(f"─ {title} ─") for title in PANELS]
    assert starts == sorted(starts)  # the panels in workflow order
    assert "─ Commands ─" not in text  # no command left outside a panel
    for name in COMMANDS:
        assert f"│ {name} " in text
    assert max(len(line) for line in text.splitlines()) <= int(columns)
    assert not [m for m in MARKUP if m in text]


def test_every_command_sits_in_a_panel_in_the_order_users_meet_them() -> None:
    group = typer.main.get_command(app)
    by_panel: dict[str, list[str]] = {}
    for name, cmd in group.commands.items():  # type: ignore[attr-defined]
        by_panel.setdefault(cmd.rich_help_panel, []).append(name)
    assert list(by_panel) == list(PANELS)
    assert by_panel[PANELS[0]] == ["reproduce", "render", "episode", "evaluate"]
    assert by_panel[PANELS[2]][-1] == "evaluate-correctors"


@pytest.mark.parametrize("name", COMMANDS)
def test_command_help_is_plain_text(
    name: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("COLUMNS", "100")
    text = _help([name], capsys)
    assert f" {name} [OPTIONS]" in text
    found = [m for m in MARKUP if m in text]
    assert not found, f"percorr {name} --help shows {found}"


def test_brackets_in_help_texts_are_shown_as_written(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    assert "Length of every episode [s]" in _help(["collect"], capsys)
    assert "one [[scenario]] table each" in _help(["evaluate"], capsys)
    assert plain_help("a\n    b [m]\n\n    c") == "a b \\[m]\n\nc"
