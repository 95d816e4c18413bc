"""Atomic, locked output files with provenance (command line, version, parameters; docs/data.md).

A file appears complete or not at all: it is written to a temporary file in the same directory
(`.NAME.tmpXXXX`, same filesystem, so the rename is atomic), flushed to disk, then moved over
the target with `os.replace`. The writer holds `NAME.lock` (`output_lock`, the `filelock`
package: an OS lock, released by the kernel when the process dies, even by SIGKILL), so two
commands writing the same output never race: the second is refused with one line (exit 2)
naming the holder. Under the lock, temporaries of this output that a killed earlier writer left
(`.NAME.tmp*`) are removed first. The lock file itself stays (it is empty but for the last
holder's pid and command line) and may be deleted when no command runs.

NetCDF is written by xarray's scipy engine, as NetCDF-3 with 64-bit offsets (int8 and float64
variables, inf kept, 4 GiB per variable). It is the one writer that a clean install of the
dependencies provides: h5netcdf >= 1.4 no longer pulls in h5py (it is the `h5netcdf[h5py]`
extra), and netCDF4 is not a dependency. Every reader opens these files (`xarray.open_dataset`
with any engine, ncdump), and the format does not depend on what else is installed.
"""

import contextlib
import glob
import json
import os
import socket
import sys
import tempfile
from pathlib import Path

import click
import filelock

import reachset

NETCDF_ENGINE = "scipy"
# The invocation being served; `sweeps.cli.main` sets it (argv may come from a caller, not sys).
COMMAND_LINE: str | None = None
NETCDF_FORMAT = "NETCDF3_64BIT"
# The metadata conventions every output follows: units and long_name on every variable and
# coordinate, flag_values / flag_meanings on labels (tests/test_sweep_metadata.py for sweeps).
CONVENTIONS = "CF-1.10"


class OutputBusy(click.ClickException):
    """Another process holds the output's lock (the CLI prints one line and exits 2)."""

    exit_code = 2


def lock_path(path) -> Path:
    """`OUT.lock` beside the output `OUT` (a file or a zarr folder)."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


def _write_owner(fd: int) -> None:
    note = f"pid {os.getpid()} on {socket.gethostname()}: {COMMAND_LINE or ' '.join(sys.argv)}"
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, (" ".join(note.split())[:500] + "\n").encode())


def lock_holder(path) -> str:
    """The note of the process that holds (or last held) the lock of output `path`."""
    try:
        note = lock_path(path).read_text(errors="replace").strip().splitlines()
    except OSError:
        note = []
    return note[0] if note else "a process that wrote no note"


@contextlib.contextmanager
def output_lock(path):
    """Hold `OUT.lock` while writing output `path`; OutputBusy if another process holds it."""
    lock = filelock.FileLock(lock_path(path), timeout=0, on_acquired=_write_owner)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise OutputBusy(
            f"{path} is being written by another process ({lock_holder(path)}); "
            f"its lock is {lock_path(path)}"
        ) from None
    try:
        yield
    finally:
        lock.release()


def remove_stale_temporaries(path) -> int:
    """Delete `.NAME.tmp*` beside `path`, left by a killed writer (call under its lock only)."""
    target = Path(path)
    stale = list(target.parent.glob(f".{glob.escape(target.name)}.tmp*"))
    for p in stale:
        with contextlib.suppress(FileNotFoundError, IsADirectoryError):
            p.unlink()
    return len(stale)


@contextlib.contextmanager
def atomic_path(path, lock: bool = True):
    """Yield a temporary path beside `path`; on success it replaces `path`, else it is removed.

    With `lock` (default) the output's lock is held throughout and stale temporaries of `path`
    are removed first; pass False only when the caller already holds `output_lock(path)`."""
    target = Path(path)
    with output_lock(target) if lock else contextlib.nullcontext():
        if lock:
            remove_stale_temporaries(target)
        with _atomic_path(target) as tmp:
            yield tmp


@contextlib.contextmanager
def _atomic_path(target: Path):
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
    """Attributes every data file carries: `Conventions` (CF-1.10), the exact command line, the
    version, the parameters (as JSON, since NetCDF attributes are flat)."""
    return {
        "Conventions": CONVENTIONS,
        "command_line": command_line or COMMAND_LINE or " ".join(sys.argv),
        "reachset_version": reachset.__version__,
        "parameters": json.dumps(parameters, sort_keys=True),
    }


def write_netcdf(
    dataset, path, parameters: dict, command_line: str | None = None, lock: bool = True
) -> Path:
    """Write an xarray Dataset to NetCDF atomically (`atomic_path`, locked unless the caller
    holds the lock), with `provenance` merged into its attrs."""
    ds = dataset.copy()
    ds.attrs = {**dataset.attrs, **provenance(parameters, command_line)}
    with atomic_path(path, lock=lock) as tmp:
        ds.to_netcdf(tmp, engine=NETCDF_ENGINE, format=NETCDF_FORMAT)
    return Path(path)


def save_figure(fig, path, **savefig_kw) -> Path:
    """Save a matplotlib figure atomically (format from the suffix of `path`)."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    with atomic_path(path, lock=False) as tmp:  # no lock file beside every figure
        fig.savefig(tmp, format=fmt, **savefig_kw)
    return Path(path)
