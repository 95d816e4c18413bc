"""Keep MJX's "Failed to import warp" lines off the terminal.

``mujoco.mjx`` imports its optional Warp backend in ``mujoco/mjx/warp/__init__.py`` and, when the
``warp`` package is missing, calls ``print('Failed to import warp: ...')`` and
``print('Failed to import mujoco_warp: ...')``. These are bare prints (no logger, no environment
variable), and harmless: MJX then uses its JAX backend, which is what this project runs. So the
only way to silence them is to capture stdout while that one module executes.

`install()` adds a meta-path finder that does exactly that, for ``mujoco.mjx.warp`` only, and
re-emits every other line the module prints. It does not import MJX itself (``import nbody``
stays light); it acts whenever MJX is first imported, from nbody, the CLI, the figures or tests.
"""

import contextlib
import importlib.abc
import io
import sys

TARGET = "mujoco.mjx.warp"
NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


class _QuietFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname != TARGET:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def quiet_exec_module(module):
            buffer = io.StringIO()
            try:
                with contextlib.redirect_stdout(buffer):
                    exec_module(module)
            finally:
                kept = [
                    line
                    for line in buffer.getvalue().splitlines(keepends=True)
                    if not line.startswith(NOISE)
                ]
                sys.stdout.write("".join(kept))

        loader.exec_module = quiet_exec_module
        return spec


def install() -> None:
    """Install the finder once (idempotent)."""
    if not any(isinstance(finder, _QuietFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, _QuietFinder())
