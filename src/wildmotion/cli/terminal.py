"""Terminal output shared by the command-line interfaces: one rich console and its helpers."""

from __future__ import annotations

import logging
import sys
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

#: The console every command prints to. Text is never hard-wrapped (``soft_wrap``): a long path
#: or message stays on one line whatever the terminal's width, in logs and CI output too; only
#: tables are laid out to the width.
console = Console(soft_wrap=True)


def bold(value: Any) -> str:
    """``value`` as bold rich markup, its own text escaped (a path like ``out[run1]`` stays)."""
    return f"[bold]{escape(str(value))}[/]"


def error_text(err: Exception) -> str:
    """An error as rich markup, its message escaped."""
    return f"[bold red]error:[/] {escape(str(err))}"


def fail(err: Exception) -> NoReturn:
    """Print ``err`` and leave the command with exit code 1."""
    console.print(error_text(err))
    raise typer.Exit(code=1)


#: How typer formats help and usage errors: rich panels on a terminal; plain click text where
#: the output is not one (a log, a pipe, CI), so that no message is hard-wrapped at a width.
MARKUP_MODE = "rich" if sys.stdout.isatty() else None


class _ConsoleHandler(logging.Handler):
    """Log records as one console line each (``warning: ...``), never wrapped."""

    def emit(self, record: logging.LogRecord) -> None:
        colour = "red" if record.levelno >= logging.ERROR else "yellow"
        if record.levelno < logging.WARNING:
            colour = "dim"
        console.print(
            f"[{colour}]{record.levelname.lower()}:[/] {escape(self.format(record))}",
            soft_wrap=True,
        )


def setup_logging(verbose: bool) -> None:
    """Log records through the console: INFO and up with ``verbose``, else WARNING and up."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(message)s",
        handlers=[_ConsoleHandler()],
        force=True,
    )
