"""The `harness` command's entry point: the standard streams made usable before anything is
imported, then the CLI (harness/cli.py)."""

from __future__ import annotations

import os
import sys


def _reopen_closed_output() -> None:
    """A command started with its stdout or stderr closed (`harness run >&-`, a daemon) writes them
    to /dev/null instead: libraries that print (GLFW's loader, the workers' C code) would fail on a
    closed stream, and a run must do its work or say why, not die mid-way."""
    for fd, name in ((1, "stdout"), (2, "stderr")):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_WRONLY)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
            os.set_inheritable(fd, True)  # as the standard streams are: child processes get them too
            setattr(sys, name, open(fd, "w", buffering=1, closefd=False))


def main() -> None:
    _reopen_closed_output()
    try:
        from harness.cli import main as cli
    except RuntimeError as e:  # MuJoCo refuses a MUJOCO_GL it does not know when it is imported
        if "MUJOCO_GL" not in str(e):
            raise
        first = (str(e).strip().splitlines() or [""])[0]
        print(
            f"harness: error: {first}; MuJoCo takes egl, osmesa, glx or glfw on Linux (cgl on macOS, wgl on "
            "Windows), or disable; or leave MUJOCO_GL unset",
            file=sys.stderr,
        )
        sys.exit(2)
    cli()
