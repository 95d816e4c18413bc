"""The store of a sweep: one Zarr store whose blocks are written in place, with a checksum each.

Layout of `reachset sweep CONFIG --out F.zarr` (docs/sweeps.md):

* ``F.zarr/`` is a Zarr v3 group, created in full before the first block is written: every
  data variable over the study's dims (``*dims, *extra``), with zarr chunks of exactly one
  block, and every coordinate. Block k is written as a region of those arrays, so there is no
  merge step; disjoint blocks are disjoint zarr chunks, so several processes can write at once.
* ``F.zarr/_blocks/sha256`` (uint8, one zarr chunk per block): the SHA-256 of block k's bytes
  (`block_digest`), written after its data. All zeros: not written (a killed run). A block
  counts as done only if its data hash to the recorded digest (`Store.verify`).
* The root attributes: the config text and its hash, the package version, the seed, the
  command line, the block geometry, and ``complete`` (1 once every block verified at the end).
  ``xarray.open_zarr("F.zarr")`` opens a finished store lazily (dask, one chunk per block).

NetCDF outputs (``--format netcdf``, small sweeps) are built in a working store of the same
layout, ``F.nc.partial.zarr``, then written to ``F.nc`` atomically with the digests of every block
in its attributes (``block_sha256``), and the working store is removed.

Blocks. The flat point index (C order over the dims) is cut into blocks that are rectangular in
the dims (`Grid`): dims after the split dim are whole, the split dim is cut into runs of `rows`,
the dims before it are single indices. A block is a contiguous range of flat indices, at most
``chunk_size`` points, so a study computes it as ``compute(spec, lo, hi)``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import shutil
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

BLOCKS_GROUP = "_blocks"
DIGEST = "sha256"
DIGEST_SIZE = 32


class Grid(NamedTuple):
    """Block geometry of a sweep over `shape` (C order) with at most `chunk_size` points a block."""

    dims: tuple
    shape: tuple
    chunk_size: int

    @property
    def n_points(self) -> int:
        return math.prod(self.shape)

    @property
    def split(self) -> int:
        """The dim that is cut: the first whose trailing dims hold at most chunk_size points."""
        for j in range(len(self.shape)):
            if math.prod(self.shape[j + 1 :]) <= self.chunk_size:
                return j
        return max(0, len(self.shape) - 1)

    @property
    def rows(self) -> int:
        """Indices of the split dim per block."""
        if not self.shape:
            return 1
        j = self.split
        return max(1, min(self.shape[j], self.chunk_size // math.prod(self.shape[j + 1 :])))

    @property
    def chunks(self) -> tuple:
        """The zarr chunk shape over the dims (one block)."""
        if not self.shape:
            return ()
        j = self.split
        return (1,) * j + (self.rows,) + tuple(self.shape[j + 1 :])

    @property
    def _segments(self) -> int:
        return -(-self.shape[self.split] // self.rows) if self.shape else 1

    @property
    def n_blocks(self) -> int:
        if not self.shape:
            return 1
        return math.prod(self.shape[: self.split]) * self._segments

    def block(self, k: int) -> tuple[int, int, tuple]:
        """(lo, hi, region) of block k: flat indices lo..hi-1 and the slices over the dims."""
        if not 0 <= k < self.n_blocks:
            raise IndexError(k)
        if not self.shape:
            return 0, 1, ()
        j, rows = self.split, self.rows
        prefix, seg = divmod(k, self._segments)
        start = seg * rows
        count = min(rows, self.shape[j] - start)
        trailing = math.prod(self.shape[j + 1 :])
        lo = (prefix * self.shape[j] + start) * trailing
        lead = np.unravel_index(prefix, self.shape[:j]) if j else ()
        region = (
            tuple(slice(int(i), int(i) + 1) for i in lead)
            + (slice(start, start + count),)
            + (slice(None),) * (len(self.shape) - j - 1)
        )
        return lo, lo + count * trailing, region

    def block_shape(self, k: int) -> tuple:
        _, _, region = self.block(k)
        return tuple(len(range(*s.indices(n))) for s, n in zip(region, self.shape, strict=True))


def block_digest(arrays: dict) -> bytes:
    """SHA-256 over the variables of one block, in name order: name, dtype, shape and bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(
            name.encode()
            + b"\0"
            + a.dtype.str.encode()
            + b"\0"
            + json.dumps(a.shape).encode()
            + b"\0"
        )
        h.update(a.view(np.uint8).reshape(-1) if a.size else b"")
    return h.digest()


def dim_sizes(dims: tuple, coords: dict, n_points: int) -> tuple:
    """Sizes of the point dims from the 1-D coordinates along them (one dim may have none)."""
    sizes = {}
    for value in coords.values():
        vdims, data = value[0], value[1]
        vdims = (vdims,) if isinstance(vdims, str) else tuple(vdims)
        if len(vdims) == 1 and vdims[0] in dims:
            sizes[vdims[0]] = len(data)
    missing = [d for d in dims if d not in sizes]
    if len(missing) > 1:
        raise ValueError(f"dims {missing} have no coordinate to give their size")
    if missing:
        known = math.prod(sizes[d] for d in dims if d in sizes)
        sizes[missing[0]] = n_points // known
    shape = tuple(sizes[d] for d in dims)
    if math.prod(shape) != n_points:
        raise ValueError(f"dims {dims} of sizes {shape} do not hold {n_points} points")
    return shape


class Store:
    """A sweep store at `path` (a Zarr v3 group, see the module docstring)."""

    def __init__(self, path):
        self.path = Path(path)
        self._attrs = None

    # --- reading ---------------------------------------------------------------------------

    def exists(self) -> bool:
        return (self.path / "zarr.json").is_file()

    def attrs(self) -> dict | None:
        """The root attributes, or None if there is no readable store here."""
        import zarr

        if self._attrs is None:
            try:
                self._attrs = dict(zarr.open_group(self.path, mode="r").attrs)
            except Exception:  # noqa: BLE001  (anything unreadable is "not a store")
                return None
        return self._attrs

    def created(self) -> bool:
        """Whether `create` ran to its end (its last step makes the digest array)."""
        try:
            self._group()[f"{BLOCKS_GROUP}/{DIGEST}"]
        except Exception:  # noqa: BLE001  (a creation that was killed)
            return False
        return True

    def consolidated(self) -> bool:
        try:
            meta = json.loads((self.path / "zarr.json").read_text())
        except (OSError, ValueError):
            return False
        return bool(meta.get("consolidated_metadata"))

    def grid(self) -> Grid:
        a = self.attrs() or {}
        return Grid(tuple(a["sweep_dims"]), tuple(a["sweep_shape"]), int(a["chunk_size"]))

    def _group(self, mode="r"):
        import zarr

        return zarr.open_group(self.path, mode=mode)

    def digests(self) -> np.ndarray:
        """(n_blocks, 32) uint8 of the recorded digests (zeros: not written or unreadable)."""
        group = self._group()
        arr = group[f"{BLOCKS_GROUP}/{DIGEST}"]
        try:
            return np.asarray(arr[...])
        except Exception:  # noqa: BLE001  (a damaged digest chunk: read them one by one)
            out = np.zeros(arr.shape, np.uint8)
            for k in range(arr.shape[0]):
                with contextlib.suppress(Exception):
                    out[k] = arr[k]
            return out

    def read_block(self, k: int, group=None) -> dict | None:
        """The stored arrays of block k (as written), or None if a chunk cannot be read."""
        group = group or self._group()
        grid = self.grid()
        _, _, region = grid.block(k)
        names = self.attrs()["block_variables"]
        out = {}
        try:
            for name in names:
                arr = group[name]
                out[name] = np.asarray(arr[region + (slice(None),) * (arr.ndim - len(region))])
        except Exception:  # noqa: BLE001  (a damaged chunk)
            return None
        return out

    def verify(self, blocks=None) -> dict[int, str]:
        """{k: "ok" | "missing" | "bad"} for `blocks` (default all): "bad" means the data of a
        block whose digest was recorded do not hash to it (changed or damaged since)."""
        grid = self.grid()
        blocks = range(grid.n_blocks) if blocks is None else blocks
        recorded = self.digests()
        group = self._group()
        status = {}
        for k in blocks:
            if not recorded[k].any():
                status[k] = "missing"
                continue
            data = self.read_block(k, group)
            ok = data is not None and block_digest(data) == bytes(recorded[k])
            status[k] = "ok" if ok else "bad"
        return status

    # --- writing (under the output's lock, or by the peers of process 0) --------------------

    def create(self, grid: Grid, first: dict, coords: dict, variables: dict, attrs: dict):
        """Create every array of the sweep (no data yet) from the results of one block `first`
        (they give each variable's dtype and trailing shape), the coordinates and attributes."""
        import dask.array as da
        import xarray as xr

        data = {}
        for name, value in first.items():
            value = np.asarray(value)
            extra, var_attrs = variables.get(name, ((), {}))
            extra = tuple(extra)
            if value.ndim - 1 != len(extra):
                raise ValueError(
                    f"study result {name!r} has shape {value.shape}, expected "
                    f"(points, {', '.join(extra)})"
                )
            shape = grid.shape + value.shape[1:]
            chunks = grid.chunks + value.shape[1:]
            data[name] = (
                (*grid.dims, *extra),
                da.zeros(shape, dtype=value.dtype, chunks=chunks),
                var_attrs,
            )
        coords = {n: _plain(c) for n, c in coords.items()}
        ds = xr.Dataset(
            data,
            coords=coords,
            attrs={
                **attrs,
                "sweep_dims": list(grid.dims),
                "sweep_shape": list(grid.shape),
                "chunk_size": grid.chunk_size,
                "n_blocks": grid.n_blocks,
                "block_variables": sorted(first),
                "complete": 0,
            },
        )
        if self.path.exists():
            shutil.rmtree(self.path)
        ds.to_zarr(self.path, mode="w-", compute=False, consolidated=False, zarr_format=3)
        self._attrs = None
        group = self._group("r+")
        blocks = group.create_group(BLOCKS_GROUP)
        blocks.attrs["about"] = (
            "sha256 of each block's bytes (sweeps.engine.store.block_digest); zeros: not written"
        )
        blocks.create_array(
            DIGEST,
            shape=(grid.n_blocks, DIGEST_SIZE),
            dtype="uint8",
            chunks=(1, DIGEST_SIZE),
            fill_value=0,
        )

    def write_block(self, k: int, results: dict, group=None) -> None:
        """Write block k's results (each of shape (hi - lo, *extra)) into its region, then its
        digest. A kill in between leaves the digest unwritten: the block is recomputed."""
        group = group or self._group("r+")
        grid = self.grid()
        lo, hi, region = grid.block(k)
        shape = grid.block_shape(k)
        names = self.attrs()["block_variables"]
        if sorted(results) != names:
            raise ValueError(f"study results {sorted(results)} differ from the store's {names}")
        arrays = {}
        for name in names:
            arr = group[name]
            value = np.asarray(results[name])
            if value.shape[:1] != (hi - lo,) or value.shape[1:] != arr.shape[len(shape) :]:
                raise ValueError(
                    f"study result {name!r} has shape {value.shape}, expected "
                    f"({hi - lo}, {', '.join(map(str, arr.shape[len(shape) :]))})"
                )
            if value.dtype != arr.dtype:
                raise ValueError(
                    f"study result {name!r} is {value.dtype}, the store holds {arr.dtype}"
                )
            value = value.reshape(shape + value.shape[1:])
            arr[region + (slice(None),) * (arr.ndim - len(region))] = value
            arrays[name] = value
        group[f"{BLOCKS_GROUP}/{DIGEST}"][k] = np.frombuffer(block_digest(arrays), np.uint8)

    def reopen(self) -> None:
        """Mark a finished store unfinished again (before blocks of it are recomputed)."""
        self._group("r+").attrs["complete"] = 0
        self._attrs = None

    def forget(self, k: int) -> None:
        """Clear block k's digest (it will be recomputed)."""
        self._group("r+")[f"{BLOCKS_GROUP}/{DIGEST}"][k] = np.zeros(DIGEST_SIZE, np.uint8)

    def finish(self, attrs: dict) -> None:
        """Mark the store complete (after every block verified) and consolidate its metadata,
        so that `xarray.open_zarr` opens it without a warning."""
        import zarr

        group = self._group("r+")
        group.attrs.update({**attrs, "complete": 1})
        self._attrs = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            zarr.consolidate_metadata(self.path)

    def remove_partials(self) -> int:
        """Delete the temp files (``*.partial``) a killed writer left inside the store."""
        stale = list(self.path.rglob("*.partial")) if self.path.is_dir() else []
        for p in stale:
            p.unlink(missing_ok=True)
        return len(stale)

    def open(self):
        """The store as a lazy xarray Dataset (dask arrays, one chunk per block)."""
        import xarray as xr

        consolidated = bool((self.attrs() or {}).get("complete"))
        return xr.open_zarr(self.path, consolidated=consolidated)

    def to_dataset(self):
        """The whole store in memory, strings as numpy unicode (for NetCDF)."""
        ds = self.open().load()
        strings = {
            name: (ds[name].dims, np.array(ds[name].values.tolist(), dtype=str), ds[name].attrs)
            for name in ds.variables
            if ds[name].dtype.kind in "OT"
        }
        coords = {n: v for n, v in strings.items() if n in ds.coords}
        ds = ds.assign_coords(coords)
        for name, value in strings.items():
            if name not in coords:
                ds[name] = value
        for var in ds.variables.values():  # zarr keeps attributes as JSON: plain ints
            if "flag_values" in var.attrs:  # CF: flag_values have the variable's type
                var.attrs["flag_values"] = np.asarray(var.attrs["flag_values"], var.dtype)
        return ds


def _plain(coord):
    """A study coordinate (dims, values) with string values as object arrays (zarr's variable
    length strings; fixed-width unicode has no zarr v3 spec yet)."""
    dims, values = coord[0], np.asarray(coord[1])
    if values.dtype.kind == "U":
        values = values.astype(object)
    return (dims, values, *coord[2:])


def netcdf_digests(path, grid: Grid, names) -> dict[int, bytes] | None:
    """Digest of every block of a finished NetCDF sweep output (None if unreadable)."""
    import xarray as xr

    from sweeps.engine import output

    try:
        with xr.open_dataset(path, engine=output.NETCDF_ENGINE, mask_and_scale=False) as ds:
            values = {n: ds[n].values for n in names}
    except Exception:  # noqa: BLE001
        return None
    out = {}
    for k in range(grid.n_blocks):
        _, _, region = grid.block(k)
        out[k] = block_digest({n: v[region] for n, v in values.items()})
    return out
