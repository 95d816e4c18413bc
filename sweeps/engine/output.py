"""Atomic output files with provenance (INTERFACE.md: command line, version, parameters).

A file appears complete or not at all: it is written to a temporary file in the same directory
(same filesystem, so the rename is atomic), flushed to disk, then moved over the target with
`os.replace`.

NetCDF is written by xarray's scipy engine, as NetCDF-3 with 64-bit offsets (int8 and float64
variables, inf kept, 4 GiB per variable). It is the one writer that a clean install of the
dependencies provides: h5netcdf >= 1.4 no longer pulls in h5py (it is the `h5netcdf[h5py]`
extra), and netCDF4 is not a dependency. Every reader opens these files (`xarray.open_dataset`
with any engine, ncdump), and the format does not depend on what else is installed.
"""

import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path

import reachset

NETCDF_ENGINE = "scipy"
# The invocation being served; `sweeps.cli.main` sets it (argv may come from a caller, not sys).
COMMAND_LINE: str | None = None
NETCDF_FORMAT = "NETCDF3_64BIT"


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside `path`; on success it replaces `path`, else it is removed."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it the usual permissions
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def provenance(parameters: dict, command_line: str | None = None) -> dict:
    """Attributes every data file carries: the exact command line, the version, the parameters
    (as JSON, since NetCDF attributes are flat)."""
    return {
        "command_line": command_line or COMMAND_LINE or " ".join(sys.argv),
        "reachset_version": reachset.__version__,
        "parameters": json.dumps(parameters, sort_keys=True),
    }


def write_netcdf(dataset, path, parameters: dict, command_line: str | None = None) -> Path:
    """Write an xarray Dataset to NetCDF atomically, with `provenance` merged into its attrs."""
    ds = dataset.copy()
    ds.attrs = {**dataset.attrs, **provenance(parameters, command_line)}
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine=NETCDF_ENGINE, format=NETCDF_FORMAT)
    return Path(path)


def save_figure(fig, path, **savefig_kw) -> Path:
    """Save a matplotlib figure atomically (format from the suffix of `path`)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig_kw)
    return Path(path)
