"""What every command of the CLI says the same way: bad input as one line on stderr and exit
code 2, warnings on stderr, an output that could not be written as one line and exit code 1."""

from __future__ import annotations

import sys
import typing

import click


def fail(message: str) -> typing.NoReturn:
    """Bad input: one line on stderr, exit code 2, nothing touched."""
    click.echo(f"harness: error: {message}", err=True)
    sys.exit(2)


def warn(message: str) -> None:
    click.echo(f"harness: warning: {message}", err=True)


def csv_list(text: str | None) -> list[str]:
    return [x.strip() for x in (text or "").split(",") if x.strip()]


def output_failed(e: OSError) -> typing.NoReturn:
    """A reader's output could not be written (full disk, read-only): one line; no partial file
    is left (outputs are written to a temp file and renamed)."""
    where = f" {e.filename}" if e.filename else ""
    click.echo(f"harness: error: cannot write{where}: {e.strerror or e}", err=True)
    sys.exit(1)
