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
from .schema import SNAP_OUTPUT, SNAP_STOPPED, SNAPSHOT_VARS, TIME_VARS


def versions() -> dict[str, str]:
    import netCDF4
    import pyamg
    import scipy

    from . import pairloops

    return {"sphlab_version": __version__, "numpy_version": np.__version__,
            "scipy_version": scipy.__version__, "pyamg_version": pyamg.__version__,
            "xarray_version": xr.__version__, "netcdf4_version": netCDF4.__version__,
            "numba_version": pairloops.numba.__version__ if pairloops.available() else ""}


def _attr(value: Any) -> Any:
    """A plugin parameter or set-up value as a netCDF attribute (str, numbers and 1-D
    arrays only). netCDF has no boolean attribute type, and an integer would read back as
    ``np.int64(1)``: a boolean is written as the string ``"true"`` or ``"false"`` (the YAML
    spelling of the ``config`` attribute); anything else not a number or a string as its
    repr."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    return repr(value)


def run_dataset(sim, partial: bool = False) -> xr.Dataset:
    """Assemble the run dataset of a :class:`sphlab.simulation.Simulation`.

    ``status`` is ``ok``, ``diverged`` or ``failed`` (an interrupted run is ``failed`` with
    ``status_reason`` saying so); ``partial`` marks a flush of a run still going as
    ``incomplete``. ``status_particles`` (variable) lists the particles involved in a stop;
    ``snapshot_flag`` tells regular output snapshots from the state at a stop.
    """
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
        n0 = len(getattr(sim, "setup0", {}).get("m", sim.setup.m))  # removed: NaN-filled
        arr = np.stack([s[k] for s in snaps]) if snaps else np.zeros((0, n0))
        if k == "phase":
            arr = arr.astype(np.int8)
        data_vars[k] = xr.Variable(("snapshot", "particle"), arr,
                                   {"units": units, "long_name": long_name})
    for name in ("m", "rho", "mu"):
        units = {"m": "kg m-1", "rho": "kg m-2", "mu": "Pa s"}[name]
        long_name = {"m": "particle mass (per unit depth)", "rho": "rest density",
                     "mu": "dynamic viscosity"}[name]
        data_vars[f"particle_{name}"] = xr.Variable(
            "particle", np.asarray(getattr(sim, "setup0", {}).get(
                name, getattr(sim.setup, name)), dtype=float),
            {"units": units, "long_name": long_name})
    flags = np.asarray(getattr(sim, "snap_flags", [SNAP_OUTPUT] * len(snaps)), dtype=np.int8)
    data_vars["snapshot_flag"] = xr.Variable(
        "snapshot", flags,
        {"units": "1", "long_name": "kind of snapshot",
         "flag_values": np.asarray([SNAP_OUTPUT, SNAP_STOPPED], dtype=np.int8),
         "flag_meanings": "output_time state_at_stop"})
    st = sim.status
    involved = np.asarray(st.particles[:100], dtype=np.int64)
    data_vars["status_particles"] = xr.Variable(
        "involved", involved,
        {"units": "1", "long_name": "indices of the particles involved in the stop "
         "(diverged or failed run; empty otherwise)"})
    coords = {
        "time": xr.Variable("time", t, {"units": "s", "long_name": "simulated time"}),
        "snapshot_time": xr.Variable("snapshot", np.asarray(sim.snap_times, dtype=float),
                                     {"units": "s", "long_name": "time of the snapshot"}),
        "particle": xr.Variable("particle", np.arange(n0),
                                {"units": "1", "long_name": "particle index"}),
    }
    cfg = sim.cfg
    steps = np.asarray(rec["step_seconds"][1:], dtype=float)
    status, reason = st.status, st.reason
    if status == "interrupted":
        status, reason = "failed", reason or "interrupted"
    elif partial and status == "ok":
        status = "incomplete"
        reason = (f"flushed at step {sim.state.step}, t = {sim.state.t:.6g} s of "
                  f"{cfg.time.t_end:g} s; the run was still going")
    attrs: dict[str, Any] = {
        "Conventions": "CF-1.8",
        "title": f"sphlab run: {cfg.scene.name}",
        "status": status,
        "status_reason": reason,
        "status_step": int(st.step if st.step >= 0 else sim.state.step),
        "status_time": float(st.time if np.isfinite(st.time) else sim.state.t),
        "status_particles": np.asarray(st.particles[:20] or [-1], dtype=np.int64),
        "config": to_yaml(cfg),
        "n_particles": int(n0),
        "n_steps": int(sim.state.step),
        "dt": float(sim.dt),
        "h": float(sim.h),
        "dx": float(sim.setup.dx),
        "bounds": np.asarray(sim.setup.bounds, dtype=float),
        "kernel": plugin_name(sim.kernel),
        "laplacian": plugin_name(sim.laplacian),
        "solver": plugin_name(sim.solver),
        "scene": plugin_name(sim.scene),
        "boundary": plugin_name(sim.stepper.boundary),
        "wall_seconds": float(getattr(sim, "wall_seconds", 0.0)),
        "median_step_seconds": float(np.median(steps)) if steps.size else 0.0,
        "two_phase_path": int(not sim.stepper.uniform),
        "pair_backend": str(sim.stepper.plist.backend),
        "neighbour_search": str(sim.stepper.plist.search),
        "threads": int(sim.stepper.threads),
        "time_scheme": str(sim.stepper.num.time_scheme),
    }
    shift = getattr(sim, "shift_sigma_initial", None)
    if shift is not None:  # the Fickian shift's diffusion number at t = 0, and its limit
        attrs["shift_sigma_initial"], attrs["shift_sigma_limit"] = (float(a) for a in shift)
        # its largest value over the run, from the recorded max speed and step (the
        # records' dt is the adaptive step's, 0 at a fixed one)
        speed = np.asarray(sim.records.get("max_speed", []), dtype=float)
        dts = np.asarray(sim.records.get("dt", []), dtype=float)
        if speed.size and dts.size == speed.size:
            sigma = sim.stepper.shift_number(speed, np.where(dts > 0, dts, sim.dt))
            if np.isfinite(sigma).any():
                attrs["shift_sigma_max"] = float(np.nanmax(sigma))
    for group, obj in (("kernel", sim.kernel), ("laplacian", sim.laplacian),
                       ("solver", sim.solver), ("scene", sim.scene),
                       ("boundary", sim.stepper.boundary)):
        for k, v in obj.get_params().items():
            attrs[f"{group}_{k}"] = _attr(v)
    attrs.update(versions())
    for k, v in sim.setup.extra.items():
        attrs[f"setup_{k}"] = _attr(v)
    if getattr(st, "traceback", ""):
        attrs["status_traceback"] = st.traceback
    if getattr(sim, "resumed_at", None):
        attrs["resumed_at_steps"] = np.asarray(sim.resumed_at, dtype=np.int64)
    from .probes import extra_variables

    data_vars.update(extra_variables(sim))  # probes, removed / free-surface particles
    ds = xr.Dataset(data_vars, coords=coords, attrs=attrs)
    try:
        metrics = sim.scene.metrics(ds)
        for k, v in metrics.items():
            ds.attrs[f"metric_{k}"] = float(v)
    except Exception as exc:  # a metric must never cost the dataset
        ds.attrs["metric_error"] = f"{type(exc).__name__}: {exc}"
    return ds


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: permissions of written files: what open() would give (mkstemp makes them 0600)
FILE_MODE = 0o666 & ~_read_umask()


def fsync_file(path: str | Path) -> None:
    """Flush a written file to the disk (before it is renamed into place)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(ds: xr.Dataset, path: str | Path) -> Path:
    """Write netCDF4 to a temporary file beside ``path``, fsync it and rename it into
    place: a reader (or a run killed at any moment) sees the old file or the new one,
    never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
        os.chmod(tmp, FILE_MODE)
        fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
