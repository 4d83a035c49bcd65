"""VTK point clouds of a run's snapshots, for ParaView (through meshio, extra ``vtk``).

Each snapshot becomes one ``.vtu`` file (points at z = 0, one vertex cell per particle,
point data u, v, p, phase, speed); a ``.pvd`` collection beside them carries the snapshot
times, so ParaView opens the whole run as a time series.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import xarray as xr

__all__ = ["require_meshio", "write_vtk"]


def require_meshio():
    """Import meshio or raise ImportError with the install hint."""
    try:
        import meshio
    except ImportError as exc:
        raise ImportError("--vtk needs meshio: pip install 'sphlab[vtk]'") from exc
    return meshio


def _atomic_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_vtk(ds: xr.Dataset, outdir: str | Path, stem: str) -> Path:
    """Write every snapshot of a run dataset as ``outdir/stem_vtk/stem_NNNN.vtu`` and the
    collection ``outdir/stem.pvd`` (open that one in ParaView). Returns the .pvd path."""
    meshio = require_meshio()
    outdir = Path(outdir)
    folder = outdir / f"{stem}_vtk"
    folder.mkdir(parents=True, exist_ok=True)
    times = ds["snapshot_time"].values if "snapshot_time" in ds else np.zeros(0)
    n = int(ds.sizes.get("particle", 0))
    cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    entries = []
    for k in range(int(ds.sizes.get("snapshot", 0))):
        x = ds["x"].values[k]
        y = ds["y"].values[k]
        u = ds["u"].values[k].astype(float)
        v = ds["v"].values[k].astype(float)
        points = np.column_stack([x, y, np.zeros_like(x)]).astype(float)
        point_data = {"u": u, "v": v, "p": ds["p"].values[k].astype(float),
                      "phase": ds["phase"].values[k].astype(np.int32),
                      "speed": np.hypot(u, v),
                      "velocity": np.column_stack([u, v, np.zeros_like(u)])}
        name = f"{stem}_{k:04d}.vtu"
        mesh = meshio.Mesh(points, cells, point_data=point_data)
        tmp = folder / f".{name}.tmp.vtu"
        meshio.write(tmp, mesh, file_format="vtu")
        os.replace(tmp, folder / name)
        entries.append((float(times[k]) if k < times.size else float(k), f"{folder.name}/{name}"))
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, f in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(f)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    pvd = outdir / f"{stem}.pvd"
    _atomic_text(pvd, "\n".join(lines))
    return pvd
