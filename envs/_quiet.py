"""Silences the two lines that mujoco-mjx prints on import when its optional `warp` backend is missing.

`mujoco.mjx.warp` (imported by `mujoco.mjx`, hence by brax) tries `import warp` and reports the failure with a
bare `print` to stdout ("Failed to import warp: ...", "Failed to import mujoco_warp: ..."); it is no logger, so a
logging filter cannot catch it. `install()` puts a finder on `sys.meta_path` that runs that one module's code with
stdout captured and writes back every captured line except those two. Nothing is imported until somebody imports
mujoco.mjx. With MAIRL_VERBOSE=1 nothing is installed and the lines are printed as before.
"""
from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import os
import sys

MODULE = "mujoco.mjx.warp"
SILENCED = ("Failed to import warp:", "Failed to import mujoco_warp:")


class _QuietLoader(importlib.abc.Loader):
    """The module's own loader, executing it with stdout filtered; every other attribute is the wrapped loader's."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        captured = io.StringIO()
        try:
            with contextlib.redirect_stdout(captured):
                self._loader.exec_module(module)
        finally:
            kept = [line for line in captured.getvalue().splitlines(keepends=True) if not line.startswith(SILENCED)]
            if kept:
                sys.stdout.write("".join(kept))


class _QuietFinder(importlib.abc.MetaPathFinder):
    """Finds MODULE as the normal path finder does, with its loader wrapped in _QuietLoader."""

    def find_spec(self, name, path, target=None):
        if name != MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None and not isinstance(spec.loader, _QuietLoader):
            spec.loader = _QuietLoader(spec.loader)
        return spec


def install() -> None:
    """Silence MODULE's import-time prints from now on (once per process; a no-op with MAIRL_VERBOSE=1)."""
    if os.environ.get("MAIRL_VERBOSE") == "1" or MODULE in sys.modules:
        return
    if not any(isinstance(f, _QuietFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietFinder())
