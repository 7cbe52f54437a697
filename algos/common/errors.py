"""An exception said in one line, for messages that must stay one line (the CLI's errors, a
failed check, a run's recorded failure)."""

from __future__ import annotations


def first_line(e: BaseException, limit: int | None = 160) -> str:
    """The first line of the exception's text, cut to `limit` characters ("" for none)."""
    return (str(e).strip().splitlines() or [""])[0][:limit]


def one_line(e: BaseException, limit: int = 160) -> str:
    """'Type: first line' (or just the type, for an exception without text)."""
    text = first_line(e, limit)
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
