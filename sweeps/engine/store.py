"""Files of a sweep: per-chunk NetCDF files, the manifest, and the merged dataset.

Layout for `--out OUT.nc`: `OUT.nc.chunks/manifest.json` (config hash, sizes, config text) and
`OUT.nc.chunks/chunk_000123.nc`, each written atomically (`sweeps.engine.output.atomic_path`: temp file,
fsync, rename), so after a SIGKILL a chunk file is either complete or absent. A chunk counts as
done only if it opens and carries this sweep's config hash and its own index range.
"""

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
import xarray as xr

import reachset
from sweeps.engine import output
INDEX_DIM = "index"  # flat point index inside a chunk file


class Layout(NamedTuple):
    out: Path
    n_points: int
    chunk_size: int
    config_hash: str

    @property
    def folder(self) -> Path:
        return self.out.with_name(self.out.name + ".chunks")

    @property
    def manifest(self) -> Path:
        return self.folder / "manifest.json"

    @property
    def n_chunks(self) -> int:
        return -(-self.n_points // self.chunk_size)

    def bounds(self, k: int) -> tuple[int, int]:
        return k * self.chunk_size, min((k + 1) * self.chunk_size, self.n_points)

    def chunk(self, k: int) -> Path:
        return self.folder / f"chunk_{k:06d}.nc"


def read_manifest(layout: Layout) -> dict | None:
    try:
        return json.loads(layout.manifest.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}  # unreadable: cannot belong to any config


def write_manifest(layout: Layout, kind: str, config_text: str) -> None:
    layout.folder.mkdir(parents=True, exist_ok=True)
    data = {"config_hash": layout.config_hash, "kind": kind, "n_points": layout.n_points,
            "chunk_size": layout.chunk_size, "n_chunks": layout.n_chunks,
            "reachset_version": reachset.__version__, "config": config_text}
    with output.atomic_path(layout.manifest) as tmp:
        tmp.write_text(json.dumps(data, indent=1))


def remove_stale_temporaries(layout: Layout) -> int:
    """Delete temp files a killed run left behind (call before any process starts writing)."""
    stale = list(layout.folder.glob(".*.tmp*")) if layout.folder.is_dir() else []
    for path in stale:
        path.unlink(missing_ok=True)
    return len(stale)


def write_chunk(layout: Layout, k: int, results: dict, extra_dims: dict) -> None:
    lo, hi = layout.bounds(k)
    data = {}
    for name, value in results.items():
        value = np.asarray(value)
        if value.shape[:1] != (hi - lo,):
            raise ValueError(f"study result {name!r} has shape {value.shape}, expected "
                             f"({hi - lo}, ...)")
        data[name] = ((INDEX_DIM, *extra_dims.get(name, ())), value)
    ds = xr.Dataset(data, attrs={"config_hash": layout.config_hash, "lo": lo, "hi": hi})
    with output.atomic_path(layout.chunk(k)) as tmp:
        ds.to_netcdf(tmp, engine=output.NETCDF_ENGINE, format=output.NETCDF_FORMAT)


def read_chunk(layout: Layout, k: int) -> xr.Dataset | None:
    """The chunk's data if its file is complete and belongs to this sweep, else None."""
    lo, hi = layout.bounds(k)
    try:
        with xr.open_dataset(layout.chunk(k), engine=output.NETCDF_ENGINE,
                             mask_and_scale=False) as ds:
            ok = (ds.attrs.get("config_hash") == layout.config_hash
                  and int(ds.attrs.get("lo", -1)) == lo and int(ds.attrs.get("hi", -1)) == hi
                  and ds.sizes.get(INDEX_DIM) == hi - lo)
            return ds.load() if ok else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def is_done(layout: Layout, k: int) -> bool:
    return layout.chunk(k).exists() and read_chunk(layout, k) is not None


def finished(layout: Layout) -> bool:
    """The merged output exists and was made by this config."""
    try:
        with xr.open_dataset(layout.out, engine=output.NETCDF_ENGINE) as ds:
            return ds.attrs.get("config_hash") == layout.config_hash
    except (OSError, ValueError, KeyError, TypeError):
        return False


def merge(layout: Layout, dims: tuple, coords: dict, variables: dict) -> xr.Dataset:
    """One dataset over the sweep dims from all chunk files (in index order)."""
    parts = []
    for k in range(layout.n_chunks):
        ds = read_chunk(layout, k)
        if ds is None:
            raise RuntimeError(f"chunk {layout.chunk(k)} is missing or invalid")
        parts.append(ds)
    shape = tuple(len(coords[d][1]) if d in coords else layout.n_points for d in dims)
    data = {}
    for name in parts[0].data_vars:
        flat = np.concatenate([p[name].values for p in parts])
        extra, attrs = variables.get(name, ((), {}))
        data[name] = ((*dims, *extra), flat.reshape(shape + flat.shape[1:]), attrs)
    return xr.Dataset(data, coords=coords)
