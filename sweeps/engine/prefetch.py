"""Imports started in a background thread, for a command whose next step waits without
holding the GIL.

`reachset sets` loads its compiled programs first (XLA deserializes the executables with the
GIL released, about 1.3 s for the extremal raster) and builds its xarray Dataset last; xarray
imports pandas, and dask when it is installed (``xarray.namedarray.pycompat``), 0.6-0.8 s on
this machine's CPU. Importing them in a thread meanwhile hides that time (measured: the load
and the import together 1.31 s instead of 2.1 s in one process). Python's import lock makes
this safe: a module that the main thread needs while the thread is importing it is waited for,
never imported twice. A failed import is left for the main thread to raise where it imports.
"""

import importlib
import threading


def _import_all(names: tuple[str, ...]) -> None:
    for name in names:
        try:
            importlib.import_module(name)
        except Exception:  # the main thread's own import raises it, where it is needed
            return


def prefetch(*names: str) -> threading.Thread:
    """Start importing the modules `names` (in order) in a daemon thread; return it."""
    thread = threading.Thread(target=_import_all, args=(names,), name="prefetch", daemon=True)
    thread.start()
    return thread
