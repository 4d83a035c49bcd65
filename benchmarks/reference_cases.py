"""Reference (validation) cases of the box scene: error tables against exact solutions and
Ghia, Ghia & Shin (1982).

    python benchmarks/reference_cases.py                  # the default tier
    python benchmarks/reference_cases.py --tier full      # the docs' full-resolution tables
    python benchmarks/reference_cases.py --only taylor_green --tier full
    python benchmarks/reference_cases.py --tier quick     # a minute: smoke test of the script

Each case runs one configs/reference/*.yaml at a resolution and time step; the scene's
metrics (``metric_*`` attributes of the run dataset) are printed as one table per
reference and written, one row per case, to benchmarks/results/reference_cases.nc
(dimension ``case``). Rows of cases not rerun are kept from an existing file, so the
tiers and ``--only`` selections can be run piecewise. ``--runs-dir DIR`` also keeps each
run dataset and its figures (the reference figure compares with the exact solution).

Time steps: dt shrinks with the spacing (a constant CFL number U dt / dx) and stays
below the explicit viscous limit 0.125 h^2 / nu of the Morris term.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "reference"
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "reference_cases.nc"


def _case(ref: str, n: int, dt: float, t_end: float, output_every: float,
          **extra: object) -> dict:
    side = int(round(math.sqrt(n))) if ref not in ("couette", "poiseuille") else \
        int(round(math.sqrt(2 * n)))
    return {"name": f"{ref}_n{n}_dt{dt:g}", "reference": ref, "config": CONFIGS / f"{ref}.yaml",
            "side": side,
            "overrides": {"particles.n": n, "time.dt": dt, "time.t_end": t_end,
                          "time.output_every": output_every, **extra}}


def cases(tier: str) -> list[dict]:
    """The cases of a tier (names are unique across tiers for one resolution/dt/t_end)."""
    if tier == "quick":
        return [_case("taylor_green", 400, 2e-3, 0.2, 0.1),
                _case("couette", 200, 2e-3, 0.5, 0.25),
                _case("poiseuille", 200, 2e-3, 0.5, 0.25),
                _case("hydrostatic", 400, 2e-3, 0.5, 0.25),
                _case("cavity_re100", 400, 4e-3, 1.0, 0.5)]
    if tier == "default":
        return [
            # Taylor-Green, Re = 100, U dt / dx = 0.05
            _case("taylor_green", 625, 2e-3, 2.0, 0.25),
            _case("taylor_green", 2500, 1e-3, 2.0, 0.25),
            # channels: H / dx = 20, 40 ("n" is Lx * Ly / dx^2 with Lx = H / 2)
            _case("couette", 200, 2e-3, 5.0, 0.5),
            _case("couette", 800, 1e-3, 5.0, 0.5),
            _case("poiseuille", 200, 2e-3, 5.0, 0.5),
            _case("poiseuille", 800, 1e-3, 5.0, 0.5),
            # still water
            _case("hydrostatic", 400, 2e-3, 3.0, 0.5),
            _case("hydrostatic", 1600, 2e-3, 3.0, 0.5),
            # cavity, Re = 100, to the steady state
            _case("cavity_re100", 400, 4e-3, 20.0, 1.0),
            _case("cavity_re100", 1600, 2e-3, 20.0, 1.0),
            # cavity, Re = 1000, one coarse resolution (the full tier has two fine ones)
            _case("cavity_re1000", 1600, 2e-3, 40.0, 2.5),
        ]
    if tier == "full":
        return [
            _case("taylor_green", 2500, 1e-3, 2.0, 0.25),
            _case("taylor_green", 10000, 5e-4, 2.0, 0.25),
            _case("taylor_green", 40000, 2.5e-4, 2.0, 0.25),
            _case("couette", 800, 1e-3, 5.0, 0.5),
            _case("couette", 3200, 3e-4, 5.0, 0.5),
            _case("poiseuille", 800, 1e-3, 5.0, 0.5),
            _case("poiseuille", 3200, 3e-4, 5.0, 0.5),
            _case("hydrostatic", 1600, 2e-3, 5.0, 0.5),
            _case("hydrostatic", 6400, 1e-3, 5.0, 0.5),
            _case("cavity_re100", 2500, 2e-3, 20.0, 1.0),
            _case("cavity_re100", 10000, 1e-3, 20.0, 1.0),
            _case("cavity_re1000", 4096, 1e-3, 60.0, 5.0),
            _case("cavity_re1000", 16384, 1e-3, 60.0, 5.0),
        ]
    raise ValueError(f"tier {tier!r}; accepted: quick, default, full")


def run_case(case: dict, runs_dir: Path | None) -> dict:
    """Run one case; returns its row (status, sizes, timings, metrics)."""
    from sphlab.config import load
    from sphlab.output import write_atomic
    from sphlab.simulation import Simulation

    cfg = load(case["config"], case["overrides"])
    t0 = time.perf_counter()
    sim = Simulation(cfg)
    status = sim.run(progress=False)
    ds = sim.dataset()
    wall = time.perf_counter() - t0
    if runs_dir is not None:
        from sphlab.plotting import run_figures

        runs_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(ds, runs_dir / f"{case['name']}.nc")
        run_figures(ds, runs_dir, case["name"])
    row = {"case": case["name"], "reference": case["reference"], "status": status.status,
           "status_reason": status.reason, "n_particles": int(sim.setup.n),
           "side_particles": case["side"], "dt": cfg.time.dt, "t_end": float(sim.state.t),
           "n_steps": int(sim.state.step), "wall_seconds": wall,
           "median_step_seconds": float(ds.attrs["median_step_seconds"])}
    row.update({k: float(v) for k, v in ds.attrs.items() if k.startswith("metric_")})
    return row


def row_from_run(case: dict, path: Path) -> dict:
    """A case's row recomputed from its stored run dataset (``--from-runs``): the scene is
    rebuilt from the dataset's ``scene_*`` attributes and its metrics evaluated again, so
    changed or new metrics need no rerun."""
    from sphlab import registry

    ds = xr.load_dataset(path)
    cls = registry.get_plugin_class("scenes", str(ds.attrs["scene"]))
    scene = cls(**{k: ds.attrs[f"scene_{k}"] for k in cls.param_defaults()
                   if f"scene_{k}" in ds.attrs})
    row = {"case": case["name"], "reference": case["reference"],
           "status": str(ds.attrs["status"]), "status_reason": str(ds.attrs["status_reason"]),
           "n_particles": int(ds.attrs["n_particles"]), "side_particles": case["side"],
           "dt": float(ds.attrs["dt"]), "t_end": float(ds["time"].values[-1]),
           "n_steps": int(ds.attrs["n_steps"]), "wall_seconds": float(ds.attrs["wall_seconds"]),
           "median_step_seconds": float(ds.attrs["median_step_seconds"])}
    row.update({f"metric_{k}": float(v) for k, v in scene.metrics(ds).items()})
    return row


def to_dataset(rows: list[dict]) -> xr.Dataset:
    """One row per case; metrics missing in a case are NaN."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys and k != "case"]
    data = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        if any(isinstance(v, str) for v in vals):
            data[k] = ("case", np.array(["" if v is None else str(v) for v in vals]))
        else:
            data[k] = ("case", np.array([np.nan if v is None else float(v) for v in vals]))
    ds = xr.Dataset(data, coords={"case": [r["case"] for r in rows]})
    units = {"dt": "s", "t_end": "s", "wall_seconds": "s", "median_step_seconds": "s"}
    for k in ds.data_vars:
        ds[k].attrs["units"] = units.get(k, "1")
    ds.attrs["title"] = "sphlab reference cases: errors against exact solutions and Ghia 1982"
    return ds


def merge(old: xr.Dataset | None, new: xr.Dataset) -> xr.Dataset:
    """Rows of ``old`` whose case is not in ``new``, then ``new``."""
    if old is None:
        return new
    old = old.copy()
    for var in old.variables.values():
        var.encoding = {}  # a loaded file's fixed string width would truncate new names
    keep = [c for c in old["case"].values if c not in set(new["case"].values)]
    if not keep:
        return new
    return xr.concat([old.sel(case=keep), new], dim="case", data_vars="all",
                     coords="minimal", compat="override", join="outer")


def observed_orders(ds: xr.Dataset, reference: str, metric: str) -> list[tuple]:
    """(n_coarse, n_fine, order) of ``metric`` between successive resolutions of a
    reference, order = log(e_coarse / e_fine) / log(dx_coarse / dx_fine)."""
    sel = ds.where(ds["reference"] == reference, drop=True)
    if metric not in sel or sel.sizes.get("case", 0) < 2:
        return []
    sel = sel.sortby("n_particles")
    n = sel["n_particles"].values
    e = sel[metric].values
    out = []
    for a in range(len(n) - 1):
        if e[a] > 0 and e[a + 1] > 0:
            out.append((int(n[a]), int(n[a + 1]),
                        math.log(e[a] / e[a + 1]) / math.log(math.sqrt(n[a + 1] / n[a]))))
    return out


TABLE_METRICS = {
    "taylor_green": ["metric_l1_error", "metric_l1_error_max", "metric_decay_rate",
                     "metric_decay_rate_error", "metric_umax_error"],
    "couette": ["metric_u_rms_error_t0p5", "metric_u_rms_error_t1", "metric_u_rms_error_t2",
                "metric_u_rms_error_final", "metric_u_max_error_max", "metric_v_max_final"],
    "poiseuille": ["metric_u_rms_error_t0p5", "metric_u_rms_error_t1",
                   "metric_u_rms_error_t2", "metric_u_rms_error_final",
                   "metric_u_max_error_max", "metric_v_max_final"],
    "hydrostatic": ["metric_pressure_rms_error", "metric_pressure_max_error",
                    "metric_spurious_speed_max", "metric_spurious_speed_final"],
    "cavity_re100": ["metric_u_rms_error", "metric_u_max_error", "metric_v_rms_error",
                     "metric_v_max_error", "metric_profile_change_rate"],
    "cavity_re1000": ["metric_u_rms_error", "metric_u_max_error", "metric_v_rms_error",
                      "metric_v_max_error", "metric_profile_change_rate"],
}


def print_tables(ds: xr.Dataset, file=sys.stdout) -> None:
    if "reference" not in ds:
        return
    for ref, metrics in TABLE_METRICS.items():
        sel = ds.where(ds["reference"] == ref, drop=True)
        if sel.sizes.get("case", 0) == 0:
            continue
        sel = sel.sortby("n_particles")
        cols = [m for m in metrics if m in sel]
        head = ["N", "dt", "t_end", "status", "wall s", "ms/step"] + [
            c.removeprefix("metric_") for c in cols]
        print(f"\n{ref}", file=file)
        print(" | ".join(head), file=file)
        for k in range(sel.sizes["case"]):
            r = sel.isel(case=k)
            vals = [f"{int(r['n_particles'])}", f"{float(r['dt']):g}",
                    f"{float(r['t_end']):g}", str(r["status"].values),
                    f"{float(r['wall_seconds']):.0f}",
                    f"{1e3 * float(r['median_step_seconds']):.1f}"]
            vals += [f"{float(r[c]):.4g}" for c in cols]
            print(" | ".join(vals), file=file)
        metric = {"taylor_green": "metric_l1_error"}.get(ref)
        if metric:
            for a, b, order in observed_orders(ds, ref, metric):
                print(f"  observed order of {metric.removeprefix('metric_')}, N {a} -> {b}: "
                      f"{order:.2f}", file=file)
            for a, b, order in observed_orders(ds, ref, "metric_decay_rate_error"):
                print(f"  observed order of decay_rate_error, N {a} -> {b}: {order:.2f}",
                      file=file)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tier", default="default", choices=("quick", "default", "full"))
    ap.add_argument("--only", default="", help="comma-separated references or case names")
    ap.add_argument("-o", "--output", default=str(DEFAULT_OUT))
    ap.add_argument("--runs-dir", default=None, help="keep each run dataset and figures")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--from-runs", default=None,
                    help="recompute the rows of the selected cases from the run datasets "
                         "kept in this directory (--runs-dir of an earlier call), no runs")
    ap.add_argument("--skip-done", action="store_true",
                    help="skip cases already in the output file with status ok (resume)")
    args = ap.parse_args(argv)
    selected = cases(args.tier)
    if args.only:
        wanted = {w.strip() for w in args.only.split(",") if w.strip()}
        selected = [c for c in selected if c["reference"] in wanted or c["name"] in wanted]
    if args.list or not selected:
        for c in selected:
            print(c["name"], c["overrides"])
        return 0 if selected or args.list else 2
    out = Path(args.output)
    old = xr.load_dataset(out) if out.is_file() else None
    if args.skip_done and old is not None:
        done = {str(c) for c, st in zip(old["case"].values, old["status"].values,
                                        strict=True) if str(st) == "ok"}
        selected = [c for c in selected if c["name"] not in done]
    rows = []
    ds = old if old is not None else to_dataset([])
    for c in selected:
        if args.from_runs:
            path = Path(args.from_runs) / f"{c['name']}.nc"
            if not path.is_file():
                continue
            rows.append(row_from_run(c, path))
            if old is not None and c["name"] in set(old["case"].values):
                # keep the measured wall time of the original call (build included)
                rows[-1]["wall_seconds"] = float(old["wall_seconds"].sel(case=c["name"]))
        else:
            print(f"running {c['name']} {c['overrides']}", file=sys.stderr, flush=True)
            rows.append(run_case(c, Path(args.runs_dir) if args.runs_dir else None))
            print(f"  {rows[-1]['status']} in {rows[-1]['wall_seconds']:.0f} s",
                  file=sys.stderr, flush=True)
        ds = merge(old, to_dataset(rows))
        from sphlab.output import write_atomic

        write_atomic(ds, out)  # after every case: a long tier can be stopped and resumed
    print_tables(ds)
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
