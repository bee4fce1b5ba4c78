"""The typer application object and the one place where user errors become exit code 2."""

from __future__ import annotations

import sys
from typing import Any

import typer

from percorr.errors import PercorrError


def _click_class(name: str) -> type[Exception]:
    """A click exception class found through typer's own API (typer >= 0.26 vendors click)."""
    for cls in typer.BadParameter.__mro__:
        if cls.__name__ == name:
            return cls
    raise ImportError(f"typer.BadParameter does not derive from a click {name}")  # pragma: no cover


_USAGE: tuple[type[Exception], ...] = (_click_class("UsageError"),)
_ABORT: tuple[type[BaseException], ...] = (typer.Abort,)
_EXIT: tuple[type[BaseException], ...] = (typer.Exit,)

app = typer.Typer(
    name="percorr",
    help="Runtime correction of learning-based perception with preimage perception contracts.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Runtime correction of learning-based perception with preimage perception contracts."""


def fail(message: str) -> None:
    """Print ``error: message`` to stderr and raise a clean exit with code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def run_app(argv: list[str] | None = None) -> int:
    """Run the app; map :class:`PercorrError` and bad usage to one line and exit code 2."""
    try:
        rv = app(args=argv, standalone_mode=False)
    except _USAGE as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare ``percorr``: the help text
            typer.echo(exc.format_message())  # type: ignore[attr-defined]
            return 0
        msg = exc.format_message().strip().splitlines()[-1]  # type: ignore[attr-defined]
        typer.echo(f"error: {msg}", err=True)
        return 2
    except _ABORT:
        typer.echo("aborted", err=True)
        return 130
    except _EXIT as exc:
        return int(exc.exit_code)  # type: ignore[attr-defined]
    except PercorrError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except FileNotFoundError as exc:
        typer.echo(f"error: file not found: {exc.filename or exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    return rv if isinstance(rv, int) else 0


def contract_option() -> Any:
    """The ``--contract`` option of the commands that can run the corrected observer."""
    return typer.Option(
        "",
        help="Corrected observer: a contract file (.pt) or a shipped name "
        "(default, paper_bnn). Default: the shipped default contract.",
    )


def parse_names(text: str) -> list[str]:
    """Split ``"T1,T2, T3"`` into ``["T1", "T2", "T3"]`` (empty items dropped)."""
    return [t.strip() for t in text.split(",") if t.strip()]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_app())
