"""Render every figure: `python -m figures.render [NAME ...] [--out DIR]`.

A figure module is any module in `figures/` (other than this one and `common`) that defines a
callable `main(out_dir)`; modules added later are picked up without registering them here. Each
figure is rendered in turn in this process (jit caches are shared); a failing one is reported
and the others still run. The exit status is non-zero if any failed.
"""

import argparse
import importlib
import pkgutil
import sys
import time
import traceback
from pathlib import Path

try:  # the XLA CPU flag must be set before jax is imported (MJX figures; docs/performance.md)
    from sweeps.engine import xla_env  # noqa: F401
except ImportError:  # pragma: no cover - figures do not require the sweeps package
    pass

PACKAGE_DIR = Path(__file__).resolve().parent
NOT_FIGURES = {"common", "render", "__main__"}


def figure_names(package_dir=PACKAGE_DIR) -> list[str]:
    """Sorted names of the candidate figure modules in figures/ (not yet imported)."""
    modules = pkgutil.iter_modules([str(package_dir)])
    return sorted(
        m.name
        for m in modules
        if not m.ispkg and not m.name.startswith("_") and m.name not in NOT_FIGURES
    )


def render(name: str, out_dir) -> Path | None:
    """Import figures.<name> and run its main(out_dir); None if it is not a figure module."""
    module = importlib.import_module(f"figures.{name}")
    entry = getattr(module, "main", None)
    if not callable(entry):
        return None
    return entry(out_dir=str(out_dir))


def main(out_dir=PACKAGE_DIR, names=None) -> int:
    """Render the named figures (default: all found); returns the number that failed."""
    import matplotlib.pyplot as plt

    failed = []
    total = time.perf_counter()
    for name in names or figure_names():
        start = time.perf_counter()
        try:
            path = render(name, out_dir)
        except Exception:  # noqa: BLE001  keep going: one broken figure must not block the others
            traceback.print_exc()
            failed.append(name)
            print(f"FAILED  {name}", flush=True)
            continue
        finally:
            plt.close("all")
        if path is not None:
            print(f"{time.perf_counter() - start:6.1f} s  {name} -> {path}", flush=True)
    print(f"{time.perf_counter() - total:6.1f} s  total; failed: {', '.join(failed) or 'none'}")
    return len(failed)


def _cli(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m figures.render", description=__doc__)
    parser.add_argument("names", nargs="*", help="figure modules to render (default: all)")
    parser.add_argument("--out", default=str(PACKAGE_DIR), help="output folder (default: figures/)")
    args = parser.parse_args(argv)
    return 1 if main(args.out, args.names or None) else 0


if __name__ == "__main__":
    sys.exit(_cli())
