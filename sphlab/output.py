"""Run datasets: xarray in memory, netCDF4 on disk (written atomically)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from . import __version__
from .config import to_yaml
from .registry import plugin_name


def versions() -> dict[str, str]:
    import netCDF4
    import pyamg
    import scipy

    return {"sphlab_version": __version__, "numpy_version": np.__version__,
            "scipy_version": scipy.__version__, "pyamg_version": pyamg.__version__,
            "xarray_version": xr.__version__, "netcdf4_version": netCDF4.__version__}


def _attr(value: Any) -> Any:
    """netCDF attributes take str, numbers and 1-D arrays only."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    return repr(value)


def run_dataset(sim) -> xr.Dataset:
    """Assemble the run dataset of a :class:`sphlab.simulation.Simulation`."""
    from .simulation import SNAPSHOT_VARS, TIME_VARS

    rec = sim.records
    t = np.asarray(rec["time"], dtype=float)
    data_vars: dict[str, Any] = {}
    for k, (units, long_name) in TIME_VARS.items():
        data_vars[k] = xr.Variable("time", np.asarray(rec[k], dtype=float),
                                   {"units": units, "long_name": long_name})
    diag_attrs = sim.scene.diagnostic_attrs()
    for k, vals in sim.diag_records.items():
        a = diag_attrs.get(k, {})
        data_vars[k] = xr.Variable("time", np.asarray(vals, dtype=float),
                                   {"units": a.get("units", "1"),
                                    "long_name": a.get("long_name", k)})
    snaps = sim.snapshots
    for k, (units, long_name) in SNAPSHOT_VARS.items():
        arr = np.stack([s[k] for s in snaps]) if snaps else np.zeros((0, sim.setup.n))
        if k == "phase":
            arr = arr.astype(np.int8)
        data_vars[k] = xr.Variable(("snapshot", "particle"), arr,
                                   {"units": units, "long_name": long_name})
    for name in ("m", "rho", "mu"):
        units = {"m": "kg m-1", "rho": "kg m-2", "mu": "Pa s"}[name]
        long_name = {"m": "particle mass (per unit depth)", "rho": "rest density",
                     "mu": "dynamic viscosity"}[name]
        data_vars[f"particle_{name}"] = xr.Variable(
            "particle", np.asarray(getattr(sim.setup, name), dtype=float),
            {"units": units, "long_name": long_name})
    coords = {
        "time": xr.Variable("time", t, {"units": "s", "long_name": "simulated time"}),
        "snapshot_time": xr.Variable("snapshot", np.asarray(sim.snap_times, dtype=float),
                                     {"units": "s", "long_name": "time of the snapshot"}),
        "particle": xr.Variable("particle", np.arange(sim.setup.n),
                                {"units": "1", "long_name": "particle index"}),
    }
    cfg = sim.cfg
    st = sim.status
    steps = np.asarray(rec["step_seconds"][1:], dtype=float)
    attrs: dict[str, Any] = {
        "Conventions": "CF-1.8",
        "title": f"sphlab run: {cfg.scene.name}",
        "status": st.status if st.status != "interrupted" else "failed",
        "status_reason": st.reason or ("interrupted" if st.status == "interrupted" else ""),
        "status_step": int(st.step),
        "status_particles": np.asarray(st.particles[:20] or [-1], dtype=np.int64),
        "config": to_yaml(cfg),
        "n_particles": int(sim.setup.n),
        "n_steps": int(sim.state.step),
        "dt": float(sim.dt),
        "h": float(sim.h),
        "dx": float(sim.setup.dx),
        "bounds": np.asarray(sim.setup.bounds, dtype=float),
        "kernel": plugin_name(sim.kernel),
        "laplacian": plugin_name(sim.laplacian),
        "solver": plugin_name(sim.solver),
        "scene": plugin_name(sim.scene),
        "wall_seconds": float(getattr(sim, "wall_seconds", 0.0)),
        "median_step_seconds": float(np.median(steps)) if steps.size else 0.0,
        "two_phase_path": int(not sim.stepper.uniform),
    }
    for group, obj in (("kernel", sim.kernel), ("laplacian", sim.laplacian),
                       ("solver", sim.solver), ("scene", sim.scene)):
        for k, v in obj.get_params().items():
            attrs[f"{group}_{k}"] = _attr(v)
    attrs.update(versions())
    for k, v in sim.setup.extra.items():
        attrs[f"setup_{k}"] = _attr(v)
    ds = xr.Dataset(data_vars, coords=coords, attrs=attrs)
    for k, v in sim.scene.metrics(ds).items():
        ds.attrs[f"metric_{k}"] = float(v)
    return ds


def write_atomic(ds: xr.Dataset, path: str | Path) -> Path:
    """Write netCDF4 to a temporary file beside ``path`` and rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
