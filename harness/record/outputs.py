"""The paths a command writes to, checked before anything is written: an output directory that
exists or can be made and is writable, an output file that is not a directory, a symbolic link
or something else than a regular file, and never a file inside a run directory (a run's own
files are written by the run alone)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from harness.record import results


class OutputError(ValueError):
    """An output path that cannot or must not be written (CLI: one line, exit 2)."""


def _cut(text: str) -> str:
    text = results.shown(text)
    return text if len(text) <= 80 else text[:60] + "..." + text[-17:]


def _fits(text: str, option: str) -> None:
    """Refuse a path longer than the system takes, or a name in it that is (one line, nothing made)."""
    limit = os.pathconf("/", "PC_PATH_MAX") if hasattr(os, "pathconf") else 4096
    name_limit = os.pathconf("/", "PC_NAME_MAX") if hasattr(os, "pathconf") else 255
    if len(os.fsencode(os.path.abspath(text))) >= limit:
        raise OutputError(f"{option} {_cut(text)}: the path is longer than this system takes ({limit} bytes)")
    long = [p for p in Path(text).parts if len(os.fsencode(p)) > name_limit]
    if long:
        raise OutputError(
            f"{option} {_cut(text)}: the name {_cut(long[0])} is longer than this system takes ({name_limit} bytes)"
        )


def writable_dir(text: str, option: str) -> Path:
    """`text` as a directory that exists or can be made, checked before anything is written."""
    if text.strip():
        _fits(text, option)
    if not text.strip():
        raise OutputError(f"{option} is empty; give a directory, e.g. {option} results")
    _refuse_misleading_links(text, option)
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {text}: exists and is not a directory")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{option} {text}: {parent} is a file, not a directory")
    # os.access says yes to root and knows nothing of read-only mounts or /proc: try it.
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".harness-probe-", dir=parent))
    except OSError as e:
        raise OutputError(f"{option} {text}: cannot write in {parent} ({e.strerror})") from None
    return path


def _refuse_misleading_links(text: str, option: str) -> None:
    """A path that does not lead where it reads: a dangling symbolic link (writing there would
    create its target, run after run), or '..' after a symbolic link (the system goes up from the
    link's target, the path as written from the link)."""
    parts = Path(text).parts
    for i in range(1, len(parts) + 1):
        prefix = Path(*parts[:i])
        if parts[i - 1] == ".." and i > 1 and os.path.islink(Path(*parts[: i - 1])):
            raise OutputError(
                f"{option} {_cut(text)}: '..' after the symbolic link {_cut(str(Path(*parts[: i - 1])))} leads to "
                f"{_cut(os.path.realpath(prefix))}, not where the path reads; give that directory itself"
            )
        if os.path.islink(prefix) and not prefix.exists():
            raise OutputError(
                f"{option} {_cut(text)}: {_cut(str(prefix))} is a symbolic link to {_cut(os.readlink(prefix))}, "
                "which does not exist; remove the link or give another directory"
            )


def writable_file(text: str, option: str) -> Path:
    """`text` as a file path whose directory exists or can be made."""
    path = Path(text)
    if not text.strip():
        raise OutputError(f"{option} is empty; give a file path")
    _fits(text, option)
    if path.is_dir():
        raise OutputError(f"{option} {text} is a directory; give a file path")
    if path.parent.exists() and not path.parent.is_dir():
        raise OutputError(f"{option} {text}: {path.parent} is a file, not a directory")
    writable_dir(str(path.parent), option)
    return path


def refuse_linked_dirs(paths: list[Path]) -> None:
    """Refuse a folder the command makes below the user's output directory (a figure's folder, its
    dotted line's) that is a symbolic link or not a directory: writing there would send the
    figure and its runs wherever the link points."""
    for path in paths:
        if os.path.islink(path):
            raise OutputError(f"{path} is a symbolic link; refusing to write through it (remove it or choose another --out)")
        if os.path.lexists(path) and not path.is_dir():
            raise OutputError(f"{path} exists and is not a directory; choose another --out")


def refuse_unsafe(paths: list[Path]) -> None:
    """Refuse (one line, nothing written) an output file that is a symbolic link, not a regular
    file, a file with other hard links, or that lies inside a run directory (a run's own files are
    never overwritten)."""
    for path in paths:
        if os.path.islink(path):
            raise OutputError(f"{path} is a symbolic link; refusing to write through it (remove it or choose another output)")
        if os.path.lexists(path) and not path.is_file():
            raise OutputError(f"{path} exists and is not a regular file; choose another output")
        if os.path.lexists(path) and os.lstat(path).st_nlink > 1:
            raise OutputError(f"{path} has other hard links (writing it would change a file elsewhere); choose another output")
        run = run_dir_holding(path)
        if run is not None:
            raise OutputError(f"{path} is inside the run directory {run}; write reader outputs outside run directories")


def run_dir_holding(path: Path) -> Path | None:
    """The run directory (one holding config.json, status.json or eval.csv) that `path` would be
    written into, if any."""
    parent = Path(os.path.realpath(path)).parent  # through links: a link to a run directory leads into it
    for d in [parent, *parent.parents]:
        if any(os.path.lexists(d / f) for f in (results.CONFIG, results.STATUS)):
            return d
    if os.path.lexists(parent / results.EVAL_CSV):
        return parent
    return None
