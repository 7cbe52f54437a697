"""Plugins: the comma-separated modules of $HARNESS_PLUGINS, imported once per process (the CLI,
the Python API and every worker, which inherits the variable), before any task or algorithm is
looked up. A plugin may register an algorithm (`algos.register`) or a task
(`harness.tasks.register`). One that cannot be loaded (no such module, or it raised) is kept as a
one-line PluginError that `check` raises: loading never raises, so that the CLI can say it in
one line for every command.
"""

from __future__ import annotations

import importlib
import os

import algos
from algos.common.errors import one_line


class PluginError(Exception):
    """A plugin of $HARNESS_PLUGINS that cannot be loaded, or one that would replace an algorithm
    without saying so (the CLI: one line, exit 2)."""


_loaded = False
_error: PluginError | None = None


def load() -> None:
    """Import the plugins once (empty items, as a trailing comma leaves, are skipped)."""
    global _loaded, _error
    if _loaded:
        return
    _loaded = True  # before importing: a plugin importing harness.tasks calls back here
    for plugin in (p.strip() for p in os.environ.get("HARNESS_PLUGINS", "").split(",")):
        if not plugin:
            continue
        try:
            importlib.import_module(plugin)
        except algos.RegistryError as e:
            _error = PluginError(f"plugin {plugin!r} (HARNESS_PLUGINS): {e}")
        except ModuleNotFoundError as e:
            if e.name is not None and plugin != e.name and not plugin.startswith(e.name + "."):
                _error = PluginError(f"plugin {plugin!r} (HARNESS_PLUGINS) raised on import: {one_line(e)}")
            else:
                _error = PluginError(
                    f"HARNESS_PLUGINS names {plugin!r}, which is not an importable module (is its folder on PYTHONPATH?)"
                )
        except BaseException as e:  # noqa: BLE001 - whatever a plugin raises (SystemExit too), one line
            if isinstance(e, KeyboardInterrupt):
                raise
            _error = PluginError(f"plugin {plugin!r} (HARNESS_PLUGINS) raised on import: {one_line(e)}")
        if _error is not None:
            return


def check() -> None:
    """Load the plugins; raise PluginError if one could not be loaded."""
    load()
    if _error is not None:
        raise _error
