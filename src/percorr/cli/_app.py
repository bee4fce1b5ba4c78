"""The typer application object and the one place where user errors become exit code 2."""

from __future__ import annotations

import sys

import click
import typer

from percorr.errors import PercorrError

try:  # recent typer releases carry their own copy of click
    from typer._click import exceptions as _tc
except ImportError:  # pragma: no cover - older typer uses click itself
    _tc = click.exceptions  # type: ignore[no-redef,misc]

_USAGE: tuple[type[Exception], ...] = (click.exceptions.UsageError, _tc.UsageError)
_ABORT: tuple[type[BaseException], ...] = (click.exceptions.Abort, typer.Abort)
_EXIT: tuple[type[BaseException], ...] = (click.exceptions.Exit, typer.Exit)
_NO_ARGS: tuple[type[Exception], ...] = tuple(
    m.NoArgsIsHelpError for m in (click.exceptions, _tc) if hasattr(m, "NoArgsIsHelpError")
)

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
    except _NO_ARGS as exc:
        typer.echo(exc.format_message())  # type: ignore[attr-defined]
        return 0
    except _USAGE as exc:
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


def parse_names(text: str) -> list[str]:
    """Split ``"T1,T2, T3"`` into ``["T1", "T2", "T3"]`` (empty items dropped)."""
    return [t.strip() for t in text.split(",") if t.strip()]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_app())
