"""The typer application object, the help panels, and the one place where user errors become
exit code 2."""

from __future__ import annotations

import inspect
import re
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from typer.core import HAS_RICH
from typer.models import ParameterInfo

from percorr.errors import ConfigError, PercorrError

F = TypeVar("F", bound=Callable[..., Any])

# The panels of ``percorr --help``, by workflow, in this order (typer shows the panels in the
# order of their first command and the commands in the order they are registered: see the
# imports in percorr/cli/__init__.py).
RUN = "Run and reproduce"
DATA = "Data and contracts"
GUARANTEES = "Correctors and guarantees"
SEARCH = "Search and scale"
UTILITIES = "Utilities"
PANELS = (RUN, DATA, GUARANTEES, SEARCH, UTILITIES)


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


_PLAIN: set[int] = set()  # the options whose help plain_help has rewritten (they stay alive)
_RICH_TAG = re.compile(r"(\\*)(\[[a-z#/@][^[]*?])")


def plain_help(text: str) -> str:
    """Help text shown as written: paragraphs (split at blank lines) joined into single lines so
    that the terminal wraps them, and square brackets (units such as [s], [[scenario]]) escaped
    from rich markup."""
    paragraphs = [" ".join(p.split()) for p in inspect.cleandoc(text).split("\n\n")]
    joined = "\n\n".join(p for p in paragraphs if p)
    if not HAS_RICH:  # typer then prints click's plain help, which reads no markup
        return joined
    return _RICH_TAG.sub(lambda m: f"{m.group(1)}{m.group(1)}\\{m.group(2)}", joined)


def command(name: str | None = None, *, panel: str) -> Callable[[F], F]:
    """Register a function as a command in the help panel ``panel`` (one of :data:`PANELS`).

    The docstring's first paragraph is the one-line summary in ``percorr --help``; the docstring
    and every option's help are shown as plain text (:func:`plain_help`).
    """
    if panel not in PANELS:
        raise ValueError(f"unknown help panel {panel!r}; known: {', '.join(PANELS)}")

    def register(fn: F) -> F:
        for param in inspect.signature(fn).parameters.values():
            info = param.default
            if isinstance(info, ParameterInfo) and info.help and id(info) not in _PLAIN:
                info.help = plain_help(info.help)
                _PLAIN.add(id(info))  # once: escaping twice would show the escapes
        doc = plain_help(fn.__doc__ or "")
        registered: F = app.command(name, help=doc, rich_help_panel=panel)(fn)
        return registered

    return register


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
        "(default, bnn, paper_bnn). Default: the shipped default contract.",
    )


def corrector_option() -> Any:
    """The ``--corrector`` option of the commands that can run the corrected observer."""
    return typer.Option(
        "paper",
        help="Corrector of the corrected observer: paper (C_J with the paper's J), value, "
        "channelwise or robust (see evaluate-correctors).",
    )


def monitor_option() -> Any:
    """The ``--monitor/--no-monitor`` option of the commands that can run the corrected
    observer."""
    return typer.Option(
        False,
        "--monitor/--no-monitor",
        help="Corrected observer: pass its sets through the conformance monitor (slower, "
        "with a wider gap, while it fires).",
    )


def check_corrected_options(observer: str, contract: str, corrector: str, monitor: bool) -> None:
    """One-line errors for ``--contract``, ``--corrector`` or ``--monitor`` given without
    ``--observer corrected``, and for an unknown corrector."""
    from percorr.experiment.observers import CORRECTOR_CHOICES, OBSERVERS

    if observer not in OBSERVERS:
        fail(f"unknown observer {observer!r}; known: {', '.join(OBSERVERS)}")
    if corrector not in CORRECTOR_CHOICES:
        fail(f"unknown corrector {corrector!r}; known: {', '.join(CORRECTOR_CHOICES)}")
    if observer != "corrected":
        given = [
            flag
            for flag, on in (
                ("--contract", bool(contract)),
                ("--corrector", corrector != "paper"),
                ("--monitor", monitor),
            )
            if on
        ]
        if given:
            verb = "applies" if len(given) == 1 else "apply"
            fail(f"{' and '.join(given)} {verb} only to --observer corrected")


def parse_names(text: str) -> list[str]:
    """Split ``"T1,T2, T3"`` into ``["T1", "T2", "T3"]`` (empty items dropped)."""
    return [t.strip() for t in text.split(",") if t.strip()]


def seeds_option(default: str = "") -> Any:
    """The ``--seeds`` option: a count or a list of seeds."""
    return typer.Option(
        default,
        help="Run every scenario with several seeds: a count N (the seeds --seed, --seed + 1, "
        "..., --seed + N - 1) or a comma-separated list (0,3,7). Default: "
        + (f"{default} seeds." if default else "--seed only."),
    )


def parse_seeds(text: str, seed: int) -> list[int]:
    """The seeds of ``--seeds`` (``""``: ``[seed]``); a bad value is a one-line error."""
    text = text.strip()
    if not text:
        return [int(seed)]
    try:
        if "," not in text:
            n = int(text)
            if n < 1:
                raise ValueError
            return [int(seed) + k for k in range(n)]
        seeds = [int(t) for t in parse_names(text)]
    except ValueError:
        raise ConfigError(
            f"--seeds must be a positive count or a comma-separated list of integers, got {text!r}"
        ) from None
    if len(set(seeds)) != len(seeds) or any(s < 0 for s in seeds):
        raise ConfigError(f"--seeds must be distinct non-negative integers, got {text!r}")
    return seeds


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run_app())
