"""Wall-time estimate of the chapter study from measured per-step costs (no full run).

    python benchmarks/study_estimate.py [--steps 12] [--warmup 3]
    python benchmarks/study_estimate.py --solver theta=0.05,max_coarse=300 --stem NAME

For each of the chapter's six cases (configs/*.yaml as configs/studies/thesis.yaml lists
them: spin-down at both viscosities, both Rayleigh-Taylor perturbations, the rising drop,
Kelvin-Helmholtz; the chapter's particle counts, dt = 0.001, each config's own shifting
and boundary layer) a few steps are timed after a warm-up; the mean wall and CPU time
per step (neighbour searches and AMG rebuilds amortised in the mean) times the case's
step count t_end / dt gives its estimate. The machine is shared, so the CPU-time
estimate (what the steps cost when they get a core) is printed beside the wall-time
one. configs/studies/thesis.yaml runs exactly these six cases (`sphlab bench ... --workers
2` measures the real wall time); thesis_variants.yaml multiplies them by its Laplacian x
solver axes and adds reference runs.

Results: a table on stdout and benchmarks/results/study_estimate.nc.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASES = {  # name: (config, overrides)
    "spindown": ("vortex_spindown.yaml", {}),
    "spindown_viscous": ("vortex_spindown_viscous.yaml", {}),
    "rayleigh_taylor": ("rayleigh_taylor.yaml", {}),
    "rayleigh_taylor_long_wave": ("rayleigh_taylor_long_wave.yaml", {}),
    "rising_drop": ("rising_drop.yaml", {}),
    "kelvin_helmholtz": ("kelvin_helmholtz.yaml", {}),
}


def measure(config: str, over: dict, steps: int, warmup: int, solver: dict | None) -> dict:
    from sphlab import config as C
    from sphlab.simulation import Simulation

    over = dict(over)
    if solver:
        over.update({f"solver.{k}": v for k, v in solver.items()})
    cfg = C.load(ROOT / "configs" / config, over)
    t0 = time.perf_counter()
    sim = Simulation(cfg)
    build = time.perf_counter() - t0
    wall, cpu, its = [], [], []
    with sim.own_global_rng():
        for k in range(warmup + steps):
            c0 = time.process_time()
            rep = sim.stepper.step(sim.state)
            if k >= warmup:
                cpu.append(time.process_time() - c0)
                wall.append(rep.step_seconds)
                its.append(rep.solver_iterations)
    n_steps = int(round(cfg.time.t_end / cfg.time.dt))
    return {"n": sim.setup.n, "steps": n_steps, "build": build,
            "mean_wall": float(np.mean(wall)), "median_wall": float(np.median(wall)),
            "mean_cpu": float(np.mean(cpu)), "iterations": float(np.mean(its)),
            "shifting": cfg.shifting.method}


def main() -> None:
    warnings.filterwarnings("ignore")
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--solver", default="", help="e.g. name=pyamg_rs (solver.* overrides)")
    ap.add_argument("--stem", default=None,
                    help="the dataset's name under benchmarks/results/ (default: "
                         "study_estimate[_<solver overrides>])")
    a = ap.parse_args()
    import yaml

    solver = {k: yaml.safe_load(v) for k, v in
              (kv.split("=", 1) for kv in a.solver.split(",") if kv)} or None
    rows = {}
    for name, (cfgfile, over) in CASES.items():
        rows[name] = r = measure(cfgfile, over, a.steps, a.warmup, solver)
        print(f"  {name:26s} N={r['n']:>6,d}: {r['mean_wall'] * 1e3:7.1f} ms/step wall, "
              f"{r['mean_cpu'] * 1e3:7.1f} ms cpu, {r['iterations']:.1f} its", flush=True)
    print(f"\n{'case':26s} {'N':>7s} {'steps':>7s} {'ms/step':>8s} {'cpu ms':>7s} "
          f"{'hours':>6s} {'cpu h':>6s}")
    tot_w = tot_c = 0.0
    for name, r in rows.items():
        hw = r["steps"] * r["mean_wall"] / 3600
        hc = r["steps"] * r["mean_cpu"] / 3600
        tot_w += hw
        tot_c += hc
        print(f"{name:26s} {r['n']:>7,d} {r['steps']:>7,d} {r['mean_wall'] * 1e3:8.1f} "
              f"{r['mean_cpu'] * 1e3:7.1f} {hw:6.2f} {hc:6.2f}")
    print(f"{'total (one method)':26s} {'':>7s} {sum(r['steps'] for r in rows.values()):>7,d}"
          f" {'':>8s} {'':>7s} {tot_w:6.2f} {tot_c:6.2f}")
    print(f"two cases at a time on the two cores (CPU estimate / 2): {tot_c / 2:.2f} h; "
          f"configs/studies/thesis_variants.yaml has 3 Laplacians x 2 solvers per "
          f"problem and reference runs at 2x resolution, so it is several times that")
    import xarray as xr

    names = list(rows)
    ds = xr.Dataset(
        {k: ("case", [rows[c][k] for c in names]) for k in
         ("n", "steps", "mean_wall", "median_wall", "mean_cpu", "iterations")},
        coords={"case": names},
        attrs={"total_hours_wall": tot_w, "total_hours_cpu": tot_c,
               "solver_override": str(solver), "machine": f"{os.cpu_count()} CPUs"})
    for k in ("mean_wall", "median_wall", "mean_cpu"):
        ds[k].attrs["units"] = "s"
    tag = "" if not solver else "_" + "_".join(f"{k}{v}" for k, v in solver.items())
    from sphlab.output import write_atomic

    stem = a.stem or f"study_estimate{tag}"
    print(f"wrote {write_atomic(ds, ROOT / 'benchmarks' / 'results' / f'{stem}.nc')}")


if __name__ == "__main__":
    main()
